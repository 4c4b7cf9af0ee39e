// Operator tools of issue 16 item 4: the plots pause (the data keeps coming, the plots hold),
// zoom in time while paused (a drag across one plot zooms all three), and export what they
// show as CSV with units and as PNG; the overlay layers hide what they name, and the choice
// survives a reload.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import { withDashboard, driveCircle, screenshot } from './harness.mjs';

const plotted = (page) => page.evaluate(() => {
  const c = window.microsteer.plots.charts;
  const t = c.error.data[0];
  return { n: t.length, last: t[t.length - 1], x: c.error.scales.x, speedX: c.speed.scales.x, currentsX: c.currents.scales.x };
});

test('the plots pause, zoom while paused, and export what they show as CSV and PNG', async (t) => {
  await withDashboard(t, 'plots-tools', {}, async ({ page, server }) => {
    await driveCircle(page, server);
    // Eight seconds of driving in the plots, so the later part of the window is all driving.
    const on = (await server.status()).time_s;
    await page.waitForFunction((t0) => {
      const t = window.microsteer.plots.charts.error.data[0];
      return t[t.length - 1] > t0 + 8;
    }, on);
    const pause = page.getByRole('button', { name: 'Pause plots' });
    await pause.click();
    assert.equal(await page.locator('#plots-pause').getAttribute('aria-pressed'), 'true');
    const frozen = await plotted(page);
    // Telemetry goes on for two seconds of loop time: the plots still show what they showed.
    await page.waitForFunction((last) => window.microsteer.store.telemetry.time_s > last + 2, frozen.last);
    const still = await plotted(page);
    assert.equal(still.last, frozen.last);
    assert.equal(still.n, frozen.n);

    // A drag across the later part of the error plot zooms all three to the same span.
    const over = page.locator('[data-plot="error"] .u-over');
    const box = await over.boundingBox();
    await page.mouse.move(box.x + box.width * 0.6, box.y + box.height / 2);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width * 0.9, box.y + box.height / 2, { steps: 6 });
    await page.mouse.up();
    const zoomed = await plotted(page);
    const fullSpan = frozen.x.max - frozen.x.min;
    const span = zoomed.x.max - zoomed.x.min;
    assert.ok(span > 0 && span < 0.5 * fullSpan, `zoomed to ${span} s of ${fullSpan} s`);
    for (const other of [zoomed.speedX, zoomed.currentsX]) {
      assert.ok(Math.abs(other.min - zoomed.x.min) < 1e-9 && Math.abs(other.max - zoomed.x.max) < 1e-9, 'the other plots follow the zoom');
    }
    await screenshot(page, 'plots-zoomed');

    // CSV: the zoomed part, with units in the header.
    const [csv] = await Promise.all([page.waitForEvent('download'), page.getByRole('button', { name: 'Export CSV' }).click()]);
    assert.match(csv.suggestedFilename(), /^microsteer-plots-.*\.csv$/);
    const lines = fs.readFileSync(await csv.path(), 'utf8').trim().split('\n');
    assert.equal(lines[0], 't_s,tracking_error_um,speed_um_s,current_px_a,current_mx_a,current_py_a,current_my_a,limit_a');
    const rows = lines.slice(1).map((l) => l.split(',').map(Number));
    assert.ok(rows.length >= 5, `${rows.length} rows`);
    for (const r of rows) {
      assert.ok(r[0] >= zoomed.x.min - 1e-3 && r[0] <= zoomed.x.max + 1e-3, `t = ${r[0]} inside the zoom`);
      assert.ok(r.slice(3, 7).every(Number.isFinite), 'four currents');
      assert.ok(r.slice(3, 7).every((a) => Math.abs(a) <= r[7] + 1e-9), 'within the limit');
    }
    assert.ok(rows.some((r) => r.slice(3, 7).some((a) => Math.abs(a) > 0.05)), 'the coils carried current');

    // PNG: a real PNG file.
    const [png] = await Promise.all([page.waitForEvent('download'), page.getByRole('button', { name: 'Export PNG' }).click()]);
    const bytes = fs.readFileSync(await png.path());
    assert.deepEqual([...bytes.subarray(0, 8)], [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]);
    assert.ok(bytes.length > 2000, `${bytes.length} bytes`);

    // Resumed, the plots jump to the newest data.
    await page.getByRole('button', { name: 'Resume plots' }).click();
    await page.waitForFunction((last) => {
      const t = window.microsteer.plots.charts.error.data[0];
      return t[t.length - 1] > last + 2;
    }, frozen.last);
  });
});

test('overlay layers hide what they name, and stay hidden after a reload', async (t) => {
  await withDashboard(t, 'layers', {}, async ({ page, server }) => {
    await driveCircle(page, server);
    const drawn = () => page.evaluate(() => window.microsteer.store.ui.drawnLayers);
    await page.waitForFunction(() => ['path', 'trail', 'particles'].every((l) => window.microsteer.store.ui.drawnLayers.includes(l)));
    await page.getByLabel('trail', { exact: true }).uncheck();
    await page.getByLabel('waypoints and path', { exact: true }).uncheck();
    await page.waitForFunction(() => {
      const d = window.microsteer.store.ui.drawnLayers;
      return !d.includes('trail') && !d.includes('path') && d.includes('particles');
    });
    await screenshot(page, 'layers-trail-path-hidden');
    // A reload keeps the choice.
    await page.reload();
    await page.waitForFunction(() => window.microsteer?.stats().framesShown > 3);
    assert.equal(await page.getByLabel('trail', { exact: true }).isChecked(), false);
    // Once the new page has a trail to draw, it still draws none.
    await page.waitForFunction(() => window.microsteer.stats().trail > 10 && window.microsteer.store.ui.drawnLayers.includes('particles'));
    const after = await drawn();
    assert.ok(!after.includes('trail') && !after.includes('path'), `drawn after the reload: ${after}`);
    // Shown again.
    await page.getByLabel('trail', { exact: true }).check();
    await page.getByLabel('waypoints and path', { exact: true }).check();
    await page.waitForFunction(() => ['path', 'trail'].every((l) => window.microsteer.store.ui.drawnLayers.includes(l)));
  });
});
