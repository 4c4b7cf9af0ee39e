// Live plots with uPlot: tracking error, speed, and the four coil currents with their limits.
// A sliding window (WINDOW_S of loop time) with a cap on points, redrawn at most once per
// animation frame when new telemetry came in; the cursors of the three plots are synced.
// Paused, the plots hold what they show (the data keeps coming in behind) and a drag across a
// plot zooms all three in time (double-click zooms out); the window, or the zoomed part of it,
// exports as CSV with units, and the three plots as one PNG.

import uPlot from 'uplot';

const WINDOW_S = 30;
const MAX_POINTS = 1200;
const SYNC_KEY = 'microsteer';

/** What a plot shows of one telemetry message. */
function trackingError(t) {
  if (t.mode === 'follow' && t.cross_track_um != null) return Math.abs(t.cross_track_um);
  if (t.mode !== 'idle' && t.setpoint_um && t.estimate) {
    return Math.hypot(t.setpoint_um[0] - t.estimate.x_um, t.setpoint_um[1] - t.estimate.y_um);
  }
  return null;
}

function speed(t) {
  return t.estimate ? Math.hypot(t.estimate.vx_um_s, t.estimate.vy_um_s) : null;
}

function css(name) {
  return getComputedStyle(document.documentElement).getPropertyValue(name).trim();
}

export class Plots {
  constructor(root, store) {
    this.root = root;
    this.store = store;
    this.boxes = {
      error: root.querySelector('[data-plot="error"]'),
      speed: root.querySelector('[data-plot="speed"]'),
      currents: root.querySelector('[data-plot="currents"]'),
    };
    this.data = { t: [], error: [], speed: [], i: [[], [], [], []] };
    this.limit = 0.8;
    this.pending = false;
    this.redraws = 0;
    this.drawMs = [];
    this.charts = {};
    this.paused = false;
    this.build();
    new ResizeObserver(() => this.resize()).observe(root);
    window.matchMedia('(prefers-color-scheme: dark)').addEventListener('change', () => this.build());
    store.subscribe('telemetry', (t) => this.push(t));
  }

  axes(unit) {
    const stroke = css('--plot-axis');
    const grid = { stroke: css('--plot-grid'), width: 1 };
    return [
      { stroke, grid, ticks: grid, size: 28, font: '11px system-ui' },
      { stroke, grid, ticks: grid, size: 46, font: '11px system-ui', label: unit, labelSize: 14, labelFont: '11px system-ui' },
    ];
  }

  options(kind, size) {
    const base = {
      ...size,
      cursor: { sync: { key: SYNC_KEY }, drag: { x: true, y: false, setScale: true } },
      // Paused, a zoom in one plot zooms the others to the same time span (live, every new
      // point resets the span anyway).
      hooks: { setScale: [(u, key) => key === 'x' && this.paused && this.zoomed(u)] },
      scales: { x: { time: false } },
      legend: { live: true },
    };
    const line = (label, colour, extra = {}) => ({ label, stroke: colour, width: 1.5, points: { show: false }, ...extra });
    const tAxis = { label: 't [s]', value: (u, v) => (v == null ? '' : v.toFixed(2)) };
    if (kind === 'error') {
      return { ...base, axes: this.axes('um'), series: [tAxis, line('error [um]', css('--plot-1'), { value: (u, v) => (v == null ? '–' : v.toFixed(1)) })] };
    }
    if (kind === 'speed') {
      return { ...base, axes: this.axes('um/s'), series: [tAxis, line('speed [um/s]', css('--plot-2'), { value: (u, v) => (v == null ? '–' : v.toFixed(0)) })] };
    }
    const fmt = { value: (u, v) => (v == null ? '–' : v.toFixed(3)) };
    const lim = css('--plot-limit');
    const axes = this.axes('A');
    axes[1].splits = () => [-this.limit, -this.limit / 2, 0, this.limit / 2, this.limit];
    axes[1].values = (u, splits) => splits.map((v) => v.toFixed(2));
    return {
      ...base,
      scales: { x: { time: false }, y: { range: () => [-this.limit * 1.1, this.limit * 1.1] } },
      axes,
      series: [
        tAxis,
        line('+x', css('--plot-1'), fmt),
        line('−x', css('--plot-2'), fmt),
        line('+y', css('--plot-3'), fmt),
        line('−y', css('--plot-4'), fmt),
        line('limit', lim, { dash: [5, 4], width: 1, value: () => `±${this.limit}` }),
        line('', lim, { dash: [5, 4], width: 1, label: '−limit', show: true, value: () => '' }),
      ],
    };
  }

  sizeOf(box) {
    const legend = box.querySelector('.u-legend');
    const legendH = legend ? legend.offsetHeight : 24;
    const heading = box.querySelector('h3');
    const headH = heading ? heading.offsetHeight : 0;
    return { width: Math.max(120, box.clientWidth - 4), height: Math.max(60, box.clientHeight - legendH - headH - 4) };
  }

  build() {
    for (const c of Object.values(this.charts)) c.destroy();
    this.charts = {};
    for (const [kind, box] of Object.entries(this.boxes)) {
      const target = box.querySelector('.chart');
      const size = { width: Math.max(120, box.clientWidth - 4), height: 80 };
      this.charts[kind] = new uPlot(this.options(kind, size), this.seriesData(kind), target);
    }
    this.resize();
  }

  resize() {
    for (const [kind, box] of Object.entries(this.boxes)) this.charts[kind]?.setSize(this.sizeOf(box));
  }

  push(t) {
    const d = this.data;
    const time = t.time_s;
    if (d.t.length && time < d.t[d.t.length - 1]) this.clear(); // the server restarted
    if (d.t.length && time === d.t[d.t.length - 1]) return;
    this.limit = t.max_current_a || this.limit;
    d.t.push(time);
    d.error.push(trackingError(t));
    d.speed.push(speed(t));
    t.currents_a.forEach((c, k) => d.i[k].push(c));
    let drop = 0;
    while (drop < d.t.length && (d.t[drop] < time - WINDOW_S || d.t.length - drop > MAX_POINTS)) drop++;
    if (drop > 0) {
      d.t.splice(0, drop);
      d.error.splice(0, drop);
      d.speed.splice(0, drop);
      d.i.forEach((s) => s.splice(0, drop));
    }
    if (!this.pending) {
      this.pending = true;
      requestAnimationFrame(() => this.draw());
    }
  }

  clear() {
    const d = this.data;
    d.t.length = 0;
    d.error.length = 0;
    d.speed.length = 0;
    d.i.forEach((s) => (s.length = 0));
  }

  seriesData(kind) {
    const d = this.data;
    if (kind === 'error') return [d.t, d.error];
    if (kind === 'speed') return [d.t, d.speed];
    const hi = d.t.map(() => this.limit);
    const lo = d.t.map(() => -this.limit);
    return [d.t, ...d.i, hi, lo];
  }

  draw() {
    this.pending = false;
    if (this.paused) return;
    const start = performance.now();
    for (const kind of Object.keys(this.charts)) this.charts[kind].setData(this.seriesData(kind));
    this.redraws += 1;
    this.drawMs.push(performance.now() - start);
    if (this.drawMs.length > 120) this.drawMs.shift();
  }

  /** Freeze (or thaw) what the plots show; thawed, they jump to the newest data. */
  setPaused(paused) {
    this.paused = paused;
    if (paused) {
      // The charts get copies: the live arrays keep growing behind the frozen plots.
      for (const [kind, c] of Object.entries(this.charts)) c.setData(this.seriesData(kind).map((a) => a.slice()));
    } else {
      this.pending = true;
      requestAnimationFrame(() => this.draw());
    }
  }

  /** Another plot was zoomed in time: show the same span here (once; no echo back). */
  zoomed(source) {
    if (this.syncing) return;
    const { min, max } = source.scales.x;
    this.syncing = true;
    for (const c of Object.values(this.charts)) {
      if (c !== source && min != null && max != null) c.setScale('x', { min, max });
    }
    this.syncing = false;
  }

  /** The time span shown now [s of loop time]: the zoomed part when paused, else all of it. */
  shownSpan() {
    const x = this.charts.error?.scales.x;
    const t = this.charts.error?.data[0] || [];
    if (!t.length) return null;
    return { from: Math.max(x?.min ?? t[0], t[0]), to: Math.min(x?.max ?? t[t.length - 1], t[t.length - 1]) };
  }

  /** The plotted rows within the shown span as CSV text, units in the header. */
  csv() {
    const span = this.shownSpan();
    const rows = ['t_s,tracking_error_um,speed_um_s,current_px_a,current_mx_a,current_py_a,current_my_a,limit_a'];
    // What is drawn (frozen while paused), not what came in since.
    const [t, error] = this.charts.error?.data || [[], []];
    const speedData = this.charts.speed?.data[1] || [];
    const cur = this.charts.currents?.data || [];
    const num = (v, digits) => (v == null ? '' : v.toFixed(digits));
    for (let k = 0; k < t.length; k++) {
      if (!span || t[k] < span.from || t[k] > span.to) continue;
      rows.push([num(t[k], 3), num(error[k], 2), num(speedData[k], 1), num(cur[1]?.[k], 4), num(cur[2]?.[k], 4),
        num(cur[3]?.[k], 4), num(cur[4]?.[k], 4), num(cur[5]?.[k], 3)].join(','));
    }
    return rows.join('\n') + '\n';
  }

  /** The three plots, one under the other, as a PNG blob. */
  png() {
    const canvases = Object.values(this.charts).map((c) => c.ctx.canvas);
    const out = document.createElement('canvas');
    out.width = Math.max(...canvases.map((c) => c.width));
    out.height = canvases.reduce((h, c) => h + c.height, 0);
    const ctx = out.getContext('2d');
    ctx.fillStyle = css('--bg') || '#fff';
    ctx.fillRect(0, 0, out.width, out.height);
    let y = 0;
    for (const c of canvases) {
      ctx.drawImage(c, 0, y);
      y += c.height;
    }
    return new Promise((resolve) => out.toBlob(resolve, 'image/png'));
  }

  stats() {
    const sorted = [...this.drawMs].sort((a, b) => a - b);
    return { redraws: this.redraws, points: this.data.t.length, drawMsMedian: sorted.length ? sorted[sorted.length >> 1] : null };
  }
}
