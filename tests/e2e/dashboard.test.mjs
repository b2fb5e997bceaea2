// Browser e2e test of the dashboard: playwright-core driving Debian's /usr/bin/chromium.
// Needs SWARMLAB_URL (run.sh starts `swarmlab serve` and sets it).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { mkdirSync, readFileSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const URL = process.env.SWARMLAB_URL || 'http://127.0.0.1:8080';
const artifacts = join(here, 'artifacts');
mkdirSync(artifacts, { recursive: true });

test('dashboard starts a trial, changes Kp and the desired density, stops, downloads, replays', async () => {
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking'],
  });
  try {
    const page = await browser.newPage({ viewport: { width: 1400, height: 1000 }, acceptDownloads: true });
    page.on('pageerror', (e) => console.error('page error:', e.message));
    await page.goto(URL + '/');
    await page.waitForSelector('#conn.ok', { timeout: 15000 });
    await page.waitForFunction(() => document.querySelectorAll('#scenario option').length >= 4);
    await page.selectOption('#scenario', 'monomodal-regulation');
    await page.fill('#overrides', 'grid.mesh=64 sim.duration=1000');
    await page.click('#start');
    await page.waitForFunction(() => window.swarmlab.frame && window.swarmlab.frame.trial && window.swarmlab.frame.tick > 5, null, { timeout: 20000 });
    await page.waitForFunction(() => document.getElementById('state').textContent === 'running');

    // Agents move on the canvas.
    const snap = () => page.evaluate(() => ({
      agents: JSON.stringify(window.swarmlab.frame.agents),
      pixels: document.getElementById('arena').toDataURL(),
    }));
    const a = await snap();
    await page.waitForTimeout(1000);
    const b = await snap();
    assert.notEqual(a.agents, b.agents, 'agent positions change');
    assert.notEqual(a.pixels, b.pixels, 'the canvas changes');

    // Kp via the slider, acknowledged with a tick and seen in the stream.
    await page.locator('#kp-slider').fill('42');
    await page.waitForFunction(() => document.getElementById('kp-ack').dataset.kp === '42', null, { timeout: 10000 });
    const kpTick = Number(await page.evaluate(() => document.getElementById('kp-ack').dataset.tick));
    assert.ok(kpTick > 0);
    await page.waitForFunction((t) => window.swarmlab.frame.kp === 42 && window.swarmlab.frame.tick >= t, kpTick, { timeout: 10000 });
    assert.equal(await page.inputValue('#kp-number'), '42');

    // Add a mode with a click on the arena.
    const before = await page.evaluate(() => window.swarmlab.modes.length);
    await page.click('#arena', { position: { x: 480, y: 160 } });
    await page.waitForFunction((n) => document.getElementById('desired-ack').dataset.modes === String(n + 1), before, { timeout: 10000 });
    await page.waitForFunction((n) => window.swarmlab.frame.modes.length === n + 1, before, { timeout: 10000 });
    await page.waitForTimeout(1200); // let a density grid with the new mode arrive
    await page.screenshot({ path: join(artifacts, 'dashboard.png'), fullPage: true });

    // Stop, then download the metrics CSV from the history.
    await page.click('#stop');
    await page.waitForFunction(() => document.getElementById('state').textContent === 'idle', null, { timeout: 15000 });
    const link = page.locator('#history tbody tr:first-child a[data-file="metrics.csv"]');
    await link.waitFor({ timeout: 15000 });
    const [download] = await Promise.all([page.waitForEvent('download'), link.click()]);
    const csv = readFileSync(await download.path(), 'utf8');
    assert.ok(csv.startsWith('tick,t,l2_error_sq,ebar_pct,kl'), csv.slice(0, 80));
    assert.ok(csv.trim().split('\n').length > 10);

    // Replay the stopped trial: the scrubber moves the recorded frame on the canvas.
    await page.click('#history tbody tr:first-child button.replay');
    await page.waitForFunction(() => window.swarmlab.replay && window.swarmlab.replay.frame && !document.getElementById('replay-panel').hidden, null, { timeout: 15000 });
    await page.waitForTimeout(200); // a drawn frame
    const r0 = await page.evaluate(() => ({ tick: window.swarmlab.replay.frame.tick, pixels: document.getElementById('arena').toDataURL() }));
    const max = await page.evaluate(() => Number(document.getElementById('replay-scrub').max));
    assert.ok(max > 5, 'several recorded frames');
    await page.locator('#replay-scrub').fill(String(max));
    await page.waitForFunction((t) => window.swarmlab.replay.frame.tick > t, r0.tick, { timeout: 5000 });
    await page.waitForTimeout(200);
    const r1 = await page.evaluate(() => ({ tick: window.swarmlab.replay.frame.tick, pixels: document.getElementById('arena').toDataURL(), t: document.getElementById('replay-t').textContent }));
    assert.notEqual(r0.pixels, r1.pixels, 'the canvas shows the scrubbed frame');
    assert.ok(Number(r1.t) > 0);
    await page.screenshot({ path: join(artifacts, 'replay.png'), fullPage: true });
    // Play from the start, then back to the live view.
    await page.locator('#replay-scrub').fill('0');
    await page.click('#replay-play');
    await page.waitForFunction(() => window.swarmlab.replay.index > 0, null, { timeout: 5000 });
    await page.click('#replay-live');
    await page.waitForFunction(() => window.swarmlab.replay === null && document.getElementById('replay-panel').hidden);
  } finally {
    await browser.close();
  }
});
