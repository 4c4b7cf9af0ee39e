// The camera canvas: decodes JPEG frames off the main thread (newest wins: a frame that
// arrives while one is decoding replaces the waiting one), scales the image to fit, draws it
// and the overlays once per animation frame when something changed, maps pointer positions
// to camera pixels, and measures data fps, display fps and end-to-end latency (on this
// page's clock: the frame's capture time is on the server's, corrected by the estimated
// offset). A frame may come smaller than the camera image (a viewer's half-size stream): it
// is drawn at the camera's size, so overlays and clicks stay in camera pixels. When no frame
// has come for STALE_MS the image is marked stale. The view zooms (1x to MAX_ZOOM, about a
// point that stays put) and pans; every mapping goes through the one zoomed fit, so clicks,
// hit tests and overlay line widths stay right. A scale bar in micrometres (from the
// calibration) is drawn on the image, so snapshots carry it too.

import { drawOverlays } from './overlay.js';

const WINDOW_MS = 2000;
/** No new frame for this long: the image on screen is marked stale [ms]. */
export const STALE_MS = 1000;
/** The closest zoom: one camera pixel over this many fitted-image pixels. */
export const MAX_ZOOM = 16;
/** The scale bar's length on screen lies in this range [CSS px]. */
const SCALE_BAR_PX = [60, 160];

/** Events per second over a sliding window. */
class RateMeter {
  constructor() {
    this.times = [];
  }
  tick(now) {
    this.times.push(now);
    while (this.times.length && this.times[0] < now - WINDOW_MS) this.times.shift();
  }
  rate(now) {
    while (this.times.length && this.times[0] < now - WINDOW_MS) this.times.shift();
    if (this.times.length < 2) return 0;
    return ((this.times.length - 1) * 1000) / Math.max(1, now - this.times[0]);
  }
}

export class CameraView {
  constructor(canvas, store, { staleMark = null, toLocalMs = (ms) => ms } = {}) {
    this.canvas = canvas;
    this.staleMark = staleMark;
    this.toLocalMs = toLocalMs;
    this.lastFrameAt = null;
    this.stale = false;
    this.ctx = canvas.getContext('2d');
    this.store = store;
    this.bitmap = null;
    this.bitmapMs = undefined; // capture time of the frame on screen
    this.decoding = false;
    this.waiting = null;
    this.dirty = true;
    this.imageW = 1024;
    this.imageH = 768;
    this.fit = { scale: 1, ox: 0, oy: 0, dpr: 1 };
    // The zoom, and the camera pixel at the centre of the canvas [px].
    this.zoom = 1;
    this.centre = null;
    this.scaleBar = null;
    this.dataRate = new RateMeter();
    this.displayRate = new RateMeter();
    this.latencies = [];
    this.framesShown = 0;
    this.errors = 0;
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    this.resize();
    const loop = () => {
      this.checkStale();
      this.render();
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  setImageSize(w, h) {
    if (w > 0 && h > 0 && (w !== this.imageW || h !== this.imageH)) {
      this.imageW = w;
      this.imageH = h;
      this.centre = null;
      this.resize();
    }
  }

  /** A frame message from the connection. */
  pushFrame(frame) {
    this.dataRate.tick(performance.now());
    this.lastFrameAt = Date.now();
    if (this.decoding) {
      this.waiting = frame;
      return;
    }
    this.decode(frame);
  }

  async decode(frame) {
    this.decoding = true;
    try {
      const blob = new Blob([frame.payload], { type: 'image/jpeg' });
      const bitmap = await createImageBitmap(blob);
      if (this.bitmap) this.bitmap.close();
      this.bitmap = bitmap;
      this.bitmapMs = frame.timestampMs;
      this.dirty = true;
    } catch {
      // A damaged frame is skipped; the next one replaces it.
      this.errors += 1;
    }
    this.decoding = false;
    if (this.waiting) {
      const next = this.waiting;
      this.waiting = null;
      this.decode(next);
    }
  }

  invalidate() {
    this.dirty = true;
  }

  /** Show or hide the stale mark (only frames seen on this page count). */
  checkStale() {
    if (!this.staleMark || this.lastFrameAt === null) return;
    const age = Date.now() - this.lastFrameAt;
    const stale = age > STALE_MS;
    if (stale) this.staleMark.querySelector('.age').textContent = (age / 1000).toFixed(0);
    if (stale !== this.stale) {
      this.stale = stale;
      this.staleMark.hidden = !stale;
      this.canvas.dataset.stale = String(stale);
    }
  }

  resize() {
    const wrap = this.canvas.parentElement;
    const dpr = window.devicePixelRatio || 1;
    const cw = Math.max(1, wrap.clientWidth);
    const ch = Math.max(1, wrap.clientHeight);
    this.canvas.style.width = `${cw}px`;
    this.canvas.style.height = `${ch}px`;
    this.canvas.width = Math.round(cw * dpr);
    this.canvas.height = Math.round(ch * dpr);
    this.size = { cw, ch, dpr };
    this.applyView();
  }

  /**
   * The fit for the current zoom and centre. The centre may stray from the image's middle by
   * (1 - 1/zoom) of half the image: the whole image at zoom 1, up to its edge when close in.
   * Zooming in about a point on the image never meets that bound (the point stays put).
   */
  applyView() {
    const { cw, ch, dpr } = this.size;
    const scale = this.baseScale() * this.zoom;
    const slack = 1 - 1 / this.zoom;
    const clampAxis = (c, extent) => Math.min(Math.max(c, (extent / 2) * (1 - slack)), (extent / 2) * (1 + slack));
    const c = this.centre ?? [this.imageW / 2, this.imageH / 2];
    this.centre = [clampAxis(c[0], this.imageW), clampAxis(c[1], this.imageH)];
    this.fit = {
      scale,
      ox: cw / 2 - this.centre[0] * scale,
      oy: ch / 2 - this.centre[1] * scale,
      dpr,
    };
    this.canvas.dataset.zoom = this.zoom.toFixed(3);
    this.dirty = true;
  }

  /** Screen pixels per camera pixel with the whole image fitted [CSS px / px]. */
  baseScale() {
    return Math.min(this.size.cw / this.imageW, this.size.ch / this.imageH);
  }

  /**
   * Zoom by `factor` about the point at (clientX, clientY), which stays under the pointer;
   * without a point, about the canvas centre.
   */
  zoomBy(factor, clientX = null, clientY = null) {
    const r = this.canvas.getBoundingClientRect();
    const sx = clientX === null ? this.size.cw / 2 : clientX - r.left;
    const sy = clientY === null ? this.size.ch / 2 : clientY - r.top;
    const { scale, ox, oy } = this.fit;
    const [u, v] = [(sx - ox) / scale, (sy - oy) / scale];
    this.zoom = Math.min(MAX_ZOOM, Math.max(1, this.zoom * factor));
    const next = this.baseScale() * this.zoom;
    this.centre = [u - (sx - this.size.cw / 2) / next, v - (sy - this.size.ch / 2) / next];
    this.applyView();
  }

  /** Move the image by (dx, dy) screen pixels (a drag). */
  panBy(dx, dy) {
    const { scale } = this.fit;
    this.centre = [this.centre[0] - dx / scale, this.centre[1] - dy / scale];
    this.applyView();
  }

  /** Back to the whole image. */
  resetView() {
    this.zoom = 1;
    this.centre = null;
    this.applyView();
  }

  /** Pointer event -> camera pixel coordinates [px] (u right, v down). */
  toImage(event) {
    const r = this.canvas.getBoundingClientRect();
    const { scale, ox, oy } = this.fit;
    return [(event.clientX - r.left - ox) / scale, (event.clientY - r.top - oy) / scale];
  }

  /** Camera pixel -> client (page) coordinates, for tests and tooltips. */
  toClient(u, v) {
    const r = this.canvas.getBoundingClientRect();
    const { scale, ox, oy } = this.fit;
    return [r.left + ox + u * scale, r.top + oy + v * scale];
  }

  render() {
    if (!this.dirty) return;
    this.dirty = false;
    const { ctx } = this;
    const { scale, ox, oy, dpr } = this.fit;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.setTransform(scale * dpr, 0, 0, scale * dpr, ox * dpr, oy * dpr);
    if (this.bitmap) {
      ctx.drawImage(this.bitmap, 0, 0, this.imageW, this.imageH);
      if (this.bitmapMs !== this.shownMs) {
        this.shownMs = this.bitmapMs;
        const now = performance.now();
        this.displayRate.tick(now);
        this.framesShown += 1;
        this.latencies.push(Date.now() - this.toLocalMs(this.bitmapMs));
        if (this.latencies.length > 60) this.latencies.shift();
      }
    } else {
      ctx.fillStyle = '#222';
      ctx.fillRect(0, 0, this.imageW, this.imageH);
    }
    const t = this.store.telemetryFor(this.bitmapMs);
    this.store.ui.drawnLayers = drawOverlays(ctx, {
      store: this.store,
      telemetry: t,
      newest: this.store.telemetry,
      pxPerScreen: 1 / scale,
    });
    this.drawScaleBar();
  }

  /**
   * A bar of a round length (1, 2 or 5 x 10^n um) at the bottom left of the visible image,
   * in screen pixels: its length is the calibration's um per camera pixel at this zoom.
   */
  drawScaleBar() {
    const T = this.store.transform;
    if (!T || !(T.s > 0)) {
      this.scaleBar = null;
      return;
    }
    const { scale, ox, oy, dpr } = this.fit;
    const umPerScreenPx = T.s / scale;
    const um = roundLength(SCALE_BAR_PX[0] * umPerScreenPx, SCALE_BAR_PX[1] * umPerScreenPx);
    const px = um / umPerScreenPx;
    this.scaleBar = { um, px, umPerScreenPx };
    const { ctx } = this;
    const { cw, ch } = this.size;
    const x = Math.max(ox, 0) + 12;
    const y = Math.min(oy + this.imageH * scale, ch) - 14;
    if (x + px > cw) return;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const label = um >= 1000 ? `${um / 1000} mm` : `${um} µm`;
    ctx.font = '12px system-ui, sans-serif';
    ctx.lineWidth = 4;
    ctx.strokeStyle = 'rgba(0, 0, 0, 0.7)';
    ctx.fillStyle = '#fff';
    ctx.strokeRect(x, y, px, 4);
    ctx.fillRect(x, y, px, 4);
    ctx.strokeText(label, x, y - 5);
    ctx.fillText(label, x, y - 5);
  }

  stats() {
    const now = performance.now();
    const sorted = [...this.latencies].sort((a, b) => a - b);
    return {
      dataFps: this.dataRate.rate(now),
      displayFps: this.displayRate.rate(now),
      latencyMs: sorted.length ? sorted[Math.floor(sorted.length / 2)] : null,
      framesShown: this.framesShown,
      decodeErrors: this.errors,
      stale: this.stale,
      frameWidth: this.bitmap?.width ?? null,
      zoom: this.zoom,
      scaleBar: this.scaleBar,
    };
  }
}

/** The one length among 1, 2, 5 x 10^n in [lo, hi], else the largest below hi [same unit]. */
export function roundLength(lo, hi) {
  let best = null;
  for (let e = Math.floor(Math.log10(Math.max(lo, 1e-9))) - 1; e <= Math.ceil(Math.log10(hi)) + 1; e++) {
    for (const m of [1, 2, 5]) {
      const L = m * 10 ** e;
      if (L <= hi) best = L;
      if (L >= lo && L <= hi) return Number(L.toPrecision(6));
    }
  }
  return Number((best ?? hi).toPrecision(6));
}
