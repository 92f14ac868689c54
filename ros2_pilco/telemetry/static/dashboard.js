// ros2_pilco dashboard: live view fed by the dashboard node over a WebSocket (/ws).
// Everything here is served by the package itself; uPlot (MIT) is vendored in static/vendor/.
"use strict";

const S = {                       // what the page holds
  trials: [], events: [], stateNames: [], plant: {}, status: null, truth: null, samples: 0,
  t: [], chi2: [], lower: [], upper: [], sigmaHat: [], sigmaPi: [],
};
const stats = { frames: 0, latencies: [], medianLatency: null, lastSeq: 0, connected: false, renders: 0 };
window.dashboardStats = stats;    // read by the browser test (and handy in the console)
const MAX_POINTS = 20000;
const COLOURS = ["#2f6fde", "#e8590c", "#2b8a3e", "#ae3ec9", "#c92a2a", "#0b7285", "#5c940d", "#862e9c"];
const $ = (id) => document.getElementById(id);
let plots = {}, dirty = false, pendingLatency = [];

// ---------------------------------------------------------------- connection
function connect(delay = 500) {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onopen = () => { stats.connected = true; setConn("live", true); delay = 500; };
  ws.onmessage = (ev) => { const f = JSON.parse(ev.data); (f.type === "snapshot" ? reset : apply)(f); };
  ws.onclose = () => {
    stats.connected = false; setConn("disconnected, retrying…", false);
    setTimeout(() => connect(Math.min(delay * 2, 5000)), delay);
  };
}
function setConn(text, ok) { const c = $("connection"); c.textContent = text; c.className = ok ? "ok" : "bad"; }

function reset(f) {
  for (const k of ["t", "chi2", "lower", "upper", "sigmaHat", "sigmaPi"]) S[k] = [];
  S.events = []; S.trials = []; S.plant = f.plant || {};
  $("namespace").textContent = f.namespace || "";
  apply(f);
}

function apply(f) {
  stats.frames += 1; stats.lastSeq = f.seq;
  if (f.state_names && f.state_names.length) S.stateNames = f.state_names;
  if (f.truth) S.truth = f.truth;
  S.samples = f.samples ?? S.samples;
  for (const p of f.points || []) addPoint(p);
  if (f.trials) S.trials = f.trials;
  if (f.status) S.status = f.status;
  for (const e of f.events || []) S.events.push(e);
  if (f.type === "update" && f.publish_ns) pendingLatency.push(f.publish_ns);
  dirty = true;
}

function addPoint(p) {
  S.t.push(p.t); S.lower.push(p.lower); S.upper.push(p.upper); S.sigmaHat.push(p.sigma_hat); S.sigmaPi.push(p.sigma_pi);
  S.chi2.push(p.chi2);
  if (S.t.length > MAX_POINTS) for (const k of ["t", "chi2", "lower", "upper", "sigmaHat", "sigmaPi"]) S[k].shift();
}

// ---------------------------------------------------------------- rendering
function frameLoop() {
  if (dirty) {
    dirty = false; render(); stats.renders += 1;
    const now = Date.now();  // drawn: publish -> shown latency of the newest message in these frames
    for (const ns of pendingLatency) stats.latencies.push(now - ns / 1e6);
    pendingLatency = [];
    if (stats.latencies.length > 200) stats.latencies.splice(0, stats.latencies.length - 200);
    const sorted = [...stats.latencies].sort((a, b) => a - b);
    stats.medianLatency = sorted.length ? sorted[Math.floor(sorted.length / 2)] : null;
    if (stats.medianLatency !== null) $("latency").textContent = `${stats.medianLatency.toFixed(0)} ms`;
  }
  requestAnimationFrame(frameLoop);
}

function render() {
  $("samples").textContent = S.samples;
  if (S.truth) $("simtime").textContent = `${S.truth.t.toFixed(1)} s`;
  drawPlant(); renderLearner(); renderPlots(); renderEvents();
}

function drawPlant() {
  const cv = $("plant"), g = cv.getContext("2d"), W = cv.width, H = cv.height;
  g.clearRect(0, 0, W, H);
  const tr = S.truth;
  if (!tr) { g.fillStyle = "#98a2b3"; g.font = "14px system-ui"; g.fillText("waiting for ground_truth…", 20, 30); return; }
  const names = tr.name || [];
  $("plant-name").textContent = S.plant.name || names.join(", ");
  $("joints").textContent = names.map((n, i) =>
    `${n}: ${fmt(tr.position[i])}${tr.velocity.length ? ` (${fmt(tr.velocity[i])}/s)` : ""}`).join("   ");
  const ci = names.indexOf("cart_slider"), pi = names.indexOf("pole_hinge");
  if (ci >= 0 && pi >= 0) return drawCartPole(g, W, H, tr.position[ci], tr.position[pi], tr.effort[ci]);
  drawJoints(g, W, H, names, tr.position);
}

function drawCartPole(g, W, H, x, theta, force) {
  // theta = 0 hangs down, anti-clockwise positive (the scenario's convention); upright at pi
  const l = S.plant.pole_length || 0.5, scale = Math.min(W / 6, H / (2.6 * l + 0.4));
  const track = 2.5, cy = H * 0.55, cx = W / 2 + Math.max(-track, Math.min(track, x)) * scale;
  g.strokeStyle = "#98a2b3"; g.lineWidth = 2; g.beginPath();
  g.moveTo(W / 2 - track * scale, cy + 18); g.lineTo(W / 2 + track * scale, cy + 18); g.stroke();
  for (let m = -2; m <= 2; m++) {   // metre marks
    g.beginPath(); g.moveTo(W / 2 + m * scale, cy + 14); g.lineTo(W / 2 + m * scale, cy + 22); g.stroke();
  }
  g.fillStyle = "#1d2330"; g.fillRect(cx - 30, cy - 14, 60, 28);
  if (force) {                      // applied force arrow
    g.strokeStyle = "#e8590c"; g.lineWidth = 3; const fx = Math.max(-60, Math.min(60, force * 6));
    g.beginPath(); g.moveTo(cx, cy + 30); g.lineTo(cx + fx, cy + 30); g.stroke();
  }
  const tx = cx + Math.sin(theta) * l * scale, ty = cy + Math.cos(theta) * l * scale;
  g.strokeStyle = "#2f6fde"; g.lineWidth = 6; g.lineCap = "round";
  g.beginPath(); g.moveTo(cx, cy); g.lineTo(tx, ty); g.stroke();
  g.fillStyle = "#c92a2a"; g.beginPath(); g.arc(tx, ty, 8, 0, 2 * Math.PI); g.fill();
  g.fillStyle = "#475467"; g.font = "12px system-ui";
  g.fillText(`x = ${fmt(x)} m   θ = ${fmt(theta)} rad${force ? `   u = ${fmt(force)} N` : ""}`, 10, H - 10);
}

const ranges = {};
function drawJoints(g, W, H, names, pos) {
  // a dial per hinge (angle), a slider per other joint (range grows with what has been seen)
  const n = names.length, w = W / n;
  names.forEach((name, i) => {
    const cx = w * i + w / 2, cy = H / 2, v = pos[i];
    g.fillStyle = "#475467"; g.font = "13px system-ui"; g.textAlign = "center";
    g.fillText(`${name} = ${fmt(v)}`, cx, H - 14);
    if (name.endsWith("hinge")) {
      const r = Math.min(w, H) * 0.32;
      g.strokeStyle = "#d0d5dd"; g.lineWidth = 2; g.beginPath(); g.arc(cx, cy, r, 0, 2 * Math.PI); g.stroke();
      g.strokeStyle = "#2f6fde"; g.lineWidth = 5; g.beginPath(); g.moveTo(cx, cy);
      g.lineTo(cx + Math.sin(v) * r, cy + Math.cos(v) * r); g.stroke();
    } else {
      const rg = ranges[name] || (ranges[name] = { lo: -1, hi: 1 });
      rg.lo = Math.min(rg.lo, v); rg.hi = Math.max(rg.hi, v);
      const x0 = cx - w * 0.4, x1 = cx + w * 0.4, px = x0 + (v - rg.lo) / (rg.hi - rg.lo) * (x1 - x0);
      g.strokeStyle = "#98a2b3"; g.lineWidth = 2; g.beginPath(); g.moveTo(x0, cy); g.lineTo(x1, cy); g.stroke();
      g.fillStyle = "#1d2330"; g.fillRect(px - 14, cy - 12, 28, 24);
    }
    g.textAlign = "start";
  });
}

function renderLearner() {
  const st = S.status; if (!st) return;
  const ph = $("phase"); ph.textContent = st.phase.replace(/_/g, " ");
  ph.className = `phase ${st.phase}`;
  $("session").textContent = `session ${st.session}, trial ${st.trial}, ${st.data_points} data points` +
    (st.solved ? ", solved" : "");
  $("message").textContent = st.message || "";
  const p = st.progress_info || {}, wrap = $("progress-wrap"), bar = $("progress-bar");
  const busy = ["training_model", "optimising_policy"].includes(st.phase);
  if (typeof p.fraction === "number" || (busy && p.label)) {
    wrap.hidden = false;
    let text = p.label || "";
    if (typeof p.fraction === "number") {
      bar.className = ""; bar.style.width = `${(100 * p.fraction).toFixed(1)}%`;
      text = `${(100 * p.fraction).toFixed(0)} %` + (text ? ` (${text})` : "");
      if (p.eta_seconds !== undefined) text += `, session about ${duration(p.eta_seconds)} left`;
    } else { bar.className = "indeterminate"; bar.style.width = ""; }
    $("progress-text").textContent = text;
  } else wrap.hidden = true;
}

function renderPlots() {
  const nst = S.stateNames.length || (S.chi2.find((c) => c) || []).length;
  if (!plots.costs) plots.costs = makeCostPlot();
  if (!plots.chi2 && nst) plots.chi2 = makeChi2Plot(nst);
  if (!plots.sigma) plots.sigma = makeSigmaPlot();
  const tri = S.trials, xs = tri.map((_, i) => i + 1);
  plots.costs.setData([xs, tri.map((r) => r.total_cost), tri.map((r) => r.predicted_cost ?? null)]);
  $("trial-count").textContent = tri.length ? `${tri.length} trials: ` + tri.map((r, i) =>
    `#${i + 1} ${r.kind}${r.solved ? " ✓" : ""} ${fmt(r.total_cost)}`).join(", ") : "no trials yet";
  if (plots.chi2) {
    const cols = [S.t];
    for (let i = 0; i < nst; i++) cols.push(S.chi2.map((c) => (c && c[i] > 0 ? c[i] : null)));
    cols.push(S.lower.map(pos), S.upper.map(pos));
    plots.chi2.setData(cols);
  }
  plots.sigma.setData([S.t, S.sigmaHat, S.sigmaPi]);
}
const pos = (v) => (v > 0 ? v : null);

function width(id) { return Math.max(300, $(id).clientWidth || 540); }
function axes(xlabel, ylabel) {
  return [{ label: xlabel, stroke: "#475467", grid: { stroke: "#eef0f3" } },
          { label: ylabel, stroke: "#475467", grid: { stroke: "#eef0f3" }, size: 60 }];
}
function makeCostPlot() {
  const bars = uPlot.paths && uPlot.paths.bars ? uPlot.paths.bars({ size: [0.6, 40] }) : undefined;
  const ax = axes("trial", "total cost");
  ax[0].incrs = [1, 2, 5, 10, 20, 50]; ax[0].values = (u, vals) => vals.map((v) => v.toFixed(0));
  return new uPlot({ width: width("costs-plot"), height: 220, legend: { live: false }, axes: ax,
    scales: { x: { time: false, range: (u, lo, hi) => [0.5, Math.max(1, hi || 1) + 0.5] },
              y: { range: (u, lo, hi) => [0, (hi > 0 ? hi : 1) * 1.1] } },
    series: [{}, { label: "measured", stroke: "#2f6fde", fill: "rgba(47,111,222,.35)", paths: bars, points: { show: !bars } },
             { label: "predicted", stroke: "#1d2330", dash: [4, 4], points: { show: true, size: 6 } }] }, [[], [], []],
    $("costs-plot"));
}
function makeChi2Plot(n) {
  const series = [{}];
  for (let i = 0; i < n; i++) series.push({ label: `χ² ${S.stateNames[i] || i}`, stroke: COLOURS[i % COLOURS.length], width: 1 });
  series.push({ label: "lower", stroke: "#667085", dash: [3, 3] }, { label: "upper", stroke: "#667085", dash: [3, 3] });
  return new uPlot({ width: width("chi2-plot"), height: 240, scales: { x: { time: false }, y: { distr: 3 } },
    axes: axes("sample time [s]", "χ²"), series }, [[], ...series.slice(1).map(() => [])], $("chi2-plot"));
}
function makeSigmaPlot() {
  return new uPlot({ width: width("sigma-plot"), height: 220, scales: { x: { time: false } },
    axes: axes("sample time [s]", "σ"),
    series: [{}, { label: "σ̂ tracked", stroke: "#2b8a3e", width: 2 }, { label: "σ_ε,π", stroke: "#2f6fde", dash: [5, 3] }] },
    [[], [], []], $("sigma-plot"));
}

const EVENT_TEXT = {
  trigger: (e) => `trigger: the χ² rule fired (σ̂ = ${fmt(e.sigma_hat)})`,
  relearn_start: (e) => `learning session ${e.session} started`,
  variance_trial: (e) => `variance trial (zero input), session ${e.session}`,
  handover: (e) => `handover: the controller operates with session ${e.session}'s policy`,
  solved: (e) => `session ${e.session}: trial ${e.trial} solved the task`,
  error: (e) => `learner error: ${e.message || ""}`,
};
function renderEvents() {
  const ol = $("events");
  if (ol.childElementCount === S.events.length) return;
  ol.innerHTML = "";
  for (const e of [...S.events].reverse()) {
    const li = document.createElement("li"); li.className = e.event;
    const when = new Date(e.wall * 1000).toLocaleTimeString();
    li.textContent = `${when}  ${(EVENT_TEXT[e.event] || ((x) => x.event))(e)}`;
    ol.appendChild(li);
  }
}

function fmt(v) { return v === null || v === undefined ? "–" : Math.abs(v) >= 100 ? v.toFixed(0) : v.toFixed(3); }
function duration(s) { s = Math.max(0, Math.round(s)); return s >= 60 ? `${Math.floor(s / 60)} min ${s % 60} s` : `${s} s`; }

window.addEventListener("resize", () => {
  for (const [id, p] of [["costs-plot", plots.costs], ["chi2-plot", plots.chi2], ["sigma-plot", plots.sigma]])
    if (p) p.setSize({ width: width(id), height: p.height });
});
connect();
requestAnimationFrame(frameLoop);
