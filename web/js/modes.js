// Click modes on the camera canvas and what pointer gestures do in each:
//   look       nothing (viewers, or to look without clicking by mistake)
//   target     click: place the target
//   waypoints  click: append; drag a waypoint: move it; right-click or Delete: remove it
//   obstacles  click-drag: new obstacle, the drag sets its radius; drag one: move it; drag its
//              dashed ring: set its influence boundary; right-click or Delete: remove it
//   select     click a particle: steer it
//   calibrate  set by the calibration wizard, which takes the clicks
// Esc cancels a drag, then the selection, then returns to look. The indicator shows the mode.

import { dist } from './geometry.js';

export const MODES = {
  look: { label: 'Look', hint: 'Clicks do nothing. Pick a tool to act on the image.', cursor: 'default' },
  target: { label: 'Place target', hint: 'Click where the bead should go.', cursor: 'crosshair' },
  waypoints: {
    label: 'Waypoints',
    hint: 'Click to append · drag to move · right-click or Delete to remove',
    cursor: 'copy',
  },
  obstacles: {
    label: 'Obstacles',
    hint: 'Drag out a new one (radius) · drag one to move · drag its dashed ring (boundary) · right-click or Delete removes',
    cursor: 'cell',
  },
  select: { label: 'Select particle', hint: 'Click the particle to steer.', cursor: 'pointer' },
  calibrate: { label: 'Calibration', hint: 'Click the dots the wizard asks for.', cursor: 'crosshair' },
};

const HIT_SCREEN_PX = 10;
const CLICK_SCREEN_PX = 4;
const DEFAULT_RADIUS_UM = 80;

export class Modes {
  constructor({ canvas, view, store, commands, notices, indicator, buttons, boundaryInput }) {
    this.canvas = canvas;
    this.view = view;
    this.store = store;
    this.commands = commands;
    this.notices = notices;
    this.indicator = indicator;
    this.buttons = buttons; // {mode: button}
    this.boundaryInput = boundaryInput;
    this.calibrationClick = null; // set by the wizard
    this.down = null;
    for (const [mode, button] of Object.entries(buttons)) {
      button.addEventListener('click', () => this.set(mode));
    }
    canvas.addEventListener('pointerdown', (e) => this.onDown(e));
    canvas.addEventListener('pointermove', (e) => this.onMove(e));
    canvas.addEventListener('pointerup', (e) => this.onUp(e));
    canvas.addEventListener('pointercancel', () => this.cancelDrag());
    canvas.addEventListener('contextmenu', (e) => this.onContextMenu(e));
    store.subscribe('mode', () => this.showMode());
    // While this page may not command (disconnected, lease elsewhere) it only looks; the mode
    // comes back when it may again.
    store.subscribe('permissions', () => {
      if (!store.canCommand && store.ui.mode !== 'look' && store.ui.mode !== 'calibrate') {
        const was = store.ui.mode;
        this.set('look');
        this.suspended = was;
      } else if (store.canCommand && this.suspended) {
        const was = this.suspended;
        if (store.ui.mode === 'look') this.set(was);
        this.suspended = null;
      }
      this.showMode();
    });
    this.showMode();
  }

  set(mode) {
    this.suspended = null;
    if (mode !== 'look' && mode !== 'calibrate' && !this.store.canCommand) {
      this.notices.error(this.store.commandBlocker);
      return;
    }
    this.store.ui.selection = null;
    this.store.setMode(mode);
    this.view.invalidate();
  }

  showMode() {
    const mode = this.store.ui.mode;
    const m = MODES[mode];
    this.indicator.querySelector('.mode-name').textContent = m.label;
    this.indicator.querySelector('.mode-hint').textContent = m.hint;
    this.indicator.dataset.mode = mode;
    this.canvas.style.cursor = m.cursor;
    for (const [name, button] of Object.entries(this.buttons)) {
      button.setAttribute('aria-pressed', String(name === mode));
    }
  }

  /** Esc: cancel a drag, then the selection, then leave the mode. */
  cancel() {
    if (this.store.ui.drag) {
      this.cancelDrag();
      return;
    }
    if (this.store.ui.selection) {
      this.store.ui.selection = null;
      this.store.publish('selection');
      this.view.invalidate();
      return;
    }
    if (this.store.ui.mode !== 'calibrate') this.set('look');
  }

  cancelDrag() {
    this.down = null;
    this.store.ui.drag = null;
    this.view.invalidate();
  }

  screenToUm(px) {
    return px / this.view.fit.scale;
  }

  // ---- hit tests, in camera pixels --------------------------------------------------------

  hitWaypoint(u, v) {
    const t = this.store.telemetry;
    const T = this.store.transform;
    if (!t || !T) return -1;
    const r = HIT_SCREEN_PX / this.view.fit.scale;
    let best = -1;
    let bestD = r;
    t.waypoints_um.forEach((p, i) => {
      const [pu, pv] = T.rigToPx(p[0], p[1]);
      const d = dist(u, v, pu, pv);
      if (d <= bestD) {
        best = i;
        bestD = d;
      }
    });
    return best;
  }

  /** {index, part: 'ring'|'body'} of the obstacle under (u, v), or null. */
  hitObstacle(u, v) {
    const t = this.store.telemetry;
    const T = this.store.transform;
    if (!t || !T) return null;
    const tol = HIT_SCREEN_PX / this.view.fit.scale;
    for (let i = t.obstacles.length - 1; i >= 0; i--) {
      const o = t.obstacles[i];
      const [cu, cv] = T.rigToPx(o.x_um, o.y_um);
      const d = dist(u, v, cu, cv);
      const rb = T.umToPx(o.radius_um + o.boundary_um);
      if (Math.abs(d - rb) <= tol && o.boundary_um > 0) return { index: i, part: 'ring' };
      if (d <= T.umToPx(o.radius_um)) return { index: i, part: 'body' };
    }
    return null;
  }

  hitParticle(u, v) {
    const t = this.store.telemetry;
    let best = null;
    let bestD = Infinity;
    for (const p of t?.particles || []) {
      const d = dist(u, v, p.x_px, p.y_px);
      if (d <= p.radius_px + HIT_SCREEN_PX / this.view.fit.scale && d < bestD) {
        best = p;
        bestD = d;
      }
    }
    return best;
  }

  // ---- gestures ---------------------------------------------------------------------------

  onDown(e) {
    if (e.button !== 0) return;
    const mode = this.store.ui.mode;
    if (mode === 'look') return;
    const T = this.store.transform;
    if (!T) return;
    const [u, v] = this.view.toImage(e);
    this.canvas.setPointerCapture(e.pointerId);
    this.down = { u, v, x: e.clientX, y: e.clientY };
    const [x, y] = T.pxToRig(u, v);
    if (mode === 'waypoints') {
      const i = this.hitWaypoint(u, v);
      if (i >= 0) {
        this.select('waypoint', i);
        this.store.ui.drag = { kind: 'waypoint-move', index: i, preview: this.store.telemetry.waypoints_um[i] };
      }
    } else if (mode === 'obstacles') {
      const hit = this.hitObstacle(u, v);
      if (hit) {
        const o = this.store.telemetry.obstacles[hit.index];
        this.select('obstacle', hit.index);
        this.store.ui.drag = {
          kind: hit.part === 'ring' ? 'obstacle-boundary' : 'obstacle-move',
          index: hit.index,
          start: [x, y],
          obstacle: { ...o },
          preview: {},
        };
      } else {
        this.store.ui.drag = { kind: 'obstacle-new', x_um: x, y_um: y, radius_um: 0, boundary_um: this.defaultBoundary() };
      }
    }
    this.view.invalidate();
  }

  onMove(e) {
    const drag = this.store.ui.drag;
    if (!this.down || !drag) return;
    const T = this.store.transform;
    const [u, v] = this.view.toImage(e);
    const [x, y] = T.pxToRig(u, v);
    if (drag.kind === 'waypoint-move') {
      drag.preview = [x, y];
    } else if (drag.kind === 'obstacle-new') {
      drag.radius_um = Math.hypot(x - drag.x_um, y - drag.y_um);
    } else if (drag.kind === 'obstacle-move') {
      drag.preview = {
        x_um: drag.obstacle.x_um + (x - drag.start[0]),
        y_um: drag.obstacle.y_um + (y - drag.start[1]),
      };
    } else if (drag.kind === 'obstacle-boundary') {
      const o = drag.obstacle;
      drag.preview = { boundary_um: Math.max(0, Math.hypot(x - o.x_um, y - o.y_um) - o.radius_um) };
    }
    this.view.invalidate();
  }

  async onUp(e) {
    if (e.button !== 0 || !this.down) return;
    const moved = Math.hypot(e.clientX - this.down.x, e.clientY - this.down.y) > CLICK_SCREEN_PX;
    const [u, v] = this.view.toImage(e);
    this.down = null;
    const drag = this.store.ui.drag;
    const T = this.store.transform;
    const mode = this.store.ui.mode;
    const [x, y] = T.pxToRig(u, v);
    const send = (action, body) => this.commands.send(action, body);
    try {
      if (mode === 'target') {
        if (!moved) await send('set_target', { x_um: x, y_um: y });
      } else if (mode === 'select') {
        if (!moved) {
          const p = this.hitParticle(u, v);
          if (p) {
            if (await send('select_particle', { id: p.id })) this.notices.info(`Steering particle #${p.id}`);
          } else {
            this.notices.error('No particle there: click on a tracked particle (a circle with an id).');
          }
        }
      } else if (mode === 'calibrate') {
        if (!moved && this.calibrationClick) this.calibrationClick(u, v);
      } else if (mode === 'waypoints') {
        if (drag?.kind === 'waypoint-move') {
          if (moved) await send('move_waypoint', { index: drag.index, x_um: drag.preview[0], y_um: drag.preview[1] });
        } else if (!moved) {
          await send('add_waypoint', { x_um: x, y_um: y });
        }
      } else if (mode === 'obstacles' && drag) {
        if (drag.kind === 'obstacle-new') {
          const radius = moved ? drag.radius_um : DEFAULT_RADIUS_UM;
          if (radius > 1) {
            await send('add_obstacle', { x_um: drag.x_um, y_um: drag.y_um, radius_um: radius, boundary_um: drag.boundary_um });
          }
        } else if (moved) {
          await this.replaceObstacle(drag.index, drag.obstacle, drag.preview);
        }
      }
    } finally {
      // The preview stays until the answer is in; a new drag begun meanwhile is kept.
      if (this.store.ui.drag === drag) this.store.ui.drag = null;
      this.view.invalidate();
    }
  }

  onContextMenu(e) {
    const mode = this.store.ui.mode;
    if (mode !== 'waypoints' && mode !== 'obstacles') return;
    e.preventDefault();
    const [u, v] = this.view.toImage(e);
    if (mode === 'waypoints') {
      const i = this.hitWaypoint(u, v);
      if (i >= 0) this.deleteItem('waypoint', i);
    } else {
      const hit = this.hitObstacle(u, v);
      if (hit) this.deleteItem('obstacle', hit.index);
    }
  }

  defaultBoundary() {
    const b = Number(this.boundaryInput.value);
    return Number.isFinite(b) && b >= 0 ? b : 100;
  }

  select(kind, index) {
    this.store.ui.selection = { kind, index };
    this.store.publish('selection');
  }

  /**
   * Replace obstacle `index` (as telemetry shows it, `o`) with `change` applied: a new current
   * centre shifts its base centre by as much, so a moving obstacle keeps moving.
   */
  async replaceObstacle(index, o, change) {
    const x = change.x_um ?? o.x_um;
    const y = change.y_um ?? o.y_um;
    const obstacle = {
      x_um: o.base_x_um + (x - o.x_um),
      y_um: o.base_y_um + (y - o.y_um),
      radius_um: change.radius_um ?? o.radius_um,
      boundary_um: change.boundary_um ?? o.boundary_um,
      motion: o.motion ?? 'static',
    };
    return this.commands.send('move_obstacle', { index, obstacle });
  }

  async deleteItem(kind, index) {
    const action = kind === 'waypoint' ? 'delete_waypoint' : 'delete_obstacle';
    this.store.ui.selection = null;
    this.store.publish('selection');
    await this.commands.send(action, { index });
    this.view.invalidate();
  }

  /** Delete key: remove the selected waypoint or obstacle. */
  deleteSelection() {
    const s = this.store.ui.selection;
    if (s) this.deleteItem(s.kind, s.index);
  }
}
