// swarmlab dashboard: starting and stopping trials, the history (distinct end states, a
// per-trial dialog with files, zip, note and delete), scenarios (view, upload, delete) and
// the comparison of trials (E and KL overlaid, summary figures side by side).
'use strict';

(() => {
  const picked = new Set();
  const STATES = ['running', 'paused', 'completed', 'stopped', 'estopped', 'failed', 'interrupted', 'unknown', 'finished'];
  const stateLabel = (s) => ({ estopped: 'e-stopped' }[s] || s);
  let lastList = [];

  // ---- start / stop ----
  $('start').onclick = async () => {
    S.actionSeq = (S.actionSeq || 0) + 1;
    const overrides = $('overrides').value.split(/\s+/).filter(Boolean);
    try {
      const r = await api('POST', '/trials', { scenario: $('scenario').value, overrides });
      ok('started ' + r.id);
      S.endedAs = null;
      if (S.status) { S.status.state = 'running'; S.status.trial = r.id; } // until /status says more
      if (r.desired && r.desired.modes) { // the spec this trial starts from (status confirms it)
        CTRL.started = { id: r.id, desired: r.desired };
        S.modes = r.desired.modes.map(cloneMode); CTRL.specKnown = true; CTRL.specKey = JSON.stringify(r.desired.modes);
        $('desired-ack').dataset.source = 'start'; $('desired-ack').className = 'ack'; $('desired-ack').textContent = r.desired.modes.length + ' mode(s) at start';
      }
      S.selected = -1; renderModes(); refreshAll();
    } catch (e) { fail('starting ' + $('scenario').value, e); }
  };
  $('stop').onclick = async () => {
    S.actionSeq = (S.actionSeq || 0) + 1;
    try {
      const r = await api('POST', '/trials/current/stop');
      S.endedAs = 'stopped'; ok('stopped ' + r.id + ' at tick ' + r.tick); refreshAll();
    } catch (e) { fail('stopping the trial', e); }
  };

  // ---- history ----
  // compact: the time today, the date and time before
  function when(ms) {
    if (!ms) return ''; const d = new Date(ms); const p = (n) => String(n).padStart(2, '0');
    const time = `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
    return d.toDateString() === new Date().toDateString() ? time : `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${time}`;
  }
  async function refreshHistory() {
    let list;
    try { list = await api('GET', '/trials'); } catch (e) { if (!S.historyFailed) fail('listing the trials', e); S.historyFailed = true; return; }
    S.historyFailed = false; lastList = list;
    const tb = $('history').querySelector('tbody');
    const key = JSON.stringify(list.slice(0, 30).map((t) => [t.id, t.state, t.note, t.files.length])) + [...picked].join();
    if (tb.dataset.key === key) return;
    tb.dataset.key = key; tb.innerHTML = '';
    for (const t of list.slice(0, 30)) {
      const tr = document.createElement('tr'); tr.dataset.id = t.id; tr.dataset.state = t.state;
      const st = STATES.includes(t.state) ? t.state : 'unknown';
      tr.innerHTML = `<td><input type="checkbox" class="pick" aria-label="compare ${esc(t.id)}" ${picked.has(t.id) ? 'checked' : ''}></td>` +
        `<td class="trial-cell" title="${esc(t.id)}"><b>${esc(t.name)}</b><br><span class="hint nowrap">${esc(when(t.started_ms))}</span>` +
        (t.note ? `<br><span class="note">${esc(t.note)}</span>` : '') + (t.tags && t.tags.length ? ' ' + t.tags.map((g) => `<span class="tag">${esc(g)}</span>`).join(' ') : '') + '</td>' +
        `<td><span class="badge b-${st}">${esc(stateLabel(t.state))}</span></td>` +
        `<td class="nowrap"><button class="small replay">replay</button> <button class="small more">files…</button></td>`;
      tr.querySelector('.replay').onclick = () => window.replayTrial(t.id); // replay.js
      tr.querySelector('.more').onclick = () => trialDialog(t);
      tr.querySelector('.pick').onchange = (ev) => { if (ev.target.checked) picked.add(t.id); else picked.delete(t.id); pickedChanged(); };
      tb.appendChild(tr);
    }
  }
  window.refreshHistory = refreshHistory;
  function pickedChanged() {
    const n = picked.size; $('compare').disabled = n < 2 || n > 8;
    $('compare-hint').textContent = n ? `${n} selected` + (n < 2 ? ' (pick 2 to 8)' : n > 8 ? ' (at most 8)' : '') : '';
  }

  function trialDialog(t) {
    const base = `${API}/trials/${encodeURIComponent(t.id)}`;
    const files = t.files.map((f) => `<a href="${base}/files/${encodeURIComponent(f)}" download="${esc(t.id)}-${esc(f)}" data-file="${esc(f)}">${esc(f)}</a>`).join(' ');
    dialog('Trial ' + t.id, `<div class="row"><span class="badge b-${esc(t.state)}">${esc(stateLabel(t.state))}</span> <span class="hint">${esc(when(t.started_ms))}</span></div>
      <h3>Files</h3><div class="files">${files || '<span class="hint">none yet</span>'}</div>
      <div class="row"><button id="t-zip">download all as zip</button><span id="t-zip-state" class="hint"></span></div>
      <h3>Note</h3><textarea id="t-note" rows="3" maxlength="4096" placeholder="what this trial was for">${esc(t.note || '')}</textarea>
      <div class="row"><label>tags <input id="t-tags" value="${esc((t.tags || []).join(', '))}" placeholder="baseline, kp-sweep"></label><button id="t-save">save note</button></div>
      <h3>Summary</h3><pre id="t-summary" class="pre hint">loading…</pre>
      <div class="row"><span class="grow"></span><button id="t-delete" class="danger">delete this recording</button></div>`);
    api('GET', `/trials/${encodeURIComponent(t.id)}`).then((d) => { $('t-summary').textContent = d.summary ? JSON.stringify(d.summary, null, 1) : 'no summary yet (the trial has not finished)'; })
      .catch((e) => { if ($('t-summary')) $('t-summary').textContent = 'not loaded: ' + e.message; });
    $('t-zip').onclick = async () => {
      $('t-zip-state').textContent = 'preparing…';
      try {
        const r = await api('GET', `/trials/${encodeURIComponent(t.id)}/archive.zip`, undefined, { raw: true });
        const url = URL.createObjectURL(await r.blob());
        const a = document.createElement('a'); a.href = url; a.download = t.id + '.zip'; document.body.appendChild(a); a.click(); a.remove();
        setTimeout(() => URL.revokeObjectURL(url), 10000);
        $('t-zip-state').textContent = 'downloaded'; ok('downloaded ' + t.id + '.zip');
      } catch (e) { $('t-zip-state').textContent = e.message; fail('zip of ' + t.id, e); }
    };
    $('t-save').onclick = async () => {
      const tags = $('t-tags').value.split(',').map((s) => s.trim()).filter(Boolean);
      try { await api('PUT', `/trials/${encodeURIComponent(t.id)}/annotation`, { note: $('t-note').value, tags }); ok('note saved for ' + t.id); $('history').querySelector('tbody').dataset.key = ''; refreshHistory(); } catch (e) { fail('saving the note', e); }
    };
    $('t-delete').onclick = async () => {
      if (!confirm('Delete the recording ' + t.id + ' and all its files?')) return;
      try { await api('DELETE', `/trials/${encodeURIComponent(t.id)}`); ok('deleted ' + t.id); picked.delete(t.id); pickedChanged(); closeDialog(); refreshHistory(); } catch (e) { fail('deleting ' + t.id, e); }
    };
  }

  // ---- comparison ----
  const COLORS = ['#6fd1ff', '#ffb86f', '#8fd18f', '#ff6f9f', '#c39bff', '#ffe36f', '#6fffe0', '#ff8a6f'];
  async function fetchCompare(ids) {
    try { return await api('GET', '/compare?ids=' + ids.map(encodeURIComponent).join(',')); } catch (e) {
      if (!e.missing) throw e;
    }
    // the station has no /compare: build it from each trial's summary and recorded series
    const trials = await Promise.all(ids.map(async (id) => {
      const [d, r] = await Promise.all([api('GET', `/trials/${encodeURIComponent(id)}`), api('GET', `/trials/${encodeURIComponent(id)}/replay?max_frames=1`)]);
      const s = r.series; const sum = d.summary || {};
      return { id, name: d.name, state: d.state, series: s, summary: {
        final_ebar_pct: s.ebar_pct[s.ebar_pct.length - 1], min_ebar_pct: Math.min(...s.ebar_pct), final_kl: s.kl[s.kl.length - 1], max_kl: Math.max(...s.kl),
        ticks: sum.ticks, sim_time: s.t[s.t.length - 1], kp: sum.kp, law: sum.law, agents: sum.agents } };
    }));
    return { trials, built: 'client' };
  }
  // Overlays series of different trials on one time axis (uPlot needs one shared x).
  function align(trials, key) {
    const ts = [...new Set(trials.flatMap((t) => t.series.t))].sort((a, b) => a - b);
    const cols = trials.map((t) => { const m = new Map(t.series.t.map((x, i) => [x, t.series[key][i]])); return ts.map((x) => (m.has(x) ? m.get(x) : null)); });
    return [ts].concat(cols);
  }
  $('compare').onclick = async () => {
    const ids = [...picked];
    let c;
    try { c = await fetchCompare(ids); } catch (e) { fail('comparing ' + ids.length + ' trials', e); return; }
    const REASON = { completed: 'completed', operator: 'stopped', estop: 'estopped', failed: 'failed', shutdown: 'interrupted' };
    for (const t of c.trials) if (!t.state) t.state = (lastList.find((x) => x.id === t.id) || {}).state || REASON[t.summary.reason] || t.summary.reason || 'running';
    const rows = [['state', (t) => stateLabel(t.state)], ['final E (%)', (t) => num(t.summary.final_ebar_pct, 3)], ['min E (%)', (t) => num(t.summary.min_ebar_pct, 3)],
      ['final KL', (t) => num(t.summary.final_kl, 4)], ['max KL', (t) => num(t.summary.max_kl, 4)], ['ticks', (t) => t.summary.ticks ?? '-'],
      ['sim time', (t) => num(t.summary.sim_time, 2)], ['Kp', (t) => t.summary.kp ?? '-'], ['law', (t) => t.summary.law ?? '-'], ['agents', (t) => t.summary.agents ?? '-']];
    const head = c.trials.map((t, i) => `<th title="${esc(t.id)}"><i class="sw" style="background:${COLORS[i % 8]}"></i>${esc(t.name || t.id)}<br><span class="hint">${esc(when((lastList.find((x) => x.id === t.id) || {}).started_ms))}</span></th>`).join('');
    const body = rows.map(([k, f]) => `<tr><th>${k}</th>${c.trials.map((t) => `<td>${esc(f(t))}</td>`).join('')}</tr>`).join('');
    dialog(`Compare ${c.trials.length} trials`, `<div class="cmp-plots"><div><b>E(t) %</b><div id="cmp-e" class="plot"></div></div><div><b>KL(t)</b><div id="cmp-kl" class="plot"></div></div></div>
      <table id="cmp-table" class="cmp"><thead><tr><th></th>${head}</tr></thead><tbody>${body}</tbody></table>
      ${c.built ? '<div class="hint">built in the browser from each recording (this station has no /compare)</div>' : ''}`);
    const ser = (unit, d) => c.trials.map((t, i) => ({ label: t.name || t.id, stroke: COLORS[i % 8], unit, digits: d }));
    const fit = (floor) => (u, min, max) => [0, window.plotNice(Math.max(floor, (max || 0) * 1.1))];
    const pe = window.makePlot($('cmp-e'), 'E (%)', ser('%', 3), fit(1)); pe.setData(align(c.trials, 'ebar_pct'));
    const pk = window.makePlot($('cmp-kl'), 'KL (nats)', ser('', 4), fit(0.01)); pk.setData(align(c.trials, 'kl'));
    window.swarmlabCompare = [pe, pk]; // the table's header is the legend
    $('cmp-table').dataset.trials = c.trials.length;
  };

  // ---- scenarios ----
  $('scenario-view').onclick = async () => {
    const name = $('scenario').value; if (!name) return;
    try {
      const s = await api('GET', '/scenarios/' + encodeURIComponent(name));
      dialog('Scenario ' + name, `<div class="row"><span class="badge">${esc(s.source || '')}</span> <span class="hint">${esc(s.description || '')}</span></div><pre class="pre" id="scenario-toml">${esc(s.toml || JSON.stringify(s.config, null, 1))}</pre>`);
    } catch (e) { fail('viewing ' + name, e); }
  };
  $('scenario-delete').onclick = async () => {
    const name = $('scenario').value; if (!name || !confirm('Delete the uploaded scenario ' + name + '?')) return;
    try { await api('DELETE', '/scenarios/' + encodeURIComponent(name)); ok('deleted scenario ' + name); refreshScenarios(); } catch (e) { fail('deleting ' + name, e); }
  };
  $('scenario-file').onchange = async (ev) => {
    const file = ev.target.files[0]; ev.target.value = ''; if (!file) return;
    const name = file.name.replace(/\.(toml|json)$/i, '').replace(/[^A-Za-z0-9_-]/g, '-').slice(0, 64);
    const text = await file.text();
    let body;
    if (/\.json$/i.test(file.name)) { try { body = { name, scenario: JSON.parse(text) }; } catch (e) { toast('bad', file.name + ' is not valid JSON: ' + e.message); return; } }
    else body = { name, toml: text };
    try { await api('POST', '/scenarios', body); ok('uploaded scenario ' + name); await refreshScenarios(); $('scenario').value = name; } catch (e) { fail('uploading ' + file.name, e); }
  };
})();
