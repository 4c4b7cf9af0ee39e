// The A* weight map (thesis Algorithm 1) on demand: fetched from GET /api/v1/costmap, turned
// into a small image (one pixel per grid cell) and drawn in the rig frame under the overlays.

/** Fetch the cost map; resolves with {map, image} for drawCostMap. */
export async function fetchCostMap() {
  const res = await fetch('/api/v1/costmap', { cache: 'no-store' });
  if (!res.ok) throw new Error(`cost map: HTTP ${res.status}`);
  const map = await res.json();
  return { map, image: costMapImage(map) };
}

function costMapImage(map) {
  const w = map.width_cells;
  const h = map.height_cells;
  const canvas = document.createElement('canvas');
  canvas.width = w;
  canvas.height = h;
  const ctx = canvas.getContext('2d');
  const img = ctx.createImageData(w, h);
  const max = Math.max(1, map.max_weight);
  // Rows come from the bottom (y_min) up; image row j is drawn at rig y_min + j cell heights,
  // so no flip is needed once the rig-frame transform is applied.
  for (let j = 0; j < h; j++) {
    for (let i = 0; i < w; i++) {
      const wgt = map.weights[j * w + i];
      const o = (j * w + i) * 4;
      if (wgt < 0) {
        img.data.set([200, 20, 20, 150], o);
      } else if (wgt > 0) {
        img.data.set([255, 150, 0, Math.round(40 + 140 * (wgt / max))], o);
      } else {
        img.data.set([40, 120, 255, 22], o);
      }
    }
  }
  ctx.putImageData(img, 0, 0);
  return canvas;
}

/** Draw the cost map (from fetchCostMap) with the calibration transform T. */
export function drawCostMap(ctx, { map, image }, T) {
  ctx.save();
  ctx.transform(...T.rigMatrix());
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(image, map.x_min_um, map.y_min_um, map.x_max_um - map.x_min_um, map.y_max_um - map.y_min_um);
  ctx.restore();
}
