// Obstacles by click-drag and the planners: an obstacle dragged out between the bead and the
// target makes Plan A* return a path around it, shown (dashed) before Go; the cost map shows
// on demand; an obstacle can be moved by dragging and its boundary edited.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import {
  withDashboard, waitFor, clickRig, dragImage, rigToPx, distance, distanceToSegment, estimateOf, screenshot, nextPaint, stats, pageSees,
} from './harness.mjs';

test('an obstacle placed by click-drag makes Plan A* return a path around it', async (t) => {
  await withDashboard(t, 'plan-astar-around-obstacle', {}, async ({ page, server }) => {
    let s = await server.status();
    const T = s.calibration.transform;
    const bead = estimateOf(s);
    const goal = [bead[0] + 560, bead[1] + 20];
    await clickRig(page, server, ...goal);
    await waitFor(async () => (await server.status()).target_um, { what: 'the target' });

    // Drag out an obstacle of radius ~110 um half way, boundary 60 um.
    await page.keyboard.press('o');
    await page.locator('#mode-indicator .mode-name', { hasText: 'Obstacles' }).waitFor();
    await page.getByLabel('New obstacle boundary b').fill('60');
    await page.locator('#camera').focus();
    const centre = [(bead[0] + goal[0]) / 2, (bead[1] + goal[1]) / 2];
    await dragImage(page, rigToPx(T, ...centre), rigToPx(T, centre[0] + 110, centre[1]));
    s = await waitFor(async () => {
      const st = await server.status();
      return st.obstacles.length === 1 && st;
    }, { what: 'the obstacle to be added' });
    const o = s.obstacles[0];
    assert.ok(distance([o.x_um, o.y_um], centre) < 6, `obstacle centre ${o.x_um},${o.y_um} at the press ${centre}`);
    assert.ok(Math.abs(o.radius_um - 110) < 8, `radius ${o.radius_um} set by the drag`);
    assert.equal(o.boundary_um, 60);
    // The straight line would cross it.
    assert.ok(distanceToSegment([o.x_um, o.y_um], bead, goal) < o.radius_um, 'the direct line is blocked');

    await page.getByRole('button', { name: 'Plan A*' }).click();
    await page.locator('#plan-result[data-planner="astar"]').waitFor();
    const text = await page.locator('#plan-result').textContent();
    assert.match(text, /A\*: \d+ points · cost \d+ · \d+ nodes expanded/);
    s = await server.status();
    const path = s.waypoints_um; // A* replaces the waypoints
    assert.ok(path.length >= 3, `a path with a detour, got ${path.length} points`);
    assert.ok(distance(path[path.length - 1], goal) < 40, 'it ends at the target');
    for (let k = 0; k + 1 < path.length; k++) {
      const clearance = distanceToSegment([o.x_um, o.y_um], path[k], path[k + 1]);
      assert.ok(clearance > o.radius_um, `segment ${k} passes ${clearance.toFixed(0)} um from the centre, outside r = ${o.radius_um}`);
    }
    assert.equal(s.mode, 'idle', 'planning does not start anything: the result shows before Go');
    assert.ok(s.planned_path_um.length >= 3, 'the planned path is in telemetry (drawn dashed)');

    // The time objective: the same planner minimising travel time at the coils' speeds. The
    // page asks for it, the server computes the force-authority map on first use, and the
    // result says what it minimised and how long following it will take.
    await page.locator('#plan-objective').selectOption('time');
    await page.getByRole('button', { name: 'Plan A*' }).click();
    await page.locator('#plan-result[data-objective="time"]').waitFor({ timeout: 120_000 });
    const quick = await page.locator('#plan-result').textContent();
    assert.match(quick, /minimises time · [\d.]+ mm · about [\d.]+ s to follow/);
    const timePlan = await server.status();
    for (let k = 0; k + 1 < timePlan.waypoints_um.length; k++) {
      const clearance = distanceToSegment([o.x_um, o.y_um], timePlan.waypoints_um[k], timePlan.waypoints_um[k + 1]);
      assert.ok(clearance > o.radius_um, `time plan segment ${k} passes ${clearance.toFixed(0)} um from the centre`);
    }
    // Back to distance for the run below; now with the map, it predicts a time too.
    await page.locator('#plan-objective').selectOption('distance');
    await page.getByRole('button', { name: 'Plan A*' }).click();
    await page.locator('#plan-result[data-objective="distance"][data-predicted-time-s]').waitFor();
    assert.match(await page.locator('#plan-result').textContent(), /minimises distance/);

    // The cost map on demand.
    await page.getByLabel('Show the A* cost map').check();
    await waitFor(() => page.evaluate(() => window.microsteer.store.ui.costMap !== null), { what: 'the cost map' });
    await nextPaint(page);
    await screenshot(page, 'plan-astar-costmap');
    await page.getByLabel('Show the A* cost map').uncheck();

    // Go follows the detour; the bead never enters the obstacle.
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    let nearest = Infinity;
    await waitFor(async () => {
      const st = await server.status();
      nearest = Math.min(nearest, distance(estimateOf(st), [o.x_um, o.y_um]));
      return distance(estimateOf(st), path[path.length - 1]) < 10;
    }, { timeoutMs: 120000, everyMs: 50, what: 'the bead to arrive round the obstacle' });
    assert.ok(nearest > o.radius_um, `the bead kept out of the obstacle (closest ${nearest.toFixed(0)} um)`);
  });
});

test('obstacles are moved by dragging and their boundary edited; potential and combined plans show', async (t) => {
  await withDashboard(t, 'obstacle-edit', {}, async ({ page, server }) => {
    let s = await server.status();
    const T = s.calibration.transform;
    const bead = estimateOf(s);
    await clickRig(page, server, bead[0] + 500, bead[1]);
    await page.keyboard.press('o');
    const c = [bead[0] + 250, bead[1] - 150];
    await dragImage(page, rigToPx(T, ...c), rigToPx(T, c[0] + 80, c[1]));
    s = await waitFor(async () => ((await server.status()).obstacles.length === 1 ? server.status() : null), { what: 'an obstacle' });
    await pageSees(page, { obstacles: 1 });
    // Drag its body 150 um up: it moves.
    const moved = [c[0], c[1] + 150];
    await dragImage(page, rigToPx(T, ...c), rigToPx(T, ...moved));
    s = await waitFor(async () => {
      const st = await server.status();
      return distance([st.obstacles[0].x_um, st.obstacles[0].y_um], moved) < 6 && st;
    }, { what: 'the obstacle to move' });
    // The editor edits the obstacle the page has selected: wait until the page has it moved.
    await page.waitForFunction(([x, y]) => {
      const o = window.microsteer.store.telemetry.obstacles[0];
      return o && Math.hypot(o.x_um - x, o.y_um - y) < 6;
    }, moved);
    // The boundary from the editor of the selected obstacle.
    await page.getByRole('spinbutton', { name: 'boundary b [um]' }).fill('150');
    await page.locator('#sel-apply').click();
    await waitFor(async () => (await server.status()).obstacles[0].boundary_um === 150, { what: 'boundary 150' });
    // Delete removes the selected one.
    await page.locator('#camera').focus();
    await page.keyboard.press('Delete');
    await waitFor(async () => (await server.status()).obstacles.length === 0, { what: 'the obstacle removed' });
    // The click below lands where the removed one was: the page must know it is gone first.
    await pageSees(page, { obstacles: 0 });
    // Put one back (a plain click gives the default size), then the other planners.
    await clickRig(page, server, bead[0] + 250, bead[1]);
    await waitFor(async () => (await server.status()).obstacles.length === 1, { what: 'a default obstacle' });
    await page.getByRole('button', { name: 'Potential field' }).click();
    await page.locator('#plan-result[data-planner="potential"]').waitFor();
    assert.equal(await page.locator('#go-with').inputValue(), 'potential');
    await page.getByRole('button', { name: 'Combined' }).click();
    await page.locator('#plan-result[data-planner="combined"]').waitFor();
    assert.equal(await page.locator('#go-with').inputValue(), 'combined');
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await waitFor(async () => (await server.status()).mode === 'combined', { what: 'combined mode' });
    // The combined plan drives the rig, and the page goes on painting while it does.
    const shown = (await stats(page)).framesShown;
    await waitFor(async () => (await server.status()).currents_a.some((i) => i !== 0), { what: 'currents on in combined mode' });
    await waitFor(async () => (await stats(page)).framesShown > shown + 30, { what: '30 more frames painted in combined mode' });
  });
});
