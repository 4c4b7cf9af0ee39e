// The emergency stop, by the button and by Shift+Space (also while typing in a field): the
// currents go to zero, the fault latches with its reason on the page, and Reset clears it.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, waitFor, clickRig, estimateOf, screenshot } from './harness.mjs';

const zero = (s) => s.currents_a.every((i) => i === 0);

async function drive(page, server) {
  const s = await server.status();
  const [x, y] = estimateOf(s);
  // Far enough that the coils stay on for a while.
  await clickRig(page, server, x + 450, y + 250);
  await waitFor(async () => (await server.status()).target_um, { what: 'a target' });
  await page.getByRole('button', { name: 'Go', exact: true }).click();
  await waitFor(async () => !zero(await server.status()), { what: 'currents on' });
}

test('the emergency stop button and Shift+Space zero the currents', async (t) => {
  await withDashboard(t, 'estop-key', {}, async ({ page, server }) => {
    await drive(page, server);
    await page.getByRole('button', { name: /EMERGENCY STOP/ }).click();
    let s = await waitFor(async () => {
      const st = await server.status();
      return zero(st) && st.faults.length > 0 && st;
    }, { what: 'zero currents after the button' });
    assert.equal(s.faults[0].kind, 'emergency_stop');
    assert.equal(s.mode, 'idle');
    // The page shows the latched fault and its reason.
    await page.getByRole('alert').getByText(/emergency stop: emergency stop button/).waitFor();
    await screenshot(page, 'estop-button');
    // Go is refused while latched; Reset clears it.
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await page.getByText(/go refused: a fault is latched/).waitFor();
    await page.getByRole('button', { name: 'Reset' }).click();
    await waitFor(async () => (await server.status()).faults.length === 0, { what: 'faults cleared' });
    await page.getByRole('alert').waitFor({ state: 'hidden' });

    // Again, now with the key while typing in a gain field.
    await page.getByRole('button', { name: 'Go', exact: true }).click();
    await waitFor(async () => !zero(await server.status()), { what: 'currents on again' });
    const field = page.getByLabel('Cruise speed');
    await field.click();
    await field.press('End');
    const typed = await field.inputValue();
    await page.keyboard.press('Shift+Space');
    s = await waitFor(async () => {
      const st = await server.status();
      return zero(st) && st.faults.length > 0 && st;
    }, { what: 'zero currents after Shift+Space' });
    assert.match(s.faults[0].message, /Shift\+Space/);
    assert.equal(await field.inputValue(), typed, 'the space did not go into the field');
    await page.getByRole('alert').waitFor();
  });
});
