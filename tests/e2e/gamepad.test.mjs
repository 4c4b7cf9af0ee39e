// A gamepad on the page (issue 29 item 4), scripted: the page's navigator.getGamepads is
// replaced by one that returns a pad the test moves. Without the dead-man (LB) the stick does
// nothing; with it the bead moves the way the stick points on the screen, in mode jog, within
// the jog limit; letting go of the dead-man zeroes the coils at once; B is the emergency stop;
// a page that stops sending (frozen) leaves the bead still once the demand expires.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, estimateOf, screenshot, nextPaint } from './harness.mjs';

const zero = (s) => s.currents_a.every((i) => i === 0);

/** Replace the browser's gamepads with one scripted pad (standard mapping), at rest. */
async function plugPad(page) {
  await page.evaluate(() => {
    const button = () => ({ pressed: false, touched: false, value: 0 });
    window.scriptedPad = {
      id: 'Scripted pad (STANDARD GAMEPAD)',
      index: 0,
      connected: true,
      mapping: 'standard',
      timestamp: 0,
      axes: [0, 0, 0, 0],
      buttons: Array.from({ length: 17 }, button),
    };
    Object.defineProperty(navigator, 'getGamepads', {
      configurable: true,
      value: () => [window.scriptedPad, null, null, null],
    });
    window.dispatchEvent(new Event('gamepadconnected'));
  });
}

/** Move the scripted pad: left stick (x right, y down, -1..1), LB (dead-man), B (e-stop). */
async function setPad(page, { x = 0, y = 0, deadman = false, estop = false } = {}) {
  await page.evaluate(([x, y, deadman, estop]) => {
    const p = window.scriptedPad;
    p.axes = [x, y, 0, 0];
    p.buttons[4] = { pressed: deadman, touched: deadman, value: deadman ? 1 : 0 };
    p.buttons[1] = { pressed: estop, touched: estop, value: estop ? 1 : 0 };
    p.timestamp += 1;
  }, [x, y, deadman, estop]);
}

test('a scripted gamepad jogs the bead with the dead-man held, stops on release and e-stops', async (t) => {
  await withDashboard(t, 'gamepad', {}, async ({ page, server }) => {
    await plugPad(page);
    const card = page.locator('#gamepad');
    await card.getByText(/Scripted pad .*hold LB/).waitFor();

    // The stick alone does nothing.
    await setPad(page, { x: 0.8 });
    await nextPaint(page);
    await nextPaint(page);
    assert.equal((await page.evaluate(() => window.microsteer.gamepad.stats)).sent, 0, 'nothing sent without the dead-man');
    assert.equal((await server.status()).mode, 'idle');

    // Dead-man held, stick right: mode jog, the bead moves right (+x: the view is not rotated).
    const start = estimateOf(await server.status());
    await setPad(page, { x: 0.8, deadman: true });
    await card.locator('#pad-deadman', { hasText: 'dead-man held' }).waitFor();
    let s = await waitFor(async () => {
      const st = await server.status();
      return st.mode === 'jog' && st.jog.velocity_um_s && st.estimate.x_um > start[0] + 40 && st;
    }, { what: 'the bead to move right in mode jog' });
    const [vx, vy] = s.jog.velocity_um_s;
    assert.ok(vx > 0 && Math.abs(vy) < 0.05 * vx, `a demand along +x: ${vx}, ${vy}`);
    assert.ok(Math.hypot(vx, vy) <= s.jog.max_speed_um_s, 'within loop.jog_max_speed_um_s');
    await card.getByText(/jog \d+ um\/s/).waitFor();
    await card.scrollIntoViewIfNeeded();
    await screenshot(page, 'gamepad-jogging');

    // Dead-man let go: a zero at once, the coils off, the mode stays jog.
    await setPad(page, { x: 0.8, deadman: false });
    s = await waitFor(async () => {
      const st = await server.status();
      return zero(st) && st.jog.velocity_um_s?.every((v) => v === 0) && st;
    }, { what: 'zero currents after the dead-man is let go' });
    assert.equal(s.mode, 'jog');
    assert.equal((await page.evaluate(() => window.microsteer.gamepad.stats)).released, 'the dead-man button was let go');

    // Stick up on the screen moves the bead up (+y).
    const before = estimateOf(await server.status());
    await setPad(page, { y: -0.9, deadman: true });
    await waitFor(async () => (await server.status()).estimate.y_um > before[1] + 40, { what: 'the bead to move up' });

    // B: the emergency stop, dead-man or not.
    await setPad(page, { y: -0.9, deadman: true, estop: true });
    s = await waitFor(async () => {
      const st = await server.status();
      return zero(st) && st.faults.length > 0 && st;
    }, { what: 'the gamepad e-stop' });
    assert.equal(s.faults[0].kind, 'emergency_stop');
    assert.match(s.faults[0].message, /gamepad/);
    assert.equal(s.mode, 'idle');
    await card.locator('#pad-estop', { hasText: 'E-STOP pressed' }).waitFor();
    await setPad(page, {});
    await page.getByRole('button', { name: 'Reset' }).click();
    await waitFor(async () => (await server.status()).faults.length === 0, { what: 'faults cleared' });

    // A frozen page (it stops reading the pad and sending, without a release): the demand
    // expires on the server by itself and the coils go to zero.
    await setPad(page, { x: -0.9, deadman: true });
    await waitFor(async () => {
      const st = await server.status();
      return st.mode === 'jog' && !zero(st);
    }, { what: 'jogging left' });
    await page.evaluate(() => {
      window.microsteer.gamepad.poll = () => {};
    });
    s = await waitFor(async () => {
      const st = await server.status();
      return zero(st) && st.jog.velocity_um_s?.every((v) => v === 0) && st;
    }, { what: 'the demand to expire with the page silent' });
    assert.equal(s.mode, 'jog');
    assert.equal(s.faults.length, 0);
  });
});
