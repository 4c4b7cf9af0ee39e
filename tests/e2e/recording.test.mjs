// Recorded runs in the browser: an operator records a run from the dashboard's Recording card
// while the bead follows a circle, stops it, and replays it on the replay page: the run is
// listed, its recorded frames are drawn with their overlays, scrubbing moves the time, Play
// advances it, a click on a plot seeks, and the CSV and MCAP downloads answer. A viewer cannot
// record.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, screenshot } from './harness.mjs';

test('an operator records a run from the dashboard and replays it', async (t) => {
  await withDashboard(t, 'recording-replay', {}, async ({ page, server, context }) => {
    await page.getByRole('button', { name: 'Circle' }).click();
    await waitFor(async () => (await server.status()).waypoints_um.length === 24, { what: 'circle waypoints' });
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await waitFor(async () => (await server.status()).mode === 'follow', { what: 'follow mode' });

    await page.getByLabel('Run name').fill('e2e circle');
    await page.getByLabel('Frames').selectOption('1');
    await page.getByRole('button', { name: 'Record', exact: true }).click();
    await page.locator('#run-status', { hasText: 'Recording run' }).waitFor();
    const live = await waitFor(async () => {
      const r = await server.rest('GET', '/runs?status=recording');
      const run = r.body.runs?.[0];
      return run && run.ticks > 60 && run.frames > 20 && run;
    }, { what: 'the run to record 60 ticks and 20 frames' });
    assert.equal(live.name, 'e2e circle');
    await page.getByRole('button', { name: 'Stop recording' }).click();
    await page.locator('#run-status', { hasText: 'Not recording' }).waitFor();
    const done = (await server.rest('GET', `/runs/${live.id}`)).body;
    assert.equal(done.status, 'completed');
    assert.equal(done.stop_reason, 'requested');

    // The replay page lists it; opening it draws a recorded frame.
    const replay = await context.newPage();
    const errors = [];
    replay.on('pageerror', (e) => errors.push(e.message));
    replay.on('console', (m) => m.type() === 'error' && errors.push(m.text()));
    await replay.goto(`${server.url}replay.html`);
    const row = replay.locator(`#runs-table tr[data-run="${live.id}"]`);
    await row.waitFor();
    assert.match(await row.innerText(), /completed/);
    await row.getByRole('button', { name: 'e2e circle' }).click();
    await replay.locator('#player-title', { hasText: `Run ${live.id}: e2e circle` }).waitFor();
    await replay.waitForFunction(() => document.getElementById('replay-camera').dataset.drawnFrame === '0');
    const max = Number(await replay.locator('#replay-scrub').getAttribute('max'));
    assert.equal(max + 1, done.ticks, 'every tick is on the timeline');

    // Scrubbing to the end shows the last frame and the run's length.
    await replay.locator('#replay-scrub').fill(String(max));
    await replay.waitForFunction((n) => document.getElementById('replay-camera').dataset.drawnFrame === String(n),
      done.frames - 1);
    const endTime = Number((await replay.locator('#replay-time').innerText()).match(/t = ([\d.]+) s/)[1]);
    assert.ok(endTime > 1, `the run lasts more than a second of loop time (${endTime} s)`);
    await screenshot(replay, 'replay-end');

    // Back to the start; Play moves the time on by itself, and stops at the end (or on Pause).
    await replay.locator('#replay-scrub').fill('0');
    await replay.getByLabel('Speed').selectOption('0.25');
    await replay.getByRole('button', { name: 'Play' }).click();
    await replay.waitForFunction(() => Number(document.getElementById('replay-scrub').value) > 10);
    const playButton = replay.locator('#replay-play');
    if ((await playButton.innerText()) === 'Pause') await playButton.click();
    await replay.locator('#replay-play', { hasText: 'Play' }).waitFor();
    // A click in the middle of a plot seeks there.
    const plot = replay.locator('[data-plot="speed"] .u-over');
    const box = await plot.boundingBox();
    await plot.click({ position: { x: box.width / 2, y: box.height / 2 } });
    await waitFor(async () => {
      const v = Number(await replay.locator('#replay-scrub').inputValue());
      return v > max * 0.3 && v < max * 0.7;
    }, { what: 'the click on the plot to seek to the middle' });

    // The downloads answer.
    const csv = await replay.request.get(`${server.url}api/v1/runs/${live.id}/samples.csv`);
    assert.equal(csv.status(), 200);
    assert.equal((await csv.text()).trim().split('\n').length, done.ticks + 1);
    const mcap = await replay.request.get(`${server.url}api/v1/runs/${live.id}/recording.mcap`);
    assert.equal(mcap.status(), 200);
    assert.equal(Buffer.from(await mcap.body()).subarray(1, 5).toString(), 'MCAP');
    assert.deepEqual(errors, [], 'no errors on the replay page');
    await replay.close();
  });
});

test('a viewer sees the recording state but cannot record', async (t) => {
  await withDashboard(t, 'recording-viewer', { viewer: true }, async ({ page, server }) => {
    await page.locator('#run-status', { hasText: 'Not recording' }).waitFor();
    assert.equal(await page.getByRole('button', { name: 'Record', exact: true }).isDisabled(), true);
    // An operator starts a run over REST: the viewer's page shows it.
    const lease = await server.rest('POST', '/lease', {}, { operator: true });
    assert.equal(lease.status, 200);
    const res = await fetch(`${server.url}api/v1/runs`, {
      method: 'POST',
      headers: {
        authorization: 'Bearer e2e-operator-token',
        'x-microsteer-lease': lease.body.lease_id,
        'content-type': 'application/json',
      },
      body: JSON.stringify({ name: 'from a script' }),
    });
    assert.equal(res.status, 201);
    await page.locator('#run-status', { hasText: 'from a script' }).waitFor();
  });
});
