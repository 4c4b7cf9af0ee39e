// Foxglove live (issue 29 item 3) read by Foxglove's own protocol client, the npm package
// @foxglove/ws-protocol (FoxgloveClient, the library the Foxglove app's connection is built on),
// against the real server started with --foxglove-bind: it accepts the server's subprotocol,
// serverInfo and channels, subscribes, and gets camera frames (foxglove.CompressedImage, a JPEG
// at the viewers' size) and ticks. An implementation independent of the Rust test client in
// tests/foxglove.rs. Needs Node's WebSocket (`node --experimental-websocket` on Node 20, as
// `make e2e` runs it).

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import { startServer, freePort, waitFor } from './harness.mjs';

const require = createRequire(import.meta.url);
const { FoxgloveClient } = require('../../web/node_modules/@foxglove/ws-protocol');

/** Width and height from a JPEG's start-of-frame marker. */
function jpegSize(bytes) {
  assert.deepEqual([bytes[0], bytes[1]], [0xff, 0xd8], 'a JPEG');
  let k = 2;
  while (k + 9 < bytes.length) {
    assert.equal(bytes[k], 0xff, `a JPEG marker at ${k}`);
    const marker = bytes[k + 1];
    const length = (bytes[k + 2] << 8) | bytes[k + 3];
    if (marker >= 0xc0 && marker <= 0xc3) {
      return [(bytes[k + 7] << 8) | bytes[k + 8], (bytes[k + 5] << 8) | bytes[k + 6]];
    }
    k += 2 + length;
  }
  throw new Error('no start-of-frame marker');
}

test("Foxglove's own client subscribes to Foxglove live and reads frames and ticks", async () => {
  assert.equal(typeof WebSocket, 'function', 'run with node --experimental-websocket (make e2e does)');
  const port = await freePort();
  const server = await startServer({ args: ['--foxglove-bind', `127.0.0.1:${port}`] });
  const client = new FoxgloveClient({ ws: new WebSocket(`ws://127.0.0.1:${port}/`, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]) });
  try {
    const seen = { info: null, channels: [], frames: [], ticks: [], errors: [] };
    const decoder = new TextDecoder();
    const topicOf = new Map();
    client.on('error', (e) => seen.errors.push(String(e?.message ?? e)));
    client.on('serverInfo', (info) => {
      seen.info = info;
    });
    client.on('advertise', (channels) => {
      seen.channels.push(...channels);
      for (const c of channels) {
        if (c.topic === '/camera' || c.topic === '/tick') topicOf.set(client.subscribe(c.id), c.topic);
      }
    });
    client.on('message', ({ subscriptionId, timestamp, data }) => {
      const topic = topicOf.get(subscriptionId);
      const json = JSON.parse(decoder.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength)));
      if (topic === '/camera' && seen.frames.length < 3) seen.frames.push({ timestamp, json });
      if (topic === '/tick' && seen.ticks.length < 5) seen.ticks.push(json);
    });
    await waitFor(() => seen.frames.length >= 3 && seen.ticks.length >= 5, {
      what: `frames and ticks (seen ${JSON.stringify({ frames: seen.frames.length, ticks: seen.ticks.length, errors: seen.errors })})`,
    });
    assert.deepEqual(seen.errors, []);
    assert.match(seen.info.name, /^microsteer/);
    assert.deepEqual(seen.info.capabilities, []);
    const byTopic = Object.fromEntries(seen.channels.map((c) => [c.topic, c]));
    assert.deepEqual(Object.keys(byTopic).sort(), ['/camera', '/events', '/scene', '/tick']);
    assert.equal(byTopic['/camera'].schemaName, 'foxglove.CompressedImage');
    assert.equal(byTopic['/tick'].schemaName, 'microsteer.Tick');
    for (const c of seen.channels) {
      assert.equal(c.encoding, 'json');
      assert.equal(c.schemaEncoding, 'jsonschema');
      assert.equal(JSON.parse(c.schema).title, c.schemaName);
    }
    for (const { timestamp, json } of seen.frames) {
      assert.equal(json.format, 'jpeg');
      assert.equal(BigInt(json.timestamp.sec) * 1_000_000_000n + BigInt(json.timestamp.nsec), timestamp);
      // The viewers' size: server.viewer_frame_scale 0.5 of the twin's 1024 x 768.
      assert.deepEqual(jpegSize(Buffer.from(json.data, 'base64')), [512, 384]);
    }
    // Ticks in order, with the recording's fields.
    const numbers = seen.ticks.map((t) => t.tick);
    assert.deepEqual([...numbers].sort((a, b) => a - b), numbers);
    for (const key of ['time_s', 'mode', 'tracking', 'estimate_x_um', 'current_px_a']) {
      assert.ok(key in seen.ticks[0], `tick has ${key}`);
    }
  } finally {
    client.close();
    await server.stop();
    fs.rmSync(server.dir, { recursive: true, force: true });
  }
});
