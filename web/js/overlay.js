// Everything drawn over the camera image, in camera pixel coordinates (the context is already
// scaled so 1 unit = 1 camera pixel; `pxPerScreen` converts screen pixels to camera pixels so
// lines and labels keep their on-screen size). Rig-frame items [um] go through the
// calibration transform. Drawn bottom to top: cost map, obstacles, path and segment band,
// planned path (dashed), trail, particles, target, force, drags, calibration marks.

import { drawCostMap } from './costmap.js';
import { drawFieldMap } from './fieldmap.js';
import { drawAuthority } from './authority_overlay.js';

const TRAIL_S = 10;
const TRAIL_MAX = 600;
const FORCE_PX_PER_PN = 0.5; // arrow length on screen per piconewton
const FORCE_MAX_PX = 140;

let colours = null;
const trail = [];
let trailKey = '';

/** Read the overlay colours from the CSS custom properties (light or dark). */
export function loadColours() {
  const css = getComputedStyle(document.documentElement);
  const get = (name) => css.getPropertyValue(name).trim();
  colours = {
    particle: get('--ov-particle'),
    steered: get('--ov-steered'),
    trail: get('--ov-trail'),
    target: get('--ov-target'),
    path: get('--ov-path'),
    planned: get('--ov-planned'),
    band: get('--ov-band'),
    segment: get('--ov-segment'),
    obstacle: get('--ov-obstacle'),
    obstacleFill: get('--ov-obstacle-fill'),
    boundary: get('--ov-boundary'),
    force: get('--ov-force'),
    select: get('--ov-select'),
    calib: get('--ov-calib'),
    text: get('--ov-text'),
    textShadow: get('--ov-text-shadow'),
  };
}

/** Remember where the steered bead was (its recent trail). */
export function noteTelemetry(t) {
  const key = `${t.revisions.particles}/${t.revisions.calibration}`;
  if (key !== trailKey) {
    trailKey = key;
    trail.length = 0;
  }
  const tr = t.tracking;
  if (tr.state === 'tracking' && tr.x_px != null) {
    const last = trail[trail.length - 1];
    if (!last || last.t !== t.time_s) trail.push({ t: t.time_s, u: tr.x_px, v: tr.y_px });
  }
  while (trail.length > TRAIL_MAX || (trail.length && trail[0].t < t.time_s - TRAIL_S)) trail.shift();
}

export function trailLength() {
  return trail.length;
}

function label(ctx, text, u, v, k, colour) {
  ctx.font = `${12 * k}px system-ui, sans-serif`;
  ctx.lineWidth = 3 * k;
  ctx.strokeStyle = colours.textShadow;
  ctx.strokeText(text, u, v);
  ctx.fillStyle = colour || colours.text;
  ctx.fillText(text, u, v);
}

function circle(ctx, u, v, r) {
  ctx.beginPath();
  ctx.arc(u, v, Math.max(r, 0), 0, 2 * Math.PI);
}

function polyline(ctx, pts, closed) {
  ctx.beginPath();
  pts.forEach(([u, v], k) => (k === 0 ? ctx.moveTo(u, v) : ctx.lineTo(u, v)));
  if (closed && pts.length > 2) ctx.closePath();
}

function cross(ctx, u, v, r) {
  ctx.beginPath();
  ctx.moveTo(u - r, v);
  ctx.lineTo(u + r, v);
  ctx.moveTo(u, v - r);
  ctx.lineTo(u, v + r);
}

/** The obstacle list to draw: the server's, or the one being edited by a drag. */
function obstaclesToDraw(t, drag) {
  const list = (t?.obstacles || []).map((o) => ({ ...o }));
  if (drag?.kind === 'obstacle-move' || drag?.kind === 'obstacle-boundary') {
    if (list[drag.index]) Object.assign(list[drag.index], drag.preview);
  }
  return list;
}

function waypointsToDraw(t, drag) {
  const list = (t?.waypoints_um || []).map((p) => [...p]);
  if (drag?.kind === 'waypoint-move' && list[drag.index]) list[drag.index] = drag.preview;
  return list;
}

/** The layers an operator can hide (`store.ui.layers[name] === false` hides one). */
export const LAYERS = ['obstacles', 'path', 'planned', 'trail', 'particles', 'target', 'force'];

/**
 * Draw every overlay for telemetry `t` (live, or rebuilt from a recording by the replay page,
 * which passes its own `trailPx`: [[u, v], ...] instead of the live trail). Returns the names
 * of the layers it drew something on.
 */
export function drawOverlays(ctx, { store, telemetry: t, newest, pxPerScreen: k, trailPx = null }) {
  if (!colours) loadColours();
  const T = store.transform;
  const ui = store.ui;
  const drawn = [];
  if (!T) return drawn;
  const on = (layer) => ui.layers?.[layer] !== false;
  const P = (p) => T.rigToPx(p[0], p[1]);
  const n = newest || t; // commands show at once: the newest telemetry for what the operator set
  ctx.lineJoin = 'round';
  ctx.lineCap = 'round';
  ctx.textBaseline = 'bottom';

  // The marker plate is under the microscope: only the calibration's own marks apply.
  if (n?.calibration?.active) {
    drawCalibration(ctx, n, ui, k);
    return ['calibration'];
  }
  if (ui.showField && ui.fieldMap) {
    drawFieldMap(ctx, ui.fieldMap, T);
    drawn.push('field');
  }
  if (ui.showAuthority && ui.authority) {
    drawn.push(drawAuthority(ctx, ui.authority, n, T, k));
  }
  if (ui.showCostMap && ui.costMap) {
    drawCostMap(ctx, ui.costMap, T);
    drawn.push('costmap');
  }

  // Obstacles: body, influence boundary (dashed), index.
  const obstacles = on('obstacles') ? obstaclesToDraw(n, ui.drag) : [];
  if (obstacles.length) drawn.push('obstacles');
  obstacles.forEach((o, i) => {
    const [u, v] = P([o.x_um, o.y_um]);
    const r = T.umToPx(o.radius_um);
    const rb = T.umToPx(o.radius_um + o.boundary_um);
    circle(ctx, u, v, r);
    ctx.fillStyle = colours.obstacleFill;
    ctx.fill();
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.obstacle;
    ctx.setLineDash([]);
    ctx.stroke();
    circle(ctx, u, v, rb);
    ctx.setLineDash([6 * k, 4 * k]);
    ctx.lineWidth = 1.5 * k;
    ctx.strokeStyle = colours.boundary;
    ctx.stroke();
    ctx.setLineDash([]);
    const selected = ui.selection?.kind === 'obstacle' && ui.selection.index === i;
    if (selected) {
      circle(ctx, u, v, rb + 4 * k);
      ctx.lineWidth = 2 * k;
      ctx.strokeStyle = colours.select;
      ctx.stroke();
    }
    label(ctx, `O${i}${o.moving ? ' (moving)' : ''}`, u + r * 0.7, v - r * 0.7, k, colours.obstacle);
  });

  // Waypoints and the path through them; the current segment with its boundary band b.
  const wps = on('path') ? waypointsToDraw(n, ui.drag) : [];
  const wpx = wps.map(P);
  if (wpx.length > 0) {
    drawn.push('path');
    const seg = t?.mode === 'follow' ? t.segment : null;
    // An open path's last segment index past the end means "holding the last waypoint".
    const onPath = seg != null && wpx.length > 1 && (n.waypoints_closed || seg < wpx.length - 1);
    if (onPath) {
      const a = wpx[seg % wpx.length];
      const b = wpx[(seg + 1) % wpx.length];
      const bandPx = T.umToPx(n.control?.line?.boundary_um ?? 94);
      ctx.lineCap = 'butt';
      ctx.strokeStyle = colours.band;
      ctx.lineWidth = 2 * bandPx;
      polyline(ctx, [a, b]);
      ctx.stroke();
      ctx.lineCap = 'round';
      // The band's edges.
      const dx = b[0] - a[0];
      const dy = b[1] - a[1];
      const len = Math.hypot(dx, dy) || 1;
      const nx = (-dy / len) * bandPx;
      const ny = (dx / len) * bandPx;
      ctx.setLineDash([4 * k, 4 * k]);
      ctx.lineWidth = 1 * k;
      ctx.strokeStyle = colours.segment;
      polyline(ctx, [[a[0] + nx, a[1] + ny], [b[0] + nx, b[1] + ny]]);
      ctx.stroke();
      polyline(ctx, [[a[0] - nx, a[1] - ny], [b[0] - nx, b[1] - ny]]);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.lineWidth = 4 * k;
      polyline(ctx, [a, b]);
      ctx.stroke();
    }
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.path;
    polyline(ctx, wpx, n.waypoints_closed);
    ctx.stroke();
    // Number the waypoints while they are few; a long preset only shows where it starts.
    const numbered = wpx.length <= 12;
    wpx.forEach(([u, v], i) => {
      const selected = ui.selection?.kind === 'waypoint' && ui.selection.index === i;
      circle(ctx, u, v, (selected ? 7 : numbered || i === 0 ? 5 : 3) * k);
      ctx.fillStyle = selected ? colours.select : colours.path;
      ctx.fill();
      if (numbered) label(ctx, String(i + 1), u + 7 * k, v - 5 * k, k, colours.path);
      else if (i === 0) label(ctx, 'start', u + 7 * k, v - 5 * k, k, colours.path);
    });
  }

  // The planned path, dashed (the thesis's figures): the planner's preview, else the server's.
  const planned = !on('planned') ? [] : ui.planPreview?.path_um?.length ? ui.planPreview.path_um : n?.planned_path_um || [];
  if (planned.length > 1) {
    drawn.push('planned');
    ctx.setLineDash([8 * k, 6 * k]);
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.planned;
    polyline(ctx, planned.map(P));
    ctx.stroke();
    ctx.setLineDash([]);
  }
  const sub = on('planned') && n?.planner?.sub_target_um;
  if (sub) {
    const [u, v] = P(sub);
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.planned;
    ctx.strokeRect(u - 5 * k, v - 5 * k, 10 * k, 10 * k);
  }

  // The trail of the steered bead.
  const trailPts = !on('trail') ? [] : trailPx || trail.map((p) => [p.u, p.v]);
  if (trailPts.length > 1) {
    drawn.push('trail');
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.trail;
    polyline(ctx, trailPts);
    ctx.stroke();
  }

  // Every tracked particle with its id; the steered one highlighted.
  const particles = on('particles') ? t?.particles || [] : [];
  if (particles.length) drawn.push('particles');
  for (const p of particles) {
    circle(ctx, p.x_px, p.y_px, p.radius_px + 3 * k);
    ctx.lineWidth = (p.steered ? 3 : 1.5) * k;
    ctx.strokeStyle = p.steered ? colours.steered : colours.particle;
    ctx.stroke();
    label(ctx, p.steered ? `#${p.id} steered` : `#${p.id}`, p.x_px + p.radius_px + 4 * k, p.y_px - p.radius_px, k,
      p.steered ? colours.steered : colours.particle);
  }
  const tr = t?.tracking;
  if (on('particles') && tr?.state === 'lost' && tr.x_px != null) {
    label(ctx, 'lost', tr.x_px + 6 * k, tr.y_px + 16 * k, k, colours.obstacle);
  }

  // The target, and the point the controller holds or tracks.
  if (on('target') && n?.target_um) {
    drawn.push('target');
    const [u, v] = P(n.target_um);
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.target;
    circle(ctx, u, v, 9 * k);
    ctx.stroke();
    cross(ctx, u, v, 14 * k);
    ctx.stroke();
    label(ctx, 'target', u + 10 * k, v - 10 * k, k, colours.target);
  }
  if (on('target') && t?.setpoint_um && t.mode !== 'idle') {
    const [u, v] = P(t.setpoint_um);
    ctx.lineWidth = 1.5 * k;
    ctx.strokeStyle = colours.target;
    cross(ctx, u, v, 5 * k);
    ctx.stroke();
  }

  // The force on the steered bead (rig frame, y up -> image), length by magnitude.
  if (on('force') && tr?.x_px != null && t?.force_n) {
    const [fx, fy] = t.force_n;
    const pn = Math.hypot(fx, fy) * 1e12;
    if (pn > 0.5) {
      drawn.push('force');
      const du = T.cos * fx - T.sin * fy;
      const dv = -(T.sin * fx + T.cos * fy);
      const norm = Math.hypot(du, dv);
      const len = Math.min(FORCE_MAX_PX, pn * FORCE_PX_PER_PN) * k;
      const ex = tr.x_px + (du / norm) * len;
      const ey = tr.y_px + (dv / norm) * len;
      ctx.lineWidth = 2.5 * k;
      ctx.strokeStyle = colours.force;
      polyline(ctx, [[tr.x_px, tr.y_px], [ex, ey]]);
      ctx.stroke();
      const ang = Math.atan2(ey - tr.y_px, ex - tr.x_px);
      ctx.beginPath();
      ctx.moveTo(ex, ey);
      ctx.lineTo(ex - 10 * k * Math.cos(ang - 0.4), ey - 10 * k * Math.sin(ang - 0.4));
      ctx.lineTo(ex - 10 * k * Math.cos(ang + 0.4), ey - 10 * k * Math.sin(ang + 0.4));
      ctx.closePath();
      ctx.fillStyle = colours.force;
      ctx.fill();
      label(ctx, `F ${pn.toFixed(0)} pN${t.saturated ? ' (saturated)' : ''}`, ex + 6 * k, ey, k, colours.force);
    }
  }

  // A new obstacle being sized by a drag.
  const d = ui.drag;
  if (d?.kind === 'obstacle-new') {
    const [u, v] = P([d.x_um, d.y_um]);
    circle(ctx, u, v, T.umToPx(d.radius_um));
    ctx.setLineDash([4 * k, 3 * k]);
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.obstacle;
    ctx.stroke();
    circle(ctx, u, v, T.umToPx(d.radius_um + d.boundary_um));
    ctx.strokeStyle = colours.boundary;
    ctx.stroke();
    ctx.setLineDash([]);
    label(ctx, `r ${d.radius_um.toFixed(0)} um`, u + 6 * k, v - 6 * k, k, colours.obstacle);
  }
  return drawn;
}

/** Calibration: the clicks so far, and the dots the fit found. */
function drawCalibration(ctx, n, ui, k) {
  const cal = n.calibration;
  for (const [u, v] of ui.calibrationClicks) {
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = colours.calib;
    cross(ctx, u, v, 12 * k);
    ctx.stroke();
  }
  if (cal.pending) {
    for (const dot of [cal.pending.centre_dot_px, cal.pending.right_dot_px]) {
      if (!dot) continue;
      circle(ctx, dot[0], dot[1], 8 * k);
      ctx.lineWidth = 2 * k;
      ctx.strokeStyle = colours.calib;
      ctx.stroke();
    }
  }
  label(ctx, 'Marker plate (calibration)', 12 * k, 24 * k, k, colours.calib);
}
