// Roles and the lease: a viewer page sees everything but can command nothing (controls
// disabled, a line saying why, and the server refuses what it might send anyway); a second
// operator page sees who holds the lease and can take it over.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, openPage, waitFor, clickRig, estimateOf, screenshot, stats, assertFits, nextPaint } from './harness.mjs';

test('a viewer page cannot command', async (t) => {
  await withDashboard(t, 'viewer-readonly', { viewer: true }, async ({ page, server }) => {
    const s0 = await stats(page);
    assert.equal(s0.role, 'viewer');
    assert.ok(s0.framesShown > 0, 'a viewer sees the live image');
    await page.getByRole('note').getByText(/View only: this page has no operator token/).waitFor();
    await assertFits(page, 'with the view-only line');
    // Every control that commands is disabled, the e-stop too.
    const enabled = await page.evaluate(() => [...document.querySelectorAll('[data-command]')].filter((e) => !e.disabled).map((e) => e.id || e.textContent));
    assert.deepEqual(enabled, [], 'no enabled command controls');
    assert.ok(await page.getByRole('button', { name: /EMERGENCY STOP/ }).isDisabled());
    assert.equal(await page.locator('#mode-indicator .mode-name').textContent(), 'Look');
    // Clicks on the image and shortcuts do nothing.
    const status = await server.status();
    const [x, y] = estimateOf(status);
    await clickRig(page, server, x + 200, y);
    await page.locator('#camera').focus();
    for (const key of ['t', 'g', 'a', 'Shift+Space']) await page.keyboard.press(key);
    await clickRig(page, server, x + 200, y);
    // Whatever those clicks and keys sent went over this page's socket before the command
    // below, and the server answers a socket's messages in order: once this (hand-sent,
    // bypassing the page's own checks) command is refused, anything sent before it has been
    // handled, so the status that follows shows its effect if it had any.
    await nextPaint(page);
    const reply = await page.evaluate(() =>
      window.microsteer.connection.command('set_target', { x_um: 0, y_um: 0 }).then(() => 'accepted', (e) => e.code),
    );
    assert.equal(reply, 'unauthorized', 'the server refuses a viewer\'s command');
    const after = await server.status();
    assert.equal(after.target_um, null, 'no target was set');
    assert.equal(after.faults.length, 0, 'no emergency stop either');
    assert.equal(after.mode, 'idle');
  });
});

test('a second operator sees the lease holder and takes the lease over', async (t) => {
  await withDashboard(t, 'lease-first-operator', {}, async ({ page, server, context }) => {
    // The first page commands, so it holds the lease.
    const [x, y] = estimateOf(await server.status());
    await clickRig(page, server, x + 150, y);
    const holder = await waitFor(async () => (await server.status()).lease.holder, { what: 'a lease holder' });
    assert.equal(holder, (await stats(page)).session);
    const second = await openPage(context, server.operatorUrl);
    try {
      const p2 = second.page;
      await p2.getByRole('note').getByText(`${holder} holds the control lease`).waitFor();
      assert.ok(await p2.getByRole('button', { name: 'Go', exact: true }).isDisabled());
      assert.ok(!(await p2.getByRole('button', { name: /EMERGENCY STOP/ }).isDisabled()), 'any operator may stop the rig');
      await screenshot(p2, 'lease-second-operator');
      await p2.getByRole('button', { name: 'Take over the lease' }).click();
      const me = (await stats(p2)).session;
      await waitFor(async () => (await server.status()).lease.holder === me, { what: 'the lease to change hands' });
      // The page learns it holds the lease from the server's next lease message: wait for it.
      await waitFor(async () => !(await p2.getByRole('button', { name: 'Go', exact: true }).isDisabled()), { what: "the new holder's Go enabled" });
      // The first page now says who holds it and disables its controls.
      await page.getByRole('note').getByText(`${me} holds the control lease`).waitFor();
      await waitFor(async () => page.getByRole('button', { name: 'Go', exact: true }).isDisabled(), { what: "the first page's Go disabled" });
      second.assertNoErrors();
    } finally {
      await second.page.close();
    }
  });
});
