// The dashboard's entry point: builds the store, the connection and every part of the page,
// and wires them together. `window.microsteer` exposes the parts for the browser tests and for
// a look from the developer console.

import { Store } from './store.js';
import { Connection } from './connection.js';
import { tokenFromLocation } from './protocol.js';
import { CameraView } from './camera_view.js';
import { loadColours, noteTelemetry, trailLength } from './overlay.js';
import { Notices } from './notices.js';
import { Commands } from './commands.js';
import { Modes } from './modes.js';
import { Controls } from './controls.js';
import { LayerToggles } from './layers.js';
import { GainsForm } from './gains.js';
import { CalibrationWizard } from './calibration_wizard.js';
import { Plots } from './plots.js';
import { StatusBar } from './status_bar.js';
import { installShortcuts } from './shortcuts.js';
import { StreamSettings } from './stream_settings.js';
import { EventLog } from './event_log.js';
import { RecordingCard } from './recording.js';
import { FieldOverlay } from './fieldmap.js';
import { AuthorityOverlay } from './authority_overlay.js';
import { installZoomPan } from './zoom_pan.js';
import { GamepadDrive } from './gamepad.js';

const $ = (id) => document.getElementById(id);

const token = tokenFromLocation();
const store = new Store();
store.hasToken = token !== null;
const notices = new Notices($('notices'));
const wsUrl = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/api/v1/ws`;
const connection = new Connection({ url: wsUrl, token });
const commands = new Commands({ connection, store, notices, token });
const eventLog = new EventLog({ root: $('event-log'), connection, notices, token });
const canvas = $('camera');
const view = new CameraView(canvas, store, {
  staleMark: $('stale'),
  toLocalMs: (ms) => connection.toLocalMs(ms),
});
const streamSettings = new StreamSettings({ connection, scale: $('frame-scale'), fps: $('frame-fps') });

const modes = new Modes({
  canvas,
  view,
  store,
  commands,
  notices,
  indicator: $('mode-indicator'),
  buttons: {
    look: $('mode-look'),
    target: $('mode-target'),
    waypoints: $('mode-waypoints'),
    obstacles: $('mode-obstacles'),
    select: $('mode-select'),
  },
  boundaryInput: $('obstacle-boundary'),
});
const zoom = installZoomPan({
  canvas,
  view,
  store,
  buttons: { zoomIn: $('zoom-in'), zoomOut: $('zoom-out'), fit: $('zoom-fit') },
});
const controls = new Controls({ store, commands, notices, view, modes });
new GainsForm({ root: $('controller'), store, commands, notices });
const wizard = new CalibrationWizard({ root: $('calibration'), store, commands, notices, modes, view });
const plots = new Plots($('plots'), store);
const statusBar = new StatusBar({ root: $('statusbar'), store, connection, view, commands, notices });
const fieldOverlay = new FieldOverlay({ box: $('show-field'), legend: $('field-legend'), store, view, notices });
const authorityOverlay = new AuthorityOverlay({
  box: $('show-authority'),
  viewSelect: $('authority-view'),
  legend: $('authority-legend'),
  store,
  view,
  notices,
});
const recording = new RecordingCard({ root: $('recording'), commands, connection, notices });
const layers = new LayerToggles({ root: $('layers'), store, view });
const gamepad = new GamepadDrive({ root: $('gamepad'), store, connection, commands, notices });
$('readonly-take').addEventListener('click', () => statusBar.take());

installShortcuts({
  help: $('help'),
  actions: {
    estop: () => commands.estop('Shift+Space'),
    escape: () => {
      if (!wizard.escape()) modes.cancel();
    },
    mode: (m) => modes.set(m),
    deleteSelection: () => modes.deleteSelection(),
    go: () => controls.go(),
    hold: () => controls.hold(),
    stop: () => controls.stop(),
    plan: (p) => controls.plan(p),
    zoomIn: zoom.zoomIn,
    zoomOut: zoom.zoomOut,
    fit: zoom.fit,
    toggleCostMap: () => {
      const box = $('show-costmap');
      box.checked = !box.checked;
      controls.setCostMap(box.checked);
    },
  },
});

// ---- the connection feeds the store ----------------------------------------------------------

let everOpen = false;
connection.on('state', ({ state }) => {
  store.setConnection(state);
  if (state === 'open' && everOpen) notices.info('Reconnected to the server.');
  if (state === 'open') everOpen = true;
  if (state === 'closed' && everOpen && !store.wasClosed) notices.error('Connection to the server lost: reconnecting…');
  store.wasClosed = state === 'closed';
});
connection.on('hello', (hello) => {
  store.setHello(hello);
  streamSettings.show(hello.frames);
  const cam = hello.rig?.camera;
  if (cam) view.setImageSize(cam.width_px, cam.height_px);
  // An operator page starts in target mode, a viewer page only looks.
  if (store.ui.mode === 'look' && store.canCommand && !store.startedMode) {
    store.startedMode = true;
    modes.set('target');
  }
});
const driveMode = $('drive-mode');
connection.on('telemetry', (t) => {
  store.setTelemetry(t);
  if (driveMode.dataset.mode !== t.mode) {
    driveMode.dataset.mode = t.mode;
    driveMode.textContent = t.mode.toUpperCase();
  }
  noteTelemetry(t);
  view.invalidate();
});
connection.on('heartbeat', (h) => store.setLease(h.lease));
connection.on('event', (e) => {
  if (e.event === 'fault') notices.error(`Fault: ${e.fault.kind.replace(/_/g, ' ')}: ${e.fault.message}`);
  // A bead lost for a frame or two is common while it moves fast; say so at most every 5 s.
  if (e.event === 'track_lost' && Date.now() - (store.lostNoticeAt || 0) > 5000) {
    store.lostNoticeAt = Date.now();
    notices.error(`Bead lost: ${e.message}`);
  }
  if (e.event === 'faults_cleared') notices.info('Faults cleared; the rig is idle.');
  if (e.event === 'model_mismatch') {
    const nominal = store.telemetry?.calibration_status?.uncalibrated ?? [];
    const calibrate = nominal.length ? ` Calibrate: ${nominal.join(', ')}.` : '';
    notices.error(`Model mismatch: the bead does not move as the model predicts (mean NIS ${e.mean_nis.toFixed(1)}, band ${e.band[0].toFixed(1)}–${e.band[1].toFixed(1)}).${calibrate}`);
  }
  if (e.event === 'model_matched') notices.info('The model fits the bead again.');
  if (e.event === 'timing_identified') {
    const exposure = e.exposure_identified ? `, exposure ${(e.exposure_s * 1e3).toFixed(1)} ms` : ' (exposure as configured: the response cannot tell it)';
    notices.info(`Timing identified: delay ${(e.delay_s * 1e3).toFixed(1)} ms${exposure}; the loop uses it now; the server saves it beside the calibration.`);
  }
  if (e.event === 'timing_failed') notices.error(`Timing identification failed: ${e.message}`);
});
connection.on('frame', (f) => view.pushFrame(f));

/** Save `blob` as `microsteer-<what>-<time>.<ext>`. */
function download(blob, what, ext) {
  if (!blob) return;
  const a = document.createElement('a');
  a.href = URL.createObjectURL(blob);
  a.download = `microsteer-${what}-${new Date().toISOString().replace(/[:.]/g, '-')}.${ext}`;
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}

// A snapshot: the canvas as drawn (image and overlays) as a PNG download.
$('snapshot').addEventListener('click', () => canvas.toBlob((blob) => download(blob, 'snapshot', 'png'), 'image/png'));

// The plots: pause (and zoom while paused), the shown window as CSV or PNG.
$('plots-pause').addEventListener('click', (e) => {
  const paused = e.currentTarget.getAttribute('aria-pressed') !== 'true';
  e.currentTarget.setAttribute('aria-pressed', String(paused));
  e.currentTarget.textContent = paused ? 'Resume plots' : 'Pause plots';
  $('plots-state').textContent = paused ? 'paused: drag across a plot to zoom, double-click to zoom out' : '';
  plots.setPaused(paused);
});
$('plots-csv').addEventListener('click', () => download(new Blob([plots.csv()], { type: 'text/csv' }), 'plots', 'csv'));
$('plots-png').addEventListener('click', async () => download(await plots.png(), 'plots', 'png'));

// Light and dark follow the system.
window.matchMedia('(prefers-color-scheme: dark)').addEventListener('change', () => {
  loadColours();
  view.invalidate();
});

connection.connect();

window.microsteer = {
  store,
  connection,
  commands,
  view,
  plots,
  notices,
  eventLog,
  recording,
  fieldOverlay,
  authorityOverlay,
  layers,
  gamepad,
  stats: () => ({
    connection: connection.state,
    role: store.role,
    session: store.session,
    ...view.stats(),
    plots: plots.stats(),
    framesReceived: connection.stats.framesReceived,
    telemetryReceived: connection.stats.telemetryReceived,
    telemetryShort: connection.stats.telemetryShort,
    telemetryChars: connection.stats.telemetryChars,
    connects: connection.stats.connects,
    silentDrops: connection.stats.silentDrops,
    clockOffsetMs: connection.clockOffsetMs,
    frames: streamSettings.current,
    trail: trailLength(),
  }),
  /** Client coordinates of a camera pixel, for tests that click on the image. */
  imageToClient: (u, v) => view.toClient(u, v),
  /** The camera pixel under client point (x, y). */
  clientToImage: (x, y) => view.toImage({ clientX: x, clientY: y }),
};
