// The field overlay: with the bead driven (the coils carry current), "Show the field" draws
// |B| over the image from GET /api/v1/fieldmap for the currents of the moment, with a colour
// scale in mT, and follows the currents as they change.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, driveCircle, screenshot } from './harness.mjs';

test('the field overlay shows |B| for the present currents with a scale in mT', async (t) => {
  await withDashboard(t, 'field-overlay', {}, async ({ page, server }) => {
    await driveCircle(page, server);
    assert.equal(await page.locator('#field-legend').isHidden(), true);
    await page.getByLabel('Show the field |B| for the present currents').check();
    const first = await page.waitForFunction(() => {
      const f = window.microsteer.store.ui.fieldMap;
      return f && f.map.max_mt > 0.1 && { max: f.map.max_mt, currents: f.map.currents_a, cells: f.map.b_mt.length };
    }).then((h) => h.jsonValue());
    assert.equal(first.cells, 64 * 48);
    assert.match(await page.locator('#field-legend').innerText(), /\|B\| for .* A[\s\S]*mT[\s\S]*mT/);
    // The server's own answer for those currents is what is drawn.
    const q = first.currents.map((a) => a.toFixed(4)).join(',');
    const direct = await server.rest('GET', `/fieldmap?currents=${q}&grid=64,48`);
    assert.equal(direct.status, 200);
    assert.ok(Math.abs(Math.max(...direct.body.b_mt) - first.max) <= 1e-9 * first.max);
    await screenshot(page, 'field-overlay-on');
    // The currents change as the bead goes round: the overlay follows them.
    await page.waitForFunction((before) => {
      const now = window.microsteer.store.ui.fieldMap?.map.currents_a;
      return now && now.some((a, k) => Math.abs(a - before[k]) > 0.02);
    }, first.currents);
    await page.getByLabel('Show the field |B| for the present currents').uncheck();
    assert.equal(await page.locator('#field-legend').isHidden(), true);
  });
});
