// hamlab panel: talks only to the panel's HTTP API and its telemetry WebSocket.
// Plots are drawn by hand on <canvas> (no third-party code).
"use strict";

const WINDOW_S = 60;
const params = new URLSearchParams(location.search);
const TOKEN = params.get("token") || "";
const CLIENT = sessionStorage.getItem("hamlab-client") || (() => {
  const a = new Uint8Array(16);
  crypto.getRandomValues(a);
  const id = Array.from(a, (b) => b.toString(16).padStart(2, "0")).join("");
  sessionStorage.setItem("hamlab-client", id);
  return id;
})();

const $ = (id) => document.getElementById(id);
let youControl = false;
let lastState = null;
let runName = null;
let gainsFor = null;

// -- the API ------------------------------------------------------------------------
async function api(method, path, body) {
  const headers = { "X-Hamlab-Client": CLIENT };
  if (TOKEN) headers["X-Hamlab-Token"] = TOKEN;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const data = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
  if (!r.ok) throw new Error(data.error || `HTTP ${r.status}`);
  return data;
}
function say(text) { $("message").textContent = text || ""; }
async function act(method, path, body) {
  try { const d = await api(method, path, body); say(""); refresh(); return d; }
  catch (e) { say(e.message); return null; }
}

// -- telemetry buffers --------------------------------------------------------------
const SERIES = ["time_s", "reference_deg", "angle_deg", "error_deg", "command",
  "rod_position_m", "biceps_pressure_pa", "triceps_pressure_pa"];
let buf = {};
function clearBuffers() { for (const k of SERIES) buf[k] = []; }
clearBuffers();
function append(sig) {
  for (const k of SERIES) for (const v of sig[k] || []) buf[k].push(v);
  const t = buf.time_s;
  if (!t.length) return;
  const tmin = t[t.length - 1] - WINDOW_S;
  let cut = 0;
  while (cut < t.length && t[cut] < tmin) cut++;
  if (cut > 0) for (const k of SERIES) buf[k].splice(0, cut);
}

// -- plots --------------------------------------------------------------------------
const COLORS = ["#1565c0", "#e53935", "#2e7d32", "#6a1b9a"];
function plot(canvas, traces, scale) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 600, h = canvas.clientHeight || 170;
  if (canvas.width !== Math.round(w * dpr)) { canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr); }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const L = 50, R = 10, T = 18, B = 20;
  const t = buf.time_s;
  const t1 = t.length ? t[t.length - 1] : WINDOW_S, t0 = Math.max(0, t1 - WINDOW_S);
  let lo = Infinity, hi = -Infinity, n = 0;
  for (const tr of traces) for (const v of buf[tr.key]) if (v !== null) { const y = v * scale; if (y < lo) lo = y; if (y > hi) hi = y; n++; }
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
  const X = (x) => L + (x - t0) / Math.max(t1 - t0, 1e-9) * (w - L - R);
  const Y = (y) => T + (hi - y) / (hi - lo) * (h - T - B);
  g.strokeStyle = "#ddd"; g.fillStyle = "#555"; g.font = "11px sans-serif"; g.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const y = lo + (hi - lo) * i / 4;
    g.beginPath(); g.moveTo(L, Y(y)); g.lineTo(w - R, Y(y)); g.stroke();
    g.fillText(y.toPrecision(3), 2, Y(y) + 4);
  }
  g.fillText(`${t0.toFixed(0)} s`, L, h - 5);
  g.fillText(`${t1.toFixed(1)} s`, w - R - 40, h - 5);
  g.fillStyle = "#222"; g.fillText(canvas.dataset.title, L, 12);
  traces.forEach((tr, i) => {
    g.strokeStyle = COLORS[i]; g.lineWidth = 1.5; g.beginPath();
    let pen = false;
    const ys = buf[tr.key];
    for (let j = 0; j < t.length; j++) {
      if (ys[j] === null) { pen = false; continue; }
      const x = X(t[j]), y = Y(ys[j] * scale);
      if (pen) g.lineTo(x, y); else { g.moveTo(x, y); pen = true; }
    }
    g.stroke();
    g.fillStyle = COLORS[i]; g.fillText(tr.label, w - R - 90 * (traces.length - i), 12);
  });
  canvas.dataset.points = String(n);
}
let dirty = false;
function draw() {
  dirty = false;
  plot($("plot-angle"), [{ key: "reference_deg", label: "reference" }, { key: "angle_deg", label: "angle" }], 1);
  plot($("plot-error"), [{ key: "error_deg", label: "error" }], 1);
  plot($("plot-command"), [{ key: "command", label: "command" }], 1);
  plot($("plot-pressure"), [{ key: "biceps_pressure_pa", label: "biceps" }, { key: "triceps_pressure_pa", label: "triceps" }], 1e-6);
  plot($("plot-rod"), [{ key: "rod_position_m", label: "rod" }], 1e3);
}
function requestDraw() { if (!dirty) { dirty = true; requestAnimationFrame(draw); } }

// -- status -------------------------------------------------------------------------
function showStatus(m) {
  $("state").textContent = m.state; $("state").dataset.state = m.state;
  const p99 = m.timing && m.timing.lateness_p99_ms;
  $("lateness").textContent = p99 === null || p99 === undefined ? "–" : `${p99.toFixed(3)} ms`;
  $("missed").textContent = m.timing ? m.timing.missed_deadlines : 0;
  $("run").textContent = m.run || "–";
  const trip = $("trip");
  if (m.trip) { trip.hidden = false; trip.textContent = `Trip at t = ${m.trip.t_s.toFixed(3)} s: ${m.trip.message}`; }
  else trip.hidden = true;
  const held = m.held !== undefined ? m.held : (m.control && m.control.held);
  const you = m.you_control !== undefined ? m.you_control : (m.control && m.control.you);
  youControl = !!you;
  document.body.classList.toggle("readonly", held && !you);
  $("control-note").textContent = you ? "you control the rig" : held ? "read-only: another client controls the rig" : "nobody controls the rig";
  if (m.command_unit) $("plot-command").dataset.title = `command (${m.command_unit})`;
  if (m.run !== runName) { runName = m.run; clearBuffers(); }
}

function buildGains(ctrl) {
  const sel = $("controller");
  if (sel.options.length !== ctrl.names.length) sel.innerHTML = ctrl.names.map((n) => `<option>${n}</option>`).join("");
  if (document.activeElement !== sel) sel.value = ctrl.name;
  const form = $("gains");
  const key = ctrl.name + JSON.stringify(ctrl.settings);
  if (gainsFor === key || form.contains(document.activeElement)) return;
  gainsFor = key;
  form.innerHTML = "";
  for (const f of ctrl.fields) {
    const label = document.createElement("label");
    label.textContent = f.name + " ";
    let input;
    if (f.type === "choice") {
      input = document.createElement("select");
      input.innerHTML = f.choices.map((c) => `<option>${c}</option>`).join("");
    } else {
      input = document.createElement("input");
      input.type = f.type === "number" ? "number" : "text";
      input.step = "any";
    }
    input.value = f.value; input.disabled = !f.editable; input.name = f.name;
    input.addEventListener("change", () => {
      const v = f.type === "number" ? Number(input.value) : input.value;
      act("POST", "/api/params", { changes: { [f.name]: v } });
    });
    label.appendChild(input);
    form.appendChild(label);
  }
}

function showRuns(runs) {
  const q = TOKEN ? `?token=${encodeURIComponent(TOKEN)}` : "";
  const fmt = (v) => (v === null || v === undefined ? "–" : v.toFixed(3));
  $("runs-body").innerHTML = runs.map((r) => {
    const m = r.metrics || {};
    const link = r.has_signals ? `<a href="/api/runs/${encodeURIComponent(r.name)}/signals.csv${q}">signals.csv</a>` : "";
    return `<tr><td>${r.name}</td><td>${fmt(m.max_error_deg)}</td><td>${fmt(m.rms_error_deg)}</td>` +
      `<td>${r.completed ? r.stopped_by || "" : "crashed"}</td><td>${r.trip || ""}</td><td>${link}</td></tr>`;
  }).join("");
}

async function refresh() {
  try {
    const s = await api("GET", "/api/state");
    lastState = s;
    showStatus(s);
    buildGains(s.controller);
    showRuns(s.runs);
    document.body.classList.toggle("no-twin", s.plant !== "twin");
    const [lo, hi] = s.limits_deg;
    $("ref-slider").min = lo; $("ref-slider").max = hi;
  } catch (e) { say(e.message); }
}

// -- the WebSocket ------------------------------------------------------------------
let messages = 0;
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const q = new URLSearchParams({ client: CLIENT });
  if (TOKEN) q.set("token", TOKEN);
  const ws = new WebSocket(`${proto}://${location.host}/api/ws?${q}`);
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    messages++;
    document.body.dataset.messages = String(messages);
    if (m.type === "telemetry") { showStatus(m); append(m.signals); requestDraw(); }
  };
  ws.onclose = () => setTimeout(connect, 1000);
}

// -- inputs -------------------------------------------------------------------------
function referenceSpec() {
  const kind = $("ref-kind").value;
  if (kind === "manual") return { kind, angle_deg: Number($("ref-angle").value) };
  const spec = { kind, amplitude_deg: Number($("ref-amp").value), offset_deg: Number($("ref-off").value) };
  if (kind === "sine") spec.frequency_hz = Number($("ref-freq").value);
  return spec;
}
$("ref-kind").addEventListener("change", () => {
  const manual = $("ref-kind").value === "manual";
  $("ref-manual").hidden = !manual; $("ref-periodic").hidden = manual;
  $("ref-freq-label").hidden = $("ref-kind").value !== "sine";
});
let refTimer = null;
function sendAngle(v) {
  // at most 20 setpoints a second while dragging; the server ramps between them
  if (refTimer) return;
  refTimer = setTimeout(() => {
    refTimer = null;
    if (lastState && lastState.state === "running" && lastState.reference.kind === "manual")
      api("POST", "/api/reference", { angle_deg: Number($("ref-angle").value) }).catch((e) => say(e.message));
  }, 50);
}
$("ref-slider").addEventListener("input", () => { $("ref-angle").value = $("ref-slider").value; sendAngle(); });
$("ref-angle").addEventListener("change", () => { $("ref-slider").value = $("ref-angle").value; sendAngle(); });
$("controller").addEventListener("change", () => act("POST", "/api/controller", { name: $("controller").value }));
$("start").addEventListener("click", () => act("POST", "/api/start", {
  reference: referenceSpec(), controller: $("controller").value, duration_s: Number($("duration").value) }));
$("stop").addEventListener("click", () => act("POST", "/api/stop", {}));
$("claim").addEventListener("click", () => act("POST", "/api/claim", {}));
$("release").addEventListener("click", () => act("POST", "/api/release", {}));
function estop() { api("POST", "/api/estop", {}).then(refresh).catch((e) => say(e.message)); }
$("estop").addEventListener("click", estop);
document.addEventListener("keydown", (ev) => {
  const typing = ev.target instanceof HTMLInputElement && ev.target.type !== "range" || ev.target instanceof HTMLSelectElement;
  if (ev.key === "Escape" || (ev.key === " " && !typing)) { ev.preventDefault(); estop(); }
});

connect();
refresh();
setInterval(refresh, 1000);
window.addEventListener("resize", requestDraw);
