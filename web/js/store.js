// What the page knows: the hello message, the newest telemetry (and the last few, to match
// overlays to the frame on screen), the lease, and the page's own UI state. Modules read it
// and subscribe to changes by topic.

import { PixelTransform } from './geometry.js';

const RECENT = 12;

export class Store {
  constructor() {
    this.hello = null;
    this.telemetry = null;
    this.recent = [];
    this.transform = null;
    this.transformKey = '';
    this.lease = null;
    this.connection = 'connecting';
    // The page was opened with an operator token (it may stop the rig even while disconnected).
    this.hasToken = false;
    // UI state owned by the page.
    this.ui = {
      mode: 'look',
      selection: null, // {kind: 'waypoint'|'obstacle', index}
      drag: null, // a drag in progress, drawn as a preview
      showCostMap: false,
      costMap: null,
      showField: false,
      fieldMap: null,
      planPreview: null,
      calibrationClicks: [],
      layers: {}, // overlay layers the operator hid ({name: false}), overlay.js LAYERS
      drawnLayers: [], // what the last draw put on the image
    };
    this.topics = new Map();
  }

  subscribe(topic, fn) {
    if (!this.topics.has(topic)) this.topics.set(topic, []);
    this.topics.get(topic).push(fn);
  }

  publish(topic, value) {
    for (const fn of this.topics.get(topic) || []) fn(value);
  }

  get role() {
    return this.hello?.role ?? 'viewer';
  }

  get session() {
    return this.hello?.session ?? null;
  }

  get isOperator() {
    return this.role === 'operator';
  }

  get connected() {
    return this.connection === 'open';
  }

  /** Why this page may not command now, or null when it may. */
  get commandBlocker() {
    if (!this.connected) return 'Not connected to the server: controls are off until it is back.';
    if (!this.isOperator) {
      return 'View only: this page has no operator token, so it can watch but not change anything. Open the operator link (…/#token=…) to control the rig.';
    }
    const holder = this.lease?.holder;
    if (holder && holder !== this.session) {
      return `${holder} holds the control lease: take it over to control the rig (the emergency stop works regardless).`;
    }
    return null;
  }

  get canCommand() {
    return this.commandBlocker === null;
  }

  setHello(hello) {
    this.hello = hello;
    this.lease = hello.lease;
    this.setTransform(hello.calibration?.transform);
    this.publish('hello', hello);
    this.publish('permissions');
  }

  setTransform(t) {
    if (!t) return;
    const key = JSON.stringify(t);
    if (key === this.transformKey) return;
    this.transformKey = key;
    this.transform = new PixelTransform(t);
    this.publish('transform', this.transform);
  }

  setTelemetry(t) {
    this.telemetry = t;
    this.recent.push(t);
    if (this.recent.length > RECENT) this.recent.shift();
    this.setTransform(t.calibration?.transform);
    this.setLease(t.lease);
    this.publish('telemetry', t);
  }

  setLease(lease) {
    if (!lease) return;
    const changed = lease.holder !== this.lease?.holder;
    this.lease = lease;
    if (changed) this.publish('permissions');
    this.publish('lease', lease);
  }

  setConnection(state) {
    this.connection = state;
    this.publish('permissions');
  }

  /** The telemetry of the frame captured at `capturedMs`, else the newest. */
  telemetryFor(capturedMs) {
    if (capturedMs !== undefined) {
      for (let k = this.recent.length - 1; k >= 0; k--) {
        if (Math.abs(this.recent[k].frame.captured_unix_ms - capturedMs) < 0.5) return this.recent[k];
      }
    }
    return this.telemetry;
  }

  setMode(mode) {
    if (this.ui.mode === mode) return;
    this.ui.mode = mode;
    this.ui.drag = null;
    this.publish('mode', mode);
  }
}
