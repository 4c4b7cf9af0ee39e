// The API docs page (/api/v1/docs): Swagger UI from npm on the generated OpenAPI document lists
// every operation and the WebSocket schema, takes the operator token under "Authorize", and a
// call tried there reaches the rig. Nothing is fetched from anywhere but this server.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, launchBrowser, waitFor, screenshot, TOKEN } from './harness.mjs';

test('the docs page lists every operation, and a call tried with the token works', async () => {
  const server = await startServer();
  const context = await launchBrowser({ viewport: { width: 1280, height: 900 } });
  try {
    const page = await context.newPage();
    const errors = [];
    const requests = [];
    page.on('pageerror', (e) => errors.push(e.message));
    page.on('request', (r) => requests.push(r.url()));
    await page.goto(`${server.url}api/v1/docs`);

    const doc = (await server.rest('GET', '/openapi.json')).body;
    let operations = 0;
    for (const item of Object.values(doc.paths)) operations += Object.keys(item).filter((m) => ['get', 'put', 'post', 'delete', 'patch'].includes(m)).length;
    await waitFor(async () => (await page.locator('.opblock').count()) === operations, { what: `${operations} operations on the page` });
    // The WebSocket schema is linked, and its messages are among the page's schemas.
    assert.equal(await page.getByRole('link', { name: /WebSocket messages' JSON Schema/ }).getAttribute('href'), '/api/v1/ws/schema.json');
    // (The page's Schemas section is built from the document's components, which carry them.)
    assert.ok(doc.components.schemas.ServerMessage && doc.components.schemas.ClientMessage, 'WebSocket schemas in the document');

    // Authorize with the operator token (the dialog also offers the lease id, for commands).
    await page.getByRole('button', { name: /Authorize/ }).first().click();
    const modal = page.locator('.modal-ux');
    await modal.getByText('X-Microsteer-Lease').first().waitFor();
    const operator = modal.locator('form').filter({ hasText: 'operator (http, Bearer)' });
    await operator.locator('input[type=text], input[type=password]').first().fill(TOKEN);
    await operator.locator('button.modal-btn.authorize').click();
    await operator.locator('button.btn-done').click();

    // Try POST /api/v1/lease from the page: the token alone may take the control lease (every
    // later command carries the lease id it answers with, in X-Microsteer-Lease).
    const op = page.locator('#operations-lease-post_lease');
    await op.locator('.opblock-summary').click();
    const tryIt = op.getByRole('button', { name: 'Try it out' });
    if (await tryIt.count()) await tryIt.click();
    const body = op.locator('textarea.body-param__text');
    if (await body.count()) await body.fill(JSON.stringify({ take_over: false }));
    await op.getByRole('button', { name: 'Execute' }).click();
    await waitFor(async () => (await server.rest('GET', '/lease')).body?.lease?.holder, { what: 'the lease taken from the docs page' });
    await op.locator('.live-responses-table .response-col_status').getByText('200').first().waitFor();
    await screenshot(page, 'api-docs');

    const origin = new URL(server.url).origin;
    const foreign = requests.filter((u) => !u.startsWith(origin) && !u.startsWith('data:'));
    assert.deepEqual(foreign, [], 'nothing fetched from elsewhere');
    assert.deepEqual(errors, [], 'no page errors');
  } finally {
    await context.close();
    await server.stop();
  }
});
