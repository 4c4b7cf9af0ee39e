// The force-authority overlay (issue 14 item 5): how fast the coils can move the bead, from
// GET /api/v1/authoritymap (computed once for the rig: 32 x 24 cells over the camera view, the
// largest speed in each direction with every current within its limit). Two views:
//   slowest    each cell coloured by the speed of its slowest direction: where the bead is
//              slow whichever way it goes
//   path       the path (planned, else the waypoints) coloured by the speed reachable along
//              each piece of it, in its own direction: where the run will be slow
// with a colour scale in um/s beside the image. The map never changes while the server runs,
// so it is fetched once.

import { ramp, gridImage, drawGridImage } from './fieldmap.js';

/** The path view samples the path this often [um]. */
const PATH_STEP_UM = 25;

/**
 * The speed [um/s] the map gives at rig point (x, y) towards (dx, dy): the nearest cell, linear
 * between its two neighbouring directions (as `AuthorityMap::speed_along` on the server).
 */
export function speedAlong(map, x, y, dx, dy) {
  const g = map.grid;
  const w = g.width_cells;
  const h = g.height_cells;
  const i = Math.floor(((x - g.x_min_um) / (g.x_max_um - g.x_min_um)) * w);
  const j = Math.floor(((y - g.y_min_um) / (g.y_max_um - g.y_min_um)) * h);
  if (i < 0 || j < 0 || i >= w || j >= h || (dx === 0 && dy === 0)) return null;
  const d = map.directions;
  const a = ((Math.atan2(dy, dx) % (2 * Math.PI)) + 2 * Math.PI) % (2 * Math.PI);
  const t = Math.min((a / (2 * Math.PI)) * d, d);
  const k0 = Math.floor(t) % d;
  const k1 = (k0 + 1) % d;
  const f = t - Math.floor(t);
  const base = (j * w + i) * d;
  return map.speeds_um_s[base + k0] * (1 - f) + map.speeds_um_s[base + k1] * f;
}

/** The path the view colours: the planned path if there is one, else the waypoints. */
function pathOf(t) {
  if (t?.planned_path_um?.length > 1) return { points: t.planned_path_um, closed: false };
  return { points: t?.waypoints_um || [], closed: !!t?.waypoints_closed };
}

/** Pieces of the path about PATH_STEP_UM long, each with the speed along it [um/s]. */
export function pathSpeeds(map, t) {
  const { points, closed } = pathOf(t);
  const out = [];
  const n = points.length;
  const segments = closed && n > 2 ? n : n - 1;
  for (let s = 0; s < segments; s++) {
    const [ax, ay] = points[s];
    const [bx, by] = points[(s + 1) % n];
    const len = Math.hypot(bx - ax, by - ay);
    const pieces = Math.max(1, Math.ceil(len / PATH_STEP_UM));
    for (let p = 0; p < pieces; p++) {
      const from = [ax + ((bx - ax) * p) / pieces, ay + ((by - ay) * p) / pieces];
      const to = [ax + ((bx - ax) * (p + 1)) / pieces, ay + ((by - ay) * (p + 1)) / pieces];
      const mid = [(from[0] + to[0]) / 2, (from[1] + to[1]) / 2];
      const speed = speedAlong(map, mid[0], mid[1], bx - ax, by - ay);
      if (speed !== null) out.push({ from, to, mid, speed });
    }
  }
  return out;
}

/** Draw the overlay (AuthorityOverlay's state) for telemetry `t`; `k` camera px per screen px. */
export function drawAuthority(ctx, authority, t, T, k) {
  const { map, image, view, lo, hi } = authority;
  if (view === 'slowest') {
    drawGridImage(ctx, map.grid, image, T);
    return 'authority';
  }
  const pieces = pathSpeeds(map, t);
  authority.along = pieces.map(({ mid, speed }) => ({ mid, speed }));
  ctx.save();
  ctx.lineWidth = 7 * k;
  ctx.lineCap = 'butt';
  for (const { from, to, speed } of pieces) {
    const [r, g, b] = ramp((speed - lo) / (hi - lo || 1));
    ctx.strokeStyle = `rgb(${r}, ${g}, ${b})`;
    ctx.beginPath();
    ctx.moveTo(...T.rigToPx(...from));
    ctx.lineTo(...T.rigToPx(...to));
    ctx.stroke();
  }
  ctx.restore();
  return 'authority-path';
}

export class AuthorityOverlay {
  constructor({ box, viewSelect, legend, store, view, notices }) {
    this.box = box;
    this.viewSelect = viewSelect;
    this.legend = legend;
    this.store = store;
    this.view = view;
    this.notices = notices;
    this.map = null;
    box.addEventListener('change', () => this.set(box.checked));
    viewSelect.addEventListener('change', () => this.show());
  }

  async set(on) {
    this.store.ui.showAuthority = on;
    this.legend.hidden = !on;
    this.viewSelect.disabled = !on;
    if (on && !this.map) {
      try {
        // While the server computes the map (once per start) it answers 503 busy with
        // Retry-After: ask again then, for up to two minutes.
        const until = Date.now() + 120_000;
        for (;;) {
          const res = await fetch('/api/v1/authoritymap?directions=24', { cache: 'no-store' });
          const body = await res.json();
          const againMs = 1000 * (Number(res.headers.get('retry-after')) || 2);
          if (res.status === 503 && body.error === 'busy' && Date.now() + againMs < until) {
            await new Promise((resolve) => setTimeout(resolve, againMs));
            continue;
          }
          if (!res.ok) throw new Error(body.message || `HTTP ${res.status}`);
          this.map = body;
          break;
        }
      } catch (e) {
        this.notices.error(`Force authority map: ${e.message}`);
        this.box.checked = false;
        this.store.ui.showAuthority = false;
        this.legend.hidden = true;
        return;
      }
    }
    this.show();
  }

  /** Build what the chosen view draws, and its colour scale. */
  show() {
    if (!this.map) return;
    const map = this.map;
    const view = this.viewSelect.value;
    const lo = Math.min(...map.slowest_um_s);
    const hi = view === 'slowest' ? Math.max(...map.slowest_um_s) : Math.max(...map.fastest_um_s);
    this.store.ui.authority = {
      map,
      view,
      lo,
      hi,
      image: gridImage(map.slowest_um_s, map.grid, lo, hi),
      along: [],
    };
    this.legend.querySelector('.for').textContent =
      view === 'slowest' ? 'Reachable speed, slowest direction' : 'Reachable speed along the path';
    this.legend.querySelector('.min').textContent = `${lo.toFixed(0)} um/s`;
    this.legend.querySelector('.max').textContent = `${hi.toFixed(0)} um/s`;
    this.view.invalidate();
  }
}
