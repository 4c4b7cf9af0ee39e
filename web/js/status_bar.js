// The status bar: connection (with the automatic reconnect's countdown), role, who holds the
// control lease (take it / release it), data fps vs display fps, end-to-end latency (frame
// capture to paint), and the control loop's period and jitter. Refreshed four times a second.

export class StatusBar {
  constructor({ root, store, connection, view, commands, notices }) {
    this.store = store;
    this.connection = connection;
    this.view = view;
    this.commands = commands;
    this.notices = notices;
    const $ = (sel) => root.querySelector(sel);
    this.el = {
      conn: $('#st-conn'),
      role: $('#st-role'),
      lease: $('#st-lease'),
      take: $('#lease-take'),
      release: $('#lease-release'),
      fps: $('#st-fps'),
      latency: $('#st-latency'),
      loop: $('#st-loop'),
      time: $('#st-time'),
    };
    this.conn = { state: 'connecting' };
    this.retryAt = null;
    connection.on('state', (s) => {
      this.conn = s;
      this.retryAt = s.retryInMs ? Date.now() + s.retryInMs : null;
      this.render();
    });
    this.el.take.addEventListener('click', () => this.take());
    this.el.release.addEventListener('click', () => this.release());
    this.el.conn.addEventListener('click', () => connection.retryNow());
    store.subscribe('permissions', () => this.render());
    store.subscribe('lease', () => this.renderLease());
    setInterval(() => this.render(), 250);
    this.render();
  }

  async take() {
    const r = await this.commands.send('lease_acquire', { take_over: true });
    if (r) {
      this.store.setLease(r.lease);
      this.notices.info(r.taken_from ? `Control lease taken over from ${r.taken_from}` : 'You hold the control lease');
    }
  }

  async release() {
    const r = await this.commands.send('lease_release');
    if (r) {
      this.store.setLease(r.lease);
      this.notices.info('Control lease released');
    }
  }

  renderLease() {
    const s = this.store;
    const holder = s.lease?.holder;
    const mine = holder && holder === s.session;
    this.el.lease.textContent = holder ? (mine ? `lease: you (${holder})` : `lease: ${holder}`) : 'lease: free';
    this.el.lease.dataset.mine = String(Boolean(mine));
    const op = s.isOperator && s.connected;
    this.el.take.hidden = !op || mine;
    this.el.release.hidden = !op || !mine;
  }

  render() {
    const s = this.store;
    const c = this.conn;
    const el = this.el;
    if (c.state === 'open') {
      el.conn.textContent = '● connected';
    } else if (c.state === 'closed') {
      const left = this.retryAt ? Math.max(0, Math.ceil((this.retryAt - Date.now()) / 1000)) : 0;
      el.conn.textContent = `● disconnected (${c.reason || 'no server'}): reconnecting in ${left} s`;
    } else {
      el.conn.textContent = c.state === 'reconnecting' ? '● reconnecting…' : '● connecting…';
    }
    el.conn.dataset.state = c.state;
    el.role.textContent = `role: ${s.role}${s.session ? ` (${s.session})` : ''}`;
    this.renderLease();
    const v = this.view.stats();
    el.fps.textContent = `data ${v.dataFps.toFixed(1)} fps · display ${v.displayFps.toFixed(1)} fps`;
    el.latency.textContent = v.latencyMs == null ? 'latency –' : `latency ${v.latencyMs.toFixed(0)} ms`;
    const off = this.connection.clockOffsetMs;
    el.latency.title = off == null
      ? 'capture to paint; the clock offset is not estimated yet'
      : `capture to paint, on this page's clock: the server's clock is ${off.toFixed(1)} ms ahead (estimated from heartbeats, round trip ${this.connection.clockRttMs.toFixed(1)} ms)`;
    const tm = s.telemetry?.timing;
    el.loop.textContent = tm
      ? `loop ${tm.period_p50_ms.toFixed(1)} ms (nominal ${tm.nominal_period_ms.toFixed(1)}) · jitter p99 ${tm.jitter_p99_ms.toFixed(1)} ms`
      : 'loop –';
    el.loop.title = tm
      ? `median period ${tm.period_p50_ms.toFixed(2)} ms, p99 ${tm.period_p99_ms.toFixed(2)} ms; processing ${tm.processing_ms.toFixed(2)} ms (track ${tm.track_ms.toFixed(2)}, detect ${tm.detect_ms.toFixed(2)}, control ${tm.control_ms.toFixed(2)})`
      : '';
    el.time.textContent = s.telemetry ? `t ${s.telemetry.time_s.toFixed(0)} s` : "";
  }
}
