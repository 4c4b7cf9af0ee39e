// The image stream this page asks for: size and rate, chosen on the page (the server's
// default until then: operators full size at the loop rate, viewers smaller and fewer), and no
// frames at all while the tab is hidden.

export class StreamSettings {
  constructor({ connection, scale, fps }) {
    this.connection = connection;
    this.scaleSelect = scale;
    this.fpsSelect = fps;
    // What the server says this page gets (hello, then each `subscribed`).
    this.current = null;
    this.chosen = {};
    connection.on('subscribed', (m) => {
      if (m.frames.max_fps > 0) this.show(m.frames);
      else this.current = m.frames;
    });
    scale.addEventListener('change', () => this.choose({ scale: Number(scale.value) }));
    fps.addEventListener('change', () => this.choose({ max_fps: Number(fps.value) }));
    document.addEventListener('visibilitychange', () => this.visibility());
  }

  /** Reflect a setting in the selects (adding an option for a value the list lacks). */
  show(frames) {
    if (!frames) return;
    this.current = frames;
    select(this.scaleSelect, frames.scale, (v) => `${v}`);
    select(this.fpsSelect, frames.max_fps, (v) => `${v} fps`);
  }

  choose(change) {
    this.chosen = { ...this.chosen, ...change };
    if (!document.hidden) this.connection.requestFrames(this.chosen);
  }

  visibility() {
    if (document.hidden) {
      this.connection.requestFrames({ max_fps: 0 });
    } else {
      const fps = this.chosen.max_fps ?? Number(this.fpsSelect.value);
      this.connection.requestFrames({ ...this.chosen, max_fps: fps });
    }
  }
}

function select(el, value, label) {
  const v = String(value);
  if (![...el.options].some((o) => o.value === v)) {
    const o = document.createElement('option');
    o.value = v;
    o.textContent = label(value);
    el.append(o);
  }
  el.value = v;
}
