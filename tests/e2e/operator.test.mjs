// Browser e2e tests of what an operator relies on at any window size and in bad states: the
// emergency stop in view and clickable at 390x844 up to 1920x1080 (with Pause and Stop
// reachable), a station that dies, a wrong token, sweeps appearing live and started from the
// page, messages that belong to one trial, and a replay that fails. Screenshots under
// artifacts/. run.sh starts the stations (SWARMLAB_URL, SWARMLAB_TOKEN_URL) and passes
// SWARMLAB_BIN, from which the station-lost test starts and kills a station of its own.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { createServer } from 'node:net';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { URL, TOKEN_URL, TOKEN, artifacts, call, apiOk, launch, openPage, waitFn, stopAny } from './helpers.mjs';

let browser;
before(async () => { browser = await launch(); await stopAny(); });
after(async () => { if (browser) await browser.close(); });

// The element of `id` is inside the window and is what a click at its centre hits.
async function reachable(page, id) {
  return page.evaluate((id) => {
    const el = document.getElementById(id); const b = el.getBoundingClientRect();
    const x = b.left + b.width / 2; const y = b.top + b.height / 2;
    const hit = document.elementFromPoint(x, y);
    return { inView: b.top >= 0 && b.left >= 0 && b.bottom <= innerHeight && b.right <= innerWidth && b.width > 0, hit: !!hit && (hit === el || el.contains(hit)), box: [b.left, b.top, b.right, b.bottom].map(Math.round), win: [innerWidth, innerHeight] };
  }, id);
}

async function estopAt(page, name, base, token) {
  const r = await reachable(page, 'estop');
  assert.ok(r.inView && r.hit, `${name}: the e-stop is not in view or covered: ${JSON.stringify(r)}`);
  await page.screenshot({ path: join(artifacts, `estop-${name}.png`) });
  // scrolled to the end of the page it is still in view
  await page.evaluate(() => window.scrollTo(0, document.documentElement.scrollHeight));
  const end = await reachable(page, 'estop');
  assert.ok(end.inView && end.hit, `${name}: the e-stop leaves the view when the page scrolls: ${JSON.stringify(end)}`);
  await page.click('#estop', { timeout: 3000 }); // no scrolling needed: it is in view
  await waitFn(page, () => document.getElementById('state').dataset.state === 'estopped');
  assert.equal((await call(base, 'GET', '/status')).data.estop.latched, true, `${name}: the click latched the e-stop`);
  await apiOk('POST', '/estop/reset', undefined, base, token);
}

test('the e-stop is in view and clickable at every window size; Pause and Stop are reachable', async () => {
  for (const [w, h] of [[390, 844], [800, 600], [1024, 768], [1920, 1080]]) {
    const name = `${w}x${h}`;
    await apiOk('POST', '/trials', { scenario: 'monomodal-regulation', overrides: ['grid.mesh=64', 'sim.duration=1000'] });
    const page = await openPage(browser, { width: w, height: h });
    await page.waitForSelector('#conn.ok', { timeout: 15000 });
    await waitFn(page, () => document.getElementById('state').dataset.state === 'running');
    for (const id of ['pause', 'stop']) {
      await page.locator('#' + id).scrollIntoViewIfNeeded();
      const r = await reachable(page, id);
      assert.ok(r.inView && r.hit, `${name}: ${id} cannot be brought into view: ${JSON.stringify(r)}`);
    }
    await page.evaluate(() => window.scrollTo(0, 0));
    await estopAt(page, name, URL);
    assert.ok(!page.errors, `${name}: no page errors`);
    await page.close();
  }
});

test('with a token at 1280x720 the e-stop is in view over the token prompt and after it', { skip: !TOKEN_URL }, async () => {
  const page = await openPage(browser, { width: 1280, height: 720 }, TOKEN_URL);
  await page.waitForSelector('#token-input', { timeout: 10000 });
  await estopAt(page, '1280x720-token-prompt', TOKEN_URL, TOKEN);
  await page.click('#token-skip');
  await page.waitForTimeout(500);
  await estopAt(page, '1280x720-token', TOKEN_URL, TOKEN);
  await page.close();
});

test('a wrong token is shown, stays shown, and the stream does not retry in a loop', { skip: !TOKEN_URL }, async () => {
  const warns = () => readFileSync(process.env.SWARMLAB_TOKEN_LOG, 'utf8').split('\n').filter((l) => /WARN/.test(l)).length;
  const page = await openPage(browser, { width: 1400, height: 900 }, TOKEN_URL, () => localStorage.setItem('swarmlab.token', 'not-the-token'));
  await waitFn(page, () => document.getElementById('token-btn').dataset.state === 'rejected');
  const w0 = warns();
  await page.waitForTimeout(5000); // two status refreshes later it still says so
  const st = await page.evaluate(() => ({ btn: document.getElementById('token-btn').textContent, cls: document.getElementById('token-btn').className, banner: !document.getElementById('token-banner').hidden, conn: document.getElementById('conn').textContent }));
  assert.equal(st.btn, 'token rejected'); assert.match(st.cls, /\bbad\b/); assert.ok(st.banner, 'the banner stays');
  assert.match(st.conn, /token rejected/, 'the stream says why it is down: ' + st.conn);
  assert.ok(warns() - w0 <= 1, `no retry loop: ${warns() - w0} WARN lines in 5 s`);
  await page.screenshot({ path: join(artifacts, 'token-rejected.png') });
  await page.click('#token-fix');
  await page.fill('#token-input', TOKEN);
  await page.click('#token-save');
  await waitFn(page, () => document.getElementById('token-btn').dataset.state === 'ok' && document.getElementById('token-banner').hidden);
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

function freePort() {
  return new Promise((resolve, reject) => {
    const s = createServer(); s.unref(); s.on('error', reject);
    s.listen(0, '127.0.0.1', () => { const { port } = s.address(); s.close(() => resolve(port)); });
  });
}

test('a station that dies: the header clears running and the rate, the arena says so', { skip: !process.env.SWARMLAB_BIN }, async () => {
  const port = await freePort(); const data = mkdtempSync(join(tmpdir(), 'swarmlab-lost-'));
  const base = `http://127.0.0.1:${port}`;
  const child = spawn(process.env.SWARMLAB_BIN, ['serve', '--idle', '--bind', `127.0.0.1:${port}`, '--scenarios', process.env.SWARMLAB_SCENARIOS,
    '--set', `station.data_root="${data}"`, '--set', 'station.listen="127.0.0.1:0"', '--set', 'robots.ids=[]', '--set', 'robots.initial=[]'], { stdio: 'ignore' });
  try {
    for (let i = 0; i < 150; i++) { try { if ((await call(base, 'GET', '/health')).status === 200) break; } catch (_) { /* not up yet */ } await new Promise((r) => setTimeout(r, 100)); }
    await apiOk('POST', '/trials', { scenario: 'monomodal-regulation', overrides: ['grid.mesh=64', 'sim.duration=1000'] }, base);
    const page = await openPage(browser, { width: 1400, height: 900 }, base);
    await page.waitForSelector('#conn.ok', { timeout: 15000 });
    await waitFn(page, () => document.getElementById('state').dataset.state === 'running' && / Hz$/.test(document.getElementById('rate').textContent));
    child.kill('SIGKILL');
    await waitFn(page, () => document.getElementById('state').dataset.state === 'lost', null, 20000);
    const h = await page.evaluate(() => ({ state: document.getElementById('state').textContent, rate: document.getElementById('rate').textContent, tick: document.getElementById('tick').textContent, conn: document.getElementById('conn').textContent, pause: document.getElementById('pause').disabled }));
    assert.deepEqual([h.rate, h.tick, h.pause], ['-', '-', true], JSON.stringify(h));
    assert.match(h.state, /STATION LOST/); assert.match(h.conn, /unreachable|retry/);
    await page.screenshot({ path: join(artifacts, 'station-lost.png') });
    const r = await reachable(page, 'estop');
    assert.ok(r.inView && r.hit, 'the e-stop stays in view');
    await page.close();
  } finally {
    child.kill('SIGKILL');
    rmSync(data, { recursive: true, force: true });
  }
});

test('sweeps: one started elsewhere appears live, the page starts one, the status column is in view', async () => {
  await stopAny();
  const page = await openPage(browser, { width: 1280, height: 720 });
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  await page.click('.tabs button[data-tab=sweeps]');
  const before = Number(await page.evaluate(() => document.getElementById('sweeps-card').dataset.sweeps || 0));
  const small = ['sim.duration=0.3', 'grid.mesh=32', 'agents.count=30'];
  const started = await call(URL, 'POST', '/sweeps', { scenario: 'monomodal-regulation', vary: ['control.kp=10,20'], set: small });
  assert.equal(started.status, 202, JSON.stringify(started.data));
  await waitFn(page, (n) => Number(document.getElementById('sweeps-card').dataset.sweeps) === n + 1, before, 15000);
  await page.selectOption('#sweep-pick', started.data.id);
  await waitFn(page, () => document.getElementById('sweep-info').dataset.done === '2', null, 60000);
  // one from the page
  await page.fill('#sweep-vary', 'control.kp=5,15,25');
  await page.fill('#sweep-set', small.join(' '));
  await page.click('#sweep-start');
  await waitFn(page, () => /trials started/.test(document.getElementById('sweep-ack').textContent));
  await waitFn(page, () => document.getElementById('sweep-info').dataset.trials === '3' && document.getElementById('sweep-info').dataset.done === '3', null, 90000);
  const rows = await page.$$eval('#sweep-rows tbody tr', (trs) => trs.map((tr) => tr.dataset.status));
  assert.deepEqual(rows, ['done', 'done', 'done']);
  const status = await page.$$eval('#sweep-rows tbody tr td:nth-child(2)', (tds) => tds.map((td) => { const b = td.getBoundingClientRect(); const box = td.closest('.sweep-table').getBoundingClientRect(); return b.right <= Math.min(box.right, innerWidth) + 1; }));
  assert.ok(status.every(Boolean), 'the status column is in view');
  await page.screenshot({ path: join(artifacts, 'sweeps.png') });
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});

test('messages belong to their trial; a failed replay is reported', async () => {
  await stopAny();
  const page = await openPage(browser, { width: 1400, height: 900 });
  await page.waitForSelector('#conn.ok', { timeout: 15000 });
  await page.selectOption('#scenario', 'monomodal-regulation');
  await page.fill('#overrides', 'grid.mesh=64 sim.duration=1000');
  await page.click('#start');
  await waitFn(page, () => document.getElementById('state').dataset.state === 'running' && window.swarmlab.frame && window.swarmlab.frame.trial);
  const first = await page.evaluate(() => window.swarmlab.frame.trial);
  await page.fill('#kp-number', '25'); await page.press('#kp-number', 'Enter');
  await waitFn(page, () => /Kp 25 applied/.test(document.getElementById('kp-ack').textContent));
  await page.click('#stop');
  await waitFn(page, () => document.getElementById('state').dataset.state === 'stopped');
  await page.click('#start');
  await waitFn(page, (id) => window.swarmlab.frame && window.swarmlab.frame.trial && window.swarmlab.frame.trial !== id, first, 20000);
  await page.waitForTimeout(500);
  const ack = await page.textContent('#kp-ack');
  assert.ok(!/25/.test(ack), 'the last trial\'s "Kp 25 applied" is gone: ' + ack);
  assert.notEqual(await page.inputValue('#kp-number'), '25', 'Kp shows the new trial\'s value');
  await page.click('#stop');
  // a replay that cannot be loaded says so
  await page.evaluate(() => window.replayTrial('no-such-trial'));
  await waitFn(page, () => document.getElementById('toast').classList.contains('bad') && /replaying no-such-trial failed/.test(document.getElementById('toast').textContent));
  assert.ok(await page.evaluate(() => document.getElementById('replay-panel').hidden), 'no empty replay panel');
  await page.screenshot({ path: join(artifacts, 'replay-failed.png') });
  assert.ok(!page.errors, 'no page errors');
  await page.close();
});
