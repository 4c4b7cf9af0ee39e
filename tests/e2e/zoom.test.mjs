// Zoom, pan and the scale bar on the camera image (issue 16 item 4): the wheel zooms about
// the pointer (the camera pixel under it stays there), a drag in Look mode and a middle-button
// drag in any mode pan, Fit shows the whole image again, and the scale bar's micrometres per
// screen pixel follow the calibration at every zoom. Clicks made while zoomed land where they
// were made: the target the server gets is the rig point under the pointer.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, stats, clickRig, imageToClient, rigToPx, distance, estimateOf, screenshot } from './harness.mjs';

const zoomOf = (page) => page.evaluate(() => window.microsteer.view.zoom);
const centreOf = (page) => page.evaluate(() => window.microsteer.view.centre);

/** Micrometres per screen pixel measured through the page's own image -> client map. */
async function measuredUmPerScreenPx(page, server, [u, v]) {
  const s = await server.status();
  const a = await imageToClient(page, u, v);
  const b = await imageToClient(page, u + 100, v);
  return (100 * s.calibration.transform.um_per_px) / distance(a, b);
}

function assertRoundLength(um) {
  const e = Math.floor(Math.log10(um));
  const m = Number((um / 10 ** e).toPrecision(6));
  assert.ok([1, 2, 5].includes(m), `scale bar ${um} um is 1, 2 or 5 x 10^n`);
}

test('the image zooms about the pointer, pans, keeps its scale bar true, and clicks land where they are made', async (t) => {
  await withDashboard(t, 'zoom-pan', {}, async ({ page, server }) => {
    await waitFor(async () => (await stats(page)).framesShown > 0 && (await stats(page)).scaleBar, { what: 'a frame and a scale bar' });
    const s0 = await server.status();
    const bead = rigToPx(s0.calibration.transform, ...estimateOf(s0));
    const fitted = (await stats(page)).scaleBar;
    assert.ok(fitted.px >= 60 && fitted.px <= 160, `bar ${fitted.px} screen px long`);
    assertRoundLength(fitted.um);
    const umPerPx1 = await measuredUmPerScreenPx(page, server, bead);
    assert.ok(Math.abs(fitted.umPerScreenPx - umPerPx1) < 1e-6 * umPerPx1, `bar ${fitted.umPerScreenPx} um/px, measured ${umPerPx1}`);

    // Four wheel notches over the bead: zoomed about 2.4x, the pixel under the pointer stays there.
    const [bx, by] = (await imageToClient(page, ...bead)).map(Math.round);
    const under = await page.evaluate(([x, y]) => window.microsteer.clientToImage(x, y), [bx, by]);
    await page.mouse.move(bx, by);
    for (let k = 0; k < 4; k++) await page.mouse.wheel(0, -100);
    await waitFor(async () => (await zoomOf(page)) > 2.3, { what: 'the wheel to zoom in' });
    const zoom = await zoomOf(page);
    const [ax, ay] = await imageToClient(page, ...under);
    assert.ok(Math.hypot(ax - bx, ay - by) < 0.5, `the pixel under the pointer moved from (${bx}, ${by}) to (${ax}, ${ay})`);
    await page.waitForFunction((z) => window.microsteer.stats().scaleBar?.umPerScreenPx < 0.99 * z, fitted.umPerScreenPx);
    const zoomedBar = (await stats(page)).scaleBar;
    const umPerPx2 = await measuredUmPerScreenPx(page, server, bead);
    assert.ok(Math.abs(zoomedBar.umPerScreenPx - umPerPx2) < 1e-6 * umPerPx2, 'the bar follows the zoom');
    assert.ok(Math.abs(umPerPx1 / umPerPx2 - zoom) < 1e-6 * zoom, `${umPerPx1 / umPerPx2} x finer at zoom ${zoom}`);
    assertRoundLength(zoomedBar.um);
    await screenshot(page, 'zoomed-in');

    // A target clicked while zoomed: the server gets the rig point under the pointer.
    await page.getByRole('button', { name: 'Target', exact: true }).click();
    const goal = [estimateOf(s0)[0] + 60, estimateOf(s0)[1] + 40];
    const canvasBox = await page.locator("#camera").boundingBox();
    const [gx, gy] = await imageToClient(page, ...rigToPx(s0.calibration.transform, ...goal));
    assert.ok(gx > canvasBox.x && gx < canvasBox.x + canvasBox.width && gy > canvasBox.y && gy < canvasBox.y + canvasBox.height, 'the goal is in view');
    await clickRig(page, server, ...goal);
    const set = await waitFor(async () => (await server.status()).target_um, { what: 'the target to be set' });
    assert.ok(distance(set, goal) < 3, `target ${set} near the click ${goal} (zoomed: ${umPerPx2.toFixed(2)} um per screen px)`);

    // A middle-button drag pans in Target mode and places nothing.
    const c0 = await centreOf(page);
    const [w] = await page.evaluate(() => [window.microsteer.view.imageW]);
    const dir = c0[0] >= w / 2 ? 1 : -1; // towards the image centre: there is room to pan
    await page.mouse.move(bx, by);
    await page.mouse.down({ button: 'middle' });
    await page.mouse.move(bx + dir * 40, by, { steps: 4 });
    await page.mouse.up({ button: 'middle' });
    const c1 = await centreOf(page);
    assert.ok(Math.abs(((c0[0] - c1[0]) * s0.calibration.transform.um_per_px) / zoomedBar.umPerScreenPx - dir * 40) < 1, `middle drag panned ${c0} -> ${c1}`);
    assert.deepEqual((await server.status()).target_um, set, 'the middle drag set no target');

    // In Look mode a left drag pans: the pixel under the pointer follows it.
    await page.getByRole('button', { name: 'Look', exact: true }).click();
    const [px0, py0] = await imageToClient(page, ...bead);
    await page.mouse.move(px0, py0);
    await page.mouse.down();
    await page.mouse.move(px0 + dir * 50, py0, { steps: 5 });
    await page.mouse.up();
    const [px1, py1] = await imageToClient(page, ...bead);
    assert.ok(Math.abs(px1 - (px0 + dir * 50)) < 1 && Math.abs(py1 - py0) < 1, `dragged (${px0}, ${py0}) -> (${px1}, ${py1})`);

    // Fit: the whole image and the first scale bar again; '+' zooms by the button's step.
    await page.getByRole('button', { name: 'Show the whole image' }).click();
    assert.equal(await zoomOf(page), 1);
    await page.waitForFunction((u) => Math.abs(window.microsteer.stats().scaleBar.umPerScreenPx - u) < 1e-9, fitted.umPerScreenPx);
    await page.locator('#camera').focus();
    await page.keyboard.press('+');
    await waitFor(async () => Math.abs((await zoomOf(page)) - 1.5) < 1e-9, { what: "'+' to zoom in" });
    await page.keyboard.press('0');
    await waitFor(async () => (await zoomOf(page)) === 1, { what: "'0' to show the whole image" });
  });
});
