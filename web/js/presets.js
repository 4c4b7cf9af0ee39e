// Waypoint presets: a circle, a figure-eight and a square of a given size [um], closed, centred
// on the target (or the bead) and shifted so the whole shape stays in the camera's view.

const SHAPES = {
  circle(size) {
    const r = size / 2;
    return Array.from({ length: 24 }, (_, k) => {
      const a = (2 * Math.PI * k) / 24;
      return [r * Math.cos(a), r * Math.sin(a)];
    });
  },
  // Lemniscate of Gerono: x = a sin t, y = a sin t cos t (crosses itself at the centre).
  'figure-eight'(size) {
    const a = size / 2;
    return Array.from({ length: 32 }, (_, k) => {
      const t = (2 * Math.PI * k) / 32;
      return [a * Math.sin(t), a * Math.sin(t) * Math.cos(t)];
    });
  },
  square(size) {
    const h = size / 2;
    return [[-h, -h], [h, -h], [h, h], [-h, h]];
  },
};

/**
 * The preset's waypoints [um] around `centre` [um], moved inside the view described by the
 * transform T and the image size (with a margin of `marginPx`).
 */
export function presetWaypoints(name, size, centre, T, width, height, marginPx = 40) {
  const shape = SHAPES[name](size);
  let [cx, cy] = centre;
  // Shift the centre until every point lies inside the view (a few passes suffice).
  for (let pass = 0; pass < 4; pass++) {
    let du = 0;
    let dv = 0;
    for (const [x, y] of shape) {
      const [u, v] = T.rigToPx(cx + x, cy + y);
      if (u < marginPx) du = Math.max(du, marginPx - u);
      if (u > width - marginPx) du = Math.min(du, width - marginPx - u);
      if (v < marginPx) dv = Math.max(dv, marginPx - v);
      if (v > height - marginPx) dv = Math.min(dv, height - marginPx - v);
    }
    if (du === 0 && dv === 0) break;
    const [cu, cv] = T.rigToPx(cx, cy);
    [cx, cy] = T.pxToRig(cu + du, cv + dv);
  }
  return shape.map(([x, y]) => ({ x_um: cx + x, y_um: cy + y }));
}
