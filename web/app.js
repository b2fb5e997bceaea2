// swarmlab dashboard: talks to /api/v1 and the /api/v1/stream WebSocket; no build step.
'use strict';

const PI = Math.PI;
const API = '/api/v1';
const $ = (id) => document.getElementById(id);
const S = {
  frame: null, density: null, connected: false, ws: null,
  modes: [], selected: -1, drag: null,
  series: { t: [], e: [], kl: [] }, lastTrial: null,
  kpApplied: null, desiredApplied: null, frames: 0,
  token: localStorage.getItem('swarmlab.token') || '', authRequired: false,
};
window.swarmlab = S;

function msg(text) { $('msg').textContent = text || ''; }

// ---- bearer token: shown when /status reports auth_required or a request gets a 401 ----
function showAuth(required) {
  S.authRequired = S.authRequired || required;
  $('auth').hidden = !S.authRequired;
  $('token').value = S.token;
}
$('token').onchange = () => {
  S.token = $('token').value.trim();
  localStorage.setItem('swarmlab.token', S.token);
  if (S.ws) { try { S.ws.close(); } catch (_) { /* reconnects in onclose */ } }
};

async function api(method, path, body) {
  const opts = { method, headers: {} };
  if (body !== undefined) { opts.headers['content-type'] = 'application/json'; opts.body = JSON.stringify(body); }
  if (S.token && method !== 'GET') opts.headers.authorization = 'Bearer ' + S.token;
  const r = await fetch(API + path, opts);
  if (r.status === 401) showAuth(true);
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  if (!r.ok) {
    const d = data && data.detail ? data.detail : (r.status + ' ' + r.statusText);
    msg(d);
    const err = new Error(d); err.status = r.status; err.problem = data; throw err;
  }
  return data;
}

// ---- coordinates ----
const arena = $('arena');
const ctx = arena.getContext('2d');
function toPx(x, y) { return [(x + PI) / (2 * PI) * arena.width, arena.height - (y + PI) / (2 * PI) * arena.height]; }
function toWorld(px, py) { return [px / arena.width * 2 * PI - PI, (arena.height - py) / arena.height * 2 * PI - PI]; }
function wrap(x) { return ((x + PI) % (2 * PI) + 2 * PI) % (2 * PI) - PI; }

// ---- heatmap ----
const heat = document.createElement('canvas');
function colour(v) { // dark blue -> teal -> yellow
  const a = Math.max(0, Math.min(1, v));
  return [Math.round(20 + 235 * a * a), Math.round(20 + 200 * Math.sqrt(a)), Math.round(60 + 90 * (1 - a))];
}
function renderHeat() {
  const d = S.density; const which = $('heatmap').value;
  if (!d || which === 'off') return false;
  const f = which === 'desired' ? d.desired : d.estimated;
  const n = d.n; heat.width = n; heat.height = n;
  const hctx = heat.getContext('2d');
  const img = hctx.createImageData(n, n);
  let max = 1e-12; for (const v of d.desired) max = Math.max(max, v); for (const v of d.estimated) max = Math.max(max, v);
  for (let i = 0; i < n; i++) for (let j = 0; j < n; j++) {
    // value [i*n+j]: x index i, y index j; canvas row n-1-j, column i
    const c = colour(f[i * n + j] / max); const k = ((n - 1 - j) * n + i) * 4;
    img.data[k] = c[0]; img.data[k + 1] = c[1]; img.data[k + 2] = c[2]; img.data[k + 3] = 255;
  }
  hctx.putImageData(img, 0, 0);
  return true;
}

function draw() {
  ctx.fillStyle = '#000'; ctx.fillRect(0, 0, arena.width, arena.height);
  if (!S.replay && renderHeat()) { ctx.imageSmoothingEnabled = true; ctx.drawImage(heat, 0, 0, arena.width, arena.height); }
  const f = S.replay ? S.replay.frame : S.frame; // replay.js sets S.replay

  if (f) {
    ctx.fillStyle = '#fff';
    for (const a of f.agents) {
      const [px, py] = toPx(a[0], a.length > 1 ? a[1] : 0);
      ctx.beginPath(); ctx.arc(px, py, 3, 0, 2 * PI); ctx.fill();
    }
    ctx.fillStyle = '#ffcc00';
    for (const r of f.references) { const [px, py] = toPx(r.x, r.y); ctx.fillRect(px - 3, py - 3, 6, 6); }
    for (const r of f.robots) {
      const [px, py] = toPx(r.x, r.y);
      ctx.save(); ctx.translate(px, py); ctx.rotate(-r.theta);
      ctx.fillStyle = '#29a3ff'; ctx.fillRect(-12, -8, 24, 16);
      ctx.fillStyle = '#fff'; ctx.fillRect(8, -3, 4, 6);
      ctx.restore();
      ctx.fillStyle = '#fff'; ctx.font = '12px sans-serif'; ctx.fillText(r.id, px + 14, py - 10);
    }
    ctx.strokeStyle = 'rgba(255,120,120,0.9)';
    for (const m of f.modes) { const [px, py] = toPx(m[0], m.length > 1 ? m[1] : 0); ctx.beginPath(); ctx.arc(px, py, 6, 0, 2 * PI); ctx.stroke(); }
  }
  if (!S.replay) S.modes.forEach((m, i) => {
    const [px, py] = toPx(m.mean[0], m.mean[1]);
    ctx.strokeStyle = i === S.selected ? '#00ff90' : '#ff4da6'; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(px - 9, py); ctx.lineTo(px + 9, py); ctx.moveTo(px, py - 9); ctx.lineTo(px, py + 9); ctx.stroke();
    ctx.lineWidth = 1;
  });
  const ser = S.replay ? S.replay.series : S.series; const cursor = S.replay ? S.replay.frame.t : null;
  plot($('plot-e'), ser.t, ser.e, '#6fd1ff', cursor);
  plot($('plot-kl'), ser.t, ser.kl, '#ffb86f', cursor);
  requestAnimationFrame(draw);
}

function plot(cv, t, y, color, cursor) {
  const c = cv.getContext('2d');
  c.fillStyle = '#0b0d10'; c.fillRect(0, 0, cv.width, cv.height);
  if (y.length < 2) return;
  let lo = Infinity, hi = -Infinity; for (const v of y) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (hi - lo < 1e-12) { hi = lo + 1; }
  const t0 = t[0], t1 = t[t.length - 1] || 1;
  c.strokeStyle = color; c.beginPath();
  for (let i = 0; i < y.length; i++) {
    const x = (t[i] - t0) / Math.max(1e-9, t1 - t0) * (cv.width - 40) + 36;
    const yy = cv.height - 14 - (y[i] - lo) / (hi - lo) * (cv.height - 24);
    if (i === 0) c.moveTo(x, yy); else c.lineTo(x, yy);
  }
  c.stroke();
  if (cursor !== null && cursor !== undefined) { // the scrubbed time of a replay
    const x = (cursor - t0) / Math.max(1e-9, t1 - t0) * (cv.width - 40) + 36;
    c.strokeStyle = '#ff5a5f'; c.beginPath(); c.moveTo(x, 0); c.lineTo(x, cv.height); c.stroke();
  }
  c.fillStyle = '#9fb3c8'; c.font = '10px sans-serif';
  c.fillText(hi.toPrecision(3), 2, 12); c.fillText(lo.toPrecision(3), 2, cv.height - 14);
  c.fillText('t=' + t1.toFixed(2), cv.width - 50, cv.height - 2);
}

// ---- stream ----
function connect() {
  // browsers cannot set headers on a WebSocket: the stream takes the token as ?token=
  const q = S.token ? '?token=' + encodeURIComponent(S.token) : '';
  const ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + API + '/stream' + q);
  S.ws = ws;
  ws.onopen = () => { S.connected = true; $('conn').textContent = 'connected'; $('conn').className = 'pill ok'; msg(''); refreshAll(); };
  ws.onclose = () => {
    S.connected = false; $('conn').textContent = 'disconnected'; $('conn').className = 'pill bad';
    refreshStatus(); // open GET: tells whether a token is needed
    if (S.authRequired && !S.token) msg('this station needs its API token: enter it in the token field');
    setTimeout(connect, 1000);
  };
  ws.onerror = () => { try { ws.close(); } catch (_) { /* reconnects in onclose */ } };
  ws.onmessage = (ev) => {
    let f; try { f = JSON.parse(ev.data); } catch (_) { return; }
    if (f.type !== 'frame') return;
    if (f.density) S.density = f.density;
    if (f.trial && f.trial !== S.lastTrial) { S.lastTrial = f.trial; S.series = { t: [], e: [], kl: [] }; if (!S.modes.length) seedModes(f); }
    if (f.trial) {
      const s = S.series; s.t.push(f.t); s.e.push(f.metrics.ebar_pct); s.kl.push(f.metrics.kl);
      if (s.t.length > 800) { s.t.shift(); s.e.shift(); s.kl.shift(); }
    }
    S.frame = f; S.frames++;
    $('tick').textContent = f.tick; $('time').textContent = f.t.toFixed(2); $('rate').textContent = f.tick_rate_hz.toFixed(1);
  };
}

function seedModes(f) {
  S.modes = (f.modes || []).map((m) => ({ mean: [m[0], m[1] || 0], kappa: [1.5, 1.5], weight: 1 }));
  renderModes();
}

async function refreshStatus() {
  try {
    const st = await api('GET', '/status');
    showAuth(!!st.auth_required);
    $('state').textContent = st.state; $('state').className = 'pill' + (st.state === 'running' ? ' ok' : '');
    $('trial-id').textContent = st.trial || '-'; $('overruns').textContent = st.overruns;
    if (st.state !== 'running' && S.frame) S.frame.trial = null;
  } catch (_) { /* shown in msg */ }
}
async function refreshScenarios() {
  try {
    const list = await api('GET', '/scenarios'); const sel = $('scenario'); const keep = sel.value;
    sel.innerHTML = '';
    for (const s of list) { const o = document.createElement('option'); o.value = s.name; o.textContent = s.name; o.title = s.description; sel.appendChild(o); }
    if (keep) sel.value = keep;
  } catch (_) { /* shown */ }
}
async function refreshHistory() {
  try {
    const list = await api('GET', '/trials'); const tb = $('history').querySelector('tbody'); tb.innerHTML = '';
    for (const t of list.slice(0, 20)) {
      const tr = document.createElement('tr');
      const files = t.files.map((f) => `<a href="${API}/trials/${encodeURIComponent(t.id)}/files/${encodeURIComponent(f)}" download="${t.id}-${f}" data-file="${f}">${f}</a>`).join('');
      tr.innerHTML = `<td>${t.id}</td><td>${t.state}</td><td>${files}</td><td><button class="replay">replay</button></td>`;
      tr.querySelector('.replay').onclick = () => window.replayTrial(t.id); // replay.js
      tb.appendChild(tr);
    }
  } catch (_) { /* shown */ }
}
async function refreshRobots() {
  try {
    const list = await api('GET', '/robots'); const tb = $('robots').querySelector('tbody'); tb.innerHTML = '';
    $('no-robots').style.display = list.length ? 'none' : '';
    const fmt = (v, d) => (v === null || v === undefined ? '-' : Number(v).toFixed(d));
    for (const r of list) {
      const tr = document.createElement('tr');
      tr.innerHTML = `<td>${r.id}</td><td>${r.connected ? 'yes' : 'no'}</td><td>${fmt(r.rtt_ms, 1)}</td><td>${fmt(r.battery, 2)}</td><td>${fmt(r.tracking_error, 3)}</td><td>${r.found ? 'found' : 'lost'}</td><td><button>stop</button></td>`;
      tr.querySelector('button').onclick = () => api('POST', `/robots/${encodeURIComponent(r.id)}/stop`).catch(() => {});
      tb.appendChild(tr);
    }
  } catch (_) { /* shown */ }
}
function refreshAll() { refreshStatus(); refreshScenarios(); refreshHistory(); refreshRobots(); }
setInterval(() => { if (S.connected) { refreshStatus(); refreshRobots(); } }, 2000);
setInterval(() => { if (S.connected) refreshHistory(); }, 5000);

// ---- trial controls ----
$('start').onclick = async () => {
  const overrides = $('overrides').value.split(/\s+/).filter(Boolean);
  try {
    const r = await api('POST', '/trials', { scenario: $('scenario').value, overrides });
    msg('started ' + r.id);
    S.modes = (r.desired && r.desired.modes ? r.desired.modes : []).map((m) => ({ mean: m.mean.slice(0, 2), kappa: m.kappa.slice(0, 2), weight: m.weight }));
    S.selected = -1; renderModes(); refreshAll();
  } catch (_) { /* shown */ }
};
$('stop').onclick = async () => {
  try { const r = await api('POST', '/trials/current/stop'); msg('stopped ' + r.id + ' at tick ' + r.tick); refreshAll(); } catch (_) { /* shown */ }
};
$('estop').onclick = async () => {
  try { const r = await api('POST', '/estop'); msg('EMERGENCY STOP: ' + (r.trial_stopped ? 'trial ' + r.trial_stopped + ' ended' : 'no trial running') + ', ' + r.robots_stopped + ' robots stopped'); refreshAll(); } catch (_) { /* shown */ }
};

async function patch(body, label) {
  try {
    const r = await api('PATCH', '/trials/current/params', body);
    S.kpApplied = r.tick;
    const el = $('kp-ack'); el.textContent = `${label} applied at tick ${r.tick}`; el.dataset.tick = r.tick; el.dataset.kp = body.kp !== undefined ? body.kp : '';
  } catch (_) { /* shown */ }
}
$('kp-slider').oninput = () => { $('kp-number').value = $('kp-slider').value; };
$('kp-slider').onchange = () => patch({ kp: Number($('kp-slider').value) }, 'Kp ' + $('kp-slider').value);
$('kp-number').onchange = () => { $('kp-slider').value = $('kp-number').value; patch({ kp: Number($('kp-number').value) }, 'Kp ' + $('kp-number').value); };
$('law').onchange = () => patch({ law: $('law').value }, 'law ' + $('law').value);
$('bandwidth').onchange = () => patch({ bandwidth: Number($('bandwidth').value) }, 'bandwidth ' + $('bandwidth').value);

// ---- desired-density editor ----
function renderModes() {
  const tb = $('modes').querySelector('tbody'); tb.innerHTML = '';
  S.modes.forEach((m, i) => {
    const tr = document.createElement('tr'); if (i === S.selected) tr.className = 'selected';
    tr.innerHTML = `<td>${i + 1}</td><td>${m.mean[0].toFixed(2)}, ${m.mean[1].toFixed(2)}</td>` +
      `<td><input type="number" min="0" step="0.5" value="${m.kappa[0]}" class="kappa"></td>` +
      `<td><input type="number" min="0.01" step="0.1" value="${m.weight}" class="weight"></td><td><button class="remove">remove</button></td>`;
    tr.onclick = (ev) => { if (ev.target.tagName !== 'INPUT' && ev.target.tagName !== 'BUTTON') { S.selected = i; renderModes(); } };
    tr.querySelector('.kappa').onchange = (ev) => { const k = Number(ev.target.value); m.kappa = [k, k]; sendDesired(); };
    tr.querySelector('.weight').onchange = (ev) => { m.weight = Number(ev.target.value); sendDesired(); };
    tr.querySelector('.remove').onclick = () => {
      if (S.modes.length <= 1) { msg('the desired density needs at least one mode'); return; }
      S.modes.splice(i, 1); S.selected = -1; renderModes(); sendDesired();
    };
    tb.appendChild(tr);
  });
}
async function sendDesired() {
  const spec = { modes: S.modes.map((m) => ({ mean: m.mean, kappa: m.kappa, weight: m.weight })) };
  try {
    const r = await api('PUT', '/trials/current/desired-density', spec);
    S.desiredApplied = r.tick;
    const el = $('desired-ack'); el.textContent = `${S.modes.length} mode(s) applied at tick ${r.tick}`; el.dataset.tick = r.tick; el.dataset.modes = S.modes.length;
  } catch (_) { /* shown */ }
}
function hit(px, py) {
  for (let i = S.modes.length - 1; i >= 0; i--) {
    const [mx, my] = toPx(S.modes[i].mean[0], S.modes[i].mean[1]);
    if (Math.hypot(mx - px, my - py) < 12) return i;
  }
  return -1;
}
function canvasPos(ev) { const r = arena.getBoundingClientRect(); return [(ev.clientX - r.left) * arena.width / r.width, (ev.clientY - r.top) * arena.height / r.height]; }
arena.onmousedown = (ev) => {
  if (S.replay) return; // no editing while a recording is shown
  const [px, py] = canvasPos(ev); const i = hit(px, py);
  if (i >= 0) { S.selected = i; S.drag = { i, moved: false }; renderModes(); return; }
  const [x, y] = toWorld(px, py); const k = Number($('new-kappa').value) || 2;
  S.modes.push({ mean: [wrap(x), wrap(y)], kappa: [k, k], weight: 1 }); S.selected = S.modes.length - 1; renderModes(); sendDesired();
};
arena.onmousemove = (ev) => {
  if (!S.drag) return; const [px, py] = canvasPos(ev); const [x, y] = toWorld(px, py);
  S.modes[S.drag.i].mean = [wrap(x), wrap(y)]; S.drag.moved = true;
};
window.addEventListener('mouseup', () => {
  if (S.drag && S.drag.moved) { renderModes(); sendDesired(); }
  S.drag = null;
});

connect();
requestAnimationFrame(draw);
