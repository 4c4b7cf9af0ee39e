// Short messages for the operator (command refused, plan found, reconnected...), shown in a
// live region so screen readers announce them; each fades after a while. The log keeps the
// last ones for the tests and for a look back.

const SHOW_MS = 6000;
const KEEP = 50;

export class Notices {
  constructor(element) {
    this.element = element;
    this.log = [];
    this.listeners = [];
  }

  /** Call `fn(text, kind)` for every notice (the event log keeps them). */
  onShow(fn) {
    this.listeners.push(fn);
  }

  show(text, kind = 'info') {
    const last = this.log[this.log.length - 1];
    const repeat = last && last.text === text && Date.now() - last.at < 3000;
    this.log.push({ text, kind, at: Date.now() });
    for (const fn of this.listeners) fn(text, kind);
    if (repeat) return; // the same message is still on screen
    if (this.log.length > KEEP) this.log.shift();
    const item = document.createElement('div');
    item.className = `notice notice-${kind}`;
    item.textContent = text;
    this.element.append(item);
    while (this.element.children.length > 4) this.element.firstElementChild.remove();
    setTimeout(() => item.remove(), kind === 'error' ? SHOW_MS * 2 : SHOW_MS);
  }

  info(text) {
    this.show(text, 'info');
  }

  error(text) {
    this.show(text, 'error');
  }
}
