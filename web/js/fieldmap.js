// The field overlay (issue 14): |B| over the camera view for the currents the coils carry now,
// from GET /api/v1/fieldmap, drawn in the rig frame under the other overlays with a colour
// scale in mT beside the image. Refetched when the currents change (by more than 0.02 A, at
// most twice a second) while it is shown.

const GRID = '64,48';
const REFRESH_MS = 500;
const CHANGE_A = 0.02;

/** A perceptual dark-blue -> green -> yellow ramp, t in [0, 1] -> [r, g, b]. */
export function ramp(t) {
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.min(Math.max(t, 0), 1) * (stops.length - 1);
  const k = Math.min(Math.floor(x), stops.length - 2);
  const f = x - k;
  return stops[k].map((a, c) => Math.round(a + (stops[k + 1][c] - a) * f));
}

/** One value per cell of `grid` (row by row from y_min) as a translucent image, lo..hi on the ramp. */
export function gridImage(values, grid, lo, hi) {
  const { width_cells: w, height_cells: h } = grid;
  const canvas = document.createElement('canvas');
  canvas.width = w;
  canvas.height = h;
  const ctx = canvas.getContext('2d');
  const img = ctx.createImageData(w, h);
  const span = hi - lo || 1;
  // Rows from y_min up, as the cost map: the rig-frame transform puts them the right way up.
  values.forEach((b, k) => img.data.set([...ramp((b - lo) / span), 120], k * 4));
  ctx.putImageData(img, 0, 0);
  return canvas;
}

/** Draw a grid image over its grid's bounds in the rig frame, through the calibration T. */
export function drawGridImage(ctx, grid, image, T) {
  ctx.save();
  ctx.transform(...T.rigMatrix());
  ctx.imageSmoothingEnabled = true;
  ctx.drawImage(image, grid.x_min_um, grid.y_min_um, grid.x_max_um - grid.x_min_um, grid.y_max_um - grid.y_min_um);
  ctx.restore();
}

/** Draw the field map (FieldOverlay's) with the calibration transform T. */
export function drawFieldMap(ctx, { map, image }, T) {
  drawGridImage(ctx, map.grid, image, T);
}

export class FieldOverlay {
  constructor({ box, legend, store, view, notices }) {
    this.box = box;
    this.legend = legend;
    this.store = store;
    this.view = view;
    this.notices = notices;
    this.shownFor = null;
    this.fetchedAt = 0;
    this.fetching = false;
    box.addEventListener('change', () => this.set(box.checked));
    store.subscribe('telemetry', (t) => this.refresh(t));
  }

  set(on) {
    this.store.ui.showField = on;
    this.shownFor = null;
    this.legend.hidden = !on;
    if (on && this.store.telemetry) this.refresh(this.store.telemetry);
    this.view.invalidate();
  }

  async refresh(t) {
    if (!this.store.ui.showField || this.fetching) return;
    const currents = t.currents_a;
    const changed = !this.shownFor || currents.some((a, k) => Math.abs(a - this.shownFor[k]) > CHANGE_A);
    if (!changed || Date.now() - this.fetchedAt < REFRESH_MS) return;
    this.fetching = true;
    this.fetchedAt = Date.now();
    try {
      const q = currents.map((a) => a.toFixed(4)).join(',');
      const res = await fetch(`/api/v1/fieldmap?currents=${q}&grid=${GRID}`, { cache: 'no-store' });
      const body = await res.json();
      if (!res.ok) throw new Error(body.message || `HTTP ${res.status}`);
      body.min_mt = Math.min(...body.b_mt);
      body.max_mt = Math.max(...body.b_mt);
      this.store.ui.fieldMap = { map: body, image: gridImage(body.b_mt, body.grid, body.min_mt, body.max_mt) };
      this.shownFor = currents;
      this.legend.querySelector('.min').textContent = `${body.min_mt.toFixed(2)} mT`;
      this.legend.querySelector('.max').textContent = `${body.max_mt.toFixed(2)} mT`;
      this.legend.querySelector('.for').textContent = `|B| for ${currents.map((a) => a.toFixed(2)).join(' / ')} A`;
      this.view.invalidate();
    } catch (e) {
      this.notices.error(`Field map: ${e.message}`);
      this.box.checked = false;
      this.set(false);
    } finally {
      this.fetching = false;
    }
  }
}
