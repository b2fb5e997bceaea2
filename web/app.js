// swarmlab dashboard core: the API client (every failure is shown, never swallowed), the
// token prompt, the live stream with backoff, the header and station state, tabs, dialogs.
// The other scripts (arena, plots, controls, trials, ops, replay, camera) build on `S`, `api`.
'use strict';

const PI = Math.PI;
const API = '/api/v1';
const $ = (id) => document.getElementById(id);
const S = {
  frame: null, density: null, connected: false, ws: null, wsRetry: 0, wsTimer: null,
  modes: [], selected: -1, drag: null, lastTrial: null, status: null,
  kpApplied: null, desiredApplied: null, frames: 0, replay: null,
  token: localStorage.getItem('swarmlab.token') || '', authRequired: false, streamProtected: false,
  tokenState: 'unknown', // 'unknown' | 'ok' | 'rejected': what the station said of the stored token
  lost: false, // the station does not answer (its status fails): nothing shown is live
  missing: {}, // endpoints that answered 404/405: features shown as "not available"
};
window.swarmlab = S;

const esc = (s) => String(s === null || s === undefined ? '' : s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
const num = (v, d) => (v === null || v === undefined || Number.isNaN(Number(v)) ? '-' : Number(v).toFixed(d));

// ---- feedback: a toast for the latest result and a log of every action ----
let toastTimer = null;
function logLine(kind, text) {
  const li = document.createElement('li'); li.className = kind;
  li.textContent = new Date().toLocaleTimeString() + '  ' + text;
  const log = $('log'); log.prepend(li);
  while (log.children.length > 200) log.lastChild.remove();
  if (kind === 'bad') { const n = log.querySelectorAll('li.bad').length; $('log-count').textContent = '(' + n + ')'; $('log-count').title = n + ' failed action(s)'; $('log-count').className = 'hint bad'; }
}
function toast(kind, text) {
  const t = $('toast'); t.className = 'toast ' + kind; t.textContent = text; t.hidden = false;
  t.dataset.kind = kind;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { t.hidden = true; }, kind === 'bad' ? 9000 : 4000);
  logLine(kind, text);
}
function ok(text) { toast('ok', text); }
function fail(what, e) { toast('bad', what + ' failed: ' + (e && e.message ? e.message : e)); }
window.msg = (text) => { if (text) toast('info', text); }; // used by replay.js / camera.js

class ApiError extends Error {}

// The API client. A 404/405 from a route that does not exist marks the feature missing.
async function api(method, path, body, opts) {
  const o = { method, headers: {} };
  if (body instanceof Blob || typeof body === 'string') { o.body = body; o.headers['content-type'] = (opts && opts.type) || 'text/plain'; }
  else if (body !== undefined) { o.headers['content-type'] = 'application/json'; o.body = JSON.stringify(body); }
  if (S.token) o.headers.authorization = 'Bearer ' + S.token;
  let r;
  try { r = await fetch(API + path, o); } catch (e) { throw new ApiError('the station is unreachable (' + e.message + ')'); }
  if (r.status === 401) { S.authRequired = true; if (S.token) S.tokenState = 'rejected'; needToken(); }
  if (opts && opts.raw && r.ok) return r;
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  if (!r.ok) {
    let d = data && data.detail ? data.detail : (r.status + ' ' + r.statusText);
    if (r.status === 401) d = 'the station needs its API token (401): ' + d;
    const noRoute = (r.status === 404 && typeof d === 'string' && d.startsWith('no route')) || r.status === 405;
    if (noRoute) { S.missing[method + ' ' + path.split('?')[0]] = true; d = 'not available on this station (' + method + ' ' + path.split('?')[0] + ': ' + r.status + ')'; }
    const err = new ApiError(d); err.status = r.status; err.problem = data; err.missing = noRoute; throw err;
  }
  return data;
}

// ---- token: asked for up front when /status says it is required; a stored token is checked
// (POST /token/check changes nothing) and a rejected one stays shown until it is replaced ----
function needToken() {
  S.authRequired = true;
  const b = $('token-btn'); b.hidden = false;
  const view = !S.token ? ['warn', 'token needed'] : S.tokenState === 'rejected' ? ['bad', 'token rejected'] : S.tokenState === 'ok' ? ['ok', 'token ok'] : ['', 'token set'];
  b.className = 'small ' + view[0]; b.textContent = view[1]; b.dataset.state = S.token ? S.tokenState : 'none';
  const banner = $('token-banner');
  banner.hidden = !(S.token && S.tokenState === 'rejected');
}
async function checkToken() {
  if (!S.token) { S.tokenState = 'unknown'; needToken(); return; }
  let r;
  try { r = await fetch(API + '/token/check', { method: 'POST', headers: { authorization: 'Bearer ' + S.token } }); } catch (_) { return; } // unreachable: shown elsewhere
  if (r.status === 204) S.tokenState = 'ok';
  else if (r.status === 401) S.tokenState = 'rejected';
  else if (r.status === 404 || r.status === 405) S.tokenState = 'unknown'; // an older station: learnt from the first refusal
  needToken();
}
function askToken(why) {
  dialog('API token', `<p>${esc(why || 'This station needs its bearer token for changes' + (S.streamProtected ? ' and for the live stream.' : '.'))}</p>
    <p class="hint">Without it you can still watch${S.streamProtected ? ' the status, robots and history (not the live stream)' : ''} and use the EMERGENCY STOP.</p>
    <div class="row"><input id="token-input" type="password" size="30" autocomplete="off" aria-label="API token" value="${esc(S.token)}">
    <button id="token-save">use token</button><button id="token-skip" class="small">continue without</button></div>
    <div id="token-check" class="hint"></div>`);
  $('token-input').focus();
  const save = async () => {
    S.token = $('token-input').value.trim(); localStorage.setItem('swarmlab.token', S.token);
    S.tokenState = 'unknown'; closeDialog();
    await checkToken();
    if (S.tokenState === 'rejected') toast('bad', 'the station rejected this token: changes will fail until it is replaced');
    else ok(S.token ? 'token stored in this browser' : 'token cleared');
    reconnect(); refreshAll();
  };
  $('token-save').onclick = save;
  $('token-input').onkeydown = (ev) => { if (ev.key === 'Enter') save(); };
  $('token-skip').onclick = () => { closeDialog(); toast('info', 'read-only: changes need the token'); };
}
$('token-btn').onclick = () => askToken();
$('token-fix').onclick = () => askToken('The station rejected the stored token. Enter the right one:');

// ---- dialog and tabs ----
function dialog(title, html) { $('dlg-title').textContent = title; $('dlg-body').innerHTML = html; $('overlay').hidden = false; }
function closeDialog() { $('overlay').hidden = true; $('dlg-body').innerHTML = ''; }
$('dlg-close').onclick = closeDialog;
$('overlay').onclick = (ev) => { if (ev.target === $('overlay')) closeDialog(); };
document.addEventListener('keydown', (ev) => { if (ev.key === 'Escape' && !$('overlay').hidden) closeDialog(); });
function showTab(name) {
  document.querySelectorAll('.tabs button').forEach((b) => b.classList.toggle('on', b.dataset.tab === name));
  document.querySelectorAll('.tab').forEach((t) => { t.hidden = t.id !== 'tab-' + name; });
  if (name === 'params' && window.refreshParams) window.refreshParams();
  if (name === 'sweeps' && window.refreshSweeps) window.refreshSweeps();
}
document.querySelectorAll('.tabs button').forEach((b) => { b.onclick = () => showTab(b.dataset.tab); });

// ---- stream: reconnects with backoff (1 s doubling to 30 s); not at all while a protected
// stream has no token ----
function connect() {
  clearTimeout(S.wsTimer); S.wsTimer = null;
  if (S.streamProtected && !S.token) { setConn('bad', 'stream: needs token'); return; }
  if (S.streamProtected && S.tokenState === 'rejected') { setConn('bad', 'stream: token rejected'); return; }
  const q = S.token ? '?token=' + encodeURIComponent(S.token) : '';
  let ws;
  try { ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + API + '/stream' + q); } catch (e) { setConn('bad', 'stream: ' + e.message); return; }
  S.ws = ws;
  let opened = false;
  ws.onopen = () => { opened = true; S.connected = true; S.wsRetry = 0; setConn('ok', 'stream: live'); refreshAll(); };
  ws.onclose = async () => {
    if (S.ws !== ws) return;
    S.connected = false; S.ws = null;
    if (!opened && S.authRequired && !S.token) { // refused: the stream needs the token; no retry loop
      S.streamProtected = true; setConn('bad', 'stream: needs token'); return;
    }
    if (!opened && S.authRequired && S.token) { // refused with a token: is it the token?
      await checkToken();
      if (S.tokenState === 'rejected') { S.streamProtected = true; setConn('bad', 'stream: token rejected'); return; }
    }
    const wait = Math.min(30, 2 ** S.wsRetry); S.wsRetry++;
    setConn('bad', 'stream: retry in ' + wait + ' s');
    refreshStatus();
    S.wsTimer = setTimeout(connect, wait * 1000);
  };
  ws.onerror = () => { try { ws.close(); } catch (_) { /* onclose retries */ } };
  ws.onmessage = (ev) => {
    let f; try { f = JSON.parse(ev.data); } catch (_) { return; }
    if (f.type !== 'frame') return;
    if (f.density) S.density = f.density;
    if (f.trial && f.trial !== S.lastTrial) { S.lastTrial = f.trial; onNewTrial(f.trial); }
    if (f.trial && window.plotPush && !f.paused) window.plotPush(f);
    S.frame = f; S.frames++;
    if (window.controlsFromFrame) window.controlsFromFrame(f);
    header();
  };
}
function reconnect() { if (S.ws) { const w = S.ws; S.ws = null; try { w.close(); } catch (_) { /* replaced */ } } S.wsRetry = 0; connect(); }
function setConn(kind, text) { $('conn').className = 'pill ' + kind; $('conn').textContent = text; }

function onNewTrial(id) {
  if (window.plotReset) window.plotReset(id);
  if (window.resetAcks) window.resetAcks(id); // the last trial's "applied" lines are not this one's
  if (window.loadRunningSpec) window.loadRunningSpec();
}

// ---- station state: idle | running | paused | ended: completed | stopped | estopped | failed ----
function trialState() {
  const st = S.status;
  if (S.lost) return 'lost';
  if (!st) return 'idle';
  if (st.estop && st.estop.latched) return 'estopped';
  if (st.state === 'running' && (st.paused || (S.frame && S.frame.paused))) return 'paused';
  if (st.state === 'running' || st.state === 'paused') return st.state;
  return S.endedAs || 'idle';
}
function header() {
  const f = S.frame; const state = trialState(); const live = state === 'running' || state === 'paused';
  const el = $('state'); el.textContent = state === 'estopped' ? 'E-STOPPED' : state === 'lost' ? 'STATION LOST' : state; el.dataset.state = state;
  el.className = 'pill st-' + state;
  $('trial-id').textContent = S.lost ? '-' : (S.status && S.status.trial) || (live && f && f.trial) || '-';
  $('tick').textContent = live && f ? f.tick : '-';
  $('time').textContent = live && f ? f.t.toFixed(2) + ' s' : '-';
  $('rate').textContent = live && f && state === 'running' ? f.tick_rate_hz.toFixed(1) + ' Hz' : (state === 'paused' ? 'paused' : '-');
  if (S.status) { $('overruns').textContent = live ? S.status.overruns : '-'; $('clients').textContent = S.lost ? '-' : S.status.clients; }
  const pause = $('pause'); pause.disabled = !live; pause.textContent = state === 'paused' ? 'Resume' : 'Pause';
  const est = S.status && S.status.estop;
  $('estop-banner').hidden = !(est && est.latched);
  if (est && est.latched) {
    $('estop-detail').textContent = [est.since_ms ? 'since ' + new Date(est.since_ms).toLocaleTimeString() : '', est.peer ? 'from ' + est.peer : '']
      .filter(Boolean).join(', ') + ' — robots held; no trial can start until it is reset';
  }
}

async function refreshStatus() {
  let st; const seq = S.actionSeq || 0;
  try { st = await api('GET', '/status'); } catch (e) {
    // nothing the page shows is live now: no running state, no rate, a frozen arena marked so
    if (!S.lost) logLine('bad', 'station unreachable: ' + e.message);
    S.lost = true; setConn('bad', 'station unreachable'); header(); return;
  }
  if (S.lost) { S.lost = false; logLine('ok', 'station reachable again'); }
  if ((S.actionSeq || 0) !== seq) return; // asked before a start / stop / e-stop of this page: stale
  const was = S.status && S.status.state !== 'idle' ? S.status.trial : null;
  S.status = st;
  S.streamProtected = S.streamProtected || !!st.stream_protected; // or learnt from a refused stream
  if (st.auth_required) { S.authRequired = true; if (S.token && S.tokenState === 'unknown' && !S.checking) { S.checking = true; checkToken().finally(() => { S.checking = false; }); } needToken(); }
  if (st.auth_required && !S.token && !S.asked) { S.asked = true; askToken(); }
  if (st.state === 'running') S.endedAs = null;
  else if (was && !S.endedAs) { // ended while we watched: how (completed, stopped, e-stopped, failed)
    S.endedAs = 'ended';
    api('GET', '/trials/' + encodeURIComponent(was)).then((d) => {
      if (S.endedAs !== 'ended') return;
      S.endedAs = d.state === 'running' || d.state === 'paused' ? null : d.state === 'finished' ? 'stopped' : d.state; header();
    })
      .catch(() => { if (S.endedAs === 'ended') S.endedAs = 'stopped'; });
  }
  if (st.state !== 'running' && S.frame) S.frame.trial = null;
  if (window.controlsFromStatus) window.controlsFromStatus(st);
  if (window.robotsFrom) window.robotsFrom(st.robots || []);
  if (window.calibFromStatus) window.calibFromStatus(st);
  header();
  if (!S.connected && !S.wsTimer && !S.ws) connect();
}
async function refreshScenarios() {
  try {
    const list = await api('GET', '/scenarios'); const sel = $('scenario'); const keep = sel.value;
    sel.innerHTML = '';
    for (const s of list) {
      const o = document.createElement('option'); o.value = s.name;
      o.textContent = s.name + (s.source === 'uploaded' || s.uploaded ? ' (uploaded)' : '');
      o.title = (s.description || '') + ` — ${s.agents} agents, ${s.duration} s`; sel.appendChild(o);
    }
    if (keep && list.some((s) => s.name === keep)) sel.value = keep;
  } catch (e) { fail('listing the scenarios', e); }
}
function refreshAll() {
  refreshStatus(); refreshScenarios();
  if (window.refreshHistory) window.refreshHistory();
}

// The height of the header and the banners under it, for the arena's size (style.css).
function watchChrome() {
  const parts = [document.querySelector('header'), $('token-banner'), $('estop-banner')];
  const set = () => document.documentElement.style.setProperty('--chrome-h', parts.reduce((h, el) => h + el.offsetHeight, 0) + 'px');
  const ro = new ResizeObserver(set); parts.forEach((el) => ro.observe(el)); set();
}

function boot() {
  watchChrome();
  refreshAll();
  setInterval(refreshStatus, 2000); // open GETs: status and robots stay current without the stream
  setInterval(() => { if (window.refreshHistory) window.refreshHistory(); }, 5000);
}
