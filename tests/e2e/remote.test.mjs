// Remote viewing on thin and broken links (issue 16): the e-stop works with the socket down
// (button and Shift+Space, over REST); a viewer gets half-size frames and may ask for full
// size; a hidden tab gets no frames; on a half-open link (the server frozen with SIGSTOP: its
// sockets stay open, nothing comes) the image is marked stale, the heartbeat timeout shows the
// connection lost, and the page reconnects once the server answers again.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, clickRig, estimateOf, screenshot, stats, pageSees } from './harness.mjs';

const zero = (s) => s.currents_a.every((i) => i === 0);
const WS = /\/api\/v1\/ws$/;

async function drive(page, server) {
  const [x, y] = estimateOf(await server.status());
  await clickRig(page, server, x + 450, y + 250);
  await waitFor(async () => (await server.status()).target_um, { what: 'a target' });
  await page.getByRole('button', { name: 'Go', exact: true }).click();
  await waitFor(async () => !zero(await server.status()), { what: 'currents on' });
}

test('the emergency stop works with the socket down, by key and by button', async (t) => {
  await withDashboard(t, 'estop-socket-down', {}, async ({ page, server, setTolerate }) => {
    // The browser may log the refused reconnects; nothing else is excused.
    setTolerate((text) => /WebSocket/.test(text));
    await drive(page, server);
    // From now on the socket cannot connect: every attempt is closed at once.
    await page.routeWebSocket(WS, (ws) => ws.close({ code: 1011, reason: 'test: the socket is down' }));
    await page.evaluate(() => window.microsteer.connection.ws.close());
    await page.locator('#st-conn[data-state="closed"]').waitFor();
    const button = page.getByRole('button', { name: /EMERGENCY STOP/ });
    assert.ok(await button.isEnabled(), 'the e-stop button is enabled with the socket down');

    await page.keyboard.press('Shift+Space');
    const s = await waitFor(async () => {
      const st = await server.status();
      return zero(st) && st.faults.some((f) => f.kind === 'emergency_stop' && /Shift\+Space/.test(f.message)) && st;
    }, { what: 'zero currents and the e-stop latched after Shift+Space, over REST' });
    assert.equal(s.mode, 'idle');
    const confirmed = () => page.evaluate(() => window.microsteer.notices.log.filter((n) => /confirmed over REST/.test(n.text)).length);
    await waitFor(async () => (await confirmed()) === 1, { what: 'the page confirming the stop over REST' });

    await button.click();
    await waitFor(async () => (await confirmed()) === 2, { what: 'the button\'s stop confirmed over REST too' });
    assert.ok(zero(await server.status()));
    await screenshot(page, 'estop-socket-down');
  });
});

test('a viewer gets half-size frames, may ask for full size, and none while hidden', async (t) => {
  await withDashboard(t, 'viewer-stream', { viewer: true }, async ({ page }) => {
    const hello = await page.evaluate(() => window.microsteer.store.hello);
    const cam = hello.rig.camera;
    await page.waitForFunction((w) => window.microsteer.stats().frameWidth === w, cam.width_px / 2);
    assert.equal(await page.locator('#frame-scale').inputValue(), '0.5');
    assert.equal(await page.locator('#frame-fps').inputValue(), '10');

    await page.locator('#frame-scale').selectOption('1');
    await page.waitForFunction((w) => window.microsteer.stats().frameWidth === w, cam.width_px);
    await screenshot(page, 'viewer-stream-full');

    // Hidden: the page asks for no frames; after the server's answer, none arrive while
    // telemetry goes on.
    const acked = page.evaluate(() => new Promise((resolve) => {
      window.microsteer.connection.on('subscribed', (m) => {
        if (m.frames.max_fps === 0) resolve();
      });
    }));
    await page.evaluate(() => {
      Object.defineProperty(document, 'hidden', { value: true, configurable: true });
      document.dispatchEvent(new Event('visibilitychange'));
    });
    await acked;
    const hidden = await stats(page);
    await page.waitForFunction((n) => window.microsteer.stats().telemetryReceived > n + 30, hidden.telemetryReceived);
    assert.equal((await stats(page)).framesReceived, hidden.framesReceived, 'no frames while hidden');

    await page.evaluate(() => {
      Object.defineProperty(document, 'hidden', { value: false, configurable: true });
      document.dispatchEvent(new Event('visibilitychange'));
    });
    await page.waitForFunction((n) => window.microsteer.stats().framesReceived > n + 2, hidden.framesReceived);
  });
});

/** A REST answer that is a success. */
async function accepted(answer) {
  const a = await answer;
  assert.ok(a.status >= 200 && a.status < 300, `${a.status}: ${JSON.stringify(a.body)}`);
  return a;
}

test('telemetry carries only what changed, and the page still shows every change', async (t) => {
  await withDashboard(t, 'telemetry-changes', { viewer: true }, async ({ page, server }) => {
    // After the first whole message the page gets short ones, and its telemetry is whole.
    await page.waitForFunction(() => window.microsteer.stats().telemetryShort > 10);
    const whole = await page.evaluate(() => window.microsteer.store.telemetry);
    for (const k of ['waypoints_um', 'obstacles', 'control', 'calibration']) assert.ok(k in whole, `${k} kept`);
    assert.equal(whole.unchanged, undefined);

    // Changes made elsewhere (REST, another client) reach the page through the short stream.
    const { lease_id: lease } = (await accepted(server.rest('POST', '/lease', {}, { operator: true }))).body;
    await accepted(server.rest('POST', '/waypoints/preset', { name: 'square', size_um: 300 }, { operator: true, lease }));
    await pageSees(page, { waypoints: 4 });
    await accepted(server.rest('POST', '/obstacles', { x_um: 250, y_um: 250, radius_um: 60, boundary_um: 40 }, { operator: true, lease }));
    await pageSees(page, { waypoints: 4, obstacles: 1 });
    await accepted(server.rest('DELETE', '/waypoints', undefined, { operator: true, lease }));
    await pageSees(page, { waypoints: 0, obstacles: 1 });
    const after = await stats(page);
    await page.waitForFunction((n) => window.microsteer.stats().telemetryShort > n + 10, after.telemetryShort);
    const t2 = await page.evaluate(() => window.microsteer.store.telemetry);
    assert.equal(t2.waypoints_um.length, 0);
    assert.equal(t2.obstacles.length, 1);
  });
});

test('a half-open link: the image is marked stale, the connection shown lost, then it recovers', async (t) => {
  await withDashboard(t, 'half-open', { viewer: true }, async ({ page, server, setTolerate }) => {
    setTolerate((text) => /WebSocket/.test(text));
    assert.equal(await page.locator('#stale').isHidden(), true);
    const before = await stats(page);
    // Frozen, not closed: the browser's socket stays open and simply hears nothing.
    process.kill(server.child.pid, 'SIGSTOP');
    try {
      await page.locator('#stale').waitFor({ state: 'visible' });
      await page.waitForFunction((drops) => window.microsteer.stats().silentDrops > drops, before.silentDrops);
      assert.notEqual((await stats(page)).connection, 'open', 'not shown as connected');
      await screenshot(page, 'half-open-lost');
    } finally {
      process.kill(server.child.pid, 'SIGCONT');
    }
    await page.waitForFunction((connects) => {
      const s = window.microsteer.stats();
      return s.connection === 'open' && s.connects > connects;
    }, before.connects);
    await page.locator('#stale').waitFor({ state: 'hidden' });
  });
});
