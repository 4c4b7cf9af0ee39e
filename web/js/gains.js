// The controller picker and its gains, each with its unit and its allowed range. The ranges
// are the server's checks (server/control/{path_follower,line_tracker,pi_controller}.rs
// `validate`), shown so the operator knows them; the server still checks every value and
// its refusal is shown. The form follows the server's values until the operator edits it.

export const CONTROLLERS = {
  follower: {
    label: 'Path follower (ours)',
    params: [
      ['cruise_um_s', 'Cruise speed', 'um/s', 0, 1e5],
      ['speed_margin', 'Speed margin', '', 0.05, 1],
      ['cross_gain_per_s', 'Cross-track gain', '1/s', 0, 1e4],
      ['cross_ki_per_s2', 'Cross-track integral', '1/s²', 0, 1e5],
      ['cross_max_um_s', 'Max cross correction', 'um/s', 0, 1e5],
      ['hold_gain_per_s', 'Hold gain', '1/s', 0, 1e4],
      ['hold_ki_per_s2', 'Hold integral', '1/s²', 0, 1e5],
      ['reaction_s', 'Reaction time', 's', 1e-4, 10],
      ['corner_overshoot_um', 'Corner overshoot', 'um', 0.01, 1e4],
      ['arrive_um', 'Arrival radius', 'um', 0.01, 1e4],
      ['drift_compensation', 'Drift compensation', 'bool'],
    ],
  },
  line: {
    label: 'Line tracking (thesis Part II)',
    params: [
      ['boundary_um', 'Boundary b', 'um', 0.1, 1e4],
      ['exponent', 'Exponent n', '', 0.05, 20],
      ['ki_rad_per_um_s', 'Integral gain Ki', 'rad/(um s)', 0, 1],
      ['force_fraction', 'Force fraction', '', 0, 1],
      ['switching', 'Waypoint switching', ['progress', 'distance', 'smooth']],
    ],
  },
  pi: {
    label: 'PI per axis (thesis Part I)',
    params: [
      ['kp_per_s', 'Kp', '1/s', 0, 1e4],
      ['ki_per_s2', 'Ki', '1/s²', 0, 1e4],
      ['switch_radius_um', 'Switch radius', 'um', 0.1, 1e4],
      ['anti_windup', 'Anti-windup', 'bool'],
      ['saturation_um_s', 'Saturation speed', 'um/s', 0, 1e5],
    ],
  },
};

export const ALLOCATORS = {
  optimal: 'Optimal (least current)',
  axis: 'Per axis (thesis Part I)',
  'thesis-lm': 'Levenberg–Marquardt (thesis Part II)',
};

function fmtLimit(v) {
  return Math.abs(v) >= 1e4 ? v.toExponential(0).replace('+', '') : String(v);
}

export class GainsForm {
  constructor({ root, store, commands, notices }) {
    this.root = root;
    this.store = store;
    this.commands = commands;
    this.notices = notices;
    this.kind = root.querySelector('#controller-kind');
    this.allocator = root.querySelector('#allocator-kind');
    this.table = root.querySelector('#gains');
    this.applyButton = root.querySelector('#gains-apply');
    this.revertButton = root.querySelector('#gains-revert');
    this.dirty = false;
    this.shownRevision = -1;
    for (const [k, c] of Object.entries(CONTROLLERS)) this.kind.add(new Option(c.label, k));
    for (const [k, label] of Object.entries(ALLOCATORS)) this.allocator.add(new Option(label, k));
    this.kind.addEventListener('change', () => {
      this.dirty = true;
      this.build(this.kind.value, this.store.telemetry?.control);
    });
    this.allocator.addEventListener('change', () => (this.dirty = true));
    this.table.addEventListener('input', () => (this.dirty = true));
    root.addEventListener('submit', (e) => {
      e.preventDefault();
      this.apply();
    });
    this.revertButton.addEventListener('click', () => {
      this.dirty = false;
      this.refresh(true);
    });
    store.subscribe('telemetry', () => this.refresh(false));
  }

  refresh(force) {
    const t = this.store.telemetry;
    if (!t) return;
    if (!force && (this.dirty || t.revisions.controller === this.shownRevision)) return;
    this.shownRevision = t.revisions.controller;
    this.kind.value = t.control.controller;
    this.allocator.value = t.control.allocator;
    this.build(t.control.controller, t.control);
  }

  build(kind, control) {
    const values = control?.[kind] || {};
    this.table.replaceChildren();
    for (const [key, label, unit, lo, hi] of CONTROLLERS[kind].params) {
      const id = `gain-${kind}-${key}`;
      const row = document.createElement('div');
      row.className = 'gain';
      const l = document.createElement('label');
      l.htmlFor = id;
      let input;
      if (unit === 'bool') {
        l.textContent = label;
        input = document.createElement('input');
        input.type = 'checkbox';
        input.checked = Boolean(values[key]);
      } else if (Array.isArray(unit)) {
        l.textContent = label;
        input = document.createElement('select');
        for (const opt of unit) input.add(new Option(opt, opt));
        input.value = values[key] ?? unit[0];
      } else {
        l.innerHTML = '';
        l.append(label, ' ');
        if (unit) {
          const u = document.createElement('span');
          u.className = 'unit';
          u.textContent = `[${unit}]`;
          l.append(u);
        }
        input = document.createElement('input');
        input.type = 'number';
        input.min = String(lo);
        input.max = String(hi);
        input.step = 'any';
        input.required = true;
        input.value = values[key] ?? '';
        input.title = `${fmtLimit(lo)} to ${fmtLimit(hi)}${unit ? ` ${unit}` : ''}`;
      }
      input.id = id;
      input.name = key;
      input.dataset.command = '';
      input.dataset.key = key;
      row.append(l, input);
      if (lo !== undefined && typeof unit === 'string' && unit !== 'bool') {
        const range = document.createElement('span');
        range.className = 'range';
        range.textContent = `${fmtLimit(lo)}–${fmtLimit(hi)}`;
        row.append(range);
      }
      this.table.append(row);
    }
    this.store.publish('permissions');
  }

  async apply() {
    const kind = this.kind.value;
    const params = {};
    for (const input of this.table.querySelectorAll('[data-key]')) {
      if (input.type === 'checkbox') params[input.dataset.key] = input.checked;
      else if (input.tagName === 'SELECT') params[input.dataset.key] = input.value;
      else {
        if (!input.checkValidity()) {
          this.notices.error(`${input.dataset.key}: ${input.validationMessage} (allowed ${input.title})`);
          input.focus();
          return;
        }
        params[input.dataset.key] = Number(input.value);
      }
    }
    const body = { controller: kind, allocator: this.allocator.value, [kind]: params };
    const r = await this.commands.send('set_controller', body);
    if (r) {
      this.dirty = false;
      this.notices.info(`Controller: ${CONTROLLERS[kind].label}, gains applied`);
    }
  }
}
