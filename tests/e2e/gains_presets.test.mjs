// The gain form is built from the server's gain tables (GET /api/v1/controller/spec), and the
// waypoint presets come from the server (POST /api/v1/waypoints/preset, control::path::presets).

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor } from './harness.mjs';

test('the gain form shows the server\'s gains, units and ranges', async (t) => {
  await withDashboard(t, 'gains-from-spec', {}, async ({ page, server }) => {
    const spec = (await server.rest('GET', '/controller/spec')).body;
    const follower = spec.controllers.find((c) => c.name === 'follower');
    await page.locator('#gain-follower-cruise_um_s').waitFor();
    for (const p of follower.params) {
      const input = page.locator(`#gain-follower-${p.name}`);
      if (p.kind === 'number') {
        assert.equal(Number(await input.getAttribute('min')), p.min, `${p.name} min`);
        assert.equal(Number(await input.getAttribute('max')), p.max, `${p.name} max`);
      } else {
        assert.equal(await input.getAttribute('type'), 'checkbox', p.name);
      }
    }
    // Every controller and allocator of the spec is offered.
    const kinds = await page.locator('#controller-kind option').evaluateAll((os) => os.map((o) => o.value));
    assert.deepEqual(kinds, spec.controllers.map((c) => c.name));
    const allocators = await page.locator('#allocator-kind option').evaluateAll((os) => os.map((o) => o.value));
    assert.deepEqual(allocators, spec.allocators.map((a) => a.name));
    // Switching to line tracking shows its choice of switching rules.
    await page.locator('#controller-kind').selectOption('line');
    const options = await page.locator('#gain-line-switching option').evaluateAll((os) => os.map((o) => o.value));
    assert.deepEqual(options, spec.controllers.find((c) => c.name === 'line').params.find((p) => p.name === 'switching').options);
    // A value applied through the form reaches the controller.
    await page.locator('#controller-kind').selectOption('follower');
    await page.locator('#gain-follower-hold_gain_per_s').fill('12.5');
    await page.locator('#gains-apply').click();
    await waitFor(async () => (await server.status()).control.follower.hold_gain_per_s === 12.5, { what: 'the gain applied' });
  });
});

/** Twice the signed area of a polygon [um^2]: negative when it runs clockwise. */
function signedArea(points) {
  let a = 0;
  for (let k = 0; k < points.length; k++) {
    const [x0, y0] = points[k];
    const [x1, y1] = points[(k + 1) % points.length];
    a += x0 * y1 - x1 * y0;
  }
  return a;
}

test('the presets are the server\'s shapes', async (t) => {
  await withDashboard(t, 'presets-from-server', {}, async ({ page, server }) => {
    await page.locator('#preset-size').fill('300');
    // The square: four corners, clockwise from the top-left (thesis Fig. 9), side 300 um.
    await page.getByRole('button', { name: 'Square' }).click();
    let s = await waitFor(async () => {
      const st = await server.status();
      return st.waypoints_um.length === 4 && st;
    }, { what: 'the square\'s 4 waypoints' });
    assert.equal(s.waypoints_closed, true);
    const sq = s.waypoints_um;
    assert.ok(signedArea(sq) < 0, `clockwise: ${JSON.stringify(sq)}`);
    assert.ok(sq[0][0] < sq[1][0] && Math.abs(sq[0][1] - sq[1][1]) < 1e-6, 'from the top-left to the right');
    assert.ok(Math.abs(sq[1][0] - sq[0][0] - 300) < 1e-6, 'side 300 um');
    // The figure-eight is as tall as it is wide.
    await page.getByRole('button', { name: 'Figure-eight' }).click();
    s = await waitFor(async () => {
      const st = await server.status();
      return st.waypoints_um.length === 32 && st;
    }, { what: 'the figure-eight\'s 32 waypoints' });
    const xs = s.waypoints_um.map((p) => p[0]);
    const ys = s.waypoints_um.map((p) => p[1]);
    const width = Math.max(...xs) - Math.min(...xs);
    const height = Math.max(...ys) - Math.min(...ys);
    assert.ok(Math.abs(width - 300) < 1 && Math.abs(height - 300) < 1, `300 x 300 um: ${width} x ${height}`);
  });
});
