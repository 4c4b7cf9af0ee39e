// Layouts and accessibility (issue 16, item 6): a phone (390x844) shows a viewer the image and
// the status without the control panel; axe-core finds no serious or critical violation on
// the operator's page (light and dark) or the phone's.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { withDashboard, screenshot, nextPaint } from './harness.mjs';
import { AxeBuilder } from '../../web/node_modules/@axe-core/playwright/dist/index.mjs';

/** Serious and critical violations, each as "rule: what (where)". */
async function seriousViolations(page) {
  const result = await new AxeBuilder({ page }).analyze();
  return result.violations
    .filter((v) => v.impact === 'serious' || v.impact === 'critical')
    .map((v) => `${v.id} (${v.impact}): ${v.help} at ${v.nodes.slice(0, 3).map((n) => n.target.join(' ')).join(', ')}`);
}

test('a phone shows a viewer the image and the status, no control panel', async (t) => {
  await withDashboard(t, 'layout-phone-viewer', { viewer: true }, async ({ page }) => {
    await page.setViewportSize({ width: 390, height: 844 });
    await page.waitForFunction(() => document.getElementById('camera').getBoundingClientRect().width < 400);
    await nextPaint(page);
    const f = await page.evaluate(() => {
      const box = (id) => document.getElementById(id).getBoundingClientRect();
      const d = document.documentElement;
      const inView = (r) => r.width > 0 && r.top >= 0 && r.bottom <= innerHeight + 0.5 && r.right <= innerWidth + 0.5;
      return {
        canvas: box('camera').width,
        canvasInView: inView(box('camera')),
        statusInView: inView(box('statusbar')),
        panelShown: box('h-tools').width > 0,
        scrolls: d.scrollHeight > innerHeight + 1 || d.scrollWidth > innerWidth + 1,
      };
    });
    assert.ok(f.canvasInView && f.canvas > 300, `the image fills the width: ${JSON.stringify(f)}`);
    assert.ok(f.statusInView, 'the status bar is in view');
    assert.equal(f.panelShown, false, 'no control panel on a phone');
    assert.equal(f.scrolls, false, 'the page does not scroll');
    await page.waitForFunction(() => window.microsteer.stats().framesShown > 5);
    await screenshot(page, 'layout-phone-viewer');
    assert.deepEqual(await seriousViolations(page), [], 'no serious accessibility violations on the phone');
  });
});

test('axe-core finds no serious or critical violation on the operator page', async (t) => {
  await withDashboard(t, 'a11y-operator', {}, async ({ page }) => {
    assert.deepEqual(await seriousViolations(page), [], 'light');
    await page.emulateMedia({ colorScheme: 'dark' });
    await nextPaint(page);
    assert.deepEqual(await seriousViolations(page), [], 'dark');
    await page.emulateMedia({ colorScheme: 'light' });
  });
});
