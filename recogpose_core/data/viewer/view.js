// recogpose viewer: video frames beside the 3D skeleton on one timeline, with per-frame charts.
// Plain canvas and vanilla JavaScript; the data is the JSON block "recogpose-data" of the page.
(function () {
  "use strict";
  const D = JSON.parse(document.getElementById("recogpose-data").textContent);
  const $ = (id) => document.getElementById(id);

  // ------------------------------------------------------------------ data
  function bytes(b64) {
    const bin = atob(b64);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return new DataView(out.buffer);
  }
  function int16Coords(b64) {  // millimetres, -32768 = missing -> cm, NaN
    const dv = bytes(b64);
    const out = new Float32Array(dv.byteLength / 2);
    for (let i = 0; i < out.length; i++) {
      const v = dv.getInt16(2 * i, true);
      out[i] = v === -32768 ? NaN : v / 10;
    }
    return out;
  }
  function float32s(b64) {
    const dv = bytes(b64);
    const out = new Float32Array(dv.byteLength / 4);
    for (let i = 0; i < out.length; i++) out[i] = dv.getFloat32(4 * i, true);
    return out;
  }

  const S = D.frames.length;                 // timeline samples
  const J = D.joint_names.length;
  const coords = int16Coords(D.joints);      // S * J * 3, cm
  const series = D.series.map((s) => Object.assign({}, s, { v: float32s(s.values) }));
  const images = D.images;
  const state = { k: 0, playing: false, yaw: 0, pitch: 0.28, dist: 430 };

  function pose(k) {
    const o = k * J * 3;
    return Number.isNaN(coords[o]) ? null : coords.subarray(o, o + J * 3);
  }
  // the ground and the vertical centre of the view from the whole track
  let ground = Infinity, top = -Infinity;
  for (let k = 0; k < S; k++) {
    const p = pose(k);
    if (!p) continue;
    for (let j = 0; j < J; j++) { ground = Math.min(ground, p[3 * j + 1]); top = Math.max(top, p[3 * j + 1]); }
  }
  if (!Number.isFinite(ground)) { ground = -95; top = 75; }
  ground -= 4;  // ankle to sole
  const centreY = (ground + top) / 2;

  function lastAtOrBefore(sorted, x) {       // index of the last entry <= x (0 if none)
    let lo = 0, hi = sorted.length - 1, best = 0;
    while (lo <= hi) {
      const mid = (lo + hi) >> 1;
      if (sorted[mid] <= x) { best = mid; lo = mid + 1; } else hi = mid - 1;
    }
    return best;
  }

  // ------------------------------------------------------------------ header
  $("title").textContent = D.title;
  const notes = Object.entries(D.notes).map(([k, v]) => k + ": " + v);
  const nth = (s) => (s === 1 ? "every frame" : "every " + s + "th frame");
  notes.push("skeleton: " + nth(D.sample_stride) + " (" + S + " of " + D.n_frames + " track frames), " +
             D.fps.toFixed(2) + " frames/s");
  if (images) {
    notes.push("video: " + nth(images.stride) + " embedded (" + images.frames.length + " JPEG images, " +
               images.width + "x" + images.height + " of " + images.source_size.join("x") +
               "); between them the last earlier image is shown");
  } else {
    notes.push("video: no frames in this page");
  }
  for (const line of notes) {
    const div = document.createElement("div");
    div.textContent = line;
    div.title = line;
    $("notes").appendChild(div);
  }

  // ------------------------------------------------------------------ video panel
  const video = $("video"), vctx = video.getContext("2d");
  if (images && images.width) { video.width = images.width; video.height = images.height; }
  const cache = new Map();
  function image(i) {
    let im = cache.get(i);
    if (!im) {
      im = new Image();
      im.onload = () => { if (wantedImage() === i) drawVideo(); };
      im.src = "data:image/jpeg;base64," + images.data[i];
      cache.set(i, im);
      if (cache.size > 200) cache.delete(cache.keys().next().value);
    }
    return im;
  }
  function wantedImage() { return images ? lastAtOrBefore(images.frames, D.frames[state.k]) : -1; }
  function drawVideo() {
    if (!images) {
      vctx.fillStyle = "#333"; vctx.fillRect(0, 0, video.width, video.height);
      centredText(vctx, video, "no video frames in this page", "#ddd");
      $("video-cap").textContent = "video";
      return;
    }
    const i = wantedImage();
    const im = image(i);
    for (let d = 1; d <= 3 && i + d < images.frames.length; d++) image(i + d);  // decode ahead
    if (im.complete && im.naturalWidth) {
      vctx.drawImage(im, 0, 0, video.width, video.height);
      document.body.dataset.videoFrame = String(images.frames[i]);
    }
    $("video-cap").textContent = "overlay, image of frame " + images.frames[i];
  }
  function centredText(ctx, canvas, text, colour) {
    ctx.fillStyle = colour; ctx.font = "bold 22px system-ui, sans-serif";
    ctx.textAlign = "center"; ctx.textBaseline = "middle";
    ctx.fillText(text, canvas.width / 2, canvas.height / 2);
    ctx.textAlign = "start"; ctx.textBaseline = "alphabetic";
  }

  // ------------------------------------------------------------------ 3D skeleton panel
  const sk = $("skeleton"), sctx = sk.getContext("2d");
  function project(x, y, z) {               // camera axes (x right, y up, z toward the camera)
    const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
    const x1 = cy * x + sy * z, z1 = -sy * x + cy * z;
    const yc = y - centreY;
    const y2 = cp * yc - sp * z1, z2 = sp * yc + cp * z1;
    const depth = Math.max(state.dist - z2, 1);
    const f = 1.9 * sk.height;
    return [sk.width / 2 + f * x1 / depth, sk.height / 2 - f * y2 / depth, depth];
  }
  function line(a, b, colour, width) {
    sctx.strokeStyle = colour; sctx.lineWidth = width;
    sctx.beginPath(); sctx.moveTo(a[0], a[1]); sctx.lineTo(b[0], b[1]); sctx.stroke();
  }
  function drawSkeleton() {
    sctx.fillStyle = "#f4f6f8"; sctx.fillRect(0, 0, sk.width, sk.height);
    for (let g = -150; g <= 150; g += 25) {  // ground grid, 25 cm
      const colour = g === 0 ? "#9aa4ae" : "#cfd5db";
      line(project(g, ground, -150), project(g, ground, 150), colour, 1);
      line(project(-150, ground, g), project(150, ground, g), colour, 1);
    }
    line(project(0, ground, 0), project(0, ground, 60), "#7a8794", 2);  // toward the camera
    const p = pose(state.k);
    if (!p) {
      centredText(sctx, sk, "no pose", "#b03030");
      return;
    }
    const pts = [];
    for (let j = 0; j < J; j++) pts.push(project(p[3 * j], p[3 * j + 1], p[3 * j + 2]));
    const bones = D.bones.map(([a, b], i) => ({ a, b, colour: D.bone_colours[i], depth: pts[a][2] + pts[b][2] }));
    bones.sort((u, v) => v.depth - u.depth);  // far first
    sctx.lineCap = "round";
    for (const bone of bones) line(pts[bone.a], pts[bone.b], bone.colour, 5);
    sctx.fillStyle = "#fff"; sctx.strokeStyle = "#333"; sctx.lineWidth = 1;
    for (const q of pts) { sctx.beginPath(); sctx.arc(q[0], q[1], 3, 0, 2 * Math.PI); sctx.fill(); sctx.stroke(); }
    sctx.fillStyle = "#333"; sctx.font = "12px system-ui, sans-serif";
    const facing = series.find((s) => s.name === "facing_deg");
    if (facing && Number.isFinite(facing.v[state.k])) sctx.fillText("facing " + facing.v[state.k].toFixed(0) + " deg", 8, 16);
  }
  let drag = null;
  sk.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; sk.style.cursor = "grabbing"; });
  window.addEventListener("mouseup", () => { drag = null; sk.style.cursor = "grab"; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    state.yaw += (e.clientX - drag[0]) * 0.01;
    state.pitch = Math.max(-0.2, Math.min(1.5, state.pitch + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY];
    drawSkeleton();
  });
  sk.addEventListener("wheel", (e) => {
    e.preventDefault();
    state.dist = Math.max(200, Math.min(1500, state.dist * Math.exp(e.deltaY * 0.001)));
    drawSkeleton();
  }, { passive: false });
  sk.addEventListener("dblclick", () => { state.yaw = 0; state.pitch = 0.28; state.dist = 430; drawSkeleton(); });

  // ------------------------------------------------------------------ charts
  const groups = { track: "track", diagnostics: "diagnostics", errors: "errors against ground truth" };
  const charts = [];
  for (const [group, heading] of Object.entries(groups)) {
    const members = series.filter((s) => s.group === group);
    if (!members.length) continue;
    const h = document.createElement("h2");
    h.textContent = heading;
    $("charts").appendChild(h);
    for (const s of members) {
      const row = document.createElement("div");
      row.className = "row";
      const lab = document.createElement("div");
      lab.className = "lab";
      const canvas = document.createElement("canvas");
      canvas.height = s.name === "valid" ? 18 : 46;
      row.appendChild(lab); row.appendChild(canvas);
      $("charts").appendChild(row);
      let lo = Infinity, hi = -Infinity;
      for (const x of s.v) if (Number.isFinite(x)) { lo = Math.min(lo, x); hi = Math.max(hi, x); }
      if (hi <= lo) { hi = lo + 1; }
      const chart = { s, lab, canvas, lo, hi, base: null };
      canvas.addEventListener("click", (e) => {
        const r = canvas.getBoundingClientRect();
        setSample(Math.round((e.clientX - r.left) / r.width * (S - 1)));
      });
      charts.push(chart);
    }
  }
  const fmt = (x) => (Number.isFinite(x) ? (Math.abs(x) >= 100 || Number.isInteger(x) ? x.toFixed(0) : x.toPrecision(3)) : "-");
  function renderChart(c) {                  // the series once, into an offscreen canvas
    const w = Math.max(50, Math.floor(c.canvas.clientWidth || 600)), h = c.canvas.height;
    c.canvas.width = w;
    const off = document.createElement("canvas");
    off.width = w; off.height = h;
    const ctx = off.getContext("2d");
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    const v = c.s.v, n = v.length;
    const X = (k) => (n > 1 ? k / (n - 1) * (w - 1) : w / 2);
    if (c.s.name === "valid") {
      for (let k = 0; k < n; k++) {
        ctx.fillStyle = v[k] > 0.5 ? "#5cb85c" : "#d9d9d9";
        ctx.fillRect(Math.floor(X(k)), 2, Math.max(1, Math.ceil(w / n)), h - 4);
      }
    } else {
      const Y = (x) => h - 3 - (x - c.lo) / (c.hi - c.lo) * (h - 6);
      ctx.strokeStyle = c.s.group === "errors" ? "#c0392b" : "#2c6fb7";
      ctx.lineWidth = 1.2;
      ctx.beginPath();
      let open = false;
      const step = Math.max(1, Math.floor(n / (2 * w)));  // min and max of each step: long series stay fast
      for (let k = 0; k < n; k += step) {
        let mn = Infinity, mx = -Infinity;
        for (let q = k; q < Math.min(n, k + step); q++) if (Number.isFinite(v[q])) { mn = Math.min(mn, v[q]); mx = Math.max(mx, v[q]); }
        if (!Number.isFinite(mn)) { open = false; continue; }
        const x = X(k);
        if (!open) { ctx.moveTo(x, Y(mn)); open = true; } else ctx.lineTo(x, Y(mn));
        if (mx > mn) ctx.lineTo(x, Y(mx));
      }
      ctx.stroke();
      ctx.fillStyle = "#888"; ctx.font = "10px system-ui, sans-serif";
      ctx.fillText(fmt(c.hi), 2, 10); ctx.fillText(fmt(c.lo), 2, h - 2);
    }
    c.base = off;
  }
  function drawCharts() {
    for (const c of charts) {
      if (!c.base || c.base.width !== Math.max(50, Math.floor(c.canvas.clientWidth || 600))) renderChart(c);
      const ctx = c.canvas.getContext("2d");
      ctx.drawImage(c.base, 0, 0);
      const x = S > 1 ? state.k / (S - 1) * (c.canvas.width - 1) : c.canvas.width / 2;
      ctx.strokeStyle = "#e03030"; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, c.canvas.height); ctx.stroke();
      const val = c.s.v[state.k];
      const text = c.s.name === "valid" ? (val > 0.5 ? "yes" : "no") : fmt(val) + (c.s.unit ? " " + c.s.unit : "");
      c.lab.innerHTML = "";
      const b = document.createElement("b");
      b.textContent = c.s.label;
      c.lab.appendChild(b);
      c.lab.appendChild(document.createTextNode(" " + text));
    }
  }
  window.addEventListener("resize", () => { for (const c of charts) c.base = null; drawCharts(); });

  // ------------------------------------------------------------------ timeline
  const slider = $("slider");
  slider.max = String(Math.max(0, S - 1));
  function setSample(k) {
    state.k = Math.max(0, Math.min(S - 1, k | 0));
    slider.value = String(state.k);
    const f = D.frames[state.k];
    $("frame-label").textContent = "frame " + f + " / " + D.frames[S - 1] + "  ·  " + (f / D.fps).toFixed(2) + " s";
    document.body.dataset.frame = String(f);
    drawVideo(); drawSkeleton(); drawCharts();
  }
  slider.addEventListener("input", () => setSample(Number(slider.value)));
  let clock = null;
  function tick(now) {
    if (!state.playing) return;
    const target = clock.frame + (now - clock.t0) / 1000 * D.fps * Number($("speed").value);
    const k = lastAtOrBefore(D.frames, target);
    if (k !== state.k) setSample(k);
    if (k >= S - 1) { setPlaying(false); return; }
    requestAnimationFrame(tick);
  }
  function setPlaying(on) {
    state.playing = on && S > 1;
    $("play").textContent = state.playing ? "pause" : "play";
    if (state.playing) {
      if (state.k >= S - 1) setSample(0);
      clock = { t0: performance.now(), frame: D.frames[state.k] };
      requestAnimationFrame(tick);
    }
  }
  $("play").addEventListener("click", () => setPlaying(!state.playing));
  $("speed").addEventListener("change", () => { if (state.playing) setPlaying(true); });
  document.addEventListener("keydown", (e) => {
    if (e.target && e.target.tagName === "SELECT") return;
    const step = e.shiftKey ? 10 : 1;
    if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
      e.preventDefault();
      setPlaying(false);
      setSample(state.k + (e.key === "ArrowRight" ? step : -step));
    } else if (e.key === " ") {
      e.preventDefault();
      setPlaying(!state.playing);
    } else if (e.key === "Home" || e.key === "End") {
      e.preventDefault();
      setSample(e.key === "Home" ? 0 : S - 1);
    }
  });

  let first = 0;
  while (first < S - 1 && !pose(first)) first++;
  setSample(first);                          // the first tracked frame
  document.body.dataset.ready = "1";
})();
