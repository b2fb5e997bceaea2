// swarmlab dashboard: the E(t) and KL(t) plots (uPlot, vendored under /vendor): axes with
// ticks and units, ranges from 0 (so a flat 5.1 % does not look like noise), zoom by dragging
// (double-click resets), the running trial's history fetched when the page loads, streaming
// updates a few times a second, and the replayed trial with its time cursor.
'use strict';

(() => {
  const AXIS = { stroke: '#9fb3c8', grid: { stroke: '#1f2730', width: 1 }, ticks: { stroke: '#2f3a46', width: 1 }, font: '11px system-ui, sans-serif', labelFont: '12px system-ui, sans-serif' };
  const live = { id: null, t: [], e: [], kl: [], dirty: false, loading: null };
  const MAX_POINTS = 20000;
  const LEGEND = 24; // px under each plot for uPlot's legend (values under the cursor)
  let cursorT = null; let shown = null; // which series the plots hold: 'live' or a replay id

  function nice(v) { // the first of 1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10 x 10^k at or above v
    if (!(v > 0)) return 1;
    const p = 10 ** Math.floor(Math.log10(v)); const m = v / p;
    return [1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10].find((s) => s >= m - 1e-9) * p;
  }
  function yRange(select, floor) {
    return (u, min, max) => {
      const mode = $(select).value;
      if (mode === '100') return [0, 100];
      if (mode === 'auto') { const pad = Math.max((max - min) * 0.1, 1e-6); return [min - pad, max + pad]; }
      return [0, nice(Math.max(floor, (max || 0) * 1.1))];
    };
  }
  const cursorPlugin = { hooks: { draw: [(u) => {
    if (cursorT === null) return;
    const x = u.valToPos(cursorT, 'x', true); const c = u.ctx;
    c.save(); c.strokeStyle = '#ff5a5f'; c.lineWidth = 2; c.beginPath(); c.moveTo(x, u.bbox.top); c.lineTo(x, u.bbox.top + u.bbox.height); c.stroke(); c.restore();
  }] } };

  // A plot of one or more series over t; `series`: [{label, stroke, unit, digits}].
  function makePlot(el, yLabel, series, range) {
    const r = el.getBoundingClientRect();
    const opts = {
      width: Math.max(200, Math.floor(r.width)), height: Math.max(100, Math.floor(r.height) - LEGEND),
      pxAlign: 0, legend: { show: true, live: true },
      cursor: { drag: { x: true, y: false }, points: { size: 5 } },
      scales: { x: { time: false, range: (u, min, max) => [0, Math.max(1, max || 0)] }, y: { range } },
      axes: [Object.assign({ label: 't (time units)', size: 36, labelSize: 16 }, AXIS),
        Object.assign({ label: yLabel, size: 54, labelSize: 16 }, AXIS)],
      series: [{ label: 't', value: (u, v) => (v === null || v === undefined ? '-' : v.toFixed(2)) }].concat(series.map((s) => ({
        label: s.label, stroke: s.stroke, width: 1.5, spanGaps: true,
        value: (u, v) => (v === null || v === undefined ? '-' : v.toFixed(s.digits) + (s.unit ? ' ' + s.unit : '')),
      }))),
      plugins: [cursorPlugin],
    };
    const u = new uPlot(opts, [[]].concat(series.map(() => [])), el);
    new ResizeObserver(() => { const b = el.getBoundingClientRect(); u.setSize({ width: Math.max(200, Math.floor(b.width)), height: Math.max(100, Math.floor(b.height) - LEGEND) }); }).observe(el);
    return u;
  }
  window.makePlot = makePlot;
  window.plotNice = nice;

  const pe = makePlot($('plot-e'), 'E (%)', [{ label: 'E', stroke: '#6fd1ff', unit: '%', digits: 3 }], yRange('e-range', 1));
  const pk = makePlot($('plot-kl'), 'KL (nats)', [{ label: 'KL', stroke: '#ffb86f', unit: '', digits: 4 }], yRange('kl-range', 0.01));
  window.swarmlabPlots = { e: pe, kl: pk, live };
  $('e-range').onchange = () => { pe.setScale('y', { min: 0, max: 1 }); pe.redraw(); live.dirty = true; };
  $('kl-range').onchange = () => { pk.setScale('y', { min: 0, max: 1 }); pk.redraw(); live.dirty = true; };

  function trim() {
    while (live.t.length > MAX_POINTS) { // halve the resolution rather than forget the start
      const keep = (a) => a.filter((_, i) => i % 2 === 0);
      live.t = keep(live.t); live.e = keep(live.e); live.kl = keep(live.kl);
    }
  }
  window.plotReset = (id) => {
    live.id = id; live.t = []; live.e = []; live.kl = []; live.dirty = true;
    live.loading = loadHistory(id);
  };
  // The series so far of the running trial (its metrics.csv, through the replay endpoint).
  async function loadHistory(id) {
    let d;
    try { d = await api('GET', `/trials/${encodeURIComponent(id)}/replay?max_frames=1`); } catch (e) {
      if (e.status !== 422) logLine('info', 'plot history of ' + id + ' not loaded: ' + e.message); // 422: nothing recorded yet
      return;
    }
    if (live.id !== id || !d.series) return;
    const t0 = live.t.length ? live.t[0] : Infinity;
    const n = d.series.t.findIndex((t) => t >= t0); const k = n < 0 ? d.series.t.length : n;
    live.t = d.series.t.slice(0, k).concat(live.t); live.e = d.series.ebar_pct.slice(0, k).concat(live.e); live.kl = d.series.kl.slice(0, k).concat(live.kl);
    live.history = k; live.dirty = true; trim();
  }
  window.plotPush = (f) => {
    if (S.status && S.status.state === 'idle') return; // the last frame of an ended trial
    if (f.trial !== live.id) window.plotReset(f.trial);
    const n = live.t.length;
    if (n && f.t <= live.t[n - 1]) return;
    live.t.push(f.t); live.e.push(f.metrics.ebar_pct); live.kl.push(f.metrics.kl); live.dirty = true; trim();
  };
  window.plotCursor = (t) => { if (t !== cursorT) { cursorT = t; pe.redraw(false); pk.redraw(false); } };

  setInterval(() => {
    const rp = S.replay;
    if (rp) {
      if (shown !== rp.id) { shown = rp.id; pe.setData([rp.series.t, rp.series.e]); pk.setData([rp.series.t, rp.series.kl]); }
      return;
    }
    if (shown !== 'live' || live.dirty) {
      shown = 'live'; live.dirty = false;
      pe.setData([live.t, live.e]); pk.setData([live.t, live.kl]);
    }
  }, 250);
})();
