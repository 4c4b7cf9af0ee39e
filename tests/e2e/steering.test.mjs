// Steering by clicking: a target placed by a click is reached (seen in the server's
// telemetry), and waypoints drawn by clicking (and edited by dragging and right-clicking) are
// followed. Presets draw closed paths.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import {
  withDashboard, waitFor, stats, clickRig, dragImage, rigToPx, distance, distanceToSegment, estimateOf, screenshot, pageSees,
} from './harness.mjs';

/** A point `dx, dy` um from the bead, kept well inside the view. */
async function nearBead(server, dx, dy) {
  const s = await server.status();
  const [x, y] = estimateOf(s);
  return [x + dx, y + dy];
}

test('a click places the target and the bead, seen in telemetry, moves to it', async (t) => {
  await withDashboard(t, 'target-reached', {}, async ({ page, server }) => {
    await page.getByRole('button', { name: 'Target', exact: true }).click();
    await page.locator('#mode-indicator .mode-name', { hasText: 'Place target' }).waitFor();
    const goal = await nearBead(server, 320, 180);
    await clickRig(page, server, ...goal);
    const s = await waitFor(async () => {
      const st = await server.status();
      return st.target_um && st;
    }, { what: 'the target to be set' });
    // One screen pixel is about 4 um at this zoom: the click lands within a few um.
    assert.ok(distance(s.target_um, goal) < 6, `target ${s.target_um} near the click ${goal}`);
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await waitFor(async () => (await server.status()).mode === 'hold', { what: 'hold mode' });
    await waitFor(async () => {
      const st = await server.status();
      return distance(estimateOf(st), st.target_um) < 8;
    }, { timeoutMs: 120000, what: 'the bead to reach the target' });
    // The twin's ground truth agrees (through the true camera pose, within the calibration error).
    const truth = await server.rest('GET', '/sim/truth');
    const steered = truth.body.beads[0];
    assert.ok(distance([steered.x_um, steered.y_um], s.target_um) < 40, 'the real bead is there too');
    assert.ok((await stats(page)).trail > 20, 'its trail is drawn');
    // Hold stops it where it is; the target stays.
    await page.getByRole('button', { name: 'Hold', exact: true }).click();
    await waitFor(async () => (await server.status()).setpoint_um != null, { what: 'a hold point' });
    assert.deepEqual((await server.status()).target_um, s.target_um);
    await page.getByRole('button', { name: 'Stop', exact: true }).click();
    await waitFor(async () => (await server.status()).mode === 'idle', { what: 'idle after Stop' });
  });
});

test('waypoints drawn by clicking are followed', async (t) => {
  await withDashboard(t, 'waypoints-followed', {}, async ({ page, server }) => {
    // A preset first: a closed circle of 24 waypoints.
    await page.getByRole('button', { name: 'Circle' }).click();
    await waitFor(async () => (await server.status()).waypoints_um.length === 24, { what: '24 circle waypoints' });
    assert.equal((await server.status()).waypoints_closed, true);
    await screenshot(page, 'waypoints-preset-circle');
    await page.getByRole('button', { name: 'Clear waypoints' }).click();
    await waitFor(async () => (await server.status()).waypoints_um.length === 0, { what: 'cleared waypoints' });

    await page.keyboard.press('w');
    await page.locator('#mode-indicator .mode-name', { hasText: 'Waypoints' }).waitFor();
    // As an operator draws a path: from the bead, then round three corners.
    const plan = [
      await nearBead(server, 0, 0),
      await nearBead(server, 250, 0),
      await nearBead(server, 250, 250),
      await nearBead(server, -50, 200),
    ];
    for (const [k, p] of plan.entries()) {
      await clickRig(page, server, ...p);
      await waitFor(async () => (await server.status()).waypoints_um.length === k + 1, { what: `waypoint ${k + 1} added` });
    }
    // A fifth, removed again by a right-click.
    const extra = await nearBead(server, -100, -100);
    await clickRig(page, server, ...extra);
    await waitFor(async () => (await server.status()).waypoints_um.length === 5, { what: 'five waypoints' });
    await pageSees(page, { waypoints: 5 });
    await clickRig(page, server, ...extra, { button: 'right' });
    await waitFor(async () => (await server.status()).waypoints_um.length === 4, { what: 'the fifth removed' });
    await pageSees(page, { waypoints: 4 });
    // Drag the last one 40 um to the left.
    let s = await server.status();
    const T = s.calibration.transform;
    const last = s.waypoints_um[3];
    const moved = [last[0] - 40, last[1]];
    await dragImage(page, rigToPx(T, ...last), rigToPx(T, ...moved));
    s = await waitFor(async () => {
      const st = await server.status();
      return distance(st.waypoints_um[3], moved) < 6 && st;
    }, { what: 'the dragged waypoint to move' });
    plan[3] = s.waypoints_um[3];
    s.waypoints_um.forEach((w, k) => assert.ok(distance(w, plan[k]) < 6, `waypoint ${k} where clicked`));

    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await waitFor(async () => (await server.status()).mode === 'follow', { what: 'follow mode' });
    await screenshot(page, 'waypoints-following');
    // Watch the bead: it passes every waypoint, keeps to the path, and ends at the last.
    const closest = plan.map(() => Infinity);
    const segments = new Set();
    let offPath = 0;
    let worst = null;
    const watch = async () => {
      const st = await server.status();
      const p = estimateOf(st);
      plan.forEach((w, k) => (closest[k] = Math.min(closest[k], distance(p, w))));
      if (st.segment != null) segments.add(st.segment);
      if (segments.size > 0) {
        const fromPath = Math.min(...plan.slice(1).map((w, k) => distanceToSegment(p, plan[k], w)));
        if (fromPath > offPath) worst = { at: p.map((v) => v.toFixed(0)), segment: st.segment, speed: Math.hypot(st.estimate.vx_um_s, st.estimate.vy_um_s).toFixed(0) };
        offPath = Math.max(offPath, fromPath);
      }
      // The follower joins the first segment where the bead is (it drifts while the path is
      // drawn), so the first waypoint is a start, not a point to pass through. It passes a
      // waypoint when it switches to the next segment: that, not how close a poll happened to
      // catch the bead (polls are sparse on a busy machine), is what shows each was reached.
      return segments.has(1) && segments.has(2) && distance(p, plan[3]) < 8;
    };
    // Sampled every 50 ms for the distances; the deadline is only for a bead that never arrives.
    const done = await waitFor(watch, { everyMs: 50, timeoutMs: 120000, what: 'the bead to pass every waypoint' }).then(() => true, () => false);
    const report = `closest to each waypoint ${closest.map((d) => d.toFixed(1))} um, farthest from the path ${offPath.toFixed(1)} um (${JSON.stringify(worst)}), segments ${[...segments]}`;
    console.log(`# waypoints: ${report}`);
    assert.ok(done, `the bead passes every waypoint after the first and ends at the last: ${report}`);
    assert.ok(segments.has(1) && segments.has(2), `tracked segments 1 and 2: ${report}`);
    const order = [...segments];
    assert.deepEqual(order, [...order].sort((a, b) => a - b), `segments in order: ${report}`);
    assert.ok(offPath < 40, `kept to the path once on it: ${report}`);
  });
});
