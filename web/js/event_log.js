// The event log panel: what happened, when and who did it, newest first. From the socket's
// events (faults, track lost, lease changes...), the page's own notices, and, for an operator,
// the server's audit log (every command, accepted or refused, and by whom), fetched while the
// panel is open. Notices fade; this keeps them.

const KEEP = 300;
const AUDIT_EVERY_MS = 2000;

export class EventLog {
  constructor({ root, connection, notices, token }) {
    this.list = root.querySelector('ol');
    this.details = root;
    this.token = token;
    this.entries = [];
    this.seenAudit = new Set();
    connection.on('event', (e) => this.add(Date.now(), 'server', describeEvent(e), e.event === 'fault' ? 'error' : 'event'));
    notices.onShow((text, kind) => this.add(Date.now(), 'this page', text, kind));
    root.addEventListener('toggle', () => this.poll());
    setInterval(() => this.poll(), AUDIT_EVERY_MS);
  }

  add(atMs, who, what, kind) {
    this.entries.unshift({ atMs, who, what, kind });
    if (this.entries.length > KEEP) this.entries.pop();
    if (this.details.open) this.render();
  }

  async poll() {
    if (!this.details.open) return;
    if (this.token) {
      try {
        const res = await fetch('/api/v1/audit', { headers: { authorization: `Bearer ${this.token}` } });
        if (res.ok) {
          for (const a of (await res.json()).entries) {
            const key = `${a.unix_time_s}|${a.client}|${a.action}`;
            if (this.seenAudit.has(key)) continue;
            this.seenAudit.add(key);
            const what = `${a.action.replace(/_/g, ' ')}${a.ok ? '' : ` refused (${a.error}${a.message ? `: ${a.message}` : ''})`}`;
            this.entries.push({ atMs: a.unix_time_s * 1000, who: `${a.client} (${a.role})`, what, kind: a.ok ? 'audit' : 'error' });
          }
          this.entries.sort((x, y) => y.atMs - x.atMs);
          this.entries.length = Math.min(this.entries.length, KEEP);
        }
      } catch {
        // the log shows what it has; the connection status says why nothing new comes
      }
    }
    this.render();
  }

  render() {
    const items = this.entries.slice(0, 100).map((e) => {
      const li = document.createElement('li');
      li.dataset.kind = e.kind;
      const time = document.createElement('time');
      time.dateTime = new Date(e.atMs).toISOString();
      time.textContent = new Date(e.atMs).toLocaleTimeString();
      const who = document.createElement('span');
      who.className = 'who';
      who.textContent = e.who;
      const what = document.createElement('span');
      what.textContent = e.what;
      li.append(time, ' ', who, ' ', what);
      return li;
    });
    this.list.replaceChildren(...items);
  }
}

function describeEvent(e) {
  const name = (e.event || 'event').replace(/_/g, ' ');
  if (e.fault) return `${name}: ${e.fault.kind.replace(/_/g, ' ')}: ${e.fault.message}`;
  if (e.message) return `${name}: ${e.message}`;
  if (e.who) return `${name}: ${e.who}`;
  return name;
}
