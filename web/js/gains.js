// The controller picker and its gains, each with its unit and its allowed range, built from
// the server's gain tables (GET /api/v1/controller/spec: server/control/gain_spec.rs, the same
// tables the configuration's validation checks), so the page cannot disagree with the server.
// The server still checks every value and its refusal is shown. The form follows the server's
// values until the operator edits it.

/** The controller spec from the server: `{controllers: [{name, label, params}], allocators}`. */
export async function fetchControlSpec() {
  const res = await fetch('/api/v1/controller/spec', { cache: 'no-store' });
  if (!res.ok) throw new Error(`GET /api/v1/controller/spec: ${res.status}`);
  return res.json();
}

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
    /** Controller name -> {label, params}, from the server. */
    this.controllers = {};
    this.ready = fetchControlSpec()
      .then((spec) => {
        for (const c of spec.controllers) {
          this.controllers[c.name] = c;
          this.kind.add(new Option(c.label, c.name));
        }
        for (const a of spec.allocators) this.allocator.add(new Option(a.label, a.name));
        this.refresh(true);
      })
      .catch((e) => notices.error(`The controller form is unavailable: ${e.message}`));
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
    if (!t || !this.controllers[t.control.controller]) return;
    if (!force && (this.dirty || t.revisions.controller === this.shownRevision)) return;
    this.shownRevision = t.revisions.controller;
    this.kind.value = t.control.controller;
    this.allocator.value = t.control.allocator;
    this.build(t.control.controller, t.control);
  }

  build(kind, control) {
    const values = control?.[kind] || {};
    this.table.replaceChildren();
    for (const p of this.controllers[kind]?.params ?? []) {
      const { name: key, label, unit } = p;
      const id = `gain-${kind}-${key}`;
      const row = document.createElement('div');
      row.className = 'gain';
      row.title = p.description;
      const l = document.createElement('label');
      l.htmlFor = id;
      let input;
      if (p.kind === 'flag') {
        l.textContent = label;
        input = document.createElement('input');
        input.type = 'checkbox';
        input.checked = Boolean(values[key] ?? p.default);
      } else if (p.kind === 'choice') {
        l.textContent = label;
        input = document.createElement('select');
        for (const opt of p.options) input.add(new Option(opt, opt));
        input.value = values[key] ?? p.default;
      } else {
        l.append(label, ' ');
        if (unit) {
          const u = document.createElement('span');
          u.className = 'unit';
          u.textContent = `[${unit}]`;
          l.append(u);
        }
        input = document.createElement('input');
        input.type = 'number';
        input.min = String(p.min);
        input.max = String(p.max);
        input.step = 'any';
        input.required = true;
        input.value = values[key] ?? '';
        input.title = `${fmtLimit(p.min)} to ${fmtLimit(p.max)}${unit ? ` ${unit}` : ''}; default ${p.default}`;
      }
      input.id = id;
      input.name = key;
      input.dataset.command = '';
      input.dataset.key = key;
      row.append(l, input);
      if (p.kind === 'number') {
        const range = document.createElement('span');
        range.className = 'range';
        range.textContent = `${fmtLimit(p.min)}–${fmtLimit(p.max)}`;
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
      this.notices.info(`Controller: ${this.controllers[kind].label}, gains applied`);
    }
  }
}
