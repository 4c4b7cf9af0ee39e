// The one place the page sends commands: checks that this page may command (role, lease,
// connection), sends over the WebSocket, and reports refusals as notices. The emergency stop
// goes over REST when the socket is down, so it never waits for a reconnect.

const ALWAYS_ALLOWED = new Set(['estop', 'lease_acquire', 'lease_release']);

export class Commands {
  constructor({ connection, store, notices, token }) {
    this.connection = connection;
    this.store = store;
    this.notices = notices;
    this.token = token;
  }

  /**
   * Send `action`; resolves with the result, or with null when it was refused (the reason is
   * shown). Never rejects, so callers need no catch.
   */
  async send(action, body, { quiet = false } = {}) {
    const blocker = this.store.commandBlocker;
    if (blocker && !(ALWAYS_ALLOWED.has(action) && this.store.isOperator && this.store.connected)) {
      if (!quiet) this.notices.error(blocker);
      return null;
    }
    try {
      return await this.connection.command(action, body);
    } catch (e) {
      const field = e.field ? ` (${e.field})` : '';
      this.notices.error(`${action.replace(/_/g, ' ')} refused: ${e.message}${field}`);
      return null;
    }
  }

  /** Emergency stop: currents to zero now. Over the socket, else over REST. */
  async estop(reason = 'emergency stop from the dashboard') {
    if (!this.store.isOperator || !this.token) {
      this.notices.error('Only an operator can stop the rig from this page (this page is view only).');
      return false;
    }
    if (this.connection.open) {
      const r = await this.send('estop', { reason });
      if (r) {
        this.notices.error('EMERGENCY STOP: coils off. Reset to continue.');
        return true;
      }
    }
    try {
      const res = await fetch('/api/v1/estop', {
        method: 'POST',
        headers: { authorization: `Bearer ${this.token}`, 'content-type': 'application/json' },
        body: JSON.stringify({ reason }),
      });
      if (res.ok) {
        this.notices.error('EMERGENCY STOP (sent over REST): coils off. Reset to continue.');
        return true;
      }
      this.notices.error(`Emergency stop refused: HTTP ${res.status}`);
    } catch (e) {
      this.notices.error(`Emergency stop could not reach the server: ${e.message}`);
    }
    return false;
  }
}
