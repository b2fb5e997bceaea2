// swarmlab dashboard: the arena canvas. Draws the heatmap, agents (those outside the arena
// [-pi, pi)^2, in the extended domain [-2 pi, 2 pi)^2, faintly; those beyond the view as edge
// marks), robots, references, current mode means and the editor's modes with their paths,
// axes with ticks, a scale bar, and a state mark (paused / stopped / e-stopped). Mouse edits
// of the desired density (controls.js sends them).
'use strict';

const arena = $('arena');
const ctx = arena.getContext('2d');
const VIEW = { arena: PI, margin: 1.5 * PI, extended: 2 * PI };
const PAD = 34; // px of axis labels around the plotted square
let half = VIEW.margin;

function plotSize() { return arena.width - 2 * PAD; }
function toPx(x, y) { const s = plotSize(); return [PAD + (x + half) / (2 * half) * s, PAD + s - (y + half) / (2 * half) * s]; }
function toWorld(px, py) { const s = plotSize(); return [(px - PAD) / s * 2 * half - half, (s - (py - PAD)) / s * 2 * half - half]; }
function wrap(x) { return ((x + PI) % (2 * PI) + 2 * PI) % (2 * PI) - PI; }
$('view').onchange = () => { half = VIEW[$('view').value] || VIEW.margin; localStorage.setItem('swarmlab.view', $('view').value); };
if (localStorage.getItem('swarmlab.view')) { $('view').value = localStorage.getItem('swarmlab.view'); half = VIEW[$('view').value] || VIEW.margin; }

// The canvas takes the largest square the arena column allows (see style.css).
function fitArena() {
  const box = arena.parentElement.getBoundingClientRect();
  const side = Math.max(240, Math.floor(Math.min(box.width, box.height)));
  if (arena.width !== side) { arena.width = side; arena.height = side; }
}
window.addEventListener('resize', fitArena);

// ---- heatmap (the density grid covers the arena only) ----
const heat = document.createElement('canvas');
function colour(v) { // dark blue -> teal -> yellow
  const a = Math.max(0, Math.min(1, v));
  return [Math.round(20 + 235 * a * a), Math.round(20 + 200 * Math.sqrt(a)), Math.round(60 + 90 * (1 - a))];
}
// e^{-x} I0(x), as the station computes it (continuum::desired::bessel_i0e)
function i0e(x) {
  x = Math.abs(x);
  if (x < 30) { const q = x * x / 4; let term = 1; let sum = 1; for (let k = 1; term > 1e-17 * sum; k++) { term *= q / (k * k); sum += term; } return sum * Math.exp(-x); }
  let term = 1; let sum = 1;
  for (let k = 1; k < 20; k++) { const t = term * (2 * k - 1) ** 2 / (k * 8 * x); if (t > term) break; term = t; sum += term; }
  return sum / Math.sqrt(2 * PI * x);
}
// The desired density of a specification at time t on an n x n grid of the arena, laid out as
// the station's density grids are ([i * n + j] at x index i, y index j).
function desiredGrid(spec, t, n) {
  const out = new Float32Array(n * n);
  const modes = (spec && spec.modes) || [];
  const total = modes.reduce((a, m) => a + (m.weight === undefined ? 1 : m.weight), 0) || 1;
  for (const m of modes) {
    const mu = modeAt(m, t); const k = m.kappa.length > 1 ? m.kappa : [m.kappa[0], m.kappa[0]];
    const w = (m.weight === undefined ? 1 : m.weight) / total / (4 * PI * PI * i0e(k[0]) * i0e(k[1]));
    const fx = []; const fy = [];
    for (let i = 0; i < n; i++) { const c = -PI + (i + 0.5) * 2 * PI / n; fx.push(Math.exp(k[0] * (Math.cos(c - mu[0]) - 1))); fy.push(Math.exp(k[1] * (Math.cos(c - mu[1]) - 1))); }
    for (let i = 0; i < n; i++) for (let j = 0; j < n; j++) out[i * n + j] += w * fx[i] * fy[j];
  }
  return out;
}
window.desiredGrid = desiredGrid;
function renderHeat() {
  const which = $('heatmap').value;
  const d = S.replay ? S.replay.density : S.density;
  if (!d || which === 'off' || !d.n) return false;
  const f = which === 'desired' || !d.estimated ? d.desired : d.estimated;
  const n = d.n; heat.width = n; heat.height = n;
  const hctx = heat.getContext('2d');
  const img = hctx.createImageData(n, n);
  let max = 1e-12; for (const v of d.desired) max = Math.max(max, v); for (const v of d.estimated || []) max = Math.max(max, v);
  for (let i = 0; i < n; i++) for (let j = 0; j < n; j++) {
    // value [i*n+j]: x index i, y index j; canvas row n-1-j, column i
    const c = colour(f[i * n + j] / max); const k = ((n - 1 - j) * n + i) * 4;
    img.data[k] = c[0]; img.data[k + 1] = c[1]; img.data[k + 2] = c[2]; img.data[k + 3] = 255;
  }
  hctx.putImageData(img, 0, 0);
  return true;
}

function axes() {
  const [x0, y0] = toPx(-PI, PI); const [x1, y1] = toPx(PI, -PI);
  // the extended domain, faint, with its border when in view
  const [ex0, ey0] = toPx(-2 * PI, 2 * PI); const [ex1, ey1] = toPx(2 * PI, -2 * PI);
  ctx.fillStyle = '#0c1118'; ctx.fillRect(ex0, ey0, ex1 - ex0, ey1 - ey0);
  ctx.strokeStyle = '#2a3542'; ctx.setLineDash([4, 4]); ctx.strokeRect(ex0, ey0, ex1 - ex0, ey1 - ey0); ctx.setLineDash([]);
  ctx.strokeStyle = '#8a96a3'; ctx.lineWidth = 1; ctx.strokeRect(x0 - 0.5, y0 - 0.5, x1 - x0 + 1, y1 - y0 + 1);
  // ticks every pi/2 on the left and bottom edges
  ctx.fillStyle = '#9fb3c8'; ctx.font = '10px sans-serif'; ctx.textAlign = 'center';
  const names = { '-4': '-2π', '-3': '-3π/2', '-2': '-π', '-1': '-π/2', 0: '0', 1: 'π/2', 2: 'π', 3: '3π/2', 4: '2π' };
  const s = plotSize();
  for (let k = -4; k <= 4; k++) {
    const v = k * PI / 2; if (Math.abs(v) > half + 1e-9) continue;
    const [px] = toPx(v, 0); const [, py] = toPx(0, v);
    ctx.fillText(names[k], px, PAD + s + 14);
    ctx.textAlign = 'right'; ctx.fillText(names[k], PAD - 6, py + 3); ctx.textAlign = 'center';
    ctx.strokeStyle = '#3a4654'; ctx.beginPath(); ctx.moveTo(px, PAD + s); ctx.lineTo(px, PAD + s + 4); ctx.moveTo(PAD - 0, py); ctx.lineTo(PAD - 4, py); ctx.stroke();
  }
  ctx.textAlign = 'left';
  if (half > PI) { ctx.fillStyle = '#56657a'; ctx.fillText('extended domain', PAD + 4, PAD + 12); }
  // scale bar: 1 scenario unit (and metres when the station reports the arena size)
  const [sx0] = toPx(0, 0); const [sx1] = toPx(1, 0); const by = PAD + s - 10; const bx = PAD + s - (sx1 - sx0) - 8;
  ctx.strokeStyle = '#dde3ea'; ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(bx, by); ctx.lineTo(bx + sx1 - sx0, by); ctx.stroke(); ctx.lineWidth = 1;
  const w = S.status && S.status.arena && S.status.arena.width_m;
  ctx.fillStyle = '#dde3ea'; ctx.textAlign = 'right';
  ctx.fillText('1 unit' + (w ? ' = ' + (w / (2 * PI)).toFixed(3) + ' m' : ''), bx + sx1 - sx0, by - 4); ctx.textAlign = 'left';
  return [x0, y0, x1 - x0, y1 - y0];
}

// Where a mode's mean is at time t (hold / line / orbit segments, as the station computes them).
function modeAt(m, t) {
  let p = m.mean.slice(0, 2); let t0 = 0;
  for (const seg of m.trajectory || []) {
    const d = seg.duration === undefined || seg.duration === null ? Infinity : seg.duration;
    const u = Math.min(t - t0, d);
    if (u <= 0) break;
    if (seg.kind === 'line') { const f = Number.isFinite(d) && d > 0 ? u / d : 1; p = [p[0] + (seg.to[0] - p[0]) * f, p[1] + (seg.to[1] - p[1]) * f]; }
    else if (seg.kind === 'orbit') {
      const c = seg.center; const r = seg.radius !== undefined && seg.radius !== null ? seg.radius : Math.hypot(p[0] - c[0], p[1] - c[1]);
      const ph = seg.phase !== undefined && seg.phase !== null ? seg.phase : Math.atan2(p[1] - c[1], p[0] - c[0]);
      const a = ph + seg.angular_speed * u; p = [c[0] + r * Math.cos(a), c[1] + r * Math.sin(a)];
    }
    if (t - t0 < d) return p;
    t0 += d;
  }
  return p;
}
function drawPath(m) {
  if (!m.trajectory || !m.trajectory.length) return;
  ctx.strokeStyle = 'rgba(255,77,166,0.45)'; ctx.setLineDash([3, 4]); ctx.beginPath();
  for (let i = 0; i <= 160; i++) { const [x, y] = modeAt(m, i * 0.125); const [px, py] = toPx(x, y); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); }
  ctx.stroke(); ctx.setLineDash([]);
}

function stateMark(rect) {
  const st = S.replay ? 'replay' : trialState();
  let text = { paused: 'PAUSED', stopped: 'STOPPED', estopped: 'E-STOPPED', completed: 'COMPLETED', failed: 'FAILED', ended: 'ENDED', lost: 'STATION UNREACHABLE' }[st];
  if (!S.replay && !S.connected && S.streamProtected && !S.token) text = 'NO LIVE VIEW: TOKEN NEEDED';
  if (!text) return;
  const [x, y, w, h] = rect;
  ctx.fillStyle = st === 'estopped' || st === 'failed' || st === 'lost' ? 'rgba(160,0,0,0.55)' : 'rgba(0,0,0,0.55)';
  ctx.fillRect(x, y + h / 2 - 28, w, 56);
  ctx.fillStyle = st === 'estopped' ? '#ffd0d0' : '#fff'; ctx.font = 'bold ' + (text.length > 12 ? 18 : 30) + 'px sans-serif'; ctx.textAlign = 'center';
  ctx.fillText(text, x + w / 2, y + h / 2 + 11); ctx.textAlign = 'left';
}

function draw() {
  fitArena();
  ctx.fillStyle = '#05070a'; ctx.fillRect(0, 0, arena.width, arena.height);
  const rect = axes();
  ctx.save(); ctx.beginPath(); ctx.rect(PAD, PAD, plotSize(), plotSize()); ctx.clip();
  ctx.fillStyle = '#000'; ctx.fillRect(rect[0], rect[1], rect[2], rect[3]);
  if (renderHeat()) { ctx.imageSmoothingEnabled = true; ctx.drawImage(heat, rect[0], rect[1], rect[2], rect[3]); }
  const f = S.replay ? S.replay.frame : S.frame;
  let outside = 0; let beyond = 0;
  if (f) {
    for (const a of f.agents) {
      const x = a[0]; const y = a.length > 1 ? a[1] : 0;
      const inArena = Math.abs(x) <= PI && Math.abs(y) <= PI;
      if (!inArena) outside++;
      if (Math.abs(x) > half || Math.abs(y) > half) { // an edge mark where it leaves the view
        beyond++;
        const [px, py] = toPx(Math.max(-half, Math.min(half, x)), Math.max(-half, Math.min(half, y)));
        ctx.fillStyle = '#ff9f40'; ctx.fillRect(px - 2, py - 2, 4, 4);
        continue;
      }
      const [px, py] = toPx(x, y);
      ctx.fillStyle = inArena ? '#fff' : 'rgba(200,215,230,0.45)';
      ctx.beginPath(); ctx.arc(px, py, 2.5, 0, 2 * PI); ctx.fill();
    }
    ctx.fillStyle = '#ffcc00';
    for (const r of f.references) { const [px, py] = toPx(r.x, r.y); ctx.fillRect(px - 3, py - 3, 6, 6); }
    const k = plotSize() / (2 * half) / 8; // robots drawn about 0.25 units long
    for (const r of f.robots) {
      const [px, py] = toPx(r.x, r.y);
      ctx.save(); ctx.translate(px, py); ctx.rotate(-r.theta);
      ctx.fillStyle = '#29a3ff'; ctx.fillRect(-k, -0.66 * k, 2 * k, 1.33 * k);
      ctx.fillStyle = '#fff'; ctx.fillRect(0.66 * k, -0.25 * k, 0.33 * k, 0.5 * k);
      ctx.restore();
      ctx.fillStyle = '#fff'; ctx.font = '12px sans-serif'; ctx.fillText(r.id, px + k + 2, py - k);
    }
    ctx.strokeStyle = 'rgba(255,120,120,0.95)'; ctx.lineWidth = 1.5;
    for (const m of f.modes || []) { const [px, py] = toPx(m[0], m.length > 1 ? m[1] : 0); ctx.beginPath(); ctx.arc(px, py, 7, 0, 2 * PI); ctx.stroke(); }
    ctx.lineWidth = 1;
  }
  if (!S.replay) S.modes.forEach((m, i) => {
    drawPath(m);
    const [px, py] = toPx(m.mean[0], m.mean[1]);
    ctx.strokeStyle = i === S.selected ? '#00ff90' : '#ff4da6'; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(px - 9, py); ctx.lineTo(px + 9, py); ctx.moveTo(px, py - 9); ctx.lineTo(px, py + 9); ctx.stroke();
    ctx.lineWidth = 1;
  });
  ctx.restore();
  stateMark(rect);
  const n = f ? f.agents.length : 0;
  const o = $('outside');
  o.textContent = f ? `${n} agents, ${outside} outside the arena` + (beyond ? `, ${beyond} beyond this view (orange edge marks)` : '') : '';
  o.dataset.outside = outside; o.dataset.beyond = beyond;
  if (window.plotCursor) window.plotCursor(S.replay ? S.replay.frame.t : null);
  requestAnimationFrame(draw);
}

// ---- editing on the canvas ----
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
  if (!canEdit()) return;
  const [x, y] = toWorld(px, py);
  if (Math.abs(x) > PI || Math.abs(y) > PI) { toast('info', 'modes live in the arena [-π, π)²: click inside it'); return; }
  const k = Number($('new-kappa').value) || 2;
  S.modes.push({ mean: [x, y], kappa: [k, k], weight: 1, trajectory: [] }); S.selected = S.modes.length - 1; renderModes(); sendDesired('mode ' + S.modes.length + ' added');
};
arena.onmousemove = (ev) => {
  if (!S.drag) return; const [px, py] = canvasPos(ev); const [x, y] = toWorld(px, py);
  if (!S.drag.moved && !canEdit()) { S.drag = null; return; }
  S.modes[S.drag.i].mean = [wrap(x), wrap(y)]; S.drag.moved = true;
};
window.addEventListener('mouseup', () => {
  if (S.drag && S.drag.moved) { const i = S.drag.i; renderModes(); sendDesired('mode ' + (i + 1) + ' moved'); }
  S.drag = null;
});
requestAnimationFrame(draw);
