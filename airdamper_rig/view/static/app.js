// airdamper view: the live page. Plain canvas drawing, no libraries; data over the page's own WebSocket (/ws).
// What is drawn is mirrored into data-* attributes of <body> and the canvases (tests read them).
"use strict";

const ZETA_PARAM = "/pressure_controller.target_zeta_a";
const EXCITATION_PARAM = "/cam_motor.excitation_hz";
const COLORS = { base: "#1f77b4", sprung: "#d62728", pressure: "#2ca02c", setpoint: "#000000",
                 measured: "#000000", maxwell: "#ff7f0e", physical: "#1f77b4" };

const state = {
  windowS: 10,
  streams: {},
  curve: { points: [], theory: null },
  params: {},
  ws: null,
  nextId: 1,
  dirty: true,
};

// -- data --------------------------------------------------------------------------------------------------
function resetStreams(names) {
  state.streams = {};
  for (const name of names) state.streams[name] = { t: [], v: [] };
}

function appendSamples(streams) {
  for (const [name, [t, v]] of Object.entries(streams)) {
    const s = state.streams[name] || (state.streams[name] = { t: [], v: [] });
    for (let i = 0; i < t.length; i++) { s.t.push(t[i]); s.v.push(v[i]); }
    const oldest = s.t.length ? s.t[s.t.length - 1] - state.windowS : 0;
    let drop = 0;
    while (drop < s.t.length && s.t[drop] < oldest) drop++;
    if (drop) { s.t.splice(0, drop); s.v.splice(0, drop); }
  }
}

function handle(msg) {
  switch (msg.op) {
    case "hello":
      state.windowS = msg.window_s;
      resetStreams(msg.streams);
      break;
    case "samples":
      appendSamples(msg.streams);
      break;
    case "curve":
      state.curve = msg;
      showOperatingPoint();
      break;
    case "diagnostics":
      showDiagnostics(msg.statuses);
      break;
    case "params":
      state.params = msg.values;
      showParams();
      break;
    case "set_result":
      showSetResult(msg);
      break;
  }
  state.dirty = true;
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => setConnected(true);
  ws.onmessage = (event) => handle(JSON.parse(event.data));
  ws.onclose = () => { setConnected(false); setTimeout(connect, 1000); };
}

// -- DOM ---------------------------------------------------------------------------------------------------
function $(id) { return document.getElementById(id); }

function setConnected(up) {
  document.body.dataset.connected = up ? "1" : "0";
  $("connection").textContent = up ? `live from ${location.host}` : "disconnected, retrying ...";
  $("connection").className = up ? "good" : "bad";
}

function fmt(value, digits = 4) {
  return typeof value === "number" && isFinite(value) ? Number(value.toPrecision(digits)).toString() : "-";
}

function showOperatingPoint() {
  const th = state.curve.theory;
  $("operating-point").textContent = th
    ? `theory at k = ${fmt(th.k)}, zeta_a = ${fmt(th.zeta_a)} (${th.source})`
    : "theory: waiting for the operating point";
  $("curve-count").textContent = String(state.curve.points.length);
}

function showParams() {
  $("param-zeta").textContent = fmt(state.params[ZETA_PARAM]);
  $("param-excitation").textContent = fmt(state.params[EXCITATION_PARAM]);
  const input = $("zeta-input");
  if (input.value === "" && typeof state.params[ZETA_PARAM] === "number") input.value = state.params[ZETA_PARAM];
}

function showDiagnostics(statuses) {
  const body = $("diagnostics").tBodies[0];
  body.replaceChildren();
  const levels = ["OK", "WARN", "ERROR", "STALE"];
  for (const s of statuses) {
    const row = body.insertRow();
    row.insertCell().textContent = s.name;
    const level = row.insertCell();
    level.textContent = levels[s.level] || String(s.level);
    level.className = `level-${s.level}`;
    row.insertCell().textContent = s.message;
  }
  document.body.dataset.diagnostics = String(statuses.length);
}

function showSetResult(msg) {
  const out = $("zeta-result");
  if (msg.ok) {
    out.textContent = `accepted: target_zeta_a = ${fmt(msg.value)}`;
    out.className = "result ok";
  } else {
    out.textContent = `refused: ${msg.reason}`;
    out.className = "result refused";
  }
  document.body.dataset.lastSet = msg.ok ? "accepted" : "refused";
}

$("zeta-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const value = parseFloat($("zeta-input").value);
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
    showSetResult({ ok: false, reason: "not connected" });
    return;
  }
  $("zeta-result").textContent = `setting target_zeta_a = ${value} ...`;
  $("zeta-result").className = "result";
  state.ws.send(JSON.stringify({ op: "set", id: state.nextId++, name: ZETA_PARAM, value }));
});

// -- plotting ----------------------------------------------------------------------------------------------
function canvasContext(canvas) {
  const rect = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(rect.width * dpr)), h = Math.max(1, Math.round(rect.height * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, rect.width, rect.height);
  return { ctx, w: rect.width, h: rect.height };
}

function niceStep(span, count) {
  const raw = span / Math.max(count, 1);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 2.5, 5, 10]) if (raw <= m * mag) return m * mag;
  return 10 * mag;
}

function extent(arrays, fallback) {
  let lo = Infinity, hi = -Infinity;
  for (const a of arrays) for (const v of a) if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!isFinite(lo)) return fallback;
  if (hi - lo < 1e-12) { const pad = Math.abs(lo) * 0.05 || 1; return [lo - pad, hi + pad]; }
  const pad = (hi - lo) * 0.08;
  return [lo - pad, hi + pad];
}

// Axes with ticks and labels in a frame; returns the data -> pixel maps.
function axes(ctx, w, h, xr, yr, xLabel, yLabel) {
  const f = { left: 62, right: w - 10, top: 8, bottom: h - 34 };
  const X = (x) => f.left + (x - xr[0]) / (xr[1] - xr[0]) * (f.right - f.left);
  const Y = (y) => f.bottom - (y - yr[0]) / (yr[1] - yr[0]) * (f.bottom - f.top);
  ctx.font = "11px system-ui, sans-serif";
  ctx.strokeStyle = "#e3e3e3"; ctx.fillStyle = "#555"; ctx.lineWidth = 1; ctx.setLineDash([]);
  const xs = niceStep(xr[1] - xr[0], 6), ys = niceStep(yr[1] - yr[0], 5);
  ctx.textAlign = "center"; ctx.textBaseline = "top";
  for (let x = Math.ceil(xr[0] / xs) * xs; x <= xr[1] + 1e-9; x += xs) {
    ctx.beginPath(); ctx.moveTo(X(x), f.top); ctx.lineTo(X(x), f.bottom); ctx.stroke();
    ctx.fillText(fmt(x, 3), X(x), f.bottom + 3);
  }
  ctx.textAlign = "right"; ctx.textBaseline = "middle";
  for (let y = Math.ceil(yr[0] / ys) * ys; y <= yr[1] + 1e-9; y += ys) {
    ctx.beginPath(); ctx.moveTo(f.left, Y(y)); ctx.lineTo(f.right, Y(y)); ctx.stroke();
    ctx.fillText(fmt(y, 3), f.left - 4, Y(y));
  }
  ctx.strokeStyle = "#888"; ctx.strokeRect(f.left, f.top, f.right - f.left, f.bottom - f.top);
  ctx.textAlign = "center"; ctx.textBaseline = "bottom"; ctx.fillText(xLabel, (f.left + f.right) / 2, h - 1);
  ctx.save(); ctx.translate(11, (f.top + f.bottom) / 2); ctx.rotate(-Math.PI / 2);
  ctx.textBaseline = "middle"; ctx.fillText(yLabel, 0, 0); ctx.restore();
  ctx.save(); ctx.beginPath(); ctx.rect(f.left, f.top, f.right - f.left, f.bottom - f.top); ctx.clip();
  return { X, Y, f };
}

function line(ctx, map, xs, ys, color, width = 1.5, dash = []) {
  ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash); ctx.beginPath();
  let pen = false;
  for (let i = 0; i < xs.length; i++) {
    if (ys[i] === null || !isFinite(ys[i])) { pen = false; continue; }
    const px = map.X(xs[i]), py = map.Y(ys[i]);
    if (pen) ctx.lineTo(px, py); else { ctx.moveTo(px, py); pen = true; }
  }
  ctx.stroke(); ctx.setLineDash([]);
}

// A boxed legend in a corner of the plot ("top-left", "top-right", "bottom-left", "bottom-right").
function legend(ctx, map, items, corner = "top-left") {
  ctx.restore();  // out of the plot clip
  ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "left"; ctx.textBaseline = "middle";
  const width = 40 + Math.max(...items.map(([label]) => ctx.measureText(label).width));
  const height = 8 + 14 * items.length;
  const x0 = corner.endsWith("left") ? map.f.left + 4 : map.f.right - 4 - width;
  const y0 = corner.startsWith("top") ? map.f.top + 4 : map.f.bottom - 4 - height;
  ctx.fillStyle = "rgba(255, 255, 255, 0.85)"; ctx.fillRect(x0, y0, width, height);
  ctx.strokeStyle = "#ccc"; ctx.lineWidth = 1; ctx.strokeRect(x0, y0, width, height);
  let y = y0 + 11;
  for (const [label, color, dash] of items) {
    ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.setLineDash(dash || []);
    ctx.beginPath(); ctx.moveTo(x0 + 6, y); ctx.lineTo(x0 + 26, y); ctx.stroke();
    ctx.setLineDash([]); ctx.fillStyle = "#333"; ctx.fillText(label, x0 + 32, y);
    y += 14;
  }
}

function message(ctx, w, h, text) {
  ctx.fillStyle = "#888"; ctx.font = "12px system-ui, sans-serif"; ctx.textAlign = "center";
  ctx.fillText(text, w / 2, h / 2);
}

// Time traces: the last window of stamp time, relative to the newest sample of the named streams.
function drawTraces(canvas, names, scale, yLabel, labels, dashes) {
  const { ctx, w, h } = canvasContext(canvas);
  const streams = names.map((n) => state.streams[n] || { t: [], v: [] });
  const newest = Math.max(...streams.map((s) => (s.t.length ? s.t[s.t.length - 1] : -Infinity)));
  const total = streams.reduce((n, s) => n + s.t.length, 0);
  canvas.dataset.drawn = String(total);
  if (!total) { message(ctx, w, h, "waiting for samples ..."); return 0; }
  const values = streams.map((s) => s.v.map((v) => v * scale));
  const map = axes(ctx, w, h, [-state.windowS, 0], extent(values, [0, 1]), "time relative to the newest stamp [s]", yLabel);
  streams.forEach((s, i) => line(ctx, map, s.t.map((t) => t - newest), values[i], COLORS[names[i]], 1.3, dashes[i]));
  legend(ctx, map, names.map((n, i) => [labels[i], COLORS[n], dashes[i]]));
  $("clock").textContent = `stamp time ${newest.toFixed(2)} s`;
  return total;
}

// Mt1 or phase against lambda: theory lines and the measured points with their 95 % intervals.
function drawCurve(canvas, key, lowKey, highKey, theoryKeys, yLabel, corner) {
  const { ctx, w, h } = canvasContext(canvas);
  const points = state.curve.points.filter((p) => p[key] !== null);
  const th = state.curve.theory;
  const lamMax = Math.max(2.2, ...points.map((p) => p.lambda * 1.05));
  const xr = [0, lamMax];
  const inRange = (lam, ys) => ys.filter((_, i) => lam[i] <= lamMax);
  const ys = points.flatMap((p) => [p[lowKey], p[highKey], p[key]]);
  const theoryYs = th ? theoryKeys.map((k) => inRange(th.lambda, th[k])) : [];
  const map = axes(ctx, w, h, xr, extent([ys, ...theoryYs], key === "mt1" ? [0, 3] : [-180, 0]), "lambda = w / w1", yLabel);
  const items = [];
  if (th) {
    line(ctx, map, th.lambda, th[theoryKeys[0]], COLORS.maxwell, 1.5, [6, 4]);
    line(ctx, map, th.lambda, th[theoryKeys[1]], COLORS.physical, 1.5);
    items.push(["paper (Maxwell)", COLORS.maxwell, [6, 4]], ["physical (three-element)", COLORS.physical]);
  }
  ctx.strokeStyle = COLORS.measured; ctx.fillStyle = COLORS.measured; ctx.lineWidth = 1.2;
  for (const p of points) {
    const px = map.X(p.lambda), py = map.Y(p[key]);
    if (p[lowKey] !== null && p[highKey] !== null) {
      const lo = map.Y(p[lowKey]), hi = map.Y(p[highKey]);
      ctx.beginPath(); ctx.moveTo(px, lo); ctx.lineTo(px, hi);
      ctx.moveTo(px - 3, lo); ctx.lineTo(px + 3, lo); ctx.moveTo(px - 3, hi); ctx.lineTo(px + 3, hi); ctx.stroke();
    }
    ctx.beginPath(); ctx.arc(px, py, 3, 0, 2 * Math.PI); ctx.fill();
  }
  items.push([`measured, ${points.length} points (95 % interval)`, COLORS.measured]);
  legend(ctx, map, items, corner);
  if (!points.length && !th) message(ctx, w, h, "waiting for the curve ...");
  canvas.dataset.drawn = String(points.length);
  return { points: points.length, theory: Boolean(th) };
}

function draw() {
  if (!state.dirty) return;
  state.dirty = false;
  const lvdt = drawTraces($("lvdt"), ["base", "sprung"], 1e3, "displacement [mm]", ["base u", "sprung mass x1"], [[], []]);
  const pressure = drawTraces($("pressure"), ["pressure", "setpoint"], 1e-5, "pressure [bar abs]", ["measured", "setpoint"], [[], [6, 4]]);
  const mt1 = drawCurve($("mt1"), "mt1", "mt1_low", "mt1_high", ["maxwell", "physical"], "Mt1 = |X1/U| [-]", "top-right");
  drawCurve($("phase"), "phase_deg", "phase_low", "phase_high", ["maxwell_phase", "physical_phase"], "phase [deg]", "bottom-left");
  const d = document.body.dataset;
  d.lvdtSamples = String(lvdt);
  d.pressureSamples = String(pressure);
  d.curvePoints = String(mt1.points);
  d.theory = mt1.theory ? "1" : "0";
}

window.addEventListener("resize", () => { state.dirty = true; });
setInterval(draw, 100);
connect();
