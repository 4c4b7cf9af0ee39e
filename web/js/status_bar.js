// The status bar: connection (with the automatic reconnect's countdown), role, who holds the
// control lease (take it / release it), data fps vs display fps, end-to-end latency (frame
// capture to paint), the control loop's period and jitter, the identified force gain, whether
// the estimator's model still fits the bead and what is not calibrated. Refreshed four times a
// second.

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
      ident: $('#st-ident'),
      model: $('#st-model'),
      calib: $('#st-calib'),
      identifyTiming: $('#identify-timing'),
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
    this.el.identifyTiming?.addEventListener('click', () => this.identifyTiming());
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
    this.renderIdentification(s.telemetry);
    this.renderModel(s.telemetry);
    el.time.textContent = s.telemetry ? `t ${s.telemetry.time_s.toFixed(0)} s` : "";
  }

  /** Start the timing identification; its progress and result show beside. */
  async identifyTiming() {
    const r = await this.commands.send('identify', { what: 'timing' });
    if (r) this.notices.info(`Identifying the timing: about ${r.duration_s.toFixed(0)} s of small moves of the bead.`);
  }

  /** The model-mismatch monitor's verdict, and what is still nominal. */
  renderModel(t) {
    const { model, calib } = this.el;
    if (!model || !calib) return;
    if (!t) {
      model.textContent = '';
      calib.textContent = '';
      return;
    }
    const inn = t.innovations;
    if (!inn) {
      model.dataset.state = 'off';
      model.textContent = 'model: not watched';
    } else {
      model.dataset.state = t.model_mismatch ? 'mismatch' : (inn.mean_nis == null ? 'waiting' : 'ok');
      const nis = inn.mean_nis == null ? 'too few frames yet' : `mean NIS ${inn.mean_nis.toFixed(2)}, band ${inn.band[0].toFixed(2)}–${inn.band[1].toFixed(2)}`;
      model.textContent = t.model_mismatch ? 'MODEL MISMATCH' : (inn.mean_nis == null ? 'model: –' : 'model fits');
      model.title = `the state estimator's normalised innovations over ${inn.window_s} s: ${nis} (2 when the model describes the bead)`
        + (t.model_mismatch ? '\nThe bead does not move as the model predicts: calibrate what is uncalibrated, or let the force-gain identification settle.' : '');
    }
    const cs = t.calibration_status;
    if (!cs) {
      calib.textContent = '';
      return;
    }
    calib.dataset.state = cs.uncalibrated.length ? 'uncalibrated' : 'calibrated';
    const ti = t.timing_identification;
    const timing = ti?.state === 'running' ? ` · identifying timing ${(100 * ti.progress).toFixed(0)} %`
      : ti?.state === 'failed' ? ` · timing identification failed: ${ti.message}`
        : ti?.state === 'done' ? ` · delay ${(ti.delay_s * 1e3).toFixed(1)} ms identified` : '';
    calib.textContent = (cs.uncalibrated.length ? `uncalibrated: ${cs.uncalibrated.join(', ')}` : 'calibrated') + timing;
    const button = this.el.identifyTiming;
    if (button) {
      button.hidden = !(this.store.isOperator && this.store.connected);
      button.disabled = ti?.state === 'running';
    }
    calib.title = `camera ${cs.camera}, timing ${cs.timing}, field ${cs.field}`
      + (cs.uncalibrated.length ? '\nFigures measured now are in nominal units: calibrate before you publish one.' : '');
  }

  /** The identified force gain with its sigma, where it started and how much motion it saw;
   * the 2x2 correction and the delay in the tooltip. Null telemetry: identification off. */
  renderIdentification(t) {
    const el = this.el.ident;
    if (!el) return;
    if (!t) {
      el.textContent = '';
      return;
    }
    const id = t.identification;
    el.dataset.state = id ? 'on' : 'off';
    if (!id) {
      el.textContent = 'force gain: model (identification off)';
      el.title = 'identification.enabled is off: the force model is used as it is';
      return;
    }
    const learning = id.excited_samples === 0 ? ', not moved yet' : '';
    el.textContent = `force gain ${id.force_gain.toFixed(3)} ± ${id.force_gain_sigma.toFixed(3)}${learning}`;
    const [[a, b], [c, d]] = id.direction_correction;
    const diameter = id.measured_diameter_um == null ? 'not measured' : `${id.measured_diameter_um.toFixed(1)} um`;
    const applied = [
      id.applied_to_allocation ? 'allocation' : null,
      id.applied_to_estimator ? 'estimator' : null,
      id.applied_to_speeds ? 'speeds' : null,
    ].filter(Boolean).join(', ') || 'nothing';
    el.title = `the bead's speed over the model's for the same force${t.simulated ? ' (simulated: the digital twin)' : ''}\n`
      + `prior ${id.prior_gain.toFixed(3)} from the measured diameter ${diameter}\n`
      + `2x2 correction [[${a.toFixed(3)}, ${b.toFixed(3)}], [${c.toFixed(3)}, ${d.toFixed(3)}]]${id.direction_corrected ? ' (allocated through)' : ''}\n`
      + `delay ${(id.delay_s * 1e3).toFixed(1)} ms (${id.delay_source})\n`
      + `${id.excited_samples} of ${id.samples} frame pairs moved the gain; applied to ${applied}`;
  }
}
