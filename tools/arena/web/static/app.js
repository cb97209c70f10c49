// The kobot arena live page (docs/arena.md, "The live view"): vanilla JS, no library, no network but its own server.
//
// Messages arrive on one WebSocket (/ws): scene, history, update, event.  Updates are drawn in
// the next animation frame (a newer one replaces one not drawn yet: the page never builds a
// backlog); each drawn update's latency (now - its `sent` stamp) goes into kobot.latency.
// DOM contract: each robot's arena element carries data-robot="<id>", #nas holds the current
// NAS, #t-steady the steady-state time once found.
"use strict";

// -- the session token: from the URL fragment into memory, out of the address bar ----------
let token = null;
function takeToken() {
  const m = /(?:^#|&)token=([^&]+)/.exec(location.hash);
  if (!m) return false;
  token = decodeURIComponent(m[1]);
  history.replaceState(null, "", location.pathname + location.search);
  return true;
}
takeToken();

const SVG = "http://www.w3.org/2000/svg";
const S = 100; // SVG user units per metre
const TRAIL_S = 8; // a trail shows the last seconds (of the run's time)...
const TRAIL_MIN = 2; // ... but at least this many updates ...
const TRAIL_MAX = 120; // ... and at most this many
const MAX_POINTS = 6000; // NAS points kept by the chart (halved when full)
const MAX_EVENTS = 300;
const COLOURS = { // Okabe & Ito's colour-blind-safe palette
  WALK: "#0072B2", TURN: "#E69F00", WAIT: "#009E73", DRIVE: "#CC79A7", UNKNOWN: "#6b7280", LOST: "#b8bcc4",
  tracked: "#0072B2", truth: "#D55E00", self: "#009E73", steady: "#CC79A7",
};
const $ = (id) => document.getElementById(id);

// What the benchmark and tests read (through Selenium): counts and per-update latency, ms.
const kobot = (window.kobot = {
  latency: [], drawMs: [], received: 0, rendered: 0, coalesced: 0, errors: 0, lastUpdate: null,
});

const view = {
  scene: null, robots: new Map(), prefix: "", series: emptySeries(), fixedSeries: false,
  tSteady: null, t: null, pending: null, frame: 0, operator: false, ws: null, retry: 500,
  duration: null, playing: null, rows: new Map(), chartSize: null, chartAt: 0, chartTimer: 0,
};

function emptySeries() { return { t: [], nas: [], nas_truth: [], nas_self: [] }; }
const finite = (v) => typeof v === "number" && Number.isFinite(v);
const fmt = (v, d) => (finite(v) ? v.toFixed(d) : "");
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}
function clock(t) {
  if (!finite(t)) return "";
  const s = Math.max(0, t), h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
  const mm = String(m).padStart(2, "0"), ss = r.toFixed(1).padStart(4, "0");
  return `${s.toFixed(1)} s  (${h ? h + ":" : ""}${mm}:${ss})`;
}

// -- the connection ---------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  view.ws = ws;
  setConn("connecting");
  ws.onopen = () => { view.retry = 500; setConn("live"); };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { kobot.errors++; return; }
    if (msg.type === "update") onUpdate(msg);
    else if (msg.type === "scene") onScene(msg);
    else if (msg.type === "event") addEvent(msg);
    else if (msg.type === "history") onHistory(msg);
  };
  ws.onclose = () => {
    setConn("reconnecting");
    setTimeout(connect, view.retry);
    view.retry = Math.min(10000, view.retry * 2);
  };
}
function setConn(state) {
  $("conn").dataset.state = state;
  $("conn-text").textContent = state;
}

// -- the scene: the arena drawn to scale -------------------------------------------------------
function onScene(scene) {
  view.scene = scene;
  view.robots.clear();
  view.t = null;
  view.pending = null;
  const fixed = scene.series && Array.isArray(scene.series.t);
  view.fixedSeries = fixed;
  view.series = fixed ? normaliseSeries(scene.series) : emptySeries();
  view.tSteady = null;
  view.duration = finite(scene.duration) ? scene.duration : null;
  const mode = scene.mode || "run";
  $("mode").textContent = { run: "live run", watch: "watching", rehearsal: "rehearsal", replay: "replay" }[mode] || mode;
  $("mode").dataset.mode = mode;
  $("title").textContent = scene.title || "";
  document.title = `kobot arena - ${scene.title || mode}`;
  // the ground truth (a rehearsal's) shows once there is some: an update's, the history's, a replay's
  showTruth(fixed && view.series.nas_truth.some(finite));
  const nasLabel = scene.nas_label || (mode === "replay" ? "recorded" : "tracked");
  $("nas-label").textContent = nasLabel;
  $("nas-key").textContent = nasLabel;
  $("replay").hidden = mode !== "replay";
  if (mode === "replay") setupSlider();
  document.body.classList.toggle("wide-arena", scene.arena.width > 1.2 * scene.arena.height);
  view.prefix = commonPrefix(scene.robots || []);
  drawArena(scene);
  buildTable(scene.robots || []);
  $("t-steady").textContent = "";
  $("nas").textContent = "";
  updateControls();
  drawChart();
}

function showTruth(on) {
  $("truth-stat").hidden = !on;
  $("truth-key").hidden = !on;
}

function normaliseSeries(s) {
  const n = s.t.length, col = (k) => (Array.isArray(s[k]) && s[k].length === n ? s[k] : new Array(n).fill(null));
  return { t: s.t.slice(), nas: col("nas"), nas_truth: col("nas_truth"), nas_self: col("nas_self") };
}

function commonPrefix(ids) {
  if (ids.length < 2) return "";
  let p = ids[0];
  for (const id of ids) while (!id.startsWith(p)) p = p.slice(0, -1);
  const cut = Math.max(p.lastIndexOf("-"), p.lastIndexOf("_")) + 1; // keep whole numbers: kobot-0|1 -> kobot-
  return p.slice(0, cut);
}
const label = (id) => (view.prefix && id.length > view.prefix.length ? id.slice(view.prefix.length) : id);

function drawArena(scene) {
  const svg = $("arena");
  svg.replaceChildren();
  const W = scene.arena.width * S, H = scene.arena.height * S, m = 14;
  svg.setAttribute("viewBox", `${-m} ${-m} ${W + 2 * m} ${H + 2 * m + 22}`);
  $("arena-size").textContent = `${scene.arena.width} × ${scene.arena.height} m`;
  const defs = el("defs", {}, svg);
  // the cue: I(d) = peak exp(-d^2 / 2 sigma^2) inside its radius, nothing outside
  const c = scene.cue, R = c.radius * S;
  // (userSpaceOnUse: the space of the circle that uses it, centred in the cue's group, which moves)
  const g = el("radialGradient", { id: "cue-grad", cx: 0, cy: 0, r: R, gradientUnits: "userSpaceOnUse" }, defs);
  for (let k = 0; k <= 10; k++) {
    const d = (k / 10) * c.radius, a = Math.exp(-(d * d) / (2 * c.sigma_m * c.sigma_m)) * (c.peak / 255);
    el("stop", { offset: k / 10, "stop-color": "#F0E442", "stop-opacity": (0.08 + 0.8 * a).toFixed(3) }, g);
  }
  const pattern = el("pattern", { id: "grid", width: 50, height: 50, patternUnits: "userSpaceOnUse", x: 0, y: H % 50 }, defs);
  el("path", { d: "M 50 0 L 0 0 0 50", class: "grid-line" }, pattern);
  el("rect", { x: 0, y: 0, width: W, height: H, class: "floor" }, svg);
  el("rect", { x: 0, y: 0, width: W, height: H, fill: "url(#grid)" }, svg);
  const cue = el("g", { id: "cue", transform: `translate(${c.x * S} ${H - c.y * S})` }, svg);
  el("circle", { r: R, fill: "url(#cue-grad)", class: "cue" }, cue);
  el("circle", { r: R, class: "cue-edge" }, cue);
  el("rect", { x: 0, y: 0, width: W, height: H, class: "wall" }, svg);
  for (const lm of scene.landmarks || []) {
    const x = lm.x * S, y = H - lm.y * S, along = Math.abs(lm.nx) > Math.abs(lm.ny);
    const w = along ? 5 : 14, h = along ? 14 : 5;
    const mark = el("g", { class: "landmark", "data-landmark": lm.id }, svg);
    el("rect", { x: x - w / 2, y: y - h / 2, width: w, height: h, rx: 1 }, mark);
    const tx = x + lm.nx * 16, ty = y - lm.ny * 16;
    const t = el("text", { x: tx, y: ty + 3.5, "text-anchor": "middle" }, mark);
    t.textContent = `L${lm.id}`;
  }
  el("g", { id: "trails" }, svg);
  el("g", { id: "bodies" }, svg);
  el("g", { id: "labels" }, svg); // above every disc: a crowd on the cue keeps its ids readable
  view.viewWidth = W + 2 * m;
  view.viewHeight = H + 2 * m + 22;
  textScale();
  // a 50 cm scale bar under the arena
  const bar = el("g", { class: "scale", transform: `translate(0 ${H + 20})` }, svg);
  el("path", { d: "M0 -4 V0 H50 V-4" }, bar);
  el("text", { x: 58, y: 0 }, bar).textContent = "50 cm";
}

// Text in the arena keeps its size on screen whatever the arena's: --u is one screen pixel in SVG units.
function textScale() {
  const svg = $("arena"), box = svg.getBoundingClientRect();
  if (!(box.width > 0 && box.height > 0 && view.viewWidth)) return;
  // the drawing fits the element (preserveAspectRatio "meet"): its scale is the tighter of the two
  const u = Math.max(view.viewWidth / box.width, view.viewHeight / box.height);
  svg.style.setProperty("--u", u.toFixed(4));
}

function robotEl(id) {
  let r = view.robots.get(id);
  if (r) return r;
  const scene = view.scene;
  const radius = ((scene && scene.robot_radius) || 0.06) * S;
  const trail = el("polyline", { class: "trail", "data-trail": id }, $("trails"));
  const g = el("g", { class: "robot", "data-robot": id }, $("bodies"));
  const body = el("g", {}, g);
  el("circle", { r: radius + 5, class: "halo" }, body);
  el("circle", { r: radius, class: "body" }, body);
  el("path", { d: `M${(radius * 0.25).toFixed(1)} 0 L${(radius * 0.95).toFixed(1)} 0`, class: "nose" }, body);
  const text = el("text", { y: -radius - 4, "text-anchor": "middle", class: "rid", "data-label": id }, $("labels"));
  text.textContent = label(id);
  el("title", {}, g).textContent = id;
  r = { id, g, body, text, trail, points: [], radius, lastT: null };
  view.robots.set(id, r);
  return r;
}

// -- updates -------------------------------------------------------------------------------
function onUpdate(msg) {
  kobot.received++;
  if (view.scene && !view.fixedSeries && finite(msg.t)) addPoint(msg); // every update, drawn or not
  if (view.pending) kobot.coalesced++;
  view.pending = msg;
  if (!view.frame) view.frame = requestAnimationFrame(render);
}

function render() {
  view.frame = 0;
  const msg = view.pending;
  view.pending = null;
  if (!msg || !view.scene) return;
  const start = performance.now();
  drawUpdate(msg);
  if (kobot.drawMs.length >= 5000) kobot.drawMs.splice(0, 1000);
  kobot.drawMs.push(performance.now() - start);
  kobot.rendered++;
  kobot.lastUpdate = msg.t;
  if (finite(msg.sent)) {
    if (kobot.latency.length >= 50000) kobot.latency.splice(0, 10000);
    kobot.latency.push(Date.now() - msg.sent);
  }
}

function drawUpdate(msg) {
  const H = view.scene.arena.height * S;
  const t = finite(msg.t) ? msg.t : null;
  const jumped = t !== null && view.t !== null && (t < view.t || t - view.t > 60);
  view.t = t;
  $("t").textContent = clock(t);
  const rows = new Map((msg.robots || []).map((r) => [r.id, r]));
  for (const p of msg.poses || []) {
    if (!finite(p.x) || !finite(p.y)) continue;
    const r = robotEl(p.id), row = rows.get(p.id) || {};
    const x = p.x * S, y = H - p.y * S, deg = finite(p.theta) ? (-p.theta * 180) / Math.PI : 0;
    r.g.setAttribute("transform", `translate(${x.toFixed(1)} ${y.toFixed(1)})`);
    r.text.setAttribute("transform", `translate(${x.toFixed(1)} ${y.toFixed(1)})`);
    r.body.setAttribute("transform", `rotate(${deg.toFixed(1)})`);
    r.g.dataset.x = p.x.toFixed(4);
    r.g.dataset.y = p.y.toFixed(4);
    const lost = p.tracked === false || row.tracked === false || row.link_ok === false;
    const behaviour = (row.behaviour || "UNKNOWN").toUpperCase();
    r.g.dataset.behaviour = behaviour;
    r.g.dataset.lost = lost;
    r.g.dataset.state = row.state || "";
    const colour = lost ? COLOURS.LOST : COLOURS[behaviour] || COLOURS.UNKNOWN;
    r.g.style.setProperty("--c", colour);
    if (jumped) r.points = [];
    r.points.push([t, `${x.toFixed(1)},${y.toFixed(1)}`]);
    while (r.points.length > TRAIL_MAX || (r.points.length > TRAIL_MIN && t - r.points[0][0] > TRAIL_S)) r.points.shift();
    r.trail.setAttribute("points", r.points.map((p) => p[1]).join(" "));
    r.trail.style.setProperty("--c", colour);
  }
  if (msg.cue && finite(msg.cue.x) && finite(msg.cue.y)) {
    $("cue").setAttribute("transform", `translate(${msg.cue.x * S} ${H - msg.cue.y * S})`);
  }
  $("nas").textContent = fmt(msg.nas, 3);
  $("nas-truth").textContent = fmt(msg.nas_truth, 3);
  if (finite(msg.nas_truth)) showTruth(true);
  $("nas-self").textContent = fmt(msg.nas_self, 3);
  if (finite(msg.nas_self)) { $("self-stat").hidden = false; $("self-key").hidden = false; }
  if (finite(msg.t_steady)) view.tSteady = msg.t_steady;
  $("t-steady").textContent = finite(view.tSteady) ? view.tSteady.toFixed(1) : "";
  if (view.scene.mode === "replay" && t !== null && !view.sliding) $("slider").value = t;
  if (view.scene.mode === "replay") $("slider-t").textContent = clock(t);
  updateRows(msg.robots || []);
  // the chart: 4 redraws a second is plenty; a skipped one is drawn when its quarter second is up
  const wait = 250 - (performance.now() - view.chartAt);
  if (wait <= 0) drawChart();
  else if (!view.chartTimer) view.chartTimer = setTimeout(() => { view.chartTimer = 0; drawChart(); }, wait);
}

function addPoint(msg) {
  const s = view.series;
  if (s.t.length && msg.t < s.t[s.t.length - 1]) view.series = emptySeries();
  const z = view.series;
  if (z.t.length && msg.t === z.t[z.t.length - 1]) return;
  z.t.push(msg.t);
  for (const k of ["nas", "nas_truth", "nas_self"]) z[k].push(finite(msg[k]) ? msg[k] : null);
  if (z.t.length > MAX_POINTS) for (const k of Object.keys(z)) z[k] = z[k].filter((_, i) => i % 2 === 0);
}

function onHistory(h) {
  if (view.fixedSeries || !Array.isArray(h.t)) return;
  view.series = normaliseSeries(h);
  if (finite(h.t_steady)) view.tSteady = h.t_steady;
  $("t-steady").textContent = finite(view.tSteady) ? view.tSteady.toFixed(1) : "";
  if (h.nas_self && h.nas_self.some(finite)) { $("self-stat").hidden = false; $("self-key").hidden = false; }
  if (view.series.nas_truth.some(finite)) showTruth(true);
  drawChart();
}

// -- the robots table ---------------------------------------------------------------------------
const COLUMNS = ["method", "state", "behaviour", "epsilon", "actions", "last_reward", "last_save_ok", "faults", "last_seen_s"];
function buildTable(ids) {
  const body = $("robots-body");
  body.replaceChildren();
  view.rows.clear();
  for (const id of ids) addRow(id);
  $("robots-count").textContent = ids.length ? `${ids.length}` : "";
}
function addRow(id) {
  const tr = document.createElement("tr");
  tr.dataset.row = id;
  tr.cells_ = {};
  const name = document.createElement("td");
  name.className = "rname";
  const chip = document.createElement("i");
  chip.className = "swatch";
  tr.swatch_ = chip;
  name.append(chip, document.createTextNode(id));
  tr.appendChild(name);
  for (const c of COLUMNS) {
    const td = document.createElement("td");
    td.dataset.col = c;
    if (["epsilon", "actions", "last_reward", "faults", "last_seen_s"].includes(c)) td.className = "num";
    tr.appendChild(td);
    tr.cells_[c] = td;
  }
  const op = document.createElement("td");
  op.className = "op-col";
  const stop = document.createElement("button");
  stop.type = "button";
  stop.className = "small";
  stop.textContent = "Stop";
  stop.dataset.stop = id;
  stop.disabled = !canSteer();
  stop.addEventListener("click", () => control("stop", id));
  op.appendChild(stop);
  tr.appendChild(op);
  $("robots-body").appendChild(tr);
  view.rows.set(id, tr);
  return tr;
}
function cell(row, c) {
  const v = row[c];
  if (v === null || v === undefined) return "–";
  if (c === "epsilon") return fmt(v, 3);
  if (c === "last_reward") return fmt(v, 2);
  if (c === "last_seen_s") return finite(v) ? `${v.toFixed(1)} s` : "–";
  if (c === "last_save_ok") return v ? "ok" : "FAILED";
  if (c === "behaviour") return String(v).toLowerCase();
  return String(v);
}
function updateRows(rows) {
  for (const row of rows) {
    const tr = view.rows.get(row.id) || addRow(row.id);
    for (const c of COLUMNS) {
      const td = tr.cells_[c], text = cell(row, c);
      if (td.textContent !== text) td.textContent = text;
    }
    const lost = row.tracked === false || row.link_ok === false;
    tr.classList.toggle("lost", lost);
    tr.classList.toggle("bad", row.last_save_ok === false || (finite(row.faults) && row.faults > 0));
    const b = (row.behaviour || "UNKNOWN").toUpperCase(), mark = lost ? "LOST" : b;
    if (tr.cells_.behaviour.dataset.b !== mark) {
      tr.cells_.behaviour.dataset.b = mark;
      tr.swatch_.style.background = lost ? COLOURS.LOST : COLOURS[b] || COLOURS.UNKNOWN;
    }
  }
}

// -- the NAS chart (canvas, drawn by hand) --------------------------------------------------------
function drawChart() {
  view.chartAt = performance.now();
  const canvas = $("chart"), dpr = window.devicePixelRatio || 1;
  const box = view.chartSize || canvas.getBoundingClientRect();
  const w = Math.max(200, box.width), h = Math.max(120, box.height);
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const L = 40, R = 12, T = 10, B = 26, pw = w - L - R, ph = h - T - B;
  const s = view.series, n = s.t.length;
  const tEnd = Math.max(view.duration || 0, n ? s.t[n - 1] : 0, finite(view.t) ? view.t : 0, 10);
  const X = (t) => L + (t / tEnd) * pw, Y = (v) => T + (1 - v) * ph;
  ctx.font = "11px system-ui, sans-serif";
  ctx.fillStyle = "#6b7280";
  ctx.strokeStyle = "#e5e7eb";
  ctx.lineWidth = 1;
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (let v = 0; v <= 1.0001; v += 0.25) {
    ctx.beginPath();
    ctx.moveTo(L, Y(v) + 0.5);
    ctx.lineTo(L + pw, Y(v) + 0.5);
    ctx.stroke();
    ctx.fillText(v.toFixed(2), L - 6, Y(v));
  }
  const step = niceStep(tEnd / 6);
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (let t = 0; t <= tEnd + 1e-9; t += step) {
    ctx.beginPath();
    ctx.moveTo(X(t) + 0.5, T);
    ctx.lineTo(X(t) + 0.5, T + ph);
    ctx.stroke();
    ctx.textAlign = X(t) > L + pw - 24 ? "right" : "center"; // the last label stays inside
    ctx.fillText(tickLabel(t, step), Math.min(X(t), w - 2), T + ph + 6);
  }
  ctx.save();
  ctx.beginPath();
  ctx.rect(L, T - 2, pw, ph + 4);
  ctx.clip();
  series(ctx, s.t, s.nas_self, X, Y, COLOURS.self, 1.5, [2, 3], false);
  series(ctx, s.t, s.nas, X, Y, COLOURS.tracked, 2, [], true);
  series(ctx, s.t, s.nas_truth, X, Y, COLOURS.truth, 1.8, [6, 4], false); // dashed, over the tracked line
  ctx.restore();
  if (finite(view.tSteady)) {
    const x = X(view.tSteady);
    ctx.strokeStyle = COLOURS.steady;
    ctx.lineWidth = 1.5;
    ctx.setLineDash([4, 3]);
    ctx.beginPath();
    ctx.moveTo(x, T);
    ctx.lineTo(x, T + ph);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = COLOURS.steady;
    ctx.textAlign = x > L + pw - 80 ? "right" : "left";
    ctx.textBaseline = "top";
    ctx.fillText(`steady ${view.tSteady.toFixed(0)} s`, x + (ctx.textAlign === "left" ? 4 : -4), T + 2);
  }
  if (view.scene && view.scene.mode === "replay" && finite(view.t)) {
    const x = X(view.t);
    ctx.strokeStyle = "#111827";
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(x, T);
    ctx.lineTo(x, T + ph);
    ctx.stroke();
  }
}
// More points than pixels (a long run): one column per pixel, its mean as the line, min..max as a band.
function columns(ts, vs, X, width) {
  const cols = new Map();
  for (let i = 0; i < ts.length; i++) {
    const v = vs[i];
    if (!finite(v)) continue;
    const px = Math.round(X(ts[i]) / width) * width;
    const c = cols.get(px);
    if (c) { c.n++; c.sum += v; c.min = Math.min(c.min, v); c.max = Math.max(c.max, v); }
    else cols.set(px, { x: px, n: 1, sum: v, min: v, max: v });
  }
  return [...cols.values()].sort((a, b) => a.x - b.x);
}
function series(ctx, ts, vs, X, Y, colour, width, dash, band) {
  const n = ts.length, span = n > 1 ? X(ts[n - 1]) - X(ts[0]) : 0;
  if (n < span / 1.5) return line(ctx, ts, vs, X, Y, colour, width, dash);
  const cols = columns(ts, vs, X, 2);
  if (band) {
    ctx.fillStyle = colour;
    ctx.globalAlpha = 0.16;
    ctx.beginPath();
    cols.forEach((c, i) => (i ? ctx.lineTo(c.x, Y(c.max)) : ctx.moveTo(c.x, Y(c.max))));
    for (let i = cols.length - 1; i >= 0; i--) ctx.lineTo(cols[i].x, Y(cols[i].min));
    ctx.closePath();
    ctx.fill();
    ctx.globalAlpha = 1;
  }
  const smooth = smoothed(cols.map((c) => c.sum / c.n), 3);
  line(ctx, cols.map((c) => c.x), smooth, (x) => x, Y, colour, width, dash);
}
function smoothed(values, k) { // a centred moving mean over 2k+1 columns
  return values.map((_, i) => {
    let sum = 0, n = 0;
    for (let j = Math.max(0, i - k); j <= Math.min(values.length - 1, i + k); j++) { sum += values[j]; n++; }
    return sum / n;
  });
}
function line(ctx, ts, vs, X, Y, colour, width, dash) {
  ctx.strokeStyle = colour;
  ctx.lineWidth = width;
  ctx.setLineDash(dash);
  ctx.lineJoin = "round";
  ctx.beginPath();
  let open = false;
  for (let i = 0; i < ts.length; i++) {
    const v = vs[i];
    if (!finite(v)) { open = false; continue; }
    if (open) ctx.lineTo(X(ts[i]), Y(v));
    else { ctx.moveTo(X(ts[i]), Y(v)); open = true; }
  }
  ctx.stroke();
  ctx.setLineDash([]);
}
function niceStep(raw) {
  const steps = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 14400];
  return steps.find((s) => s >= raw) || 3600 * Math.ceil(raw / 3600);
}
function tickLabel(t, step) {
  if (step >= 60 && t % 60 === 0) return t >= 3600 && step >= 3600 ? `${t / 3600} h` : `${t / 60} min`;
  return `${t} s`;
}

// -- the event log ----------------------------------------------------------------------------
function addEvent(e) {
  const li = document.createElement("li");
  li.dataset.kind = e.kind || "";
  const when = document.createElement("span");
  when.className = "when mono";
  when.textContent = finite(e.t) ? `${e.t.toFixed(1)} s` : new Date().toLocaleTimeString();
  const kind = document.createElement("span");
  kind.className = "kind";
  kind.textContent = (e.kind || "event").replace(/_/g, " ");
  const text = document.createElement("span");
  text.className = "msg";
  text.textContent = (e.robot ? `${e.robot}: ` : "") + (e.message || "");
  li.append(when, kind, text);
  const list = $("events");
  list.prepend(li);
  while (list.children.length > MAX_EVENTS) list.lastChild.remove();
  $("events-count").textContent = `${list.children.length}`;
}

// -- steering: only with the token, and the server checks it ------------------------------------
const canSteer = () => view.operator && !!(view.scene && view.scene.control);
function updateControls() {
  const on = canSteer();
  for (const id of ["btn-start", "btn-stop", "btn-stop-all"]) $(id).disabled = !on;
  for (const b of document.querySelectorAll("button[data-stop]")) b.disabled = !on;
  const role = $("role");
  role.dataset.role = view.operator ? "operator" : "viewer";
  role.textContent = view.operator ? "operator" : "read-only viewer";
  let note = "read-only: open the operator URL the station printed to steer";
  if (view.operator) note = on ? "you can steer this experiment" : "this view cannot steer (a watch, a world server or a replay)";
  else if (token && view.tokenRefused) note = "the token in the URL was refused: open the URL the station printed";
  $("control-note").textContent = note;
}
async function checkOperator() {
  if (!token) return;
  try {
    const r = await fetch("/api/operator", { method: "POST", headers: { "X-Kobot-Token": token }, cache: "no-store" });
    view.operator = r.ok;
    view.tokenRefused = !r.ok;
  } catch (e) {
    setTimeout(checkOperator, 2000);
  }
  updateControls();
}
async function control(action, robot) {
  const msg = $("control-msg");
  msg.dataset.state = "busy";
  msg.textContent = `${action} ${robot || "all"}...`;
  try {
    const r = await fetch("/api/control", {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-Kobot-Token": token || "" },
      body: JSON.stringify({ action, robot: robot || null }),
      cache: "no-store",
    });
    const body = await r.json().catch(() => ({}));
    msg.dataset.state = r.ok ? "ok" : "error";
    msg.textContent = r.ok ? `${action} ${robot || "all"}: ${summary(body.result)}` : `${action} refused: ${body.error || r.status}`;
  } catch (e) {
    msg.dataset.state = "error";
    msg.textContent = `${action}: the server did not answer`;
  }
}
function summary(result) {
  if (result === null || result === undefined) return "done";
  if (typeof result !== "object") return String(result);
  if (typeof result.message === "string") return result.message;
  return Object.entries(result).slice(0, 4).map(([k, v]) => `${k} ${typeof v === "object" ? JSON.stringify(v) : v}`).join(", ");
}

// -- replay: a slider that scrubs the run ------------------------------------------------------
function setupSlider() {
  const slider = $("slider");
  slider.max = view.duration || 1;
  slider.step = Math.max(0.1, (view.duration || 1) / 2000);
  slider.value = 0;
}
function seek(t) {
  if (view.ws && view.ws.readyState === WebSocket.OPEN) view.ws.send(JSON.stringify({ type: "seek", t }));
}
function setupReplayControls() {
  const slider = $("slider");
  slider.addEventListener("input", () => { view.sliding = true; seek(Number(slider.value)); });
  slider.addEventListener("change", () => { view.sliding = false; });
  $("play").addEventListener("click", () => {
    if (view.playing) {
      clearInterval(view.playing);
      view.playing = null;
      $("play").textContent = "Play";
      return;
    }
    $("play").textContent = "Pause";
    view.playing = setInterval(() => {
      const t = Math.min(Number(slider.max), Number(slider.value) + Number($("speed").value) * 0.1);
      slider.value = t;
      seek(t);
      if (t >= Number(slider.max)) $("play").click();
    }, 100);
  });
}

function footer() {
  const lat = kobot.latency.slice(-100).sort((a, b) => a - b);
  const p50 = lat.length ? `, latency ${lat[Math.floor(lat.length / 2)].toFixed(0)} ms` : "";
  $("foot-stats").textContent = `${kobot.rendered} of ${kobot.received} updates drawn${p50}`;
}

document.getElementById("btn-start").addEventListener("click", () => control("start", null));
document.getElementById("btn-stop").addEventListener("click", () => control("stop", null));
document.getElementById("btn-stop-all").addEventListener("click", () => control("stop-all", null));
new ResizeObserver((entries) => {
  const r = entries[entries.length - 1].contentRect;
  view.chartSize = { width: r.width, height: r.height };
  drawChart();
}).observe($("chart"));
new ResizeObserver(textScale).observe($("arena"));
window.addEventListener("hashchange", () => { if (takeToken()) checkOperator(); });
setupReplayControls();
setInterval(footer, 1000);
updateControls();
checkOperator();
connect();
