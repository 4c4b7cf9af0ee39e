// The camera canvas: decodes JPEG frames off the main thread (newest wins: a frame that
// arrives while one is decoding replaces the waiting one), scales the image to fit, draws it
// and the overlays once per animation frame when something changed, maps pointer positions
// to camera pixels, and measures data fps, display fps and end-to-end latency (on this
// page's clock: the frame's capture time is on the server's, corrected by the estimated
// offset). A frame may come smaller than the camera image (a viewer's half-size stream): it
// is drawn at the camera's size, so overlays and clicks stay in camera pixels. When no frame
// has come for STALE_MS the image is marked stale.

import { drawOverlays } from './overlay.js';

const WINDOW_MS = 2000;
/** No new frame for this long: the image on screen is marked stale [ms]. */
export const STALE_MS = 1000;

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
    const scale = Math.min(cw / this.imageW, ch / this.imageH);
    this.fit = {
      scale,
      ox: (cw - this.imageW * scale) / 2,
      oy: (ch - this.imageH * scale) / 2,
      dpr,
    };
    this.dirty = true;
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
    };
  }
}
