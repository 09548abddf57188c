// wsnmocap live view: our own small WebGL renderer, link panel, strip chart, replay controls.
// Feed contract: docs/view.md. Quaternions are Hamilton, scalar first [w, x, y, z], sensor -> earth (ENU).
// No external code: this page must work with no network.
"use strict";

(function () {
  const PALETTE = [[0.36, 0.66, 1.0], [1.0, 0.62, 0.26], [0.45, 0.85, 0.5], [0.93, 0.42, 0.55], [0.75, 0.6, 1.0],
    [0.98, 0.85, 0.35], [0.35, 0.85, 0.85], [0.85, 0.55, 0.4]];
  const GREY = [0.55, 0.565, 0.59];
  const WIDTH = 0.055;          // m, box cross-section
  const ROOT = [0, 0, 1.4];     // m, where the first root segment's proximal joint sits (ENU)
  const CHART_SECONDS = 10;
  const MAX_LANES = 6;
  const LAT_KEEP = 20000;
  const GAP_SLACK = 0.1;        // s beyond 1.5 packet periods before a silent node is drawn grey (delivery jitter)
  const CHART_INTERVAL = 50;    // ms: the strip chart is redrawn at most 20 times a second, and only when it changed
  const QUERY = new URLSearchParams(location.search);

  const state = {
    layout: null, mode: "live", connected: false, messages: 0, framesDrawn: 0,
    segs: {}, joints: {}, status: null, statusById: null, statusAt: 0, replay: null,
    latencies: [], parts: [], drawnRows: [], frameTimes: [], newestT: -Infinity,
    corrections: 0, version: 0, chartVersion: 0, cameraVersion: 0, drawnKey: null, chartKey: null, chartAt: -Infinity,
  };

  // ------------------------------------------------------------------ math (column-major 4x4)
  function quatToMat3(q) {
    const [w, x, y, z] = q;
    return [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),   // column 0
      2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x),         // column 1
      2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)];        // column 2
  }
  function modelMatrix(R, p, s) {  // T(p) * R * S(s)
    return [R[0] * s[0], R[1] * s[0], R[2] * s[0], 0, R[3] * s[1], R[4] * s[1], R[5] * s[1], 0,
      R[6] * s[2], R[7] * s[2], R[8] * s[2], 0, p[0], p[1], p[2], 1];
  }
  function mul(a, b) {
    const o = new Array(16);
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
      let v = 0;
      for (let k = 0; k < 4; k++) v += a[k * 4 + r] * b[c * 4 + k];
      o[c * 4 + r] = v;
    }
    return o;
  }
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
  }
  function lookAt(eye, at, up) {
    const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    const norm = (v) => { const n = Math.hypot(v[0], v[1], v[2]) || 1; return [v[0] / n, v[1] / n, v[2] / n]; };
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    const f = norm(sub(at, eye)), s = norm(cross(f, up)), u = cross(s, f);
    return [s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0, -dot(s, eye), -dot(u, eye), dot(f, eye), 1];
  }
  function rotate(R, v) { return [R[0] * v[0] + R[3] * v[1] + R[6] * v[2], R[1] * v[0] + R[4] * v[1] + R[7] * v[2], R[2] * v[0] + R[5] * v[1] + R[8] * v[2]]; }

  // ------------------------------------------------------------------ WebGL
  const canvas = document.getElementById("scene");
  // No multisampling unless ?antialias=1: with no GPU (SwiftShader) it costs a fifth of a core at 17 nodes and
  // blocks the page's thread so long each frame that feed messages wait tens of ms (benchmarks/view.py).
  const gl = canvas.getContext("webgl", { antialias: QUERY.get("antialias") === "1", preserveDrawingBuffer: false });
  const VS = "attribute vec3 pos; attribute vec3 nrm; uniform mat4 mvp; uniform mat4 model; varying vec3 vN;" +
    "void main(){ gl_Position = mvp * vec4(pos, 1.0); vN = mat3(model) * nrm; }";
  const FS = "precision mediump float; uniform vec3 color; uniform float lit; varying vec3 vN;" +
    "void main(){ vec3 L = normalize(vec3(0.45, -0.55, 0.75)); float d = lit > 0.5 ? 0.38 + 0.62 * max(dot(normalize(vN), L), 0.0) : 1.0;" +
    " gl_FragColor = vec4(color * d, 1.0); }";
  let prog, loc, cube, grid, marks, stand;

  function shader(kind, src) {
    const s = gl.createShader(kind);
    gl.shaderSource(s, src); gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }
  function buffer(data) {
    const b = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, b); gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(data), gl.STATIC_DRAW);
    return { buf: b, n: data.length / 6 };
  }
  function cubeMesh() {  // x in [-1, 0] (the segment runs along -x from its proximal joint), y, z in [-0.5, 0.5]
    const faces = [[[1, 0, 0], 0], [[-1, 0, 0], 0], [[0, 1, 0], 1], [[0, -1, 0], 1], [[0, 0, 1], 2], [[0, 0, -1], 2]];
    const out = [];
    for (const [n] of faces) {
      const a = n.findIndex((v) => v !== 0), b = (a + 1) % 3, c = (a + 2) % 3;
      const corner = (u, v) => { const p = [0, 0, 0]; p[a] = n[a] * 0.5; p[b] = u; p[c] = v; p[0] = p[0] - 0.5; return p; };
      const q = [corner(-0.5, -0.5), corner(0.5, -0.5), corner(0.5, 0.5), corner(-0.5, 0.5)];
      for (const i of [0, 1, 2, 0, 2, 3]) out.push(...q[i], ...n);
    }
    return buffer(out);
  }
  function gridMesh() {
    const out = [];
    for (let i = -4; i <= 4; i++) {
      const v = i * 0.5;
      out.push(v, -2, 0, 0, 0, 0, v, 2, 0, 0, 0, 0, -2, v, 0, 0, 0, 0, 2, v, 0, 0, 0, 0);
    }
    return buffer(out);
  }
  function marksMesh() {  // north arrow on the floor (+y is north in ENU), an upright "N" beyond it, a stand under the root
    const L = [[0, 0, 0.002, 0, 2.25, 0.002], [-0.08, 2.13, 0.002, 0, 2.25, 0.002], [0.08, 2.13, 0.002, 0, 2.25, 0.002],
      [-0.1, 2.4, 0, -0.1, 2.4, 0.3], [-0.1, 2.4, 0.3, 0.1, 2.4, 0], [0.1, 2.4, 0, 0.1, 2.4, 0.3]];
    const out = [];
    for (const l of L) out.push(l[0], l[1], l[2], 0, 0, 0, l[3], l[4], l[5], 0, 0, 0);
    return buffer(out);
  }
  function standMesh() { return buffer([ROOT[0], ROOT[1], 0, 0, 0, 0, ROOT[0], ROOT[1], ROOT[2], 0, 0, 0]); }
  function initGL() {
    prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER, VS)); gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, FS));
    gl.linkProgram(prog);
    loc = { pos: gl.getAttribLocation(prog, "pos"), nrm: gl.getAttribLocation(prog, "nrm"),
      mvp: gl.getUniformLocation(prog, "mvp"), model: gl.getUniformLocation(prog, "model"),
      color: gl.getUniformLocation(prog, "color"), lit: gl.getUniformLocation(prog, "lit") };
    cube = cubeMesh(); grid = gridMesh(); marks = marksMesh(); stand = standMesh();
    gl.enable(gl.DEPTH_TEST);
  }
  function bind(mesh) {
    gl.bindBuffer(gl.ARRAY_BUFFER, mesh.buf);
    gl.enableVertexAttribArray(loc.pos); gl.vertexAttribPointer(loc.pos, 3, gl.FLOAT, false, 24, 0);
    gl.enableVertexAttribArray(loc.nrm); gl.vertexAttribPointer(loc.nrm, 3, gl.FLOAT, false, 24, 12);
  }
  const IDENTITY = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
  function drawLines(mesh, viewProj, color) {
    bind(mesh);
    gl.uniformMatrix4fv(loc.mvp, false, new Float32Array(viewProj));
    gl.uniformMatrix4fv(loc.model, false, new Float32Array(IDENTITY));
    gl.uniform3fv(loc.color, color); gl.uniform1f(loc.lit, 0);
    gl.drawArrays(gl.LINES, 0, mesh.n);
  }

  // ------------------------------------------------------------------ camera
  const cam = { az: -0.75, el: 0.25, dist: 1.9, target: [0, 0.25, 1.1] };
  function resetCamera() { Object.assign(cam, { az: -0.75, el: 0.25, dist: 1.9 }); state.cameraVersion++; }
  let drag = null;
  canvas.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    cam.az -= (e.clientX - drag[0]) * 0.008;
    cam.el = Math.max(-0.2, Math.min(1.5, cam.el + (e.clientY - drag[1]) * 0.008));
    drag = [e.clientX, e.clientY];
    state.cameraVersion++;
  });
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); cam.dist = Math.max(0.6, Math.min(15, cam.dist * Math.exp(e.deltaY * 0.001))); state.cameraVersion++; }, { passive: false });
  canvas.addEventListener("dblclick", resetCamera);
  function viewProjection() {
    const ce = Math.cos(cam.el);
    const eye = [cam.target[0] + cam.dist * ce * Math.cos(cam.az), cam.target[1] + cam.dist * ce * Math.sin(cam.az), cam.target[2] + cam.dist * Math.sin(cam.el)];
    return mul(perspective(0.8, canvas.width / Math.max(1, canvas.height), 0.05, 100), lookAt(eye, cam.target, [0, 0, 1]));
  }

  // ------------------------------------------------------------------ pose of every segment
  function inGap(seg, nowPerf) {
    if (seg.in_gap) return true;
    const period = state.layout.packet_period_s;
    if (state.mode === "live") {
      if (seg.recvPerf === null) return true;
      return (nowPerf - seg.recvPerf) / 1000 > 1.5 * period + GAP_SLACK;
    }
    const row = nodeRow(seg.node_id);
    return row ? row.in_gap : false;
  }
  let bySegment = {};
  function poses(nowPerf) {
    const out = {}, lay = state.layout;
    let rootIndex = 0;
    const place = (s) => {
      if (out[s.name]) return out[s.name];
      let origin;
      if (s.parent && state.segs[s.parent]) {
        const p = place(bySegment[s.parent]);
        origin = p.distal;
      } else {
        // further roots on a grid, 5 a row, 0.6 m apart (east, then south)
        origin = [ROOT[0] + 0.6 * (rootIndex % 5), ROOT[1] - 0.6 * Math.floor(rootIndex / 5), ROOT[2]]; rootIndex++;
      }
      const seg = state.segs[s.name];
      const q = seg.q;
      const known = q !== null && q.every((v) => v !== null);
      const R = quatToMat3(known ? q : [1, 0, 0, 0]);
      const d = rotate(R, [-s.length, 0, 0]);
      const scale = [s.length, WIDTH, WIDTH];
      out[s.name] = { model: modelMatrix(R, origin, scale), scale, origin, distal: [origin[0] + d[0], origin[1] + d[1], origin[2] + d[2]],
        known, grey: !known || inGap(seg, nowPerf) };
      return out[s.name];
    };
    for (const s of lay.segments) place(s);
    return out;
  }

  // Draws the scene when anything it shows changed (data, camera, size, a segment turning grey); returns
  // whether it drew. Each segment's first drawing of a new packet records its latency (docs/view.md).
  function draw(nowPerf) {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    const P = state.layout ? poses(nowPerf) : {};
    const key = [state.version, state.cameraVersion, w, h, Object.values(P).map((p) => (p.grey ? 1 : 0)).join("")].join(":");
    if (key === state.drawnKey) return false;
    state.drawnKey = key;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.09, 0.1, 0.12, 1); gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.useProgram(prog);
    const vp = viewProjection();
    drawLines(grid, vp, [0.26, 0.29, 0.33]);
    drawLines(marks, vp, [0.9, 0.35, 0.3]);
    drawLines(stand, vp, [0.32, 0.36, 0.41]);
    if (!state.layout) return true;
    bind(cube);
    state.layout.segments.forEach((s, i) => {
      const p = P[s.name], seg = state.segs[s.name];
      if (!p.known) { seg.drawn = null; return; }
      gl.uniformMatrix4fv(loc.mvp, false, new Float32Array(mul(vp, p.model)));
      gl.uniformMatrix4fv(loc.model, false, new Float32Array(p.model));
      gl.uniform3fv(loc.color, p.grey ? GREY : PALETTE[i % PALETTE.length]); gl.uniform1f(loc.lit, 1);
      gl.drawArrays(gl.TRIANGLES, 0, cube.n);
      seg.drawn = { model: p.model, scale: p.scale, origin: p.origin, t: seg.t, index: seg.index, in_gap: seg.in_gap, grey: p.grey };
    });
    if (FINISH) gl.finish();  // ?finish=1: stamp after the rasteriser is done, not when the commands are issued
    recordLatencies(wallNow());
    return true;
  }
  const FINISH = QUERY.get("finish") === "1";
  function wallNow() { return (performance.timeOrigin + performance.now()) / 1000; }
  function keep(list, item) {
    list.push(item);
    if (list.length > LAT_KEEP) list.splice(0, list.length - LAT_KEEP);
  }
  function recordLatencies(wall) {
    for (const s of state.layout.segments) {
      const seg = state.segs[s.name];
      if (seg.fresh && seg.drawn && seg.arrival_wall !== null) {
        keep(state.latencies, wall - seg.arrival_wall);
        keep(state.drawnRows, [seg.node_id, seg.index, seg.arrival_wall, wall]);
        const f = seg.feed;
        if (f.released !== null && f.sent !== null) {  // receiver, server, delivery, page (s)
          keep(state.parts, [f.released - seg.arrival_wall, f.sent - f.released, f.received - f.sent, wall - f.received]);
        }
      }
      seg.fresh = false;
    }
  }

  // ------------------------------------------------------------------ strip chart
  const chart = document.getElementById("chart"), ctx = chart.getContext("2d");
  const LOST_FILL = "rgba(255, 90, 70, 0.28)";     // lost samples, held or predicted
  const REBUILT_FILL = "rgba(70, 200, 230, 0.25)";  // lost samples rebuilt by a late correction (wire v2)
  // Shade each run of lost rows: red while held, blue once a correction rebuilt them.
  function shadeGaps(J, X, left, y0, height) {
    const half = 0.5 / state.layout.rate;
    let start = null, kind = 0;
    for (let i = 0; i <= J.t.length; i++) {
      const k = i < J.t.length && J.gap[i] ? (J.filled[i] ? 2 : 1) : 0;
      if (k === kind) continue;
      if (kind !== 0) {
        const a = Math.max(left, X(J.t[start] - half)), b = X(J.t[i - 1] + half);
        ctx.fillStyle = kind === 2 ? REBUILT_FILL : LOST_FILL;
        ctx.fillRect(a, y0, Math.max(1, b - a), height);
      }
      start = i; kind = k;
    }
  }
  function drawChart() {
    const w = chart.clientWidth, h = chart.clientHeight;
    if (chart.width !== w || chart.height !== h) { chart.width = w; chart.height = h; }
    ctx.fillStyle = "#15181d"; ctx.fillRect(0, 0, w, h);
    if (!state.layout) return;
    // At most MAX_LANES joints: those with lost samples in the window first, then the others, in body order.
    const all = state.layout.joints.map((j, k) => [j.name, k]);
    const gappy = all.filter(([n]) => state.joints[n] && state.joints[n].gap.some(Boolean));
    const rest = all.filter(([n]) => !(state.joints[n] && state.joints[n].gap.some(Boolean)));
    const shown = gappy.concat(rest).slice(0, MAX_LANES).sort((a, b) => a[1] - b[1]);
    const names = shown.map(([n]) => n), hidden = all.length - shown.length;
    const lanes = Math.max(1, names.length), left = 44, right = 8, laneH = (h - 18) / lanes;
    const tEnd = state.newestT, tStart = tEnd - CHART_SECONDS;
    const X = (t) => left + ((t - tStart) / CHART_SECONDS) * (w - left - right);
    state.chartLanes = { X, lanes: Object.fromEntries(names.map((n, k) => [n, [4 + k * laneH, laneH - 4]])) };
    ctx.font = "11px system-ui"; ctx.textBaseline = "middle";
    names.forEach((name, k) => {
      const J = state.joints[name], y0 = 4 + k * laneH, Y = (deg) => y0 + laneH - 4 - (deg / 180) * (laneH - 14);
      ctx.strokeStyle = "#2b313a"; ctx.strokeRect(left, y0, w - left - right, laneH - 4);
      ctx.fillStyle = "#8a96a3"; ctx.fillText("180°", 4, Y(180)); ctx.fillText("0°", 4, Y(0)); ctx.fillText(name, left + 6, y0 + 9);
      if (!J || !J.t.length || !isFinite(tEnd)) return;
      shadeGaps(J, X, left, y0, laneH - 4);
      ctx.fillStyle = LOST_FILL;
      const jl = state.layout.joints[shown[k][1]];
      const live = [jl.parent, jl.child].some((s) => state.segs[s] && state.segs[s].drawn && state.segs[s].drawn.grey);
      if (live) {  // a gap still open: shade from the last sample to the right edge
        const a = Math.max(left, X(J.t[J.t.length - 1]));
        ctx.fillRect(a, y0, w - right - a, laneH - 4);
      }
      ctx.strokeStyle = "#8fb8ff"; ctx.lineWidth = 1.5; ctx.beginPath();
      let pen = false;
      for (let i = 0; i < J.t.length; i++) {
        const a = J.angle[i];
        if (a === null || J.t[i] < tStart) { pen = false; continue; }
        const x = X(J.t[i]), y = Y(a * 180 / Math.PI);
        if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y);
        pen = true;
      }
      ctx.stroke();
    });
    ctx.fillStyle = "#8a96a3";
    ctx.fillText(`last ${CHART_SECONDS} s · red: lost (held or predicted) · blue: lost, rebuilt late (v2) · relative rotation angle` +
      (hidden ? ` · ${hidden} more joints not shown (joints with gaps come first)` : ""), left, h - 8);
  }

  // ------------------------------------------------------------------ panels
  const $ = (id) => document.getElementById(id);
  const fmt = (v, d, unit) => (v === null || v === undefined ? "–" : v.toFixed(d) + (unit || ""));
  function nodeRow(id) { return state.statusById ? state.statusById.get(id) || null : null; }
  function sinceLast(n, nowPerf) {
    if (state.mode === "live") {
      const seg = state.segs[n.segment];
      if (seg && seg.recvPerf !== null) return (nowPerf - seg.recvPerf) / 1000;
    }
    if (n.since_last_s === null) return null;
    const playing = state.mode === "replay" && state.replay && !state.replay.paused;
    return n.since_last_s + (state.mode === "live" ? (nowPerf - state.statusAt) / 1000 : playing ? 0 : 0);
  }
  function updatePanels(nowPerf) {
    const st = state.status, lay = state.layout;
    if (!lay) return;
    $("mode").textContent = state.mode;
    $("strategy").textContent = lay.strategy || "–";
    $("body").textContent = `${lay.name || "body"}: ${lay.segments.length} nodes, ${lay.rate} Hz, ${lay.samples_per_packet} samples/packet`;
    if (st) {
      const s = st.session;
      $("datagrams").textContent = s.datagrams ?? "–";
      $("decode-errors").textContent = `${s.decode_errors} (unknown nodes ${s.unknown_nodes})`;
      $("updates").textContent = `${s.segment_updates ?? "–"} segment, ${s.joint_updates ?? "–"} joint`;
    }
    $("fps").textContent = `redrawn ${fps()}×/s (on new data)`;
    updateLinks(nowPerf);
    if (state.mode === "replay" && state.replay) {
      const r = state.replay;
      $("play").textContent = r.paused ? "play" : "pause";
      if (!seeking) { $("seek").max = r.duration; $("seek").value = r.position; }
      $("pos").textContent = `${r.position.toFixed(1)} / ${r.duration.toFixed(1)} s`;
      if (document.activeElement !== $("speed")) $("speed").value = String(r.speed);
    }
  }
  // The link panel: one row per node, built once per layout; each refresh writes only the cells whose text
  // changed (rewriting the whole table at 100 nodes cost the page most of its frames: benchmarks/view.py).
  let links = null;
  function buildLinks() {
    const tbody = document.querySelector("#links tbody");
    tbody.textContent = "";
    links = state.layout.segments.map((seg, i) => {
      const tr = document.createElement("tr"), cells = [];
      for (let c = 0; c < 9; c++) { const td = document.createElement("td"); tr.appendChild(td); cells.push(td); }
      cells[4].className = "gapcell";
      const dot = document.createElement("span"), name = document.createTextNode(seg.name);
      dot.className = "dot"; cells[1].append(dot, name);
      tbody.appendChild(tr);
      const colour = "rgb(" + PALETTE[i % PALETTE.length].map((v) => Math.round(v * 255)).join(",") + ")";
      return { tr, cells, dot, colour, text: new Array(9).fill(null), gap: null };
    });
  }
  function updateLinks(nowPerf) {
    const lay = state.layout;
    if (!links || links.length !== lay.segments.length) buildLinks();
    lay.segments.forEach((seg, i) => {
      const L = links[i], n = nodeRow(seg.node_id), drawn = state.segs[seg.name].drawn;
      const gap = drawn ? drawn.grey : true;
      const since = n ? sinceLast(n, nowPerf) : null;
      const gapS = gap && since !== null ? Math.max(0, since - lay.packet_period_s) : 0;
      const text = [String(seg.node_id), null, n ? fmt(n.packets_per_s, 1) : "–", n ? fmt(n.loss_pct, 1, "%") : "–",
        gap ? (since === null ? "no data" : fmt(gapS, 2, " s")) : "–", since === null ? "–" : fmt(since * 1000, 0, " ms"),
        n ? String(n.crc_errors) : "–", n ? String(n.conflicts) : "–", String(state.segs[seg.name].filled || "–")];
      for (let c = 0; c < 9; c++) {
        if (c !== 1 && text[c] !== L.text[c]) { L.cells[c].textContent = text[c]; L.text[c] = text[c]; }
      }
      if (gap !== L.gap) { L.tr.className = gap ? "gap" : ""; L.dot.style.background = gap ? "rgb(140,144,150)" : L.colour; L.gap = gap; }
    });
  }
  function fps() {  // scene frames drawn in the last second
    const now = performance.now();
    return state.frameTimes.filter((t) => t >= now - 1000).length;
  }

  // ------------------------------------------------------------------ feed
  let ws = null, retry = 250, seeking = false;
  function send(obj) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(obj)); }
  $("play").addEventListener("click", () => send({ cmd: state.replay && state.replay.paused ? "play" : "pause" }));
  $("seek").addEventListener("input", () => { seeking = true; });
  $("seek").addEventListener("change", () => { seeking = false; send({ cmd: "seek", t: parseFloat($("seek").value) }); });
  $("speed").addEventListener("change", () => send({ cmd: "speed", value: parseFloat($("speed").value) }));

  function resetData() {
    state.segs = {}; state.joints = {}; state.newestT = -Infinity;
    for (const s of state.layout.segments) {
      state.segs[s.name] = { name: s.name, node_id: s.node_id, q: null, t: null, index: null, in_gap: true,
        arrival_wall: null, recvPerf: null, fresh: false, drawn: null, feed: null, filled: 0 };
    }
    for (const j of state.layout.joints) state.joints[j.name] = { t: [], angle: [], gap: [], filled: [] };
    state.version++; state.chartVersion++;
  }
  // m: one message; nowPerf: when its text reached the handler; text: {sent, received} epoch s of that text.
  function onMessage(m, nowPerf, text) {
    if (m.type === "hello") {
      state.layout = m; state.mode = m.mode; resetData(); links = null;
      bySegment = Object.fromEntries(m.segments.map((x) => [x.name, x]));
      $("replay").hidden = m.mode !== "replay";
    } else if (m.type === "reset") {
      resetData();
    } else if (m.type === "seg") {
      const seg = state.segs[m.segment];
      if (!seg || !m.t.length) return;
      const k = m.t.length - 1;
      Object.assign(seg, { q: m.q[k], t: m.t[k], index: m.index[k], in_gap: m.in_gap[k], arrival_wall: m.arrival_wall, recvPerf: nowPerf, fresh: true,
        feed: { released: m.released_wall ?? null, sent: text.sent, received: text.received } });
      state.newestT = Math.max(state.newestT, m.t[k]);
      state.version++; state.chartVersion++;
    } else if (m.type === "joint") {
      const J = state.joints[m.name];
      if (!J) return;
      for (let i = 0; i < m.t.length; i++) { J.t.push(m.t[i]); J.angle.push(m.angle[i]); J.gap.push(m.in_gap[i]); J.filled.push(false); }
      const cut = J.t.findIndex((t) => t >= state.newestT - CHART_SECONDS - 1);
      if (cut > 0) { J.t.splice(0, cut); J.angle.splice(0, cut); J.gap.splice(0, cut); J.filled.splice(0, cut); }
      state.chartVersion++;
    } else if (m.type === "correction") {
      applyCorrection(m);
    } else if (m.type === "status") {
      state.status = m; state.statusAt = nowPerf; state.statusById = new Map(m.nodes.map((n) => [n.node_id, n]));
    } else if (m.type === "replay") {
      state.replay = m;
    }
  }
  // A late correction (wire v2): the rebuilt rows replace the held ones; the chart's rows at those times take the
  // recomputed angles and are marked rebuilt; rows the page does not have (yet) are skipped.
  function applyCorrection(m) {
    state.corrections++;
    const seg = state.segs[m.segment];
    if (seg) {
      seg.filled += m.index.length;
      const k = m.index.indexOf(seg.index);
      if (k >= 0 && m.q[k] !== null) { seg.q = m.q[k]; state.version++; }
    }
    const tol = 0.25 / state.layout.rate;
    for (const c of m.joints || []) {
      const J = state.joints[c.name];
      if (!J) continue;
      for (let i = 0; i < c.t.length; i++) {
        let lo = 0, hi = J.t.length;  // first row at or after c.t[i] - tol
        while (lo < hi) { const mid = (lo + hi) >> 1; if (J.t[mid] < c.t[i] - tol) lo = mid + 1; else hi = mid; }
        if (lo < J.t.length && J.t[lo] <= c.t[i] + tol) { J.angle[lo] = c.angle[i]; J.filled[lo] = true; }
      }
    }
    state.chartVersion++;
  }
  function connect() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/feed";
    ws = new WebSocket(url);
    ws.onopen = () => { state.connected = true; retry = 250; const c = $("conn"); c.textContent = "connected"; c.className = "conn up"; };
    ws.onmessage = (ev) => {
      const now = performance.now();
      state.messages++;
      const msgs = JSON.parse(ev.data), last = msgs[msgs.length - 1];
      const text = { sent: last && last.type === "sent" ? last.wall : null, received: (performance.timeOrigin + now) / 1000 };
      for (const m of msgs) onMessage(m, now, text);
    };
    ws.onclose = () => {
      state.connected = false;
      const c = $("conn"); c.textContent = "reconnecting…"; c.className = "conn down";
      setTimeout(connect, retry); retry = Math.min(2000, retry * 2);
    };
  }

  // ------------------------------------------------------------------ main loop and the test hook
  let lastPanel = 0;
  // Every animation frame: the scene if it changed; the chart if it changed and CHART_INTERVAL passed; the panels
  // every 200 ms. Nothing is redrawn for nothing: an idle page (a paused replay) leaves the CPU to the session.
  function frame() {
    const now = performance.now();  // not the callback's time stamp: that can precede the messages just handled
    if (draw(now)) {
      state.framesDrawn++;
      state.frameTimes.push(now);
      while (state.frameTimes.length && state.frameTimes[0] < now - 1000) state.frameTimes.shift();
    }
    const chartKey = [state.chartVersion, chart.clientWidth, chart.clientHeight, state.drawnKey.split(":").pop()].join(":");
    if (chartKey !== state.chartKey && now - state.chartAt >= CHART_INTERVAL) {
      drawChart(); state.chartKey = chartKey; state.chartAt = now;
    }
    if (now - lastPanel > 200) { updatePanels(now); lastPanel = now; }
    requestAnimationFrame(frame);
  }
  window.__wsnmocap = {
    get connected() { return state.connected; },
    get mode() { return state.mode; },
    get layout() { return state.layout; },
    get framesDrawn() { return state.framesDrawn; },
    get messages() { return state.messages; },
    get status() { return state.status; },
    get replay() { return state.replay; },
    fps,
    latencies() { return state.latencies.slice(); },
    // Per latency with the feed's stamps: [receiver, server, delivery, page] s (docs/view.md, "Debug hook").
    latencyParts() { return state.parts.slice(); },
    // Per latency: [node_id, sample index of the drawn row, arrival epoch s, drawn epoch s] (to join with send times).
    drawnRows() { return state.drawnRows.slice(); },
    clearLatencies() { state.latencies.length = 0; state.parts.length = 0; state.drawnRows.length = 0; },
    wallNow,
    // What the last animation frame drew, per segment: model matrix (column-major, T * R * S),
    // box scale, proximal joint, the row's time / sample index / gap flag, and whether it was drawn grey.
    segments() { const o = {}; for (const k in state.segs) o[k] = state.segs[k].drawn; return o; },
    joints() {
      const o = {};
      for (const k in state.joints) {
        const J = state.joints[k];
        o[k] = { n: J.t.length, gaps: J.gap.filter(Boolean).length, rebuilt: J.filled.filter(Boolean).length };
      }
      return o;
    },
    // The chart's rows of one joint: t (s), angle (rad), gap and rebuilt flags.
    jointRows(name) { const J = state.joints[name]; return J ? { t: J.t, angle: J.angle, gap: J.gap, rebuilt: J.filled } : null; },
    get corrections() { return state.corrections; },
    // Mean [r, g, b] of the chart's lane of joint `name` at time t (s) as last drawn: what a viewer sees there.
    chartColour(name, t) {
      const g = state.chartLanes, lane = g && g.lanes[name];
      if (!lane) return null;
      const px = ctx.getImageData(Math.round(g.X(t)), Math.round(lane[0]), 1, Math.round(lane[1])).data, m = [0, 0, 0];
      for (let i = 0; i < px.length; i += 4) for (let c = 0; c < 3; c++) m[c] += px[i + c] / (px.length / 4);
      return m;
    },
    rebuiltRows() { const o = {}; for (const k in state.segs) o[k] = state.segs[k].filled; return o; },
    send,
  };
  initGL();
  connect();
  requestAnimationFrame(frame);
})();
