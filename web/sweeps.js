// swarmlab dashboard: parameter sweeps under the station's data root. Lists them from
// /sweeps, shows the chosen one's table (varied keys, seed, final/min E, final/max KL, status)
// read live from its trials, its plots and a link to sweep.csv. Refreshes every 10 s.
'use strict';

(() => {
  const card = $('sweeps-card');
  if (!card) return;
  card.innerHTML = '<h2>Sweeps</h2>' +
    '<div class="row"><select id="sweep-pick" aria-label="sweep"></select>' +
    ' <button id="sweep-refresh">Refresh</button> <a id="sweep-csv" target="_blank">sweep.csv</a></div>' +
    '<div id="sweep-info" class="hint"></div>' +
    '<div style="overflow:auto;max-height:320px"><table id="sweep-rows"><thead></thead><tbody></tbody></table></div>' +
    '<div id="sweep-plots"></div>';
  const pick = $('sweep-pick');
  const base = (id) => `${API}/sweeps/${encodeURIComponent(id)}`;
  const num = (v, d) => (v === null || v === undefined) ? '' : Number(v).toFixed(d);
  const cell = (tag, text) => { const c = document.createElement(tag); c.textContent = text; return c; };

  async function show(id) {
    if (!id) return;
    let d;
    try { d = await api('GET', `/sweeps/${encodeURIComponent(id)}`); } catch (_) { return; } // shown in msg
    $('sweep-info').textContent = `${d.scenario}: ${d.trials} trials (${d.done} done, ${d.failed} failed, ` +
      `${d.running} running, ${d.pending} pending), ${d.seeds} seed(s)` + (d.robots ? `, ${d.robots} robots` : '');
    $('sweep-csv').href = `${base(id)}/files/sweep.csv`;
    const head = document.createElement('tr');
    for (const h of ['#', ...d.keys, 'seed', 'final E %', 'min E %', 'final KL', 'max KL', 'wall s', 'status']) head.appendChild(cell('th', h));
    const thead = $('sweep-rows').querySelector('thead'); thead.replaceChildren(head);
    const body = $('sweep-rows').querySelector('tbody'); body.replaceChildren();
    for (const r of d.rows) {
      const tr = document.createElement('tr');
      for (const v of [r.index, ...r.values, r.seed, num(r.final_ebar_pct, 2), num(r.min_ebar_pct, 2),
        num(r.final_kl, 4), num(r.max_kl, 4), num(r.wall_time_s, 1), r.status]) tr.appendChild(cell('td', String(v)));
      if (r.error) tr.title = r.error;
      body.appendChild(tr);
    }
    const plots = $('sweep-plots'); plots.replaceChildren();
    for (const f of d.files.filter((n) => n.endsWith('.png'))) {
      const img = document.createElement('img');
      img.src = `${base(id)}/files/${encodeURIComponent(f)}?t=${d.modified_ms}`; img.alt = f; img.className = 'camera';
      plots.appendChild(img);
    }
  }

  async function list() {
    let all;
    try { all = await api('GET', '/sweeps'); } catch (_) { return; }
    card.hidden = all.length === 0;
    const keep = pick.value;
    pick.replaceChildren(...all.map((s) => { const o = document.createElement('option'); o.value = s.id; o.textContent = `${s.id} (${s.keys.join(' x ') || 'seeds'})`; return o; }));
    if (all.some((s) => s.id === keep)) pick.value = keep;
    await show(pick.value);
  }

  pick.onchange = () => show(pick.value);
  $('sweep-refresh').onclick = list;
  list();
  setInterval(() => { if (!card.hidden) list(); }, 10000);
})();
