// Shared by the e2e test files: the stations run.sh started (SWARMLAB_URL, SWARMLAB_TOKEN_URL,
// SWARMLAB_TOKEN), the API client, Debian's chromium through playwright-core, page helpers.
import assert from 'node:assert/strict';
import { mkdirSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
export const URL = process.env.SWARMLAB_URL || 'http://127.0.0.1:8080';
export const TOKEN_URL = process.env.SWARMLAB_TOKEN_URL;
export const TOKEN = process.env.SWARMLAB_TOKEN;
export const STRICT = process.env.E2E_STRICT === '1';
export const artifacts = join(here, 'artifacts');
mkdirSync(artifacts, { recursive: true });

export async function call(base, method, path, body, token) {
  const headers = {};
  if (body !== undefined) headers['content-type'] = 'application/json';
  if (token) headers.authorization = 'Bearer ' + token;
  const r = await fetch(base + '/api/v1' + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await r.text();
  let data = null; try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  return { status: r.status, data };
}
export const apiOk = async (method, path, body, base = URL, token) => {
  const r = await call(base, method, path, body, token);
  assert.ok(r.status >= 200 && r.status < 300, `${method} ${path}: ${r.status} ${JSON.stringify(r.data)}`);
  return r.data;
};
export async function launch() {
  return chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium', headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking'],
  });
}
// A page on `base`, its JavaScript errors counted in page.errors, confirm() accepted.
export async function openPage(browser, viewport = { width: 1400, height: 900 }, base = URL, init) {
  const page = await browser.newPage({ viewport, acceptDownloads: true });
  page.on('pageerror', (e) => { console.error('page error:', e.message); page.errors = (page.errors || 0) + 1; });
  page.on('dialog', (d) => d.accept()); // confirm() of reset / delete
  if (init) await page.addInitScript(init);
  await page.goto(base + '/');
  return page;
}
export const waitFn = (page, fn, arg, timeout = 15000) => page.waitForFunction(fn, arg, { timeout });
export async function stopAny(base = URL, token) {
  const st = (await call(base, 'GET', '/status')).data;
  if (st.state !== 'idle') await call(base, 'POST', '/trials/current/stop', undefined, token);
}
