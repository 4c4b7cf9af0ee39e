// The one WebSocket to the server: connects, says heartbeat every second, reconnects by
// itself with a growing delay, and turns commands into promises answered by their replies.
// It estimates the offset between the server's clock and this page's (from the heartbeats'
// round trips), and calls a link lost when nothing has come from the server for
// SILENCE_MS (the server sends a heartbeat every second): a half-open link, where the socket
// stays "open" but no data flows, is shown as lost instead of as a frozen, "connected" page.
//
// Listeners: on('state', {state, attempt, retryInMs, reason}), on('hello', msg),
// on('telemetry', msg), on('event', msg), on('heartbeat', msg), on('frame', decoded),
// on('subscribed', msg). Telemetry comes with only what changed (by revision): the parts
// left out are filled in from the last whole message, so listeners always get it whole.

import {
  subprotocols, decodeBinary, heartbeat, subscribe, completeTelemetry, command, OPCODE_FRAME, CHANNEL_CAMERA,
} from './protocol.js';

const HEARTBEAT_MS = 1000;
/** Nothing from the server for this long: the link is down [ms] (three missed heartbeats). */
export const SILENCE_MS = 3500;
/** Clock samples kept; the one with the shortest round trip gives the offset. */
const CLOCK_SAMPLES = 16;
const COMMAND_TIMEOUT_MS = 10000;
const RETRY_MIN_MS = 500;
const RETRY_MAX_MS = 5000;

/** A refused or failed command: `code` is the server's machine-readable error. */
export class CommandError extends Error {
  constructor(action, error) {
    super(error?.message || String(error));
    this.name = 'CommandError';
    this.action = action;
    this.code = error?.error || 'failed';
    this.field = error?.field;
    // With `busy`: when to ask again [s].
    this.retryAfterS = error?.retry_after_s;
  }
}

export class Connection {
  constructor({ url, token }) {
    this.url = url;
    this.token = token;
    this.ws = null;
    this.state = 'connecting';
    this.attempt = 0;
    this.nextId = 1;
    this.pending = new Map();
    this.listeners = new Map();
    this.heartbeatTimer = null;
    this.retryTimer = null;
    this.stats = { framesReceived: 0, telemetryReceived: 0, telemetryShort: 0, telemetryChars: 0, connects: 0, silentDrops: 0 };
    this.lastReceivedAt = 0;
    this.clockSamples = [];
    // Server clock minus this page's clock [ms]; null until the first sample.
    this.clockOffsetMs = null;
    this.clockRttMs = null;
    // The frames this page asks for (sent again after each reconnect); null: the server's default.
    this.frameRequest = null;
    // The last whole telemetry (of this socket): what a message's `unchanged` parts were.
    this.lastTelemetry = null;
  }

  /** A server wall-clock time [Unix ms] on this page's clock. */
  toLocalMs(serverMs) {
    return serverMs - (this.clockOffsetMs ?? 0);
  }

  /** Ask for frames `{max_fps, scale, quality}` now and after every reconnect. */
  requestFrames(frames) {
    this.frameRequest = { ...(this.frameRequest || {}), ...frames };
    this.sendRaw(subscribe(this.frameRequest));
  }

  noteClock(msg, receivedMs) {
    const rtt = receivedMs - msg.client_time_ms;
    if (!(rtt >= 0)) return;
    this.clockSamples.push({ rtt, offset: msg.server_time_ms - (msg.client_time_ms + receivedMs) / 2 });
    if (this.clockSamples.length > CLOCK_SAMPLES) this.clockSamples.shift();
    const best = this.clockSamples.reduce((a, b) => (b.rtt < a.rtt ? b : a));
    this.clockOffsetMs = best.offset;
    this.clockRttMs = best.rtt;
  }

  /** Give up on the present socket (it may never say "closed" on a half-open link). */
  drop(reason) {
    const ws = this.ws;
    if (!ws) return;
    this.ws = null;
    clearInterval(this.heartbeatTimer);
    try {
      ws.close(4000, 'no data from the server');
    } catch {
      // closing a dead socket may throw; it is gone either way
    }
    this.failPending('the connection was lost');
    this.scheduleRetry(reason);
  }

  on(kind, fn) {
    if (!this.listeners.has(kind)) this.listeners.set(kind, []);
    this.listeners.get(kind).push(fn);
  }

  emit(kind, value) {
    for (const fn of this.listeners.get(kind) || []) fn(value);
  }

  setState(state, extra = {}) {
    this.state = state;
    this.emit('state', { state, attempt: this.attempt, ...extra });
  }

  get open() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  connect() {
    clearTimeout(this.retryTimer);
    this.attempt += 1;
    this.setState(this.stats.connects > 0 ? 'reconnecting' : 'connecting');
    let ws;
    try {
      ws = new WebSocket(this.url, subprotocols(this.token));
    } catch (e) {
      this.scheduleRetry(String(e));
      return;
    }
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    ws.onopen = () => {
      this.stats.connects += 1;
      this.attempt = 0;
      this.lastReceivedAt = Date.now();
      this.setState('open');
      this.lastTelemetry = null;
      this.sendRaw(subscribe(this.frameRequest));
      this.sendRaw(heartbeat());
      this.heartbeatTimer = setInterval(() => {
        if (Date.now() - this.lastReceivedAt > SILENCE_MS) {
          this.stats.silentDrops += 1;
          this.drop(`nothing from the server for ${SILENCE_MS / 1000} s (the link is down)`);
          return;
        }
        this.sendRaw(heartbeat());
      }, HEARTBEAT_MS);
    };
    ws.onmessage = (e) => {
      if (this.ws !== ws) return;
      this.lastReceivedAt = Date.now();
      this.receive(e.data);
    };
    ws.onclose = (e) => {
      if (this.ws !== ws) return;
      clearInterval(this.heartbeatTimer);
      this.ws = null;
      this.failPending('the connection closed');
      this.scheduleRetry(e.reason || (e.code === 1006 ? 'connection lost' : `closed (${e.code})`));
    };
    // An error is always followed by close, which does the work.
    ws.onerror = () => {};
  }

  scheduleRetry(reason) {
    const delay = Math.min(RETRY_MAX_MS, RETRY_MIN_MS * 2 ** Math.min(this.attempt, 4));
    this.setState('closed', { retryInMs: delay, reason });
    this.retryTimer = setTimeout(() => this.connect(), delay);
  }

  /** Try again now (the status bar's "reconnect now"). */
  retryNow() {
    if (this.state === 'closed') this.connect();
  }

  receive(data) {
    if (typeof data !== 'string') {
      const decoded = decodeBinary(data);
      if (decoded && decoded.opcode === OPCODE_FRAME && decoded.channel === CHANNEL_CAMERA) {
        this.stats.framesReceived += 1;
        this.emit('frame', decoded);
      }
      return;
    }
    let msg;
    try {
      msg = JSON.parse(data);
    } catch {
      return;
    }
    switch (msg.type) {
      case 'reply': {
        const p = this.pending.get(msg.id);
        if (!p) return;
        this.pending.delete(msg.id);
        clearTimeout(p.timer);
        if (msg.ok) p.resolve(msg.result ?? {});
        else p.reject(new CommandError(p.action, msg.error));
        break;
      }
      case 'telemetry': {
        this.stats.telemetryReceived += 1;
        this.stats.telemetryChars += data.length;
        if (msg.unchanged) this.stats.telemetryShort += 1;
        const whole = completeTelemetry(msg, this.lastTelemetry);
        if (!whole) break; // cannot happen: a session's first telemetry is whole
        this.lastTelemetry = whole;
        this.emit('telemetry', whole);
        break;
      }
      case 'clock':
        this.noteClock(msg, Date.now());
        break;
      default:
        this.emit(msg.type, msg);
    }
  }

  sendRaw(text) {
    if (!this.open) return false;
    this.ws.send(text);
    return true;
  }

  /** Send a command; resolves with its result, rejects with a CommandError (also when no reply
   *  comes within timeoutMs). */
  command(action, body, { timeoutMs = COMMAND_TIMEOUT_MS } = {}) {
    return new Promise((resolve, reject) => {
      if (!this.open) {
        reject(new CommandError(action, { error: 'disconnected', message: 'not connected to the server' }));
        return;
      }
      const id = this.nextId++;
      const timer = setTimeout(() => {
        this.pending.delete(id);
        reject(new CommandError(action, { error: 'timeout', message: `no reply to ${action} within ${timeoutMs / 1000} s` }));
      }, timeoutMs);
      this.pending.set(id, { resolve, reject, timer, action });
      this.ws.send(command(id, action, body));
    });
  }

  failPending(message) {
    for (const [id, p] of this.pending) {
      clearTimeout(p.timer);
      p.reject(new CommandError(p.action, { error: 'disconnected', message }));
      this.pending.delete(id);
    }
  }
}
