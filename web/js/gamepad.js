// A gamepad on the page (the browser Gamepad API), for steering by hand: hold the dead-man
// button (LB) and the left stick asks for a velocity through the water (the loop's mode jog,
// the `jog` command); the B button is the emergency stop. The card shows the pad's state.
//
// - The stick's direction is taken on the image (up on the stick is up on the screen) and turned
//   into the rig frame through the calibration; its deflection past a small dead zone scales the
//   speed from zero to the cap: the smaller of `loop.jog_max_speed_um_s` (telemetry `jog`) and,
//   with a margin, what the coils can give in that direction at the bead (GET /authority there,
//   refreshed while jogging). The server checks both again and refuses a demand beyond them.
// - While the dead-man is held the demand is sent ten times a second (one at a time: a new one
//   waits for the last reply, newest wins). Letting go of the dead-man, centring the stick,
//   losing the pad or hiding the page sends a zero at once; a page that stops altogether sends
//   nothing, and the server's demand expires by itself within `loop.jog_timeout_s`.
// - The e-stop button works whenever the page holds an operator token, dead-man or not, lease
//   or not (as the page's e-stop button).
//
// Buttons and axes are those of the browser's "standard" mapping (Xbox-style layout).

export const DEADMAN_BUTTON = 4; // LB
export const ESTOP_BUTTON = 1; // B
export const DEAD_ZONE = 0.12;
/** How often a held demand is sent again [ms] (well inside the server's timeout). */
const REFRESH_MS = 100;
/** The share of the reachable speed the full stick asks for (the reach is sampled every 5 deg). */
const REACH_MARGIN = 0.9;
const REACH_REFRESH_MS = 1000;

/** The first connected gamepad, or null. */
function firstPad() {
  const pads = typeof navigator.getGamepads === 'function' ? navigator.getGamepads() : [];
  for (const p of pads || []) if (p && p.connected !== false) return p;
  return null;
}

const pressed = (pad, k) => {
  const b = pad.buttons?.[k];
  return !!b && (typeof b === 'object' ? b.pressed || b.value > 0.5 : b > 0.5);
};

/** The stick's deflection past the dead zone, rescaled to 0..1, and its direction on screen. */
export function stickDemand(x, y) {
  const r = Math.hypot(x, y);
  if (!(r > DEAD_ZONE)) return { fraction: 0, dx: 0, dy: 0 };
  return { fraction: Math.min(1, (r - DEAD_ZONE) / (1 - DEAD_ZONE)), dx: x / r, dy: y / r };
}

/** The reach along `angle` [rad] from 72 speeds every 5 deg from +x, linearly between them. */
export function reachAlong(speeds, angle) {
  const n = speeds.length;
  const step = (2 * Math.PI) / n;
  let a = angle % (2 * Math.PI);
  if (a < 0) a += 2 * Math.PI;
  const k = Math.floor(a / step) % n;
  const t = a / step - Math.floor(a / step);
  return speeds[k] * (1 - t) + speeds[(k + 1) % n] * t;
}

export class GamepadDrive {
  constructor({ root, store, connection, commands, notices }) {
    this.root = root;
    this.store = store;
    this.connection = connection;
    this.commands = commands;
    this.notices = notices;
    this.$ = (sel) => root.querySelector(sel);
    this.state = { connected: false, id: '', x: 0, y: 0, deadman: false, estop: false };
    this.sent = [0, 0]; // the last demand the server accepted [um/s]
    this.jogging = false; // the last demand sent was not zero
    this.inFlight = false;
    this.lastSentAt = 0;
    this.reach = null; // {at: [x, y], speeds, fetchedAt}
    this.reachPending = false;
    this.lastRefusal = '';
    this.stats = { sent: 0, refused: 0, estops: 0, zeros: 0, released: '' };
    window.addEventListener('gamepadconnected', () => this.poll());
    window.addEventListener('gamepaddisconnected', () => this.poll());
    document.addEventListener('visibilitychange', () => {
      if (document.hidden) this.release('the page was hidden');
    });
    const frame = () => {
      this.poll();
      requestAnimationFrame(frame);
    };
    requestAnimationFrame(frame);
  }

  /** Read the pad, act on it, show it. Runs every animation frame (none while hidden). */
  poll() {
    const pad = firstPad();
    const was = this.state;
    const now = {
      connected: !!pad,
      id: pad?.id || '',
      x: pad?.axes?.[0] ?? 0,
      y: pad?.axes?.[1] ?? 0,
      deadman: !!pad && pressed(pad, DEADMAN_BUTTON),
      estop: !!pad && pressed(pad, ESTOP_BUTTON),
    };
    this.state = now;
    if (now.estop && !was.estop) {
      this.stats.estops += 1;
      this.jogging = false;
      this.commands.estop('gamepad emergency stop button');
    }
    if (!now.connected && was.connected) this.release('the gamepad was disconnected');
    else if (!now.deadman && was.deadman) this.release('the dead-man button was let go');
    else if (now.deadman && !now.estop) this.drive(now);
    this.render();
  }

  /** The demand for the stick now [um/s, rig frame], or null while the reach is not known. */
  velocity(x, y) {
    const s = stickDemand(x, y);
    if (s.fraction === 0) return [0, 0];
    const t = this.store.transform;
    const jog = this.store.telemetry?.jog;
    if (!t || !jog || !this.reach) return null;
    // A direction on screen (v down) in the rig frame: the calibration's linear part.
    const [ox, oy] = t.pxToRig(0, 0);
    const [px, py] = t.pxToRig(s.dx, s.dy);
    const len = Math.hypot(px - ox, py - oy);
    const [ux, uy] = [(px - ox) / len, (py - oy) / len];
    const reach = reachAlong(this.reach.speeds, Math.atan2(uy, ux));
    const cap = Math.min(jog.max_speed_um_s, REACH_MARGIN * reach);
    return [ux * s.fraction * cap, uy * s.fraction * cap];
  }

  drive(pad) {
    if (!this.store.canCommand) return;
    this.refreshReach();
    const v = this.velocity(pad.x, pad.y);
    if (v === null) return;
    const zero = v[0] === 0 && v[1] === 0;
    // A centred stick is sent once (a release), a deflected one every REFRESH_MS.
    if (zero && !this.jogging) return;
    if (!zero && performance.now() - this.lastSentAt < REFRESH_MS) return;
    this.send(v);
  }

  /** Stop pushing now: a zero demand, if the last one was not. */
  release(why) {
    if (!this.jogging) return;
    this.stats.zeros += 1;
    this.stats.released = why;
    this.send([0, 0], { force: true });
  }

  async send(v, { force = false } = {}) {
    if (this.inFlight && !force) return;
    this.inFlight = true;
    this.lastSentAt = performance.now();
    const zero = v[0] === 0 && v[1] === 0;
    this.jogging = !zero;
    this.stats.sent += 1;
    try {
      const r = await this.connection.command('jog', { vx_um_s: v[0], vy_um_s: v[1] });
      this.sent = r.velocity_um_s;
      this.lastRefusal = '';
    } catch (e) {
      this.stats.refused += 1;
      const text = `Gamepad jog refused: ${e.message}${e.field ? ` (${e.field})` : ''}`;
      // Said once, not ten times a second.
      if (text !== this.lastRefusal) this.notices.error(text);
      this.lastRefusal = text;
      // The server's demand stays what it was until it expires; the next send tries again.
      if (zero) this.jogging = true;
    } finally {
      this.inFlight = false;
    }
  }

  /** The reach at the bead in every direction, fetched when jogging starts and every second. */
  async refreshReach() {
    const e = this.store.telemetry?.estimate;
    if (!e || this.reachPending) return;
    if (this.reach && performance.now() - this.reach.fetchedAt < REACH_REFRESH_MS) return;
    this.reachPending = true;
    try {
      const res = await fetch(`/api/v1/authority?x_um=${e.x_um}&y_um=${e.y_um}`);
      if (res.ok) {
        // Keyed by degrees from +x ("0", "5", ...): in direction order.
        const speeds = Object.entries((await res.json()).max_speed_um_s)
          .map(([deg, v]) => [Number(deg), v])
          .sort((a, b) => a[0] - b[0])
          .map(([, v]) => v);
        this.reach = { at: [e.x_um, e.y_um], speeds, fetchedAt: performance.now() };
      }
    } catch {
      // Offline: the connection says so; no reach, no demand.
    } finally {
      this.reachPending = false;
    }
  }

  /** Show the pad: what it is, its stick, its two buttons, the demand in force. */
  render() {
    const s = this.state;
    const t = this.store.telemetry;
    // Written only when it changes: this runs every animation frame.
    const put = (el, text) => {
      if (el.textContent !== text) el.textContent = text;
    };
    this.root.dataset.connected = String(s.connected);
    this.root.dataset.deadman = String(s.deadman);
    put(
      this.$('#pad-status'),
      s.connected
        ? `${s.id || 'gamepad'}: hold LB and steer with the left stick; B stops the rig.`
        : 'No gamepad: connect one and press any button.',
    );
    const dot = this.$('.pad-dot');
    const clamp = (a) => Math.max(-1, Math.min(1, a));
    dot.style.left = `${50 + 40 * clamp(s.x)}%`;
    dot.style.top = `${50 + 40 * clamp(s.y)}%`;
    put(this.$('#pad-stick'), `stick ${s.x.toFixed(2)}, ${s.y.toFixed(2)}`);
    const flag = (el, on, text) => {
      el.dataset.on = String(on);
      put(el, text);
    };
    flag(this.$('#pad-deadman'), s.deadman, s.deadman ? 'dead-man held' : 'dead-man released');
    flag(this.$('#pad-estop'), s.estop, s.estop ? 'E-STOP pressed' : 'e-stop ready');
    const jog = t?.jog;
    const v = jog?.velocity_um_s;
    const speed = v ? Math.hypot(v[0], v[1]) : 0;
    const left = jog?.expires_in_s == null ? '' : `, ${jog.expires_in_s.toFixed(1)} s left`;
    put(
      this.$('#pad-demand'),
      t?.mode === 'jog'
        ? `jog ${speed.toFixed(0)} um/s${v ? ` (${v[0].toFixed(0)}, ${v[1].toFixed(0)})` : ''}${left}; at most ${jog.max_speed_um_s} um/s`
        : `not jogging (mode ${t?.mode ?? '–'})`,
    );
  }
}
