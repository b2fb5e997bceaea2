// swarmlab dashboard: safety and operations. The e-stop (no token needed) and its latch with
// an explicit reset, pause / resume, the robots (held robots and resume, stop, motor
// calibration as a job with progress) and the parameter table (value, range, unit).
'use strict';

(() => {
  // ---- e-stop ----
  $('estop').onclick = async () => {
    S.actionSeq = (S.actionSeq || 0) + 1;
    try {
      const r = await api('POST', '/estop');
      S.endedAs = 'estopped';
      if (S.status && r.latched) S.status.estop = Object.assign({}, S.status.estop, { latched: true, since_ms: Date.now() });
      toast('bad', 'EMERGENCY STOP: ' + (r.trial_stopped ? 'trial ' + r.trial_stopped + ' ended' : 'no trial was running') + ', ' + r.robots_stopped + ' robot(s) stopped' + (r.latched ? '; latched until reset' : ''));
      header(); refreshAll();
    } catch (e) { fail('EMERGENCY STOP', e); }
  };
  $('estop-reset').onclick = async () => {
    S.actionSeq = (S.actionSeq || 0) + 1;
    if (!confirm('Reset the e-stop? Trials may start and robots may move again.')) return;
    try { await api('POST', '/estop/reset'); S.endedAs = null; ok('e-stop reset'); refreshAll(); } catch (e) { fail('resetting the e-stop', e); }
  };
  const paint = () => { document.body.classList.toggle('estopped', trialState() === 'estopped'); };
  setInterval(paint, 500);

  // ---- pause / resume ----
  $('pause').onclick = async () => {
    const resume = trialState() === 'paused';
    try {
      const r = await api('POST', `/trials/current/${resume ? 'resume' : 'pause'}`);
      if (S.status) S.status.paused = r.paused;
      if (S.status && S.status.state !== 'idle') S.status.state = r.paused ? 'paused' : 'running';
      ok(`${resume ? 'resumed' : 'paused'} ${r.id} at tick ${r.tick}`); header(); refreshStatus();
    } catch (e) { fail(resume ? 'resume' : 'pause', e); }
  };

  // ---- robots ----
  const fmt = (v, d) => num(v, d);
  let robotsKey = '';
  window.robotsFrom = (list) => {
    $('no-robots').style.display = list.length ? 'none' : '';
    $('robots-count').textContent = list.length ? '(' + list.filter((r) => r.connected).length + '/' + list.length + ')' : '';
    const key = JSON.stringify(list) + trialState();
    if (key === robotsKey) return; robotsKey = key;
    const tb = $('robots').querySelector('tbody'); tb.innerHTML = '';
    for (const r of list) {
      const tr = document.createElement('tr'); tr.dataset.id = r.id; tr.dataset.held = r.held ? '1' : '0';
      const live = ['running', 'paused'].includes(trialState());
      // connected but not seen by the camera: commanded, not steered (robot_unobserved)
      const driving = r.observed ? '<span class="badge b-running">driving</span>' : '<span class="badge b-unobserved" title="connected, but the camera does not see it: not steered">unobserved</span>';
      const state = r.held ? '<span class="badge b-held">held</span>' : (r.connected ? (live ? driving : '<span class="badge">ready</span>') : '<span class="badge b-unknown">offline</span>');
      const f = r.figures || {};
      const settled = f.settled_t === null || f.settled_t === undefined ? '-' : fmt(f.settled_t, 1);
      const recent = f.recent_tracking_error_m === null || f.recent_tracking_error_m === undefined ? '' : `; median of the last 2 time units ${fmt(f.recent_tracking_error_m, 3)} m`;
      const whole = f.clamped_pct === null || f.clamped_pct === undefined ? '' : `; whole trial ${fmt(f.clamped_pct, 1)} %`;
      tr.innerHTML = `<td>${esc(r.id)}</td><td>${fmt(r.rtt_ms, 1)}</td><td>${fmt(r.battery, 2)}</td>` +
        `<td title="tracking error at its last driven tick${recent}">${fmt(r.tracking_error, 3)}</td>` +
        `<td title="trial time since which it stayed within 0.05 m of one spot">${settled}</td>` +
        `<td title="commands changed by the safety layer over the last 2 time units${whole}">${fmt(f.recent_clamped_pct, 0)}</td>` +
        `<td class="nowrap">${state}${r.found ? '' : ' <span class="badge b-unknown" title="the camera lost it">lost</span>'}</td>` +
        `<td class="nowrap">${r.held ? '<button class="small resume">resume</button>' : '<button class="small stop">stop</button>'} <button class="small calib" title="motor calibration (no trial may run)">calib</button></td>`;
      const b = tr.querySelector('.stop, .resume');
      b.onclick = async () => {
        const verb = r.held ? 'resume' : 'stop';
        try { await api('POST', `/robots/${encodeURIComponent(r.id)}/${verb}`); ok(`robot ${r.id}: ${verb === 'stop' ? 'stopped (held)' : 'resumed'}`); robotsKey = ''; refreshStatus(); } catch (e) { fail(`robot ${r.id} ${verb}`, e); }
      };
      tr.querySelector('.calib').onclick = () => calibrate(r.id);
      tb.appendChild(tr);
    }
  };

  // ---- calibration jobs ----
  let job = null;
  async function calibrate(id) {
    if (!confirm(`Calibrate the motors of robot ${id}? It spins in place for about 20 s.`)) return;
    $('calib').textContent = `robot ${id}: starting…`; $('calib').className = 'hint';
    let r;
    try { r = await api('POST', `/robots/${encodeURIComponent(id)}/calibrate`); } catch (e) { $('calib').textContent = `robot ${id}: ${e.message}`; $('calib').className = 'bad'; fail(`calibrating robot ${id}`, e); return; }
    if (r && r.job) { job = r.job; ok(`calibration job ${r.job} started for robot ${id}`); poll(); return; }
    // a station without jobs answers with the result once done
    $('calib').textContent = `robot ${id}: done (this station runs calibration synchronously; no progress available) ` + JSON.stringify(r).slice(0, 300);
    ok(`robot ${id} calibrated`);
  }
  async function poll() {
    if (!job) return;
    let j;
    try { j = await api('GET', '/jobs/' + encodeURIComponent(job)); } catch (e) { $('calib').textContent = 'job ' + job + ': ' + e.message; $('calib').className = 'bad'; fail('calibration progress', e); job = null; return; }
    const p = $('calib-progress'); p.hidden = false; p.value = j.progress || 0;
    const el = $('calib'); el.dataset.state = j.state;
    if (j.state === 'running') {
      el.className = 'hint';
      el.textContent = `robot ${j.robot}: ${Math.round((j.progress || 0) * 100)} %` + (j.elapsed_s !== undefined ? `, ${num(j.elapsed_s, 0)} of about ${num(j.expected_s, 0)} s` : '');
      setTimeout(poll, 1000); return;
    }
    job = null;
    if (j.state === 'done') {
      el.className = 'ack'; p.value = 1;
      const fit = (j.result && j.result.fit) || {};
      const wheel = (k) => (fit[k] ? `${k}: gain ${num(fit[k].gain, 4)}` + (fit[k].trim_us !== undefined ? `, trim ${num(fit[k].trim_us, 1)} µs` : '') + (fit[k].residual_rms_rad_s !== undefined ? `, rms ${num(fit[k].residual_rms_rad_s, 3)} rad/s` : '') : '');
      const parts = Object.keys(fit).filter((k) => fit[k] && typeof fit[k] === 'object').map(wheel);
      el.textContent = `robot ${j.robot}: calibrated` + (parts.length ? ' — ' + parts.join('; ') : '') + (j.result && j.result.file ? ` (saved as ${j.result.file})` : '');
      ok(`robot ${j.robot} calibrated`);
    } else {
      const why = j.error ? (j.error.detail || j.error.title || JSON.stringify(j.error)) : j.state;
      el.className = 'bad'; el.textContent = `robot ${j.robot}: calibration ${j.state}: ${why}`; toast('bad', `calibration of robot ${j.robot} failed: ${why}`);
    }
  }
  window.calibFromStatus = () => {};

  // ---- parameters ----
  function range(r) {
    if (!r) return '';
    if (r.values) return r.values.join(' | ');
    const lo = r.min === undefined || r.min === null ? '-∞' : r.min; const hi = r.max === undefined || r.max === null ? '∞' : r.max;
    return (r.min_exclusive ? '(' : '[') + lo + ', ' + hi + (r.max_exclusive ? ')' : ']');
  }
  window.refreshParams = async () => {
    const tb = $('params').querySelector('tbody');
    let d;
    try { d = await api('GET', '/params'); } catch (e) {
      tb.innerHTML = ''; $('params-note').textContent = e.missing ? 'not available: this station has no GET /params' : 'not loaded: ' + e.message;
      if (!e.missing) fail('reading the parameters', e); return;
    }
    tb.innerHTML = '';
    for (const p of d.params || []) {
      const tr = document.createElement('tr'); tr.dataset.name = p.name;
      const v = p.value === null || p.value === undefined ? (p.nullable ? 'none' : '-') : (typeof p.value === 'number' ? String(+p.value.toPrecision(6)) : String(p.value));
      tr.innerHTML = `<td title="${esc(p.description || '')}">${esc(p.name)}${p.live ? ' <span class="tag">live</span>' : ''}</td><td class="val">${esc(v)}</td><td class="nowrap">${esc(range(p.range))}</td><td>${esc(p.unit || '')}</td>`;
      tb.appendChild(tr);
    }
    $('params-note').textContent = (d.trial ? 'running values of ' + d.trial : 'station defaults (no trial running)') + '; hover a name for its description';
    if (d.trial) {
      try {
        const h = await api('GET', `/trials/${encodeURIComponent(d.trial)}/params`);
        const ch = h.changes || [];
        $('params-note').textContent += `; ${ch.length} change(s) so far: ` + ch.slice(-6).map((c) => `tick ${c.tick} ${c.event}`).join(', ');
      } catch (e) { if (!e.missing) fail('reading the parameter history', e); }
    }
  };
  $('params-reload').onclick = () => window.refreshParams();
})();
