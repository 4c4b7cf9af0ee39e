// The operator's buttons: Go / Hold / Stop, the planners (their result shown before Go), the
// clear buttons and waypoint presets, the editor of the selected waypoint or obstacle, the
// cost map toggle, the emergency stop and Reset after a fault (with its reason). Everything
// that commands is disabled, with a line saying why, while this page may not command.

import { fetchCostMap } from './costmap.js';

const GO_MODES = { follow: 'follow', target: 'hold', potential: 'potential', combined: 'combined' };
const PLAN_GO = { astar: 'follow', potential: 'potential', combined: 'combined' };
const PLANNER_NAMES = { astar: 'A*', potential: 'Potential field', combined: 'Combined' };

export class Controls {
  constructor({ store, commands, notices, view, modes }) {
    this.store = store;
    this.commands = commands;
    this.notices = notices;
    this.view = view;
    this.modes = modes;
    const $ = (id) => document.getElementById(id);
    this.$ = $;
    this.goWith = $('go-with');
    $('btn-go').addEventListener('click', () => this.go());
    $('btn-hold').addEventListener('click', () => this.hold());
    $('btn-stop').addEventListener('click', () => this.stop());
    $('plan-astar').addEventListener('click', () => this.plan('astar'));
    $('plan-potential').addEventListener('click', () => this.plan('potential'));
    $('plan-combined').addEventListener('click', () => this.plan('combined'));
    $('clear-target').addEventListener('click', () => this.commands.send('clear_target'));
    // Cleared waypoints start an open path again.
    $('clear-waypoints').addEventListener('click', () => this.commands.send('set_waypoints', { waypoints: [], closed: false }));
    $('path-closed').addEventListener('change', (e) => this.setClosed(e.target.checked));
    $('clear-obstacles').addEventListener('click', () => this.commands.send('clear_obstacles'));
    for (const b of document.querySelectorAll('[data-preset]')) {
      b.addEventListener('click', () => this.preset(b.dataset.preset));
    }
    $('estop').addEventListener('click', () => this.commands.estop('emergency stop button'));
    $('btn-reset').addEventListener('click', () => this.reset());
    $('goto').addEventListener('submit', (e) => {
      e.preventDefault();
      this.goTo(Number($('goto-x').value), Number($('goto-y').value));
    });
    $('waypoint-add').addEventListener('click', () => this.addWaypoint(Number($('waypoint-x').value), Number($('waypoint-y').value)));
    $('show-costmap').addEventListener('change', (e) => this.setCostMap(e.target.checked));
    $('sel-apply').addEventListener('click', () => this.applySelection());
    $('sel-delete').addEventListener('click', () => this.modes.deleteSelection());
    this.costMapKey = '';
    this.costMapAt = 0;
    store.subscribe('permissions', () => this.permissions());
    store.subscribe('telemetry', (t) => this.telemetry(t));
    store.subscribe('selection', () => this.showSelection());
    this.permissions();
  }

  /** Enable what this page may use now; say why the rest is off. */
  permissions() {
    const s = this.store;
    const blocker = s.commandBlocker;
    for (const el of document.querySelectorAll('[data-command]')) el.disabled = blocker !== null;
    const estop = this.$('estop');
    // Always on for an operator page (it holds a token), connected or not: the stop goes over
    // REST as well as the socket.
    estop.disabled = !s.hasToken;
    estop.title = estop.disabled
      ? 'Only an operator page can stop the rig'
      : 'Emergency stop: all coil currents to zero now (Shift+Space, from anywhere)';
    const banner = this.$('readonly');
    banner.hidden = blocker === null;
    banner.querySelector('.why').textContent = blocker || '';
    banner.dataset.kind = !s.connected ? 'disconnected' : s.isOperator ? 'lease' : 'viewer';
    this.$('readonly-take').hidden = !(s.isOperator && s.connected && blocker !== null);
  }

  go() {
    const how = this.goWith.value;
    this.store.ui.planPreview = null;
    // "auto" is the server's choice (waypoints if any, else the target) from its own scene: the
    // telemetry here may not yet show the edit just made (a Go right after a preset).
    if (how === 'auto') return this.commands.send('go');
    return this.commands.send('set_mode', { mode: GO_MODES[how] });
  }

  hold() {
    return this.commands.send('hold');
  }

  /** Numeric go-to: the target at (x, y) [um], then hold the bead there. */
  async goTo(x, y) {
    if (!(await this.commands.send('set_target', { x_um: x, y_um: y }))) return null;
    this.store.ui.planPreview = null;
    return this.commands.send('set_mode', { mode: 'hold' });
  }

  /** Numeric waypoint: appended at (x, y) [um]; the server checks it as a clicked one. */
  addWaypoint(x, y) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) {
      this.notices.error('Add waypoint: give x and y in um.');
      return null;
    }
    return this.commands.send('add_waypoint', { x_um: x, y_um: y });
  }

  stop() {
    return this.commands.send('set_mode', { mode: 'idle' });
  }

  /** The server's faults_cleared event tells every page, this one too. */
  reset() {
    return this.commands.send('reset');
  }

  async plan(planner) {
    // The objective applies to A*; the other planners minimise nothing the page can choose.
    const body = planner === 'astar' ? { planner, objective: this.$('plan-objective').value } : { planner };
    if (!this.store.canCommand) return this.commands.send('plan', body); // says why not
    const out = this.$('plan-result');
    const quickest = body.objective === 'time';
    // The first time plan waits for the force-authority map, computed once on the server.
    out.textContent = `${PLANNER_NAMES[planner]}: planning…${quickest ? ' (the first quickest path waits for the force-authority map, computed once)' : ''}`;
    const r = await this.commands.send('plan', body, quickest ? { timeoutMs: 120_000 } : {});
    if (!r) {
      out.textContent = `${PLANNER_NAMES[planner]}: no plan (see the message).`;
      return null;
    }
    this.store.ui.planPreview = r;
    this.goWith.value = PLAN_GO[planner];
    const parts = [`${PLANNER_NAMES[planner]}: ${r.path_um.length} points`];
    if (r.cost != null) parts.push(`cost ${r.cost.toFixed(0)}`);
    if (r.expanded != null) parts.push(`${r.expanded} nodes expanded`);
    if (planner === 'astar') parts.push(`minimises ${r.objective}`);
    parts.push(`${(r.length_um / 1000).toFixed(2)} mm`);
    if (r.predicted_time_s != null) parts.push(`about ${r.predicted_time_s.toFixed(1)} s to follow`);
    // Small maps plan in microseconds: say so rather than "0.0 ms".
    parts.push(r.duration_ms < 1 ? `${(r.duration_ms * 1000).toFixed(0)} us` : `${r.duration_ms.toFixed(1)} ms`);
    if (r.stuck) parts.push('stops in a local minimum before the target');
    out.textContent = `${parts.join(' · ')}. Press Go to ${planner === 'astar' ? 'follow it' : `drive with the ${PLANNER_NAMES[planner].toLowerCase()} planner`}.`;
    out.dataset.planner = planner;
    out.dataset.objective = r.objective;
    if (r.predicted_time_s != null) out.dataset.predictedTimeS = String(r.predicted_time_s);
    else delete out.dataset.predictedTimeS;
    out.dataset.points = String(r.path_um.length);
    this.view.invalidate();
    return r;
  }

  /** A preset shape from the server (control::path::presets), around the target or the bead. */
  async preset(name) {
    const s = this.store;
    const t = s.telemetry;
    if (!t) return;
    const size = Number(this.$('preset-size').value) || 400;
    const body = { name, size_um: size };
    const centre = t.target_um ?? (t.estimate ? [t.estimate.x_um, t.estimate.y_um] : null);
    if (centre) body.centre_um = centre;
    const r = await this.commands.send('waypoint_preset', body);
    if (r) {
      this.goWith.value = 'follow';
      this.notices.info(`${name} of ${size} um: ${r.count} waypoints, closed. Press Go to follow.`);
    }
  }

  /** Open or close the current path (the waypoints stay). */
  async setClosed(closed) {
    const t = this.store.telemetry;
    if (!t) return;
    const waypoints = t.waypoints_um.map(([x, y]) => ({ x_um: x, y_um: y }));
    await this.commands.send('set_waypoints', { waypoints, closed });
  }

  telemetry(t) {
    const closedBox = this.$('path-closed');
    if (document.activeElement !== closedBox) closedBox.checked = t.waypoints_closed;
    // The run line.
    const tr = t.tracking;
    const parts = [`mode ${t.mode}`];
    if (t.mode === 'follow' && t.segment != null && t.waypoints_um.length > 1) {
      const count = t.waypoints_closed ? t.waypoints_um.length : t.waypoints_um.length - 1;
      parts.push(`segment ${t.segment + 1}/${count}`);
    }
    if (t.cross_track_um != null) parts.push(`cross-track ${t.cross_track_um.toFixed(1)} um`);
    parts.push(`bead ${tr.state}${tr.message ? ` (${tr.message})` : ''}`);
    if (t.estimate) parts.push(`at (${t.estimate.x_um.toFixed(0)}, ${t.estimate.y_um.toFixed(0)}) um`);
    if (t.target_um) parts.push(`target (${t.target_um[0].toFixed(0)}, ${t.target_um[1].toFixed(0)}) um`);
    if (t.planner?.stuck) parts.push('planner: stuck');
    this.$('run-state').textContent = parts.join(' · ');
    this.$('run-state').dataset.mode = t.mode;
    // Faults latch until reset; show why.
    const banner = this.$('fault');
    banner.hidden = t.faults.length === 0;
    if (t.faults.length) {
      banner.querySelector('.why').textContent = t.faults.map((f) => `${f.kind.replace(/_/g, ' ')}: ${f.message}`).join('; ');
    }
    this.$('counts').textContent = `${t.waypoints_um.length} waypoints · ${t.obstacles.length} obstacles`;
    this.refreshCostMap(t);
    if (this.store.ui.selection && !this.editing()) this.showSelection();
  }

  // ---- cost map on demand -------------------------------------------------------------------

  async setCostMap(on) {
    this.store.ui.showCostMap = on;
    this.costMapKey = '';
    if (on && this.store.telemetry) await this.refreshCostMap(this.store.telemetry);
    this.view.invalidate();
  }

  async refreshCostMap(t) {
    if (!this.store.ui.showCostMap || this.fetching) return;
    const key = `${t.revisions.obstacles}/${t.revisions.calibration}`;
    const moving = t.obstacles.some((o) => o.moving);
    const stale = key !== this.costMapKey || (moving && Date.now() - this.costMapAt > 1000);
    if (!stale) return;
    this.fetching = true;
    try {
      this.store.ui.costMap = await fetchCostMap();
      this.costMapKey = key;
      this.costMapAt = Date.now();
      this.view.invalidate();
    } catch (e) {
      this.notices.error(`Cost map: ${e.message}`);
      this.store.ui.showCostMap = false;
      this.$('show-costmap').checked = false;
    } finally {
      this.fetching = false;
    }
  }

  // ---- the selected waypoint or obstacle ----------------------------------------------------

  editing() {
    return this.$('selection').contains(document.activeElement);
  }

  showSelection() {
    const box = this.$('selection');
    const sel = this.store.ui.selection;
    const t = this.store.telemetry;
    const item = sel && t ? (sel.kind === 'waypoint' ? t.waypoints_um[sel.index] : t.obstacles[sel.index]) : null;
    box.hidden = !item;
    if (!item) return;
    const set = (id, v, show = true) => {
      const input = this.$(id);
      input.closest('.field').hidden = !show;
      if (show) input.value = Number(v).toFixed(1);
    };
    if (sel.kind === 'waypoint') {
      this.$('sel-title').textContent = `Waypoint ${sel.index + 1}`;
      set('sel-x', item[0]);
      set('sel-y', item[1]);
      set('sel-r', 0, false);
      set('sel-b', 0, false);
    } else {
      this.$('sel-title').textContent = `Obstacle O${sel.index}${item.moving ? ' (moving)' : ''}`;
      set('sel-x', item.x_um);
      set('sel-y', item.y_um);
      set('sel-r', item.radius_um);
      set('sel-b', item.boundary_um);
    }
  }

  async applySelection() {
    const sel = this.store.ui.selection;
    const t = this.store.telemetry;
    if (!sel || !t) return;
    const num = (id) => Number(this.$(id).value);
    if (sel.kind === 'waypoint') {
      await this.commands.send('move_waypoint', { index: sel.index, x_um: num('sel-x'), y_um: num('sel-y') });
    } else {
      const o = t.obstacles[sel.index];
      await this.modes.replaceObstacle(sel.index, o, {
        x_um: num('sel-x'),
        y_um: num('sel-y'),
        radius_um: num('sel-r'),
        boundary_um: num('sel-b'),
      });
    }
    document.activeElement?.blur();
    this.showSelection();
  }
}
