// The page connects, shows live frames with overlays, follows the system's light/dark scheme,
// fits 1280x800 and 1920x1080, lists its shortcuts, ignores shortcuts while typing, and keeps
// painting the frames it receives while plotting (the measured rates go to target/e2e/fps.json,
// a report: no rate is asserted).

import { test } from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import path from 'node:path';
import { withDashboard, waitFor, stats, screenshot, OUT, layout, assertFits, nextPaint } from './harness.mjs';

test('the page connects and shows live frames with overlays', async (t) => {
  await withDashboard(t, 'connect', {}, async ({ page, server }) => {
    await waitFor(async () => (await stats(page)).framesShown >= 30, { what: '30 frames on screen' });
    const s = await stats(page);
    assert.equal(s.connection, 'open');
    assert.equal(s.role, 'operator');
    assert.equal(s.decodeErrors, 0);
    await page.getByText('● connected').waitFor();
    await page.getByText(`role: operator (${s.session})`).waitFor();
    // The camera image is on the canvas: the centre of the image is the twin's grey background.
    const centre = await page.evaluate(() => {
      const c = document.getElementById('camera');
      const [x, y] = window.microsteer.imageToClient(512, 300);
      const r = c.getBoundingClientRect();
      const k = c.width / r.width;
      const d = c.getContext('2d').getImageData(Math.round((x - r.left) * k), Math.round((y - r.top) * k), 1, 1).data;
      return Array.from(d);
    });
    assert.ok(centre[0] > 80 && centre[0] < 250, `grey background on the canvas, got ${centre}`);
    // Every tracked particle is drawn with its id, the steered one named.
    const status = await server.status();
    assert.ok(status.particles.length >= 3, 'the twin shows several beads');
    const steered = status.particles.find((p) => p.steered);
    assert.ok(steered, 'one bead is steered');
    await waitFor(async () => (await stats(page)).trail > 10, { what: 'a trail of the steered bead' });
    // The click mode is visible: an operator page starts placing the target.
    await page.locator('#mode-indicator .mode-name', { hasText: 'Place target' }).waitFor();
    // Status bar figures: shown, whatever they measure on this machine.
    await page.getByText(/data \d+\.\d fps · display \d+\.\d fps/).waitFor();
    await page.getByText(/latency \d+ ms/).waitFor();
    await page.getByText(/loop \d+\.\d ms \(nominal 33\.3\)/).waitFor();
    // The identified force gain (issue 26) beside them, with the telemetry's figures.
    const ident = page.locator('#st-ident');
    await ident.getByText(/force gain \d+\.\d{3} ± \d+\.\d{3}/).waitFor();
    const telemetry = await server.status();
    assert.ok(telemetry.identification, 'telemetry carries identification');
    assert.match(await ident.getAttribute('title'), /prior \d+\.\d{3} from the measured diameter/);
    // What is not calibrated, as the telemetry says (a fresh twin: the nominal camera).
    assert.ok(telemetry.calibration_status.uncalibrated.includes('camera'));
    await page.locator('#st-calib').getByText(/uncalibrated: camera/).waitFor();
    // The model-mismatch monitor's verdict, with its chi-square figures once judged.
    await page.locator('#st-model').getByText(/^(model fits|MODEL MISMATCH|model: –)$/).waitFor();
    // An operator may identify the timing from the status bar; the loop reports it there.
    await page.locator('#identify-timing').click();
    await page.locator('#st-calib').getByText(/identifying timing \d+ %|delay \d+\.\d ms identified|timing identification failed/).waitFor();
  });
});

test('shortcuts: ? lists them, and they never fire while typing', async (t) => {
  await withDashboard(t, 'shortcuts', {}, async ({ page }) => {
    await page.keyboard.press('?');
    await page.getByRole('dialog', { name: 'Keyboard shortcuts' }).waitFor();
    await screenshot(page, 'shortcuts-help');
    await page.keyboard.press('Escape');
    await waitFor(() => page.evaluate(() => !document.getElementById('help').open), { what: 'the help to close' });
    // 'w' switches to waypoints...
    await page.locator('#camera').focus();
    await page.keyboard.press('w');
    await page.locator('#mode-indicator .mode-name', { hasText: 'Waypoints' }).waitFor();
    // ...but typed into a field it is just a character: the mode stays.
    await page.keyboard.press('t');
    await page.locator('#mode-indicator .mode-name', { hasText: 'Place target' }).waitFor();
    const size = page.getByRole('spinbutton', { name: 'Preset size' });
    await size.fill('');
    await size.focus();
    await page.keyboard.type('5w0o0');
    // The keys have been handled (and anything they changed drawn) before the check.
    await nextPaint(page);
    assert.equal(await page.locator('#mode-indicator .mode-name').textContent(), 'Place target');
    // Esc leaves the mode.
    await page.locator('#camera').focus();
    await page.keyboard.press('Escape');
    await page.locator('#mode-indicator .mode-name', { hasText: 'Look' }).waitFor();
  });
});

test('light and dark follow the system; 1280x800 and 1920x1080 fit', async (t) => {
  await withDashboard(t, 'layout-1280x800-light', {}, async ({ page }) => {
    let f = await assertFits(page, 'at 1280x800');
    assert.ok(f.canvas > 600, `a usable camera view: ${f.canvas}px wide`);
    const light = f.bg;
    await page.emulateMedia({ colorScheme: 'dark' });
    // The dark scheme changes the background.
    await waitFor(async () => (await layout(page)).bg !== light, { what: 'a dark background' });
    await nextPaint(page);
    await screenshot(page, 'layout-1280x800-dark');
    await page.setViewportSize({ width: 1920, height: 1080 });
    await waitFor(async () => (await layout(page)).canvas > 1200, { what: 'the camera view to grow at 1920x1080' });
    await nextPaint(page);
    f = await assertFits(page, 'at 1920x1080');
    assert.ok(f.canvas > 1200, `the camera view grows: ${f.canvas}px`);
    await screenshot(page, 'layout-1920x1080-dark');
    await page.emulateMedia({ colorScheme: 'light' });
    await page.setViewportSize({ width: 1280, height: 800 });
  });
});

// Renamed from 'frame rate while plotting, with the bead moving': it asserts that painting
// keeps up, not a rate. The rates it measures are a report (target/e2e/fps.json).
test('frames received keep being painted while plotting, with the bead moving', async (t) => {
  await withDashboard(t, 'fps-while-plotting', {}, async ({ page, server }) => {
    // Give the plots something to draw: follow a figure-eight.
    await page.getByRole('button', { name: 'Figure-eight' }).click();
    await waitFor(async () => (await server.status()).waypoints_um.length > 0, { what: 'the preset waypoints' });
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await waitFor(async () => (await server.status()).mode === 'follow', { what: 'follow mode' });
    // A frame on the wire is known by its capture time (the header's timestamp): note the newest
    // received; the view keeps the capture time of the frame it last painted (`shownMs`).
    await page.evaluate(() => {
      window.e2eNewestReceivedMs = null;
      window.microsteer.connection.on('frame', (f) => {
        window.e2eNewestReceivedMs = f.timestampMs;
      });
    });
    const probe = () =>
      page.evaluate(() => ({
        received: window.e2eNewestReceivedMs,
        painted: window.microsteer.view.shownMs ?? null,
        stats: window.microsteer.stats(),
      }));
    // Warm up: the plots have data and the page paints while following.
    await waitFor(async () => {
      const p = await probe();
      return p.received != null && p.stats.plots.points > 30 && p.stats.framesShown > 30;
    }, { what: 'frames and plot points while following' });

    const a = await stats(page);
    const t0 = Date.now();
    // Round after round, while the bead moves and the plots redraw: the painted counter
    // advances, and the page paints the newest frame it had received (or a newer one; the view
    // decodes newest-wins, so a frame overtaken on the way may be skipped).
    const ROUNDS = 20;
    for (let round = 0; round < ROUNDS; round++) {
      const before = await probe();
      await waitFor(async () => {
        const now = await probe();
        return (
          now.painted != null &&
          now.painted >= before.received &&
          now.stats.framesShown > before.stats.framesShown &&
          now.stats.plots.redraws > before.stats.plots.redraws
        );
      }, { everyMs: 20, what: `round ${round}: the frame received at ${before.received} (or a newer one) painted, the plots redrawn` });
    }
    // Enough frames for the report's rates to mean something (a count, not a time).
    await waitFor(async () => (await stats(page)).framesReceived >= a.framesReceived + 300, { what: '300 more frames received' });
    const b = await stats(page);
    const seconds = (Date.now() - t0) / 1000;
    assert.equal(b.decodeErrors, 0, 'every frame decoded');
    assert.ok(b.framesShown > a.framesShown && b.plots.redraws > a.plots.redraws, 'painting and plotting went on');

    // The report: what this machine managed. Nothing below is compared with a threshold.
    const s = await server.status();
    const result = {
      measured_over_s: seconds,
      server_loop_hz: 1000 / s.timing.nominal_period_ms,
      frames_received_per_s: (b.framesReceived - a.framesReceived) / seconds,
      frames_painted_per_s: (b.framesShown - a.framesShown) / seconds,
      telemetry_per_s: (b.telemetryReceived - a.telemetryReceived) / seconds,
      plot_redraws_per_s: (b.plots.redraws - a.plots.redraws) / seconds,
      plot_points: b.plots.points,
      plot_draw_ms_median: b.plots.drawMsMedian,
      latency_ms_median: b.latencyMs,
    };
    fs.writeFileSync(path.join(OUT, 'fps.json'), `${JSON.stringify(result, null, 2)}\n`);
    console.log(`# frame rate while plotting (report only): ${JSON.stringify(result)}`);
  });
});
