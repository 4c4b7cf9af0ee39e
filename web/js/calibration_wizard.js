// The calibration wizard for the marker plate (thesis appendix "Markers"): switch the twin to
// the plate, click the centre dot, then the dot 300 um to its right; the server fits the
// transform and the wizard shows offset, rotation and scale to accept or redo.
//
// Steps: idle -> centre -> right -> review -> (accept: idle | redo: centre); cancel anywhere.

const STEPS = {
  idle: 'Calibrate the camera against the marker plate: offset, rotation and scale of the image.',
  centre: 'Step 1 of 2: click the centre dot of the marker plate.',
  right: 'Step 2 of 2: click the dot to the right of the centre dot (300 um away).',
  busy: 'Fitting the transform…',
  review: 'Check the result, then accept it or redo the clicks.',
};

function fmtTransform(t, width, height) {
  const dx = t.origin_px[0] - width / 2;
  const dy = t.origin_px[1] - height / 2;
  return {
    offset: `${dx >= 0 ? '+' : ''}${dx.toFixed(2)}, ${dy >= 0 ? '+' : ''}${dy.toFixed(2)} px from the image centre`,
    rotation: `${((t.rotation_rad * 180) / Math.PI).toFixed(3)}°`,
    scale: `${t.um_per_px.toFixed(4)} um/px`,
  };
}

export class CalibrationWizard {
  constructor({ root, store, commands, notices, modes, view }) {
    this.root = root;
    this.store = store;
    this.commands = commands;
    this.notices = notices;
    this.modes = modes;
    this.view = view;
    this.step = 'idle';
    this.el = {
      text: root.querySelector('#calib-step'),
      current: root.querySelector('#calib-current'),
      result: root.querySelector('#calib-result'),
      start: root.querySelector('#calib-start'),
      accept: root.querySelector('#calib-accept'),
      redo: root.querySelector('#calib-redo'),
      cancel: root.querySelector('#calib-cancel'),
    };
    this.el.start.addEventListener('click', () => this.start());
    this.el.accept.addEventListener('click', () => this.accept());
    this.el.redo.addEventListener('click', () => this.redo());
    this.el.cancel.addEventListener('click', () => this.cancel());
    modes.calibrationClick = (u, v) => this.click(u, v);
    store.subscribe('telemetry', (t) => this.follow(t));
    this.show();
  }

  get size() {
    const cam = this.store.hello?.rig?.camera;
    return [cam?.width_px ?? 1024, cam?.height_px ?? 768];
  }

  setStep(step) {
    this.step = step;
    this.show();
  }

  show() {
    const s = this.step;
    this.root.dataset.step = s;
    this.el.text.textContent = STEPS[s];
    this.el.start.hidden = s !== 'idle';
    this.el.accept.hidden = s !== 'review';
    this.el.redo.hidden = s !== 'review';
    this.el.cancel.hidden = s === 'idle';
    this.el.result.hidden = s !== 'review';
    if (s === 'centre' || s === 'right') this.store.setMode('calibrate');
    else if (this.store.ui.mode === 'calibrate') this.store.setMode('look');
  }

  /** Keep in step with the server: another operator may start or end a calibration. */
  follow(t) {
    const cal = t.calibration;
    const [w, h] = this.size;
    const f = fmtTransform(cal.transform, w, h);
    this.el.current.textContent = `In use (${cal.source}): ${f.scale}, ${f.rotation}, origin ${f.offset}`;
    // Telemetry sent before our start may still arrive: only an end seen after a start counts.
    if (cal.active) this.seenActive = true;
    if (!cal.active && this.seenActive && this.step !== 'idle' && this.step !== 'busy') {
      this.seenActive = false;
      this.store.ui.calibrationClicks = [];
      this.setStep('idle');
    }
  }

  async start() {
    const r = await this.commands.send('calibration_start');
    if (!r) return;
    this.seenActive = false;
    this.store.ui.calibrationClicks = [];
    this.setStep('centre');
    this.notices.info('The marker plate is under the microscope; coils are off.');
  }

  async click(u, v) {
    if (this.step === 'centre') {
      this.store.ui.calibrationClicks = [[u, v]];
      this.setStep('right');
    } else if (this.step === 'right') {
      const [c] = this.store.ui.calibrationClicks;
      this.store.ui.calibrationClicks = [c, [u, v]];
      this.setStep('busy');
      const r = await this.commands.send('calibration_clicks', {
        centre_px: { x_px: c[0], y_px: c[1] },
        right_px: { x_px: u, y_px: v },
      });
      if (!r) {
        this.store.ui.calibrationClicks = [];
        this.setStep('centre');
        return;
      }
      this.showResult(r);
      this.setStep('review');
    }
    this.view.invalidate();
  }

  showResult(r) {
    const [w, h] = this.size;
    const f = fmtTransform(r.transform, w, h);
    const rows = [
      ['Offset', f.offset],
      ['Rotation', f.rotation],
      ['Scale', f.scale],
      ['Dots used', String(r.dots_used)],
      ['Residual', `${r.residual_rms_px.toFixed(3)} px rms`],
    ];
    this.el.result.replaceChildren(
      ...rows.flatMap(([k, v]) => {
        const dt = document.createElement('dt');
        dt.textContent = k;
        const dd = document.createElement('dd');
        dd.textContent = v;
        dd.dataset.field = k.toLowerCase().replace(' ', '_');
        return [dt, dd];
      }),
    );
  }

  async accept() {
    const r = await this.commands.send('calibration_accept');
    if (!r) return;
    this.store.ui.calibrationClicks = [];
    this.setStep('idle');
    this.notices.info('Calibration accepted and saved: pixels and micrometres now use it.');
    this.view.invalidate();
  }

  redo() {
    this.store.ui.calibrationClicks = [];
    this.setStep('centre');
    this.view.invalidate();
  }

  async cancel() {
    this.store.ui.calibrationClicks = [];
    this.setStep('idle');
    await this.commands.send('calibration_cancel');
    this.view.invalidate();
  }

  /** Esc while clicking dots: start the clicks again. */
  escape() {
    if (this.step === 'right') {
      this.redo();
      return true;
    }
    return false;
  }
}
