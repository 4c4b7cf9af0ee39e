// The page reconnects by itself after the server restarts: it says it lost the connection,
// disables its controls meanwhile, and once the server is back shows frames and commands again.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, stats, screenshot, clickRig, estimateOf, assertFits } from './harness.mjs';

test('the page reconnects after a server restart', async (t) => {
  await withDashboard(t, 'reconnected', {}, async ({ page, server, setTolerate, tolerated }) => {
    assert.equal((await stats(page)).connects, 1);
    // While the server is down on purpose, chromium itself logs each refused connection
    // attempt as a console error; those (and only those) are expected here.
    setTolerate((text) => /net::ERR_CONNECTION_REFUSED/.test(text));
    await server.stop();
    await page.getByText(/● disconnected .*reconnecting in \d+ s/).waitFor();
    assert.ok(await page.getByRole('button', { name: 'Go', exact: true }).isDisabled(), 'controls off while disconnected');
    await page.getByRole('note').getByText(/Not connected to the server/).waitFor();
    await assertFits(page, 'with the not-connected line');
    await screenshot(page, 'reconnect-disconnected');
    await server.start();
    await waitFor(async () => (await stats(page)).connects === 2, { what: 'the page to reconnect' });
    setTolerate(() => false);
    const shown = (await stats(page)).framesShown;
    await waitFor(async () => (await stats(page)).framesShown > shown + 20, { what: 'frames after reconnecting' });
    await page.getByText('● connected').waitFor();
    // The notice fades after a while (longer than a slow machine may take to get here), so
    // the page's notice log is what is checked, not the fading toast.
    await page.waitForFunction(() => window.microsteer.notices.log.some((n) => n.text === 'Reconnected to the server.'));
    // It commands again, as the operator it was.
    assert.equal((await stats(page)).role, 'operator');
    const [x, y] = estimateOf(await server.status());
    await clickRig(page, server, x + 100, y + 100);
    await waitFor(async () => (await server.status()).target_um, { what: 'a target set after reconnecting' });
    console.log(`# browser-logged refused connections while the server was down: ${tolerated.length}`);
  });
});
