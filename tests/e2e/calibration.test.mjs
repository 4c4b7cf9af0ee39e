// The calibration wizard against the twin's marker plate: start (the twin shows the plate),
// click the centre dot and the dot to its right, read offset, rotation and scale, redo once,
// accept; the server then uses the new transform, close to the twin's true camera pose.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, clickImage, screenshot } from './harness.mjs';

// The twin's true camera (config/sim.toml [sim.camera] defaults): what calibration must find.
const TRUE_UM_PER_PX = 2.338;
const TRUE_ROTATION_DEG = 0.6;
const TRUE_OFFSET_PX = [7.3, -4.1];

/** Where a rig point [um] appears through the true camera pose. */
function truePx(x, y) {
  const t = (TRUE_ROTATION_DEG * Math.PI) / 180;
  return [
    512 + TRUE_OFFSET_PX[0] + (Math.cos(t) * x - Math.sin(t) * y) / TRUE_UM_PER_PX,
    384 + TRUE_OFFSET_PX[1] - (Math.sin(t) * x + Math.cos(t) * y) / TRUE_UM_PER_PX,
  ];
}

test('the calibration wizard completes', async (t) => {
  await withDashboard(t, 'calibration-accepted', {}, async ({ page, server }) => {
    const before = await server.status();
    assert.equal(before.calibration.source, 'nominal');
    await page.getByRole('button', { name: 'Calibrate camera…' }).click();
    await waitFor(async () => (await server.status()).calibration.active, { what: 'the marker plate' });
    await page.getByText('Step 1 of 2: click the centre dot').waitFor();
    await page.locator('#mode-indicator .mode-name', { hasText: 'Calibration' }).waitFor();
    // A few pixels off, as a person would click (the fit refines to the dot centres).
    const [cu, cv] = truePx(0, 0);
    const [ru, rv] = truePx(300, 0);
    await clickImage(page, cu + 3, cv - 2);
    await page.getByText('Step 2 of 2').waitFor();
    // A wrong second click (far from any dot) is refused and the wizard starts the clicks again.
    await clickImage(page, cu + 60, cv + 60);
    await page.getByText('Step 1 of 2').waitFor();
    await clickImage(page, cu - 2, cv + 2);
    await clickImage(page, ru + 2, rv - 3);
    await page.locator('#calib-result dd[data-field="scale"]').waitFor();
    await screenshot(page, 'calibration-review');
    const scale = await page.locator('#calib-result dd[data-field="scale"]').textContent();
    const rotation = await page.locator('#calib-result dd[data-field="rotation"]').textContent();
    const offset = await page.locator('#calib-result dd[data-field="offset"]').textContent();
    assert.ok(Math.abs(parseFloat(scale) - TRUE_UM_PER_PX) < 0.01, `scale ${scale}`);
    assert.ok(Math.abs(parseFloat(rotation) - TRUE_ROTATION_DEG) < 0.2, `rotation ${rotation}`);
    const [dx, dy] = offset.split(',').map(parseFloat);
    assert.ok(Math.abs(dx - TRUE_OFFSET_PX[0]) < 1 && Math.abs(dy - TRUE_OFFSET_PX[1]) < 1, `offset ${offset}`);
    // Redo, then the same clicks again, then accept.
    await page.getByRole('button', { name: 'Redo' }).click();
    await page.getByText('Step 1 of 2').waitFor();
    await clickImage(page, cu, cv);
    await clickImage(page, ru, rv);
    await page.getByRole('button', { name: 'Accept' }).click();
    const s = await waitFor(async () => {
      const st = await server.status();
      return st.calibration.source === 'calibrated' && !st.calibration.active && st;
    }, { what: 'the calibration to be accepted' });
    const tr = s.calibration.transform;
    assert.ok(Math.abs(tr.um_per_px - TRUE_UM_PER_PX) < 0.01, `um_per_px ${tr.um_per_px}`);
    assert.ok(Math.abs((tr.rotation_rad * 180) / Math.PI - TRUE_ROTATION_DEG) < 0.2, `rotation ${tr.rotation_rad}`);
    await page.getByText('In use (calibrated)').waitFor();
    // The particles are back, tracked through the new transform; the page's transform follows.
    await waitFor(async () => (await server.status()).estimate != null, { what: 'the bead again' });
    const pageScale = await page.evaluate(() => window.microsteer.store.transform.s);
    assert.equal(pageScale, tr.um_per_px);
  });
});
