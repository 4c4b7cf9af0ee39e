// The rig <-> pixel map (server/geometry.rs), and small 2-D helpers.
//
// Rig frame: micrometres, origin at the reservoir centre, x right, y up. Pixel frame: camera
// pixels, origin at the image's top-left corner, u right, v down. With the calibration
// {origin_px: [u0, v0], rotation_rad: t, um_per_px: s}:
//   u = u0 + (cos t x - sin t y) / s,   v = v0 - (sin t x + cos t y) / s.

/** A calibration transform from the hello message or telemetry. */
export class PixelTransform {
  constructor({ origin_px, rotation_rad, um_per_px }) {
    this.u0 = origin_px[0];
    this.v0 = origin_px[1];
    this.t = rotation_rad;
    this.s = um_per_px;
    this.cos = Math.cos(rotation_rad);
    this.sin = Math.sin(rotation_rad);
  }

  /** Rig point [um] -> pixel point [px], as [u, v]. */
  rigToPx(x, y) {
    return [
      this.u0 + (this.cos * x - this.sin * y) / this.s,
      this.v0 - (this.sin * x + this.cos * y) / this.s,
    ];
  }

  /** Pixel point [px] -> rig point [um], as [x, y]. */
  pxToRig(u, v) {
    const du = (u - this.u0) * this.s;
    const dv = (v - this.v0) * this.s;
    // The inverse of [[c, -s], [-s, -c]] / scale is itself times scale^2 (a reflection-rotation).
    return [this.cos * du - this.sin * dv, -this.sin * du - this.cos * dv];
  }

  /** A length in the rig frame [um] -> [px]. */
  umToPx(d) {
    return d / this.s;
  }

  /**
   * The canvas transform (a, b, c, d, e, f) that draws rig-frame coordinates [um] in pixel
   * coordinates: px = M * rig + origin.
   */
  rigMatrix() {
    const k = 1 / this.s;
    return [this.cos * k, -this.sin * k, -this.sin * k, -this.cos * k, this.u0, this.v0];
  }
}

export function dist(ax, ay, bx, by) {
  return Math.hypot(ax - bx, ay - by);
}
