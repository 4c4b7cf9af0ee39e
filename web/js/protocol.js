// The WebSocket protocol of server/api/ws.rs (version 1): subprotocols, frame messages, and
// the messages the page sends.

export const PROTOCOL = 'microsteer.v1';
export const OPCODE_FRAME = 1;
export const CHANNEL_CAMERA = 1;
const HEADER_BYTES = 13;

/** Subprotocols to offer: `bearer.<token>` makes the session an operator. */
export function subprotocols(token) {
  return token ? [PROTOCOL, `bearer.${token}`] : [PROTOCOL];
}

/**
 * Decode a binary message `[u8 opcode][u32 LE channel][u64 LE timestamp_ns][payload]`.
 * Returns {opcode, channel, timestampMs, payload} or null when it is too short.
 */
export function decodeBinary(buffer) {
  if (buffer.byteLength < HEADER_BYTES) return null;
  const view = new DataView(buffer);
  return {
    opcode: view.getUint8(0),
    channel: view.getUint32(1, true),
    // Wall-clock Unix time of capture; ms as a double keeps sub-microsecond precision.
    timestampMs: Number(view.getBigUint64(5, true)) / 1e6,
    payload: new Uint8Array(buffer, HEADER_BYTES),
  };
}

/** A heartbeat with this page's clock: the server answers with a `clock` message. */
export function heartbeat(clientTimeMs = Date.now()) {
  return JSON.stringify({ type: 'heartbeat', client_time_ms: clientTimeMs });
}

/** Ask for frames: `{max_fps, scale, quality}`, any of them (0 fps: none). */
/** Ask for `frames` (`{max_fps, scale, quality}`, null: as now) and telemetry with only what changed. */
export function subscribe(frames) {
  const msg = { type: 'subscribe', telemetry: { changes_only: true } };
  if (frames) msg.frames = frames;
  return JSON.stringify(msg);
}

/**
 * The whole telemetry from `msg` and the last whole one: a message with `unchanged` left
 * those keys out (their revisions did not move), so they are taken from `last`.
 */
export function completeTelemetry(msg, last) {
  if (!msg.unchanged) return msg;
  if (!last) return null;
  const whole = { ...msg };
  for (const k of msg.unchanged) whole[k] = last[k];
  delete whole.unchanged;
  return whole;
}

export function command(id, action, body) {
  const msg = { type: 'command', id, action };
  if (body !== undefined) msg.body = body;
  return JSON.stringify(msg);
}

/**
 * The operator token from the page address (`#token=...`), or null. Once read it is taken out
 * of the address (so it is not in the history, a shared screen or a copied link) and kept in
 * this tab's sessionStorage, so a reload of the tab stays an operator page.
 */
export function tokenFromLocation(loc = window.location, storage = globalThis.sessionStorage, history = globalThis.history) {
  const hash = new URLSearchParams(loc.hash.replace(/^#/, ''));
  const token = hash.get('token');
  if (token && token.length > 0) {
    hash.delete('token');
    const rest = hash.toString();
    try {
      storage?.setItem('microsteer.token', token);
    } catch {
      // No storage: the page still works, a reload is a viewer page.
    }
    history?.replaceState(history.state, '', `${loc.pathname}${loc.search}${rest ? `#${rest}` : ''}`);
    return token;
  }
  try {
    return storage?.getItem('microsteer.token') || null;
  } catch {
    return null;
  }
}
