// The replay page: the catalog of recorded runs (GET /api/v1/runs) and a player for one run
// (GET /api/v1/runs/{id}/timeline): the recorded frames with the live page's overlays rebuilt
// from the recorded ticks and scenes, a timeline with play, pause, speed and scrubbing, the
// plots of the whole run with a cursor at the present time, and the CSV and MCAP downloads.
// `#run=ID` in the address opens a run, so a replay can be linked.

import uPlot from 'uplot';
import { PixelTransform } from './geometry.js';
import { drawOverlays, loadColours } from './overlay.js';

const $ = (id) => document.getElementById(id);
const MAX_TICKS = 20000; // more are decimated by the server (every Nth tick)
const TRAIL_S = 10;
const IMAGE_CACHE = 120;

const fmt = (v, d) => (v == null || Number.isNaN(v) ? '–' : v.toFixed(d));
const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

async function getJson(url) {
  const res = await fetch(url);
  const body = await res.json().catch(() => ({}));
  if (!res.ok) throw new Error(body.message || `HTTP ${res.status}`);
  return body;
}

/** Index of the last element of the sorted `xs` with key(x) <= v, or -1. */
function lastAtOrBefore(xs, v, key) {
  let lo = 0;
  let hi = xs.length - 1;
  let found = -1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (key(xs[mid]) <= v) {
      found = mid;
      lo = mid + 1;
    } else {
      hi = mid - 1;
    }
  }
  return found;
}

const pair = (x, y) => (x == null || y == null ? null : [x, y]);

/** A live-telemetry-shaped object from a recorded tick and the scene in force, for the overlays. */
function telemetryOf(tick, scene, boundaryUm) {
  return {
    mode: tick.mode,
    segment: tick.segment,
    time_s: tick.time_s,
    tracking: { state: tick.tracking, x_px: tick.measured_x_px, y_px: tick.measured_y_px },
    particles: [],
    waypoints_um: scene?.waypoints_um || [],
    waypoints_closed: !!scene?.waypoints_closed,
    planned_path_um: scene?.planned_path_um || [],
    obstacles: scene?.obstacles || [],
    target_um: pair(tick.target_x_um, tick.target_y_um),
    setpoint_um: pair(tick.setpoint_x_um, tick.setpoint_y_um),
    force_n: [tick.force_x_n, tick.force_y_n],
    saturated: tick.saturated,
    control: { line: { boundary_um: boundaryUm } },
    calibration: { active: false },
  };
}

function trackingError(r) {
  if (r.mode === 'follow' && r.cross_track_um != null) return Math.abs(r.cross_track_um);
  if (r.mode !== 'idle' && r.setpoint_x_um != null && r.estimate_x_um != null) {
    return Math.hypot(r.setpoint_x_um - r.estimate_x_um, r.setpoint_y_um - r.estimate_y_um);
  }
  return null;
}

class Player {
  constructor() {
    this.canvas = $('replay-camera');
    this.ctx = this.canvas.getContext('2d');
    this.scrub = $('replay-scrub');
    this.playButton = $('replay-play');
    this.speed = $('replay-speed');
    this.images = new Map();
    this.charts = [];
    this.playing = false;
    this.run = null;
    this.index = 0;
    this.scrub.addEventListener('input', () => this.seek(Number(this.scrub.value)));
    this.playButton.addEventListener('click', () => (this.playing ? this.pause() : this.play()));
    document.addEventListener('keydown', (e) => {
      if (!this.run || e.target.matches('input[type=search], input[type=text]')) return;
      if (e.key === ' ') {
        e.preventDefault();
        if (this.playing) this.pause();
        else this.play();
      }
    });
    new ResizeObserver(() => this.resizePlots()).observe($('replay-plots'));
  }

  async open(id) {
    this.pause();
    const info = await getJson(`/api/v1/runs/${id}`);
    const every = Math.max(1, Math.ceil(info.ticks / MAX_TICKS));
    const tl = await getJson(`/api/v1/runs/${id}/timeline?every=${every}`);
    this.run = tl.run;
    this.ticks = tl.ticks;
    this.scenes = tl.scenes;
    this.frames = tl.frames;
    this.images.clear();
    this.t0 = this.ticks.length ? this.ticks[0].time_s : 0;
    const cfg = this.run.config || {};
    this.boundaryUm = cfg.control?.line?.boundary_um ?? 94;
    this.radiusUm = (cfg.particle?.diameter_um ?? 100) / 2;
    this.size = [cfg.camera?.width_px ?? 1024, cfg.camera?.height_px ?? 768];
    $('player').hidden = false;
    $('player-title').textContent = `Run ${this.run.id}: ${this.run.name}`;
    const length = this.ticks.length ? this.ticks[this.ticks.length - 1].time_s - this.t0 : 0;
    $('player-meta').textContent = `${this.run.status}${this.run.stop_reason ? ` (${this.run.stop_reason})` : ''} · `
      + `${new Date(this.run.started_unix_s * 1000).toLocaleString()} · by ${this.run.operator} · ${fmt(length, 1)} s · `
      + `${this.run.ticks} ticks${every > 1 ? ` (every ${every}th shown)` : ''} · ${this.frames.length} frames`
      + `${this.run.notes ? ` · ${this.run.notes}` : ''}`;
    $('no-frames').hidden = this.frames.length > 0;
    this.scrub.max = String(Math.max(0, this.ticks.length - 1));
    this.buildPlots();
    this.seek(0);
    history.replaceState(null, '', `#run=${id}`);
  }

  /** Show tick `i` (an index into the recorded ticks). */
  seek(i) {
    if (!this.ticks?.length) return;
    this.index = Math.min(Math.max(0, Math.round(i)), this.ticks.length - 1);
    this.scrub.value = String(this.index);
    const r = this.ticks[this.index];
    const t = r.time_s - this.t0;
    $('replay-time').textContent = `t = ${fmt(t, 2)} s`;
    $('replay-state').textContent = `mode ${r.mode} · ${r.tracking} · bead (${fmt(r.estimate_x_um, 1)}, ${fmt(r.estimate_y_um, 1)}) um`
      + ` · currents ${[r.current_px_a, r.current_mx_a, r.current_py_a, r.current_my_a].map((a) => fmt(a, 3)).join(' / ')} A`
      + `${r.faults?.length ? ` · FAULT ${r.faults.join('; ')}` : ''}`;
    for (const u of this.charts) u.setCursor({ left: u.valToPos(t, 'x'), top: 10 });
    this.draw();
  }

  currentFrame() {
    const tick = this.ticks[this.index].tick;
    const k = lastAtOrBefore(this.frames, tick, (f) => f.tick ?? -1);
    return k < 0 ? null : this.frames[k].n;
  }

  image(n) {
    let img = this.images.get(n);
    if (!img) {
      img = new Image();
      img.decoding = 'async';
      img.onload = () => {
        if (this.currentFrame() === n) this.draw();
      };
      img.src = `/api/v1/runs/${this.run.id}/frames/${n}.jpg`;
      this.images.set(n, img);
      if (this.images.size > IMAGE_CACHE) this.images.delete(this.images.keys().next().value);
    }
    return img;
  }

  draw() {
    const r = this.ticks[this.index];
    const n = this.currentFrame();
    const img = n == null ? null : this.image(n);
    const ready = img && img.complete && img.naturalWidth > 0;
    const [w, h] = ready ? [img.naturalWidth, img.naturalHeight] : this.size;
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    if (ready) ctx.drawImage(img, 0, 0, w, h);
    else {
      ctx.fillStyle = '#111';
      ctx.fillRect(0, 0, w, h);
    }
    this.canvas.dataset.frame = n == null ? '' : String(n);
    this.canvas.dataset.drawnFrame = ready ? String(n) : '';
    const k = this.scenes.length ? lastAtOrBefore(this.scenes, r.tick, (s) => s.tick) : -1;
    const scene = k < 0 ? null : this.scenes[k];
    if (!scene?.calibration_transform) return;
    const T = new PixelTransform(scene.calibration_transform);
    const trailPx = [];
    for (let j = this.index; j >= 0 && this.ticks[j].time_s > r.time_s - TRAIL_S; j--) {
      const p = this.ticks[j];
      if (p.measured_x_px != null && p.tracking === 'tracking') trailPx.push([p.measured_x_px, p.measured_y_px]);
    }
    const t = telemetryOf(r, scene, this.boundaryUm);
    if (r.measured_x_px != null) {
      t.particles = [{ id: 0, x_px: r.measured_x_px, y_px: r.measured_y_px, radius_px: T.umToPx(this.radiusUm), steered: true }];
    }
    const pxPerScreen = w / Math.max(1, this.canvas.clientWidth);
    drawOverlays(ctx, { store: { transform: T, ui: {} }, telemetry: t, newest: t, pxPerScreen, trailPx: trailPx.reverse() });
  }

  play() {
    if (!this.ticks?.length) return;
    if (this.index >= this.ticks.length - 1) this.seek(0);
    this.playing = true;
    this.playButton.textContent = 'Pause';
    this.playButton.setAttribute('aria-pressed', 'true');
    let last = performance.now();
    let loopTime = this.ticks[this.index].time_s;
    const step = (now) => {
      if (!this.playing) return;
      loopTime += ((now - last) / 1000) * Number(this.speed.value);
      last = now;
      const i = lastAtOrBefore(this.ticks, loopTime, (p) => p.time_s);
      if (i !== this.index) this.seek(i);
      if (this.index >= this.ticks.length - 1) {
        this.pause();
        return;
      }
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  }

  pause() {
    this.playing = false;
    this.playButton.textContent = 'Play';
    this.playButton.setAttribute('aria-pressed', 'false');
  }

  buildPlots() {
    for (const u of this.charts) u.destroy();
    this.charts = [];
    const t = this.ticks.map((r) => r.time_s - this.t0);
    const box = (kind) => $('replay-plots').querySelector(`[data-plot="${kind}"] .chart`);
    const axis = (unit) => {
      const stroke = css('--plot-axis');
      const grid = { stroke: css('--plot-grid'), width: 1 };
      return [
        { stroke, grid, ticks: grid, size: 28, font: '11px system-ui' },
        { stroke, grid, ticks: grid, size: 46, font: '11px system-ui', label: unit, labelSize: 14, labelFont: '11px system-ui' },
      ];
    };
    const line = (label, colour) => ({ label, stroke: colour, width: 1.5, points: { show: false } });
    const tAxis = { label: 't [s]', value: (u, v) => (v == null ? '' : v.toFixed(2)) };
    const specs = [
      ['error', 'um', [line('error [um]', css('--plot-1'))], [this.ticks.map(trackingError)]],
      ['speed', 'um/s', [line('speed [um/s]', css('--plot-2'))],
        [this.ticks.map((r) => (r.estimate_vx_um_s == null ? null : Math.hypot(r.estimate_vx_um_s, r.estimate_vy_um_s)))]],
      ['currents', 'A', ['+x', '-x', '+y', '-y'].map((c, j) => line(`${c} [A]`, css(`--plot-${j + 1}`))),
        ['current_px_a', 'current_mx_a', 'current_py_a', 'current_my_a'].map((key) => this.ticks.map((r) => r[key]))],
    ];
    for (const [kind, unit, series, columns] of specs) {
      const el = box(kind);
      const u = new uPlot({
        width: Math.max(200, el.clientWidth || 300),
        height: 140,
        scales: { x: { time: false } },
        axes: axis(unit),
        series: [tAxis, ...series],
        cursor: { drag: { x: false, y: false } },
        legend: { live: true },
      }, [t, ...columns], el);
      // A click on a plot seeks there.
      u.over.addEventListener('click', (e) => {
        const x = u.posToVal(e.offsetX, 'x');
        this.seek(lastAtOrBefore(this.ticks, x + this.t0, (p) => p.time_s));
      });
      this.charts.push(u);
    }
  }

  resizePlots() {
    for (const u of this.charts) {
      const el = u.root.parentElement;
      if (el.clientWidth > 0) u.setSize({ width: el.clientWidth, height: 140 });
    }
  }
}

class RunsTable {
  constructor(player) {
    this.player = player;
    this.body = $('runs-table').querySelector('tbody');
    this.filter = $('runs-filter');
    this.filter.addEventListener('input', () => this.load());
    $('runs-refresh').addEventListener('click', () => this.load());
  }

  async load() {
    const q = this.filter.value.trim();
    let runs;
    try {
      runs = (await getJson(`/api/v1/runs${q ? `?name=${encodeURIComponent(q)}` : ''}`)).runs;
    } catch (e) {
      $('runs-empty').hidden = false;
      $('runs-empty').textContent = `Could not list the runs: ${e.message}`;
      return;
    }
    $('runs-empty').hidden = runs.length > 0;
    this.body.replaceChildren(...runs.map((r) => this.row(r)));
  }

  row(r) {
    const tr = document.createElement('tr');
    tr.dataset.run = String(r.id);
    const cell = (text) => {
      const td = document.createElement('td');
      td.textContent = text;
      tr.append(td);
      return td;
    };
    cell(String(r.id));
    const open = document.createElement('button');
    open.type = 'button';
    open.className = 'link';
    open.textContent = r.name;
    open.title = 'Replay this run';
    open.addEventListener('click', () => openRun(r.id));
    cell('').append(open);
    cell(r.status);
    cell(new Date(r.started_unix_s * 1000).toLocaleString());
    cell(r.ended_unix_s ? fmt(r.ended_unix_s - r.started_unix_s, 1) : '…');
    cell(String(r.ticks));
    cell(String(r.frames));
    cell(fmt(r.size_bytes / 1e6, 1));
    const dl = cell('');
    for (const [label, file] of [['CSV', 'samples.csv'], ['MCAP', 'recording.mcap']]) {
      const a = document.createElement('a');
      a.href = `/api/v1/runs/${r.id}/${file}`;
      a.textContent = label;
      a.setAttribute('download', '');
      dl.append(a, ' ');
    }
    return tr;
  }
}

/** Open run `id` in the player; a failure is said on the page. */
function openRun(id) {
  $('replay-error').hidden = true;
  player.open(id).catch((e) => {
    $('replay-error').hidden = false;
    $('replay-error').textContent = `Could not open run ${id}: ${e.message}`;
  });
}

loadColours();
const player = new Player();
const table = new RunsTable(player);
table.load();
const fromHash = /run=(\d+)/.exec(location.hash);
if (fromHash) openRun(Number(fromHash[1]));
window.microsteerReplay = { player, table };
