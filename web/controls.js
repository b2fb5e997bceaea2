// swarmlab dashboard: the live controls (Kp, law, bandwidth, speed limit), which always show
// the running values from the stream and /status, and the desired-density editor, which
// edits the running specification (trajectories, kappa and weights kept unless changed).
'use strict';

const CTRL = { pending: {}, specKey: '', specKnown: false, editedAt: 0 };

// ---- running parameters -> controls (not while the operator is typing in one) ----
function setControl(id, value) {
  const el = $(id);
  if (document.activeElement === el || CTRL.pending[id]) return;
  const v = value === null || value === undefined ? '' : String(value);
  if (el.value !== v) el.value = v;
}
function showParams(p, src) {
  if (!p) return;
  if (p.kp !== undefined && p.kp !== null) { setControl('kp-number', p.kp); if (!CTRL.pending['kp-number']) setControl('kp-slider', Math.min(100, p.kp)); }
  if (p.law) setControl('law', p.law);
  if (p.bandwidth !== undefined && p.bandwidth !== null) setControl('bandwidth', p.bandwidth);
  if ('speed_limit' in p) setControl('speed-limit', p.speed_limit);
  $('running-src').textContent = 'running values (' + src + ')';
  $('running-src').dataset.src = src;
}
window.controlsFromFrame = (f) => {
  if (!f.trial) return;
  if (f.params) showParams(f.params, 'stream');
  else if (f.kp) showParams({ kp: f.kp }, 'stream: Kp only');
  if (f.desired !== undefined) showSpec(f.desired);
};
window.controlsFromStatus = (st) => {
  if (st.state === 'idle' || !st.trial) return;
  if (st.params) showParams(st.params, 'status');
  if (st.desired !== undefined) showSpec(st.desired);
  else if (!CTRL.specKnown && !(CTRL.started && CTRL.started.id === st.trial)) specUnknown();
};

// ---- the running specification -> editor ----
function cloneMode(m) {
  return { mean: m.mean.slice(0, 2), kappa: (m.kappa.length > 1 ? m.kappa : [m.kappa[0], m.kappa[0]]).slice(0, 2), weight: m.weight === undefined ? 1 : m.weight, trajectory: JSON.parse(JSON.stringify(m.trajectory || [])) };
}
function showSpec(spec) {
  if (!spec || !spec.modes) return;
  CTRL.specKnown = true;
  const key = JSON.stringify(spec.modes);
  if (key === CTRL.specKey) return;
  // not over the operator's unsent or just-sent edit
  if (Date.now() - CTRL.editedAt < 2500 || S.drag || (document.activeElement && $('modes').contains(document.activeElement))) return;
  CTRL.specKey = key;
  S.modes = spec.modes.map(cloneMode);
  if (S.selected >= S.modes.length) S.selected = -1;
  $('desired-ack').dataset.source = 'running';
  renderModes();
}
function specUnknown() {
  const el = $('desired-ack');
  el.textContent = 'not available: this station does not report the running desired density; editing is off so nothing running is overwritten';
  el.className = 'ack warn'; el.dataset.source = 'unknown';
}
window.loadRunningSpec = async () => {
  CTRL.specKey = ''; CTRL.specKnown = false; CTRL.editedAt = 0;
  try {
    const st = await api('GET', '/status');
    if (st.desired) showSpec(st.desired);
    else if (st.desired === undefined && CTRL.started && CTRL.started.id === st.trial) {
      // this page started the trial: its initial spec (a station without status.desired)
      showSpec(CTRL.started.desired);
      $('desired-ack').className = 'ack warn'; $('desired-ack').dataset.source = 'start';
      $('desired-ack').textContent = 'as started from this page (this station does not report later changes)';
    } else if (st.desired === undefined) specUnknown();
    if (st.params) showParams(st.params, 'status');
  } catch (e) { fail('reading the running specification', e); }
};
$('modes-reload').onclick = () => window.loadRunningSpec();

// A new trial starts with its own values: the last trial's acknowledgements go.
window.resetAcks = (id) => {
  for (const ack of ['kp-ack', 'desired-ack']) {
    const el = $(ack); el.className = 'ack'; el.textContent = '-';
    delete el.dataset.tick; delete el.dataset.kp; delete el.dataset.modes; el.dataset.trial = id || '';
  }
};

// ---- controls -> PATCH ----
async function patch(body, label, ids) {
  ids.forEach((id) => { CTRL.pending[id] = true; });
  const el = $('kp-ack');
  try {
    const r = await api('PATCH', '/trials/current/params', body);
    S.kpApplied = r.tick;
    el.className = 'ack'; el.textContent = `${label} applied at tick ${r.tick}`; el.dataset.tick = r.tick; el.dataset.kp = body.kp !== undefined ? body.kp : '';
    ok(`${label} applied at tick ${r.tick}`);
  } catch (e) {
    el.className = 'ack bad'; el.textContent = `${label} refused: ${e.message}`; delete el.dataset.tick;
    fail(label, e);
  } finally {
    setTimeout(() => { ids.forEach((id) => { delete CTRL.pending[id]; }); }, 600); // the next frame shows what runs
  }
}
$('kp-slider').oninput = () => { $('kp-number').value = $('kp-slider').value; };
$('kp-slider').onchange = () => patch({ kp: Number($('kp-slider').value) }, 'Kp ' + $('kp-slider').value, ['kp-slider', 'kp-number']);
$('kp-number').onchange = () => { $('kp-slider').value = Math.min(100, Number($('kp-number').value)); patch({ kp: Number($('kp-number').value) }, 'Kp ' + $('kp-number').value, ['kp-slider', 'kp-number']); };
$('law').onchange = () => patch({ law: $('law').value }, 'law ' + $('law').value, ['law']);
$('bandwidth').onchange = () => patch({ bandwidth: Number($('bandwidth').value) }, 'bandwidth ' + $('bandwidth').value, ['bandwidth']);
$('speed-limit').onchange = () => {
  const v = $('speed-limit').value.trim();
  patch({ speed_limit: v === '' ? null : Number(v) }, v === '' ? 'no speed limit' : 'speed limit ' + v, ['speed-limit']);
};
$('speed-none').onclick = () => { $('speed-limit').value = ''; patch({ speed_limit: null }, 'no speed limit', ['speed-limit']); };

// ---- the editor ----
function motion(m) {
  if (!m.trajectory || !m.trajectory.length) return 'static';
  return m.trajectory.map((s) => (s.kind === 'orbit' ? `orbit ${num(s.angular_speed, 2)}` : s.kind)).join('→');
}
function parseKappa(text) {
  const k = text.split(/[\s,]+/).filter(Boolean).map(Number);
  if (!k.length || k.length > 2 || k.some((v) => !Number.isFinite(v) || v < 0)) return null;
  return k.length === 1 ? [k[0], k[0]] : k;
}
function renderModes() {
  const tb = $('modes').querySelector('tbody'); tb.innerHTML = '';
  S.modes.forEach((m, i) => {
    const tr = document.createElement('tr'); if (i === S.selected) tr.className = 'selected';
    const k = m.kappa[0] === m.kappa[1] ? String(m.kappa[0]) : m.kappa.join(', ');
    tr.innerHTML = `<td>${i + 1}</td><td class="nowrap">${m.mean[0].toFixed(2)}, ${m.mean[1].toFixed(2)}</td>` +
      `<td><input type="text" value="${esc(k)}" class="kappa" size="5" title="kappa, or kx, ky" aria-label="kappa of mode ${i + 1}"></td>` +
      `<td><input type="number" min="0.01" step="0.1" value="${m.weight}" class="weight" aria-label="weight of mode ${i + 1}"></td>` +
      `<td class="motion nowrap"><button class="link traj" title="edit the trajectory: ${esc(JSON.stringify(m.trajectory || []))}">${esc(motion(m))}</button></td>` +
      `<td><button class="remove small" title="remove mode ${i + 1}">✕</button></td>`;
    tr.dataset.trajectory = JSON.stringify(m.trajectory || []);
    tr.onclick = (ev) => { if (ev.target.tagName !== 'INPUT' && ev.target.tagName !== 'BUTTON') { S.selected = i; renderModes(); } };
    tr.querySelector('.kappa').onchange = (ev) => {
      const kk = parseKappa(ev.target.value);
      if (!kk) { toast('bad', `mode ${i + 1}: kappa must be one or two numbers >= 0`); ev.target.value = k; return; }
      m.kappa = kk; sendDesired(`mode ${i + 1} kappa ${kk.join(', ')}`);
    };
    tr.querySelector('.weight').onchange = (ev) => { m.weight = Number(ev.target.value); sendDesired(`mode ${i + 1} weight ${m.weight}`); };
    tr.querySelector('.traj').onclick = () => editTrajectory(i);
    tr.querySelector('.remove').onclick = () => {
      if (S.modes.length <= 1) { toast('bad', 'the desired density needs at least one mode'); return; }
      S.modes.splice(i, 1); S.selected = -1; renderModes(); sendDesired(`mode ${i + 1} removed`);
    };
    tb.appendChild(tr);
  });
}
function editTrajectory(i) {
  const m = S.modes[i];
  dialog(`Mode ${i + 1}: trajectory`, `<p class="hint">Segments in order: <code>{"kind":"hold","duration":1}</code>, <code>{"kind":"line","to":[x,y],"duration":2}</code>,
    <code>{"kind":"orbit","center":[x,y],"angular_speed":0.78}</code> (radius, phase, duration optional). The mean is where the mode is at t = 0; the station evaluates the path at the trial's time.</p>
    <textarea id="traj-text" rows="10" spellcheck="false">${esc(JSON.stringify(m.trajectory || [], null, 1))}</textarea>
    <div class="row"><button id="traj-apply">apply</button><span id="traj-err" class="bad"></span></div>`);
  $('traj-apply').onclick = async () => {
    let t;
    try { t = JSON.parse($('traj-text').value); if (!Array.isArray(t)) throw new Error('a JSON array of segments'); } catch (e) { $('traj-err').textContent = 'not valid: ' + e.message; return; }
    const old = m.trajectory; m.trajectory = t;
    if (await sendDesired(`mode ${i + 1} trajectory`)) { closeDialog(); renderModes(); } else { m.trajectory = old; $('traj-err').textContent = 'refused, see the message'; }
  };
}
// Whether the editor holds the running specification (else an edit would overwrite it).
function canEdit() {
  if (CTRL.specKnown || $('desired-ack').dataset.source !== 'unknown') return true;
  toast('bad', 'not sent: the running desired density is not available from this station, so an edit would overwrite it');
  return false;
}
async function sendDesired(label) {
  const el = $('desired-ack');
  if (!canEdit()) { window.loadRunningSpec(); return false; }
  CTRL.editedAt = Date.now();
  const spec = { modes: S.modes.map((m) => ({ mean: m.mean, kappa: m.kappa, weight: m.weight, trajectory: m.trajectory || [] })) };
  try {
    const r = await api('PUT', '/trials/current/desired-density', spec);
    S.desiredApplied = r.tick; CTRL.specKey = JSON.stringify(spec.modes); CTRL.editedAt = Date.now();
    el.className = 'ack'; el.textContent = `${label || 'desired density'}: ${S.modes.length} mode(s) applied at tick ${r.tick}`; el.dataset.tick = r.tick; el.dataset.modes = S.modes.length;
    ok(`${label || 'desired density'} applied at tick ${r.tick}`);
    return true;
  } catch (e) {
    el.className = 'ack bad'; el.textContent = `${label || 'desired density'} refused: ${e.message}`;
    fail(label || 'changing the desired density', e);
    CTRL.editedAt = 0; CTRL.specKey = ''; // show what runs again
    return false;
  }
}
