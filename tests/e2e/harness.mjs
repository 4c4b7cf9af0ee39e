// Shared by the browser tests: start the real microsteer server on the twin (a fresh one per
// test, on a free port, with a small config), launch Debian's chromium headless through
// playwright-core, open the dashboard, collect console and page errors, click on camera
// pixels, take screenshots into target/e2e/, and talk to the REST API to check the rig.
//
// The rule (tests/README.md): a test asserts outcomes, never a rate, a latency or a duration,
// and never waits a fixed time. Wait for the condition instead:
// - `waitFor(fn, {what})` polls `fn` (server state, page stats) until it is truthy;
// - playwright's `locator.waitFor()` / `page.waitForFunction()` for what the page shows;
// - `nextPaint(page)` when only "the page has handled what was sent and drawn it" is needed.
// Every wait has a generous overall deadline (DEADLINE_MS): it only decides how long a broken
// run takes to fail, never whether a slow machine passes. Measured rates go to a report
// (target/e2e/fps.json), not into an assertion.
import { spawn, execFileSync } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import assert from 'node:assert/strict';
import { after } from 'node:test';
// playwright-core lives with the page's packages (web/package.json, installed by `npm ci`).
import { chromium } from '../../web/node_modules/playwright-core/index.mjs';

export const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
export const OUT = path.join(ROOT, 'target', 'e2e');
export const TOKEN = 'e2e-operator-token';
const BIN = process.env.MICROSTEER_BIN || path.join(ROOT, 'target', 'debug', 'microsteer');

fs.mkdirSync(OUT, { recursive: true });

/**
 * How long any wait may take before the test fails [ms]: generous, so that a busy machine only
 * makes a test slower, never failing. It is a bound on a broken run, not a requirement.
 */
export const DEADLINE_MS = 60000;

/** The pause between two polls of a condition [ms] (not a wait for anything by itself). */
const pollPause = (ms) => new Promise((r) => setTimeout(r, ms));

/**
 * Poll `fn` until it returns something truthy and return that; fail naming `what` (and the
 * last value seen) when `timeoutMs` passes first. `everyMs` is the polling interval.
 */
export async function waitFor(fn, { timeoutMs = DEADLINE_MS, everyMs = 100, what = 'condition' } = {}) {
  const deadline = Date.now() + timeoutMs;
  let last;
  for (;;) {
    try {
      last = await fn();
      if (last) return last;
    } catch (e) {
      last = e;
    }
    if (Date.now() >= deadline) break;
    await pollPause(everyMs);
  }
  throw new Error(`gave up after ${timeoutMs} ms waiting for ${what} (last: ${last instanceof Error ? last.message : JSON.stringify(last)})`);
}

/**
 * Resolve once the page has run its pending tasks and painted twice: key and mouse handlers
 * have run, what they changed is drawn. For checks that something did NOT happen.
 */
export function nextPaint(page) {
  return page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r()))));
}

export async function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.unref();
    s.on('error', reject);
    s.listen(0, '127.0.0.1', () => {
      const { port } = s.address();
      s.close(() => resolve(port));
    });
  });
}

/**
 * A microsteer server on the twin. `extra` is TOML appended to the test config (a modest loop
 * rate: the tests share two cores with everything else), `args` more arguments of `serve`.
 * Overruns never latch a fault here:
 * the tick measures its own processing on the wall clock, and on a busy machine a debug build
 * runs late without anything being wrong with what these tests check; likewise a camera frame.
 */
export async function startServer({ extra = '', rateHz = 30, args = [] } = {}) {
  const port = await freePort();
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'microsteer-e2e-'));
  const config = path.join(dir, 'e2e.toml');
  fs.writeFileSync(
    config,
    `# written by tests/e2e/harness.mjs
[loop]
rate_hz = ${rateHz}
stream_fps = ${rateHz}
overrun_limit = 10000
# Nor does a frame late on a starved machine (the deadline itself is tested in tests/safety.rs).
frame_deadline_ms = 5000
# The speed schedule's map costs seconds of CPU per server; its own tests are in Rust.
speed_schedule = false

[server]
lease_timeout_s = 5.0
telemetry_hz = 30.0

[calibration]
file = ${JSON.stringify(path.join(dir, 'calibration.toml'))}

[recording]
data_dir = ${JSON.stringify(path.join(dir, 'data'))}
${extra}
`,
  );
  const server = {
    port,
    dir,
    config,
    url: `http://127.0.0.1:${port}/`,
    operatorUrl: `http://127.0.0.1:${port}/#token=${TOKEN}`,
    child: null,
    log: [],
  };
  server.start = async () => {
    const child = spawn(BIN, ['--config', config, 'serve', '--bind', `127.0.0.1:${port}`, '--operator-token', TOKEN, ...args], {
      cwd: ROOT,
      stdio: ['ignore', 'pipe', 'pipe'],
      env: { ...process.env, RUST_LOG: process.env.RUST_LOG || 'warn' },
    });
    server.child = child;
    child.stdout.on('data', (d) => server.log.push(d.toString()));
    child.stderr.on('data', (d) => server.log.push(d.toString()));
    const exited = new Promise((resolve) => child.on('exit', resolve));
    server.exited = exited;
    await waitFor(async () => {
      if (child.exitCode !== null) throw new Error(`the server exited: ${server.log.join('')}`);
      const s = await server.status();
      return s.estimate != null;
    }, { what: 'the server to start and track the bead' });
  };
  server.stop = async () => {
    const child = server.child;
    if (!child || child.exitCode !== null) return;
    child.kill('SIGTERM');
    // A server that does not stop on SIGTERM is killed (and the test goes on with a new one).
    const done = await waitFor(() => child.exitCode !== null || child.signalCode !== null, {
      what: 'the server to exit after SIGTERM',
    }).then(() => true, () => false);
    if (!done) {
      child.kill('SIGKILL');
      await server.exited;
    }
    server.child = null;
  };
  /** A REST call; `operator` sends the token. Resolves with {status, body}. */
  server.rest = async (method, route, body, { operator = false, client = 'e2e-rest', lease } = {}) => {
    const headers = { 'x-microsteer-client': client };
    if (operator) headers.authorization = `Bearer ${TOKEN}`;
    if (lease) headers['x-microsteer-lease'] = lease;
    if (body !== undefined) headers['content-type'] = 'application/json';
    const res = await fetch(`http://127.0.0.1:${port}/api/v1${route}`, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    const text = await res.text();
    let json = null;
    try {
      json = JSON.parse(text);
    } catch {
      json = text;
    }
    return { status: res.status, body: json };
  };
  server.status = async () => {
    const r = await server.rest('GET', '/status');
    if (r.status !== 200) throw new Error(`status: HTTP ${r.status}`);
    return r.body;
  };
  await server.start();
  return server;
}

export function chromiumPath() {
  try {
    return execFileSync('which', ['chromium'], { encoding: 'utf8' }).trim();
  } catch {
    throw new Error('chromium is not installed (make test installs the Debian package)');
  }
}

/** Debian's chromium, headless, with a fresh profile. */
export async function launchBrowser({ viewport = { width: 1280, height: 800 } } = {}) {
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'microsteer-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: chromiumPath(),
    headless: true,
    viewport,
    args: [
      '--headless',
      '--no-sandbox',
      '--disable-gpu',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
      '--no-first-run',
      '--disable-quic',
    ],
  });
  // Playwright's own waits (locator.waitFor, waitForFunction) get the same generous deadline.
  context.setDefaultTimeout(DEADLINE_MS);
  const close = context.close.bind(context);
  context.close = async () => {
    await close();
    fs.rmSync(profile, { recursive: true, force: true });
  };
  return context;
}

// One chromium for all the tests of a file (node --test runs each file in its own process):
// launched by the first test that needs it, closed after the file's last test.
let sharedContext = null;
function sharedBrowser() {
  sharedContext ??= launchBrowser();
  return sharedContext;
}
after(async () => {
  if (sharedContext) await (await sharedContext).close();
});

/**
 * Open the dashboard at `url`; every console error and page error is recorded. `tolerate(msg)`
 * may excuse a browser message (only the reconnect test uses it, for the browser's own log of
 * refused connections while the server is down on purpose).
 */
export async function openPage(context, url) {
  const page = await context.newPage();
  const errors = [];
  const tolerated = [];
  let tolerate = () => false;
  page.on('console', (m) => {
    if (m.type() !== 'error') return;
    const text = m.text();
    (tolerate(text) ? tolerated : errors).push(`console error: ${text}`);
  });
  page.on('pageerror', (e) => errors.push(`page error: ${e.message}`));
  await page.goto(url);
  await page.waitForFunction(() => window.microsteer?.stats().framesShown > 3, null, { timeout: DEADLINE_MS });
  return {
    page,
    errors,
    tolerated,
    setTolerate(fn) {
      tolerate = fn;
    },
    assertNoErrors() {
      assert.deepEqual(errors, [], 'no console or page errors');
    },
  };
}

export async function screenshot(page, name) {
  const file = path.join(OUT, `${name}.png`);
  await page.screenshot({ path: file });
  return file;
}

export const stats = (page) => page.evaluate(() => window.microsteer.stats());

/**
 * Wait until the page's own copy of the telemetry has `n` waypoints and `m` obstacles (when
 * given): the page picks what a click or a drag hits from it, so a click on a waypoint or an
 * obstacle the server already has must wait until the page has it too.
 */
export function pageSees(page, { waypoints, obstacles }) {
  return page.waitForFunction(
    ([w, o]) => {
      const t = window.microsteer.store.telemetry;
      return t && (w == null || t.waypoints_um.length === w) && (o == null || t.obstacles.length === o);
    },
    [waypoints, obstacles],
  );
}

/** Where the main parts are: all in view, no page scrolling, and the camera view's width. */
export function layout(page) {
  return page.evaluate(() => {
    const inView = (id) => {
      const r = document.getElementById(id).getBoundingClientRect();
      return r.width > 0 && r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight + 0.5 && r.right <= innerWidth + 0.5;
    };
    const d = document.documentElement;
    return {
      estop: inView('estop'),
      statusbar: inView('statusbar'),
      plots: inView('plots'),
      canvas: document.getElementById('camera').getBoundingClientRect().width,
      scrolls: d.scrollHeight > innerHeight + 1 || d.scrollWidth > innerWidth + 1,
      bg: getComputedStyle(document.body).backgroundColor,
    };
  });
}

export async function assertFits(page, what) {
  const f = await layout(page);
  assert.ok(f.estop && f.statusbar && f.plots && !f.scrolls, `everything in view ${what}: ${JSON.stringify(f)}`);
  return f;
}

/** The rig -> pixel map of server/geometry.rs, written again here so the page is checked. */
export function rigToPx(transform, x, y) {
  const { origin_px: [u0, v0], rotation_rad: t, um_per_px: s } = transform;
  return [u0 + (Math.cos(t) * x - Math.sin(t) * y) / s, v0 - (Math.sin(t) * x + Math.cos(t) * y) / s];
}

/** Client coordinates of camera pixel (u, v) on the page's canvas. */
export async function imageToClient(page, u, v) {
  return page.evaluate(([a, b]) => window.microsteer.imageToClient(a, b), [u, v]);
}

export async function clickImage(page, u, v, options = {}) {
  const [x, y] = await imageToClient(page, u, v);
  await page.mouse.click(x, y, options);
}

/** Press at (u0, v0), move in steps to (u1, v1), release: a drag on the image. */
export async function dragImage(page, [u0, v0], [u1, v1], steps = 8) {
  const [x0, y0] = await imageToClient(page, u0, v0);
  const [x1, y1] = await imageToClient(page, u1, v1);
  await page.mouse.move(x0, y0);
  await page.mouse.down();
  for (let k = 1; k <= steps; k++) {
    await page.mouse.move(x0 + ((x1 - x0) * k) / steps, y0 + ((y1 - y0) * k) / steps);
  }
  await page.mouse.up();
}

/** Click a rig point [um] on the image through the transform the server reports. */
export async function clickRig(page, server, x, y, options = {}) {
  const s = await server.status();
  const [u, v] = rigToPx(s.calibration.transform, x, y);
  await clickImage(page, u, v, options);
  return [u, v];
}

export const distance = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1]);

/** Distance from point p to the segment a-b. */
export function distanceToSegment(p, a, b) {
  const dx = b[0] - a[0];
  const dy = b[1] - a[1];
  const len2 = dx * dx + dy * dy;
  const t = len2 > 0 ? Math.max(0, Math.min(1, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2)) : 0;
  return Math.hypot(p[0] - (a[0] + t * dx), p[1] - (a[1] + t * dy));
}

export const estimateOf = (s) => [s.estimate.x_um, s.estimate.y_um];

/** Drive the bead round the Circle preset from the page until the coils carry current. */
export async function driveCircle(page, server) {
  await page.getByRole('button', { name: 'Circle' }).click();
  await waitFor(async () => (await server.status()).waypoints_um.length === 24, { what: 'circle waypoints' });
  await page.getByRole('button', { name: 'Go', exact: true }).click();
  await waitFor(async () => {
    const s = await server.status();
    return s.mode === 'follow' && s.currents_a.some((a) => Math.abs(a) > 0.1);
  }, { what: 'the coils to carry current' });
}

/**
 * One test: a fresh server and page (operator by default) in the file's shared chromium, or in
 * `browser` when given; the page's errors are checked at the end and a screenshot is saved even
 * when the test fails.
 */
export async function withDashboard(t, name, { viewer = false, extra, browser }, body) {
  const server = await startServer({ extra });
  const context = browser || (await sharedBrowser());
  let opened;
  try {
    opened = await openPage(context, viewer ? server.url : server.operatorUrl);
    await body({ ...opened, server, context });
    await screenshot(opened.page, name);
    opened.assertNoErrors();
  } catch (e) {
    if (opened) {
      await screenshot(opened.page, `${name}-FAILED`).catch(() => {});
      const notices = await opened.page.evaluate(() => window.microsteer.notices.log.map((n) => `${n.kind}: ${n.text}`)).catch(() => []);
      e.message += `\npage notices:\n${notices.join('\n')}\npage errors:\n${opened.errors.join('\n')}`;
    }
    e.message += `\nserver log:\n${server.log.join('').slice(-3000)}`;
    throw e;
  } finally {
    if (opened) await opened.page.close().catch(() => {});
    await server.stop();
    fs.rmSync(server.dir, { recursive: true, force: true });
  }
}
