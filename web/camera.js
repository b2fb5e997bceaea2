// swarmlab dashboard: the annotated camera view (vision builds with an image-producing
// camera). Shown while /status says a view exists; the <img> reads the MJPEG stream.
'use strict';

(() => {
  const card = $('camera-card'); const img = $('camera-img');
  async function check() {
    let st;
    try { st = await api('GET', '/status'); } catch (_) { return; }
    const cam = st.camera || {};
    const on = !!cam.view;
    card.hidden = !on;
    $('camera-info').textContent = on
      ? `${cam.view_width || ''} px at ${cam.view_fps || ''} fps; ${cam.stalled ? 'STALLED' : 'live'}; stalls ${cam.stalls || 0}`
      : '';
    if (on && !img.dataset.on) { img.src = API + '/camera/stream'; img.dataset.on = '1'; }
    if (!on && img.dataset.on) { img.removeAttribute('src'); delete img.dataset.on; }
  }
  img.onerror = () => { delete img.dataset.on; }; // the next check reconnects
  setInterval(check, 3000);
  check();
})();
