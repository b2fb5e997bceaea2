// swarmlab dashboard: replay of a recorded trial. Loads /trials/{id}/replay and shows one
// recorded frame at a time through app.js's drawing (S.replay = { frame, series, density }):
// the agents and robots, the desired modes where they were then and the desired density
// heatmap (from the recorded specification and its live changes); a scrubber, play/pause and
// speed; "Live view" returns to the stream. A replay that cannot be loaded is reported.
'use strict';

(() => {
  const R = { data: null, playing: false, pos: 0, wall: 0, speed: 1 };
  const panel = $('replay-panel'); const scrub = $('replay-scrub'); const playBtn = $('replay-play');

  const GRID = 48; // heatmap cells per side
  // the desired specification in force at `tick` (the start's, or the last live change before)
  function specAt(tick) {
    let spec = null;
    for (const c of (R.data && R.data.desired) || []) { if (c.tick <= tick) spec = c.desired; else break; }
    return spec;
  }
  function toFrame(f) {
    const spec = specAt(f.tick);
    const modes = spec ? spec.modes.map((m) => modeAt(m, f.t)) : [];
    return { tick: f.tick, t: f.t, agents: f.agents, robots: f.robots, references: f.references, metrics: f.metrics, modes, spec };
  }

  function show(i) {
    const d = R.data; if (!d) return;
    const k = Math.max(0, Math.min(d.frames.length - 1, i | 0));
    const f = d.frames[k];
    S.replay.frame = toFrame(f); S.replay.index = k;
    S.replay.density = S.replay.frame.spec ? { n: GRID, desired: window.desiredGrid(S.replay.frame.spec, f.t, GRID) } : null;
    scrub.value = String(k);
    $('replay-t').textContent = f.t.toFixed(2);
  }

  // the last frame at or before tick position `pos`
  function indexAt(pos) {
    const fr = R.data.frames; let lo = 0, hi = fr.length - 1;
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (fr[mid].tick <= pos) lo = mid; else hi = mid - 1; }
    return lo;
  }

  function setPlaying(on) {
    R.playing = on; playBtn.textContent = on ? 'pause' : 'play';
    if (on) {
      const fr = R.data.frames;
      if (S.replay.index >= fr.length - 1) show(0);
      R.pos = fr[S.replay.index].tick; R.wall = performance.now();
      requestAnimationFrame(step);
    }
  }

  function step(now) {
    if (!R.playing || !R.data || !S.replay) return;
    R.pos += (now - R.wall) / 1000 * R.data.tick_hz * R.speed; R.wall = now;
    const fr = R.data.frames;
    show(indexAt(R.pos));
    if (R.pos >= fr[fr.length - 1].tick) { setPlaying(false); return; }
    requestAnimationFrame(step);
  }

  async function open(id) {
    let d;
    try { d = await api('GET', `/trials/${encodeURIComponent(id)}/replay`); } catch (e) { fail('replaying ' + id, e); return; }
    if (!d.frames || !d.frames.length) { toast('bad', 'replaying ' + id + ' failed: the recording has no frames'); return; }
    R.data = d; R.playing = false; playBtn.textContent = 'play';
    S.replay = { id, index: 0, frame: null, density: null, series: { t: d.series.t, e: d.series.ebar_pct, kl: d.series.kl } };
    scrub.min = '0'; scrub.max = String(d.frames.length - 1); scrub.value = '0';
    $('replay-id').textContent = id;
    $('replay-end').textContent = d.frames[d.frames.length - 1].t.toFixed(2);
    $('replay-info').textContent = `${d.frames.length} of ${d.frames_recorded} recorded frames (stride ${d.stride})` +
      (d.partial ? '; the recording was cut off, shown up to its last complete frame' : '') + (d.complete ? '' : '; trial not finished') +
      ((d.desired || []).length ? `; heatmap: the desired density (${d.desired.length - 1} live change(s)); the estimate is not recorded` : '; no desired density recorded');
    panel.hidden = false;
    show(0);
    msg('replaying ' + id);
  }

  function live() {
    R.playing = false; R.data = null; S.replay = null; panel.hidden = true; msg('');
  }

  scrub.oninput = () => { if (R.data) { show(Number(scrub.value)); R.pos = R.data.frames[S.replay.index].tick; R.wall = performance.now(); } };
  playBtn.onclick = () => { if (R.data) setPlaying(!R.playing); };
  $('replay-speed').onchange = () => { R.speed = Number($('replay-speed').value) || 1; };
  $('replay-live').onclick = live;
  window.replayTrial = open;
  window.liveView = live;
})();
