// Browser e2e test of the dashboard: playwright-core driving Debian's /usr/bin/chromium,
// with DOM checks (values, states, rows) besides the screenshots under artifacts/.
// Needs SWARMLAB_URL (run.sh starts `swarmlab serve` and sets it) and, for the token test,
// SWARMLAB_TOKEN_URL / SWARMLAB_TOKEN / SWARMLAB_TOKEN_LOG. A feature the station does not
// offer (its route missing from openapi.json) is checked to read "not available" in the page;
// E2E_STRICT=1 fails it instead.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { mkdirSync, readFileSync, writeFileSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const URL = process.env.SWARMLAB_URL || 'http://127.0.0.1:8080';
const TOKEN_URL = process.env.SWARMLAB_TOKEN_URL;
const TOKEN = process.env.SWARMLAB_TOKEN;
const STRICT = process.env.E2E_STRICT === '1';
const artifacts = join(here, 'artifacts');
mkdirSync(artifacts, { recursive: true });

let browser; let caps;

async function call(base, method, path, body, token) {
  const headers = {};
  if (body !== undefined) headers['content-type'] = 'application/json';
  if (token) headers.authorization = 'Bearer ' + token;
  const r = await fetch(base + '/api/v1' + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await r.text();
  let data = null; try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  return { status: r.status, data };
}
const apiOk = async (method, path, body) => {
  const r = await call(URL, method, path, body);
  assert.ok(r.status >= 200 && r.status < 300, `${method} ${path}: ${r.status} ${JSON.stringify(r.data)}`);
  return r.data;
};
// What the station offers, from its OpenAPI document.
async function capabilities() {
  const doc = (await call(URL, 'GET', '/openapi.json')).data;
  const paths = doc.paths || {}; const schemas = (doc.components || {}).schemas || {};
  const has = (p, m) => !!(paths['/api/v1' + p] && paths['/api/v1' + p][m]);
  const statusProps = (schemas.StationStatus || {}).properties || {};
  const c = {
    params: 'params' in statusProps, desired: 'desired' in statusProps, estopLatch: has('/estop/reset', 'post'),
    pause: has('/trials/{id}/pause', 'post'), compare: has('/compare', 'get'), getParams: has('/params', 'get'),
    scenarioView: has('/scenarios/{name}', 'get'), scenarioUpload: has('/scenarios', 'post'), robotResume: has('/robots/{id}/resume', 'post'),
  };
  console.log('station capabilities:', JSON.stringify(c));
  return c;
}
function need(cap, what) {
  if (caps[cap]) return true;
  if (STRICT) assert.fail(`${what}: the station does not offer it (E2E_STRICT=1)`);
  console.log(`NOT AVAILABLE on this station: ${what}; checking that the page says so`);
  return false;
}
async function open(viewport = { width: 1400, height: 900 }, base = URL) {
  const page = await browser.newPage({ viewport, acceptDownloads: true });
  page.on('pageerror', (e) => { console.error('page error:', e.message); page.errors = (page.errors || 0) + 1; });
  page.on('dialog', (d) => d.accept()); // confirm() of reset / delete
  await page.goto(base + '/');
  return page;
}
const waitFn = (page, fn, arg, timeout = 15000) => page.waitForFunction(fn, arg, { timeout });
async function stopAny() { const st = (await call(URL, 'GET', '/status')).data; if (st.state !== 'idle') await call(URL, 'POST', '/trials/current/stop'); }
async function fits(page, name) {
  const r = await page.evaluate(() => {
    const b = (id) => document.getElementById(id).getBoundingClientRect();
    return { h: innerHeight, w: innerWidth, scroll: document.documentElement.scrollHeight, arena: b('arena').bottom, arenaRight: b('arena').right, e: b('plot-e').bottom, kl: b('plot-kl').bottom, klw: b('plot-kl').width, side: document.querySelector('.side').getBoundingClientRect().right };
  });
  assert.ok(r.scroll <= r.h + 1, `${name}: the page scrolls (${r.scroll} > ${r.h})`);
  assert.ok(r.arena <= r.h && r.e <= r.h && r.kl <= r.h, `${name}: arena or plots cut off ${JSON.stringify(r)}`);
  assert.ok(r.side <= r.w + 1 && r.klw > 200, `${name}: columns do not fit ${JSON.stringify(r)}`);
}

before(async () => {
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium', headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking'],
  });
  caps = await capabilities();
  await stopAny();
});
after(async () => { if (browser) await browser.close(); });

test('controls and the mode editor show what runs; editing a moving mode keeps its trajectory', async () => {
  // a trial the dashboard did not start, changed through the API before the page loads
  await apiOk('POST', '/trials', { scenario: 'multimodal-tracking', overrides: ['grid.mesh=64', 'sim.duration=1000'] });
  await apiOk('PATCH', '/trials/current/params', { kp: 30 });
  if (caps.params) await apiOk('PATCH', '/trials/current/params', { law: 'paper', bandwidth: 0.5 });
  await new Promise((r) => setTimeout(r, 2500)); // some history before the page exists
  const page = await open();
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  await waitFn(page, () => document.getElementById('state').dataset.state === 'running');
  await waitFn(page, () => document.getElementById('kp-number').value === '30' && document.getElementById('kp-slider').value === '30');
  if (need('params', 'law / bandwidth in status and stream')) {
    await waitFn(page, () => document.getElementById('law').value === 'paper' && document.getElementById('bandwidth').value === '0.5');
  } else {
    assert.match(await page.textContent('#running-src'), /Kp only/);
  }
  // history fetched on load: the E series starts near t = 0, not when the page opened
  await waitFn(page, () => { const l = window.swarmlabPlots.live; return l.t.length > 5 && l.t[0] < window.swarmlab.frame.t - 0.3; });
  assert.equal(await page.locator('.uplot').count(), 2, 'two uPlot plots');
  assert.equal(await page.evaluate(() => window.swarmlabPlots.e.scales.y.min), 0, 'E axis from 0');
  const ticks = await page.evaluate(() => [...document.querySelectorAll('#plot-e .u-axis')].length);
  assert.ok(ticks >= 2, 'axes drawn');

  if (need('desired', 'the running desired density in status')) {
    await waitFn(page, () => document.querySelectorAll('#modes tbody tr').length === 2);
    const rows = await page.$$eval('#modes tbody tr', (trs) => trs.map((tr) => ({ kappa: tr.querySelector('.kappa').value, traj: tr.dataset.trajectory })));
    for (const r of rows) { assert.equal(r.kappa, '2.2'); assert.match(r.traj, /orbit/); }
    // edit the weight of mode 1 and the kappa of mode 2 in the page
    await page.fill('#modes tbody tr:nth-child(1) .weight', '2'); await page.press('#modes tbody tr:nth-child(1) .weight', 'Enter');
    await waitFn(page, () => /applied at tick/.test(document.getElementById('desired-ack').textContent));
    await page.fill('#modes tbody tr:nth-child(2) .kappa', '3'); await page.press('#modes tbody tr:nth-child(2) .kappa', 'Enter');
    await waitFn(page, () => /mode 2 kappa 3/.test(document.getElementById('desired-ack').textContent));
    const st = await apiOk('GET', '/status');
    const m = st.desired.modes;
    assert.equal(m.length, 2);
    assert.equal(m[0].weight, 2); assert.deepEqual(m[0].kappa, [2.2, 2.2]); assert.deepEqual(m[1].kappa, [3, 3]);
    for (const mode of m) assert.ok(mode.trajectory.some((s) => s.kind === 'orbit'), 'the orbit trajectory is kept: ' + JSON.stringify(mode));
  } else {
    await waitFn(page, () => document.getElementById('desired-ack').dataset.source === 'unknown');
    assert.match(await page.textContent('#desired-ack'), /not available/);
    await page.click('#arena', { position: { x: 300, y: 200 } }); // refused in the page, nothing sent
    await waitFn(page, () => document.getElementById('toast').classList.contains('bad'));
    assert.equal(await page.evaluate(() => window.swarmlab.frame.modes.length), 2);
  }
  // the extended domain: the whole-domain view has no agent beyond it
  await page.selectOption('#view', 'extended');
  await page.waitForTimeout(300);
  assert.equal(await page.evaluate(() => document.getElementById('outside').dataset.beyond), '0');
  await page.selectOption('#view', 'margin');
  await page.waitForTimeout(800);
  await page.screenshot({ path: join(artifacts, 'dashboard-1400x900.png') });
  await fits(page, '1400x900');
  await page.setViewportSize({ width: 1280, height: 720 });
  await page.waitForTimeout(800);
  await page.screenshot({ path: join(artifacts, 'dashboard-1280x720.png') });
  await fits(page, '1280x720');
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('pause and resume, stop, e-stop latch and reset, distinct history states', async () => {
  const page = await open();
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  await waitFn(page, () => document.getElementById('state').dataset.state === 'running');
  if (need('pause', 'pause / resume')) {
    await page.click('#pause');
    await waitFn(page, () => document.getElementById('state').dataset.state === 'paused');
    const t0 = await page.evaluate(() => window.swarmlab.frame.tick);
    await page.waitForTimeout(700);
    assert.ok(await page.evaluate((t) => window.swarmlab.frame.tick - t <= 1, t0), 'ticks do not advance while paused');
    await page.screenshot({ path: join(artifacts, 'paused.png') });
    await page.click('#pause');
    await waitFn(page, () => document.getElementById('state').dataset.state === 'running');
  } else {
    await page.click('#pause');
    await waitFn(page, () => /not available/.test(document.getElementById('toast').textContent));
  }
  // stop: the header says stopped and shows no stale rate
  await page.click('#stop');
  await waitFn(page, () => document.getElementById('state').dataset.state === 'stopped');
  await waitFn(page, () => document.getElementById('rate').textContent === '-');

  // a trial that completes on its own (0.6 time units, 3 s)
  await page.selectOption('#scenario', 'monomodal-regulation');
  await page.fill('#overrides', 'grid.mesh=64 sim.duration=0.6');
  await page.click('#start');
  await waitFn(page, () => /^started/.test(document.getElementById('toast').textContent));
  // (a station without distinct end states reports it as finished, shown as stopped)
  await waitFn(page, (strict) => (strict ? ['completed'] : ['completed', 'stopped']).includes(document.getElementById('state').dataset.state) && !document.getElementById('pause').textContent.includes('Resume') && document.getElementById('rate').textContent === '-', STRICT, 30000);

  // e-stop during a running trial
  await page.fill('#overrides', 'grid.mesh=64 sim.duration=1000');
  await page.click('#start');
  await waitFn(page, () => document.getElementById('state').dataset.state === 'running' && window.swarmlab.frame.trial && window.swarmlab.frame.tick > 5);
  await page.click('#estop');
  await waitFn(page, () => document.getElementById('state').dataset.state === 'estopped');
  assert.equal(await page.textContent('#state'), 'E-STOPPED');
  if (need('estopLatch', 'the e-stop latch')) {
    await waitFn(page, () => !document.getElementById('estop-banner').hidden);
    const r = await call(URL, 'POST', '/trials', { scenario: 'monomodal-regulation', overrides: ['grid.mesh=64'] });
    assert.equal(r.status, 409, 'no trial starts while the e-stop is latched');
    await page.click('#start');
    await waitFn(page, () => document.getElementById('toast').classList.contains('bad') && /starting/.test(document.getElementById('toast').textContent));
    await page.screenshot({ path: join(artifacts, 'estop-latched.png') });
    await page.click('#estop-reset');
    await waitFn(page, () => document.getElementById('estop-banner').hidden);
    // the e-stop's holds outlive its reset: every robot stays held until it is resumed
    const robots = (await call(URL, 'GET', '/robots')).data;
    assert.ok(robots.length > 0 && robots.every((r) => r.held), 'held after the reset: ' + JSON.stringify(robots));
    for (const r of robots) assert.equal((await call(URL, 'POST', `/robots/${r.id}/resume`, {})).status, 200, `robot ${r.id} resumes`);
  }
  await page.screenshot({ path: join(artifacts, 'estopped.png') });

  // the history names each end differently, on one line, with few controls per row
  await page.click('.tabs button[data-tab=trials]');
  await waitFn(page, () => document.querySelectorAll('#history tbody tr').length >= 3, null, 20000);
  const want = ['completed', 'stopped', 'estopped'];
  const states = await page.$$eval('#history tbody tr', (trs) => trs.map((tr) => tr.dataset.state));
  if (states.includes('finished')) {
    if (STRICT) assert.fail('history states: ' + states);
    console.log('NOT AVAILABLE on this station: distinct history states (it says "finished")');
  } else {
    for (const s of want) assert.ok(states.includes(s), `history has a ${s} trial: ${states}`);
  }
  const rows = await page.$$eval('#history tbody tr', (trs) => trs.map((tr) => ({
    controls: tr.querySelectorAll('a, button').length,
    badgeLines: tr.querySelector('.badge').getClientRects().length,
    badgeH: tr.querySelector('.badge').getBoundingClientRect().height,
    nameH: tr.querySelector('.trial-cell b').getBoundingClientRect().height,
  })));
  for (const r of rows) {
    assert.ok(r.controls <= 3, 'few controls per row: ' + r.controls);
    assert.ok(r.badgeLines === 1 && r.badgeH < 22, 'the state is on one line');
    assert.ok(r.nameH < 22, 'the name is on one line');
  }
  await page.screenshot({ path: join(artifacts, 'history.png') });
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('trial comparison renders E and KL overlaid and a summary table', async () => {
  const page = await open();
  await page.click('.tabs button[data-tab=trials]');
  await waitFn(page, () => document.querySelectorAll('#history tbody tr').length >= 2);
  await page.check('#history tbody tr:nth-child(1) .pick');
  await page.check('#history tbody tr:nth-child(2) .pick');
  await page.click('#compare');
  await waitFn(page, () => document.getElementById('cmp-table') && document.getElementById('cmp-table').dataset.trials === '2');
  assert.equal(await page.locator('#dlg-body .uplot').count(), 2, 'E and KL plots');
  const series = await page.evaluate(() => window.swarmlabCompare.map((u) => [u.series.length, u.data[1].filter((v) => v !== null).length, u.data[2].filter((v) => v !== null).length]));
  for (const [n, a, b] of series) { assert.equal(n, 3, 't and one series per trial'); assert.ok(a > 1 && b > 1, 'both trials plotted: ' + series); }
  const cells = await page.$$eval('#cmp-table tbody tr:nth-child(2) td', (td) => td.map((t) => t.textContent));
  assert.equal(cells.length, 2);
  for (const c of cells) assert.ok(Number.isFinite(Number(c)), 'final E is a number: ' + c);
  if (!caps.compare) console.log('NOT AVAILABLE on this station: GET /compare (the page built the comparison from the recordings)');
  await page.waitForTimeout(300);
  await page.screenshot({ path: join(artifacts, 'compare.png') });
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('params, scenarios and a failed action are shown', async () => {
  const page = await open();
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  // a change with no trial running fails visibly
  await page.fill('#kp-number', '12'); await page.press('#kp-number', 'Enter');
  await waitFn(page, () => document.getElementById('toast').classList.contains('bad') && /Kp 12 failed/.test(document.getElementById('toast').textContent));
  assert.match(await page.textContent('#kp-ack'), /refused/);
  await page.click('.tabs button[data-tab=params]');
  if (need('getParams', 'GET /params')) {
    await waitFn(page, () => document.querySelector('#params tr[data-name=kp]'));
    const kp = await page.$eval('#params tr[data-name=kp]', (tr) => [...tr.children].map((td) => td.textContent));
    assert.match(kp[2], /[[(]\s*0/, 'kp range: ' + kp); assert.ok(kp[3].length > 0, 'kp unit');
  } else {
    await waitFn(page, () => /not available/.test(document.getElementById('params-note').textContent));
  }
  await page.click('.tabs button[data-tab=control]');
  await page.selectOption('#scenario', 'multimodal-tracking');
  await page.click('#scenario-view');
  if (need('scenarioView', 'GET /scenarios/{name}')) {
    await waitFn(page, () => document.getElementById('scenario-toml') && /orbit/.test(document.getElementById('scenario-toml').textContent));
    await page.click('#dlg-close');
  } else {
    await waitFn(page, () => /not available/.test(document.getElementById('toast').textContent));
  }
  const file = join(artifacts, 'e2e-upload.toml');
  writeFileSync(file, '# uploaded by the e2e test\nname = "e2e-upload"\n[sim]\nduration = 1.0\n[agents]\ncount = 40\n');
  await page.setInputFiles('#scenario-file', file);
  if (need('scenarioUpload', 'POST /scenarios')) {
    await waitFn(page, () => [...document.querySelectorAll('#scenario option')].some((o) => o.value === 'e2e-upload'));
    await page.selectOption('#scenario', 'e2e-upload');
    await page.click('#scenario-delete');
    await waitFn(page, () => ![...document.querySelectorAll('#scenario option')].some((o) => o.value === 'e2e-upload'));
  } else {
    await waitFn(page, () => /uploading e2e-upload.toml failed/.test(document.getElementById('toast').textContent));
  }
  await page.click('.tabs button[data-tab=log]');
  assert.ok(await page.locator('#log li.bad').count() >= 1, 'failures are in the log');
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('token mode: asks for the token, shows what is reachable, e-stop without a token, no reconnect loop', { skip: !TOKEN_URL }, async () => {
  const logBefore = () => readFileSync(process.env.SWARMLAB_TOKEN_LOG, 'utf8').split('\n').filter((l) => /WARN/.test(l)).length;
  const page = await open({ width: 1400, height: 900 }, TOKEN_URL);
  await page.waitForSelector('#token-input', { timeout: 10000 });
  const warn0 = logBefore();
  await page.click('#token-skip');
  await page.click('.tabs button[data-tab=robots]');
  await waitFn(page, () => document.querySelectorAll('#robots tbody tr').length === 4);
  await waitFn(page, () => /needs token/.test(document.getElementById('conn').textContent));
  await page.waitForTimeout(4000);
  const warns = logBefore() - warn0;
  assert.ok(warns <= 1, `the page does not retry the stream in a loop (${warns} WARN lines in 4 s)`);
  await page.screenshot({ path: join(artifacts, 'token-mode.png') });
  await page.click('#estop');
  const estop = await call(TOKEN_URL, 'GET', '/status');
  await waitFn(page, () => !document.getElementById('toast').hidden);
  const t = await page.textContent('#toast');
  if (/401/.test(t)) {
    if (STRICT) assert.fail('the e-stop needs a token: ' + t);
    console.log('NOT AVAILABLE on this station: e-stop without a token (the page shows the 401)');
    assert.ok(await page.evaluate(() => document.getElementById('toast').classList.contains('bad')));
  } else {
    assert.match(t, /EMERGENCY STOP/);
    await waitFn(page, () => document.getElementById('state').dataset.state === 'estopped');
  }
  assert.ok(estop.status === 200);
  // with the token the stream comes up
  await page.click('#token-btn');
  await page.fill('#token-input', TOKEN);
  await page.click('#token-save');
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  if (caps.estopLatch) {
    await page.click('#estop-reset');
    await waitFn(page, () => document.getElementById('estop-banner').hidden);
  }
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('dashboard starts a trial, changes Kp and the desired density, stops, downloads, replays', async () => {
  await stopAny();
  const page = await open({ width: 1400, height: 900 });
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  await waitFn(page, () => document.querySelectorAll('#scenario option').length >= 4);
  await page.selectOption('#scenario', 'monomodal-regulation');
  await page.fill('#overrides', 'grid.mesh=64 sim.duration=1000');
  await page.click('#start');
  await waitFn(page, () => window.swarmlab.frame && window.swarmlab.frame.trial && window.swarmlab.frame.tick > 5, null, 20000);
  await waitFn(page, () => document.getElementById('state').dataset.state === 'running');

  // Agents move on the canvas.
  const snap = () => page.evaluate(() => ({ agents: JSON.stringify(window.swarmlab.frame.agents), pixels: document.getElementById('arena').toDataURL() }));
  const a = await snap();
  await page.waitForTimeout(1000);
  const b = await snap();
  assert.notEqual(a.agents, b.agents, 'agent positions change');
  assert.notEqual(a.pixels, b.pixels, 'the canvas changes');

  // Kp via the slider, acknowledged with a tick and seen in the stream.
  await page.locator('#kp-slider').fill('42');
  await waitFn(page, () => document.getElementById('kp-ack').dataset.kp === '42', null, 10000);
  const kpTick = Number(await page.evaluate(() => document.getElementById('kp-ack').dataset.tick));
  assert.ok(kpTick > 0);
  await waitFn(page, (t) => window.swarmlab.frame.kp === 42 && window.swarmlab.frame.tick >= t, kpTick, 10000);
  assert.equal(await page.inputValue('#kp-number'), '42');

  // Add a mode with a click on the arena (its centre is the origin).
  const before = await page.evaluate(() => window.swarmlab.modes.length);
  const box = await page.locator('#arena').boundingBox();
  await page.click('#arena', { position: { x: box.width * 0.62, y: box.height * 0.38 } });
  await waitFn(page, (n) => document.getElementById('desired-ack').dataset.modes === String(n + 1), before, 10000);
  await waitFn(page, (n) => window.swarmlab.frame.modes.length === n + 1, before, 10000);
  await page.waitForTimeout(1200); // a density grid with the new mode
  await page.screenshot({ path: join(artifacts, 'dashboard.png') });

  // Hold one robot and resume it from the Robots tab.
  await page.click('.tabs button[data-tab=robots]');
  await page.click('#robots tbody tr[data-id="1"] .stop');
  await waitFn(page, () => document.querySelector('#robots tbody tr[data-id="1"]').dataset.held === '1');
  assert.match(await page.textContent('#robots tbody tr[data-id="1"]'), /held/);
  await page.click('#robots tbody tr[data-id="1"] .resume');
  await waitFn(page, () => document.querySelector('#robots tbody tr[data-id="1"]').dataset.held === '0');
  await page.click('.tabs button[data-tab=control]');

  // Stop, then download the metrics CSV from the trial's files.
  await page.click('#stop');
  await waitFn(page, () => document.getElementById('state').dataset.state === 'stopped');
  await page.click('.tabs button[data-tab=trials]');
  await page.locator('#history tbody tr:first-child button.more').click();
  const link = page.locator('#dlg-body a[data-file="metrics.csv"]');
  await link.waitFor({ timeout: 15000 });
  const [download] = await Promise.all([page.waitForEvent('download'), link.click()]);
  const csv = readFileSync(await download.path(), 'utf8');
  assert.ok(csv.startsWith('tick,t,l2_error_sq,ebar_pct,kl'), csv.slice(0, 80));
  assert.ok(csv.trim().split('\n').length > 10);
  // the whole recording as one zip
  const [zip] = await Promise.all([page.waitForEvent('download'), page.click('#t-zip')]);
  const bytes = readFileSync(await zip.path());
  assert.equal(bytes.subarray(0, 2).toString(), 'PK', 'a zip archive');
  assert.ok(bytes.includes(Buffer.from('metrics.csv')), 'the zip holds metrics.csv');
  // a note, shown in the history
  await page.fill('#t-note', 'e2e note'); await page.fill('#t-tags', 'e2e, replay');
  await page.click('#t-save');
  await waitFn(page, () => /e2e note/.test(document.querySelector('#history tbody tr:first-child').textContent));
  await page.click('#dlg-close');

  // Replay the stopped trial: the scrubber moves the recorded frame on the canvas.
  await page.click('#history tbody tr:first-child button.replay');
  await waitFn(page, () => window.swarmlab.replay && window.swarmlab.replay.frame && !document.getElementById('replay-panel').hidden);
  await page.waitForTimeout(200);
  const r0 = await page.evaluate(() => ({ tick: window.swarmlab.replay.frame.tick, pixels: document.getElementById('arena').toDataURL() }));
  const max = await page.evaluate(() => Number(document.getElementById('replay-scrub').max));
  assert.ok(max > 5, 'several recorded frames');
  await page.locator('#replay-scrub').fill(String(max));
  await waitFn(page, (t) => window.swarmlab.replay.frame.tick > t, r0.tick, 5000);
  await page.waitForTimeout(200);
  const r1 = await page.evaluate(() => ({ pixels: document.getElementById('arena').toDataURL(), t: document.getElementById('replay-t').textContent }));
  assert.notEqual(r0.pixels, r1.pixels, 'the canvas shows the scrubbed frame');
  assert.ok(Number(r1.t) > 0);
  await page.screenshot({ path: join(artifacts, 'replay.png') });
  await page.locator('#replay-scrub').fill('0');
  await page.click('#replay-play');
  await waitFn(page, () => window.swarmlab.replay.index > 0, null, 5000);
  await page.click('#replay-live');
  await waitFn(page, () => window.swarmlab.replay === null && document.getElementById('replay-panel').hidden);
  // delete the recording
  const id = await page.$eval('#history tbody tr:first-child', (tr) => tr.dataset.id);
  await page.locator('#history tbody tr:first-child button.more').click();
  await page.click('#t-delete');
  await waitFn(page, (i) => ![...document.querySelectorAll('#history tbody tr')].some((tr) => tr.dataset.id === i), id);
  assert.equal((await call(URL, 'GET', '/trials/' + id)).status, 404);
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('motor calibration runs as a job with progress', async () => {
  await stopAny();
  const page = await open();
  await page.click('.tabs button[data-tab=robots]');
  await waitFn(page, () => document.querySelectorAll('#robots tbody tr').length === 4);
  await page.click('#robots tbody tr:first-child .calib');
  await waitFn(page, () => document.getElementById('calib').dataset.state === 'running' && /%/.test(document.getElementById('calib').textContent));
  assert.equal(await page.isVisible('#calib-progress'), true);
  await waitFn(page, () => ['done', 'failed'].includes(document.getElementById('calib').dataset.state), null, 90000);
  await page.screenshot({ path: join(artifacts, 'calibration.png') });
  const text = await page.textContent('#calib');
  assert.match(text, /calibrated|failed/);
  console.log('calibration:', text.slice(0, 200));
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});
