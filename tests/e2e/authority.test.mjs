// The force-authority overlay (issue 14 item 5): "Show the force authority" draws the map of
// GET /api/v1/authoritymap over the image, each cell by the speed of its slowest direction,
// with a colour scale in um/s; "along the path" colours the waypoint path by the speed the
// coils give along each piece of it. The speeds the page uses are checked against the server's
// map, looked up here again (nearest cell, linear between directions).

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, screenshot } from './harness.mjs';

/** The map's speed at (x, y) towards (dx, dy), as server/authority/mod.rs speed_along. */
function expectedSpeed(map, [x, y], [dx, dy]) {
  const g = map.grid;
  const i = Math.floor(((x - g.x_min_um) / (g.x_max_um - g.x_min_um)) * g.width_cells);
  const j = Math.floor(((y - g.y_min_um) / (g.y_max_um - g.y_min_um)) * g.height_cells);
  const d = map.directions;
  let a = Math.atan2(dy, dx);
  if (a < 0) a += 2 * Math.PI;
  const t = (a / (2 * Math.PI)) * d;
  const k0 = Math.floor(t) % d;
  const f = t - Math.floor(t);
  const s = map.speeds_um_s.slice((j * g.width_cells + i) * d, (j * g.width_cells + i + 1) * d);
  return s[k0] * (1 - f) + s[(k0 + 1) % d] * f;
}

test('the force-authority overlay shows the slowest direction per cell and the speed along the path, in um/s', async (t) => {
  await withDashboard(t, 'authority-overlay', {}, async ({ page, server }) => {
    const legend = page.locator('#authority-legend');
    assert.equal(await legend.isHidden(), true);
    await page.getByLabel('Show the force authority (reachable speed)').check();
    await page.waitForFunction(() => window.microsteer.store.ui.drawnLayers?.includes('authority'));
    const direct = await server.rest('GET', '/authoritymap?directions=24');
    assert.equal(direct.status, 200);
    const map = direct.body;
    const shown = await page.evaluate(() => {
      const a = window.microsteer.store.ui.authority;
      return { view: a.view, lo: a.lo, hi: a.hi, cells: a.map.slowest_um_s.length };
    });
    assert.equal(shown.view, 'slowest');
    assert.equal(shown.cells, map.grid.width_cells * map.grid.height_cells);
    assert.equal(shown.lo, Math.min(...map.slowest_um_s));
    assert.equal(shown.hi, Math.max(...map.slowest_um_s));
    const text = await legend.innerText();
    assert.match(text, /slowest direction/);
    assert.ok(text.includes(`${shown.lo.toFixed(0)} um/s`) && text.includes(`${shown.hi.toFixed(0)} um/s`), text);
    await screenshot(page, 'authority-slowest');

    // Along the path: the Circle's pieces, each with the map's speed in its own direction.
    await page.getByRole('button', { name: 'Circle' }).click();
    await waitFor(async () => (await server.status()).waypoints_um.length === 24, { what: 'circle waypoints' });
    await page.locator('#authority-view').selectOption('path');
    const along = await page.waitForFunction(() => {
      const a = window.microsteer.store.ui.authority;
      const drawn = window.microsteer.store.ui.drawnLayers;
      return a.view === 'path' && drawn?.includes('authority-path') && a.along.length >= 24 && a.along;
    }).then((h) => h.jsonValue());
    const s = await server.status();
    const w = s.waypoints_um;
    const lo = Math.min(...map.slowest_um_s);
    const hi = Math.max(...map.fastest_um_s);
    // Each piece lies on a segment of the closed circle; its speed is the map's along that segment.
    let checked = 0;
    for (const { mid, speed } of along) {
      assert.ok(speed >= lo - 1e-9 && speed <= hi + 1e-9, `${speed} um/s within ${lo}..${hi}`);
      for (let k = 0; k < w.length; k++) {
        const a = w[k];
        const b = w[(k + 1) % w.length];
        const cross = (b[0] - a[0]) * (mid[1] - a[1]) - (b[1] - a[1]) * (mid[0] - a[0]);
        const within = (mid[0] - a[0]) * (b[0] - mid[0]) + (mid[1] - a[1]) * (b[1] - mid[1]) >= 0;
        if (Math.abs(cross) < 1e-6 * Math.hypot(b[0] - a[0], b[1] - a[1]) ** 2 && within) {
          const want = expectedSpeed(map, mid, [b[0] - a[0], b[1] - a[1]]);
          assert.ok(Math.abs(speed - want) <= 1e-9 * want, `piece at ${mid}: ${speed} vs ${want}`);
          checked += 1;
          break;
        }
      }
    }
    assert.equal(checked, along.length, 'every piece lies on the path');
    assert.match(await legend.innerText(), /along the path/);
    await screenshot(page, 'authority-along-path');

    await page.getByLabel('Show the force authority (reachable speed)').uncheck();
    assert.equal(await legend.isHidden(), true);
    await page.waitForFunction(() => !window.microsteer.store.ui.drawnLayers?.some((l) => l.startsWith('authority')));
  });
});
