// swarmlab dashboard: parameter sweeps under the station's data root (the Sweeps tab). Lists
// them from /sweeps, live (every 3 s while the tab is open, every 10 s for the tab's count, so
// a sweep started anywhere appears without a reload); shows the chosen one's table (status
// first, the varied values, seed, final E and KL) read live from its trials, its plots and
// sweep.csv; starts a sweep of a scenario on the station (POST /sweeps) and stops it.
'use strict';

(() => {
  const card = $('sweeps-card');
  if (!card) return;
  card.innerHTML = '<h2>Sweeps <span id="sweep-count" class="hint"></span></h2>' +
    '<div class="row"><select id="sweep-pick" aria-label="sweep"></select>' +
    ' <button id="sweep-refresh" class="small">refresh</button> <a id="sweep-csv" target="_blank" hidden>sweep.csv</a>' +
    ' <button id="sweep-stop" class="small danger" hidden title="start no further trial; the running ones finish">stop</button></div>' +
    '<div id="sweep-info" class="hint">no sweeps yet</div>' +
    '<div class="sweep-table"><table id="sweep-rows"><thead></thead><tbody></tbody></table></div>' +
    '<div id="sweep-plots"></div>' +
    '<h3>New sweep <span class="hint">headless trials on the station, while no trial runs</span></h3>' +
    '<div class="row"><select id="sweep-scenario" aria-label="sweep scenario"></select>' +
    ' <label>seeds <input id="sweep-seeds" type="number" min="1" max="16" value="1"></label>' +
    ' <label>jobs <input id="sweep-jobs" type="number" min="1" max="8" value="1"></label></div>' +
    '<div class="row"><label class="grow">vary <input id="sweep-vary" value="control.kp=10,20" placeholder="control.kp=10,20,40 (space between keys)"></label></div>' +
    '<div class="row"><label class="grow">set <input id="sweep-set" value="sim.duration=1 grid.mesh=64" placeholder="sim.duration=2 agents.count=50"></label></div>' +
    '<div class="row"><button id="sweep-start">Start sweep</button><span id="sweep-ack" class="ack"></span></div>';
  const pick = $('sweep-pick');
  const base = (id) => `${API}/sweeps/${encodeURIComponent(id)}`;
  const fmt = (v, d) => (v === null || v === undefined) ? '' : Number(v).toFixed(d);
  const cell = (tag, text) => { const c = document.createElement(tag); c.textContent = text; return c; };
  let plotsKey = '';
  const visible = () => !$('tab-sweeps').hidden;

  async function show(id) {
    if (!id) return;
    let d;
    try { d = await api('GET', `/sweeps/${encodeURIComponent(id)}`); } catch (e) { $('sweep-info').textContent = 'not loaded: ' + e.message; return; }
    $('sweep-info').textContent = `${d.scenario}: ${d.trials} trials (${d.done} done, ${d.failed} failed, ` +
      `${d.running} running, ${d.pending} pending), ${d.seeds} seed(s)` + (d.robots ? `, ${d.robots} robots` : '') + (d.active ? '; running on this station' : '');
    $('sweep-info').dataset.done = d.done; $('sweep-info').dataset.trials = d.trials;
    $('sweep-csv').href = `${base(id)}/files/sweep.csv`; $('sweep-csv').hidden = !d.files.includes('sweep.csv');
    $('sweep-stop').hidden = !d.active;
    const head = document.createElement('tr');
    for (const h of ['#', 'status', ...d.keys, 'seed', 'final E %', 'final KL']) head.appendChild(cell('th', h));
    $('sweep-rows').querySelector('thead').replaceChildren(head);
    const body = $('sweep-rows').querySelector('tbody'); body.replaceChildren();
    for (const r of d.rows) {
      const tr = document.createElement('tr'); tr.dataset.status = r.status;
      for (const v of [r.index, r.status, ...r.values, r.seed, fmt(r.final_ebar_pct, 2), fmt(r.final_kl, 4)]) tr.appendChild(cell('td', String(v)));
      tr.children[1].className = 'badge-cell s-' + r.status;
      if (r.error) tr.title = r.error;
      body.appendChild(tr);
    }
    const key = id + d.modified_ms + d.files.join();
    if (key === plotsKey) return;
    plotsKey = key;
    const plots = $('sweep-plots'); plots.replaceChildren();
    for (const f of d.files.filter((n) => n.endsWith('.png'))) {
      const img = document.createElement('img');
      img.src = `${base(id)}/files/${encodeURIComponent(f)}?t=${d.modified_ms}`; img.alt = f; img.className = 'camera';
      plots.appendChild(img);
    }
  }

  async function list() {
    let all;
    try { all = await api('GET', '/sweeps'); } catch (_) { return; } // the status pill says when the station is lost
    $('sweeps-count').textContent = all.length ? `(${all.length})` : '';
    $('sweep-count').textContent = all.length ? `${all.length} under the data root` : '';
    card.dataset.sweeps = all.length;
    const keep = pick.value;
    pick.replaceChildren(...all.map((s) => { const o = document.createElement('option'); o.value = s.id; o.textContent = `${s.id} (${s.keys.join(' x ') || 'seeds'})` + (s.active ? ' running' : ''); return o; }));
    if (all.some((s) => s.id === keep)) pick.value = keep;
    if (!all.length) { $('sweep-info').textContent = 'no sweeps yet: start one below, or with `swarmlab sweep --out <data_root>/<name>`'; return; }
    if (visible()) await show(pick.value);
  }

  async function scenarios() {
    try {
      const l = await api('GET', '/scenarios'); const sel = $('sweep-scenario'); const keep = sel.value;
      sel.replaceChildren(...l.map((s) => { const o = document.createElement('option'); o.value = s.name; o.textContent = s.name; return o; }));
      if (keep && l.some((s) => s.name === keep)) sel.value = keep;
    } catch (_) { /* shown by the trial card */ }
  }

  $('sweep-start').onclick = async () => {
    const words = (id) => $(id).value.split(/\s+/).filter(Boolean);
    const body = { scenario: $('sweep-scenario').value, vary: words('sweep-vary'), set: words('sweep-set'), seeds: Number($('sweep-seeds').value) || 1, jobs: Number($('sweep-jobs').value) || 1 };
    const ack = $('sweep-ack');
    try {
      const r = await api('POST', '/sweeps', body);
      ack.className = 'ack'; ack.textContent = `${r.id}: ${r.trials} trials started`; ack.dataset.id = r.id;
      ok(`sweep ${r.id} started (${r.trials} trials)`);
      await list(); pick.value = r.id; await show(r.id);
    } catch (e) { ack.className = 'ack bad'; ack.textContent = 'refused: ' + e.message; fail('starting the sweep', e); }
  };
  $('sweep-stop').onclick = async () => {
    try { await api('POST', `/sweeps/${encodeURIComponent(pick.value)}/stop`); ok('sweep ' + pick.value + ': no further trials start'); await show(pick.value); } catch (e) { fail('stopping the sweep', e); }
  };
  pick.onchange = () => { plotsKey = ''; show(pick.value); };
  $('sweep-refresh').onclick = list;
  window.refreshSweeps = () => { scenarios(); list(); };
  list();
  setInterval(() => { if (visible()) list(); }, 3000);
  setInterval(() => { if (!visible()) list(); }, 10000);
})();
