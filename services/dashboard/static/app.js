// rlnav dashboard: hand-written, no framework, no CDN. Canvas drawings of the live robot, the reward
// curve (paper Fig. 5), an episode over its world, and the evaluation table beside the paper's Table 3.
"use strict";

const $ = (s) => document.querySelector(s);
const COLORS = { reached: "#3fb950", collision: "#f85149", out_of_bounds: "#a371f7", timeout: "#8b949e" };
const ROBOT_RADIUS = 0.105; // m, TurtleBot3 Burger (rlnav/profile.py)
const state = {
  robots: [], selected: null, scenarios: {}, runs: [], runId: null, curve: null,
  page: 0, pageSize: 15, outcome: "", episode: null, live: { version: -1 }, liveCount: 0,
};
window.rlnav = state; // for the browser test and for curious people

// ------------------------------------------------------------------ helpers

function toast(text) {
  const t = $("#toast"); t.textContent = text; t.classList.add("show");
  clearTimeout(toast.timer); toast.timer = setTimeout(() => t.classList.remove("show"), 2500);
}
const fmt = (v, d = 2) => (v === null || v === undefined || !isFinite(v) ? "–" : Number(v).toFixed(d));
const pm = (s) => (s && s.mean !== null ? `${fmt(s.mean)}±${fmt(s.std)}` : "–");
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);

async function api(path, opts = {}) {
  const r = await fetch(path, opts);
  if (!r.ok) {
    let detail = r.statusText;
    try { const j = await r.json(); detail = typeof j.detail === "string" ? j.detail : JSON.stringify(j.detail); } catch (e) {}
    const err = new Error(`${r.status}: ${detail}`); err.status = r.status; throw err;
  }
  return r.json();
}

function token() {
  let t = localStorage.getItem("rlnav_token");
  if (!t) {
    t = prompt("Bearer token (printed at the dashboard's first start, kept in its token file):");
    if (t) localStorage.setItem("rlnav_token", t.trim());
  }
  return t ? t.trim() : null;
}

async function act(path, body) {
  const t = token();
  if (!t) { toast("no token: action not sent"); return null; }
  try {
    return await api(path, { method: "POST", headers: { "content-type": "application/json", authorization: `Bearer ${t}` },
                             body: JSON.stringify(body) });
  } catch (e) {
    if (e.status === 401) localStorage.removeItem("rlnav_token");
    toast(e.message); return null;
  }
}

// A canvas sized to its CSS box at the device's pixel ratio.
function prep(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
  }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  return { g, w, h };
}

// World (m, y up) -> screen transform that fits a box, equal scale on both axes.
function view(box, w, h, pad = 24) {
  const [[x0, y0], [x1, y1]] = box;
  const s = Math.min((w - 2 * pad) / Math.max(x1 - x0, 1e-3), (h - 2 * pad) / Math.max(y1 - y0, 1e-3));
  const ox = (w - s * (x1 - x0)) / 2, oy = (h - s * (y1 - y0)) / 2;
  const v = { s, x: (x) => ox + (x - x0) * s, y: (y) => h - oy - (y - y0) * s };
  v.inv = (px, py) => [x0 + (px - ox) / s, y0 + (h - oy - py) / s];
  return v;
}

function extent(pointSets, margin = 1.0) {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const pts of pointSets) for (const p of pts || []) {
    if (!p) continue;
    x0 = Math.min(x0, p[0]); y0 = Math.min(y0, p[1]); x1 = Math.max(x1, p[0]); y1 = Math.max(y1, p[1]);
  }
  if (!isFinite(x0)) return [[-5, -5], [5, 5]];
  return [[x0 - margin, y0 - margin], [x1 + margin, y1 + margin]];
}

function drawGrid(g, v, box) {
  const [[x0, y0], [x1, y1]] = box;
  g.lineWidth = 1;
  for (let x = Math.ceil(x0); x <= x1; x++) {
    g.strokeStyle = x === 0 ? "#2f3b4a" : "#1a212b";
    g.beginPath(); g.moveTo(v.x(x), v.y(y0)); g.lineTo(v.x(x), v.y(y1)); g.stroke();
  }
  for (let y = Math.ceil(y0); y <= y1; y++) {
    g.strokeStyle = y === 0 ? "#2f3b4a" : "#1a212b";
    g.beginPath(); g.moveTo(v.x(x0), v.y(y)); g.lineTo(v.x(x1), v.y(y)); g.stroke();
  }
}

function drawBounds(g, v, bounds) {
  if (!bounds) return;
  const [[x0, y0], [x1, y1]] = bounds;
  g.strokeStyle = "#3b4654"; g.setLineDash([6, 4]); g.lineWidth = 1.5;
  g.strokeRect(v.x(x0), v.y(y1), (x1 - x0) * v.s, (y1 - y0) * v.s);
  g.setLineDash([]);
}

function drawBox(g, v, size, pos, yaw, fill, stroke) {
  g.save(); g.translate(v.x(pos[0]), v.y(pos[1])); g.rotate(-(yaw || 0));
  g.fillStyle = fill; g.strokeStyle = stroke; g.lineWidth = 1.5;
  g.fillRect(-size[0] * v.s / 2, -size[1] * v.s / 2, size[0] * v.s, size[1] * v.s);
  g.strokeRect(-size[0] * v.s / 2, -size[1] * v.s / 2, size[0] * v.s, size[1] * v.s);
  g.restore();
}

function polyline(g, v, pts, color, width, dash) {
  if (!pts || pts.length < 2) return;
  g.strokeStyle = color; g.lineWidth = width; g.setLineDash(dash || []); g.lineJoin = "round";
  g.beginPath(); g.moveTo(v.x(pts[0][0]), v.y(pts[0][1]));
  for (const p of pts) g.lineTo(v.x(p[0]), v.y(p[1]));
  g.stroke(); g.setLineDash([]);
}

function drawGoal(g, v, goal, tol) {
  if (!goal) return;
  const r = Math.max((tol || 0.2) * v.s, 5);
  g.fillStyle = "rgba(63,185,80,.18)"; g.strokeStyle = "#3fb950"; g.lineWidth = 2;
  g.beginPath(); g.arc(v.x(goal[0]), v.y(goal[1]), r, 0, 2 * Math.PI); g.fill(); g.stroke();
  g.beginPath(); g.moveTo(v.x(goal[0]), v.y(goal[1])); g.lineTo(v.x(goal[0]), v.y(goal[1]) - 18); g.stroke();
  g.fillStyle = "#3fb950"; g.beginPath();
  g.moveTo(v.x(goal[0]), v.y(goal[1]) - 18); g.lineTo(v.x(goal[0]) + 11, v.y(goal[1]) - 14);
  g.lineTo(v.x(goal[0]), v.y(goal[1]) - 10); g.fill();
}

function drawRobot(g, v, pose, color) {
  if (!pose) return;
  const [x, y, yaw] = pose, r = Math.max(ROBOT_RADIUS * v.s, 7);
  g.fillStyle = color || "#ffffff"; g.strokeStyle = "#0d1117"; g.lineWidth = 2;
  g.beginPath(); g.arc(v.x(x), v.y(y), r, 0, 2 * Math.PI); g.fill(); g.stroke();
  g.strokeStyle = "#0d1117"; g.lineWidth = 3;
  g.beginPath(); g.moveTo(v.x(x), v.y(y)); g.lineTo(v.x(x) + Math.cos(yaw) * r, v.y(y) - Math.sin(yaw) * r); g.stroke();
}

// ------------------------------------------------------------------ live view

function selectedRobot() { return state.robots.find((r) => r.name === state.selected) || null; }

function renderTabs() {
  const tabs = $("#robot-tabs");
  const names = state.robots.map((r) => r.name).join(",");
  if (tabs.dataset.names !== names) {
    tabs.innerHTML = state.robots.map((r) => `<button data-name="${esc(r.name)}"><span class="dot"></span>${esc(r.name)}</button>`).join("");
    tabs.dataset.names = names;
    tabs.querySelectorAll("button").forEach((b) => (b.onclick = () => { state.selected = b.dataset.name; renderLive(); }));
  }
  tabs.querySelectorAll("button").forEach((b) => {
    const r = state.robots.find((x) => x.name === b.dataset.name);
    b.classList.toggle("active", b.dataset.name === state.selected);
    b.querySelector(".dot").classList.toggle("on", !!(r && r.online));
  });
  const online = state.robots.filter((r) => r.online).length;
  $("#robots-online").textContent = `${online} robot${online === 1 ? "" : "s"} online`;
}

function renderLive() {
  renderTabs();
  const canvas = $("#live-canvas");
  const { g, w, h } = prep(canvas);
  const r = selectedRobot();
  if (!r) {
    g.fillStyle = "#8b949e"; g.font = "15px system-ui"; g.textAlign = "center";
    g.fillText("waiting for a robot on the bus… (rlnav sim, rlnav up, or a bridge)", w / 2, h / 2);
    canvas.view = null; return;
  }
  const sc = state.scenarios[r.scenario];
  const obstaclePts = (r.obstacles || []).map((o) => o.position);
  const box = sc ? [[sc.bounds[0][0] - 0.5, sc.bounds[0][1] - 0.5], [sc.bounds[1][0] + 0.5, sc.bounds[1][1] + 0.5]]
                 : extent([r.plan, r.trail, obstaclePts, [r.pose], [r.goal]], 1.5);
  const v = view(box, w, h);
  canvas.view = v;
  drawGrid(g, v, box);
  drawBounds(g, v, sc && sc.bounds);
  for (const wl of (sc && sc.walls) || []) drawBox(g, v, wl.size, wl.position, wl.yaw, "#30363d", "#484f58");
  for (const o of r.obstacles || []) drawBox(g, v, o.size, o.position, 0, "rgba(210,153,34,.35)", "#d29922");
  polyline(g, v, r.plan, "#4fc3f7", 2, [8, 5]);
  polyline(g, v, r.trail, "#ff9e3d", 3);
  drawGoal(g, v, r.goal, sc && sc.goal_tolerance);
  g.fillStyle = "#ff5d73";
  for (const p of r.scan || []) g.fillRect(v.x(p[0]) - 1.5, v.y(p[1]) - 1.5, 3, 3);
  drawRobot(g, v, r.pose, r.estop ? "#f85149" : "#ffffff");
  if (r.estop) {
    g.fillStyle = "rgba(248,81,73,.9)"; g.font = "bold 16px system-ui"; g.textAlign = "left";
    g.fillText("EMERGENCY STOP HELD", 14, 24);
  }
  if (!r.online) {
    g.fillStyle = "rgba(139,148,158,.9)"; g.font = "bold 14px system-ui"; g.textAlign = "left";
    g.fillText("offline: last known state", 14, h - 14);
  }
  $("#hud-scenario").textContent = r.scenario || "–";
  $("#hud-run").textContent = r.run === null ? "–" : `${r.run} · ${r.seed}`;
  $("#hud-pose").textContent = r.pose ? `${fmt(r.pose[0])}, ${fmt(r.pose[1])}, ${fmt(r.pose[2])}` : "–";
  $("#hud-vel").textContent = r.odom ? `${fmt(r.odom.v)} m/s · ${fmt(r.odom.w)} rad/s` : "–";
  $("#hud-clear").textContent = r.clearance === null ? "–" : `${fmt(r.clearance)} m`;
  $("#hud-time").textContent = r.sim_time === null ? "–" : `${fmt(r.sim_time, 1)} s`;
  const lo = r.last_outcome;
  $("#hud-outcome").innerHTML = lo ? `<span class="pill ${esc(lo.outcome)}">${esc(lo.outcome)}</span> ${fmt(lo.time_s, 1)} s` : "–";
  $("#hud-planner").textContent = r.planner ? (r.planner.planner || r.planner.name || Object.keys(r.planner).length + " fields") : "–";
  $("#estop").classList.toggle("held", !!r.estop);
}

function connectLive() {
  const es = new EventSource("/api/live");
  es.onopen = () => { $("#conn").classList.add("on"); $("#conn-text").textContent = "live"; };
  es.onerror = () => { $("#conn").classList.remove("on"); $("#conn-text").textContent = "reconnecting…"; };
  es.onmessage = (ev) => {
    const snap = JSON.parse(ev.data);
    state.live = snap; state.liveCount++;
    state.robots = snap.robots;
    if (!state.selected || !selectedRobot()) {
      const pick = state.robots.find((r) => r.online && !r.lockstep) || state.robots[0];
      state.selected = pick ? pick.name : null;
    }
    requestAnimationFrame(renderLive);
  };
}

$("#live-canvas").addEventListener("click", async (ev) => {
  const c = ev.currentTarget, r = selectedRobot();
  if (!c.view || !r) return;
  const rect = c.getBoundingClientRect();
  const [x, y] = c.view.inv(ev.clientX - rect.left, ev.clientY - rect.top);
  const res = await act(`/api/robots/${encodeURIComponent(r.name)}/goal`, { x: +x.toFixed(2), y: +y.toFixed(2) });
  if (res) toast(`goal (${fmt(x)}, ${fmt(y)}) sent to ${r.name}`);
});
$("#estop").onclick = async () => {
  const r = selectedRobot(); if (!r) return;
  if (await act(`/api/robots/${encodeURIComponent(r.name)}/estop`, { stop: true })) toast(`${r.name}: emergency stop held`);
};
$("#release").onclick = async () => {
  const r = selectedRobot(); if (!r) return;
  if (await act(`/api/robots/${encodeURIComponent(r.name)}/estop`, { stop: false })) toast(`${r.name}: released`);
};
$("#token-btn").onclick = () => { localStorage.removeItem("rlnav_token"); if (token()) toast("token saved in this browser"); };

// ------------------------------------------------------------------ training curve

async function refreshRuns() {
  state.runs = await api("/api/runs");
  const sel = $("#run-select");
  const ids = state.runs.map((r) => r.run_id).join(",");
  if (sel.dataset.ids !== ids) {
    sel.innerHTML = state.runs.map((r) => `<option value="${esc(r.run_id)}">${esc(r.run_id)} · ${esc(r.agent || r.source)}</option>`).join("");
    sel.dataset.ids = ids;
  }
  if (!state.runId || !state.runs.find((r) => r.run_id === state.runId)) {
    const pick = state.runs.find((r) => r.source === "trainer") || state.runs[0];
    state.runId = pick ? pick.run_id : null;
  }
  if (state.runId) sel.value = state.runId;
  const run = state.runs.find((r) => r.run_id === state.runId);
  if (!run) { drawCurve(); return; }
  $("#kpi-episodes").textContent = run.stored_episodes;
  $("#kpi-success").textContent = run.success_rate_100 === null ? "–" : `${Math.round(run.success_rate_100 * 100)} %`;
  $("#kpi-reward").textContent = fmt(run.mean_reward_100, 1);
  $("#kpi-state").innerHTML = `<span class="pill ${esc(run.state)}">${esc(run.state)}</span>`;
  state.curve = await api(`/api/runs/${encodeURIComponent(state.runId)}/curve`);
  drawCurve();
  await refreshEpisodes();
}

function drawCurve() {
  const { g, w, h } = prep($("#curve-canvas"));
  const c = state.curve;
  const pts = c ? c.episode.map((e, i) => [e, c.reward[i], c.moving_average[i], c.outcome[i]]).filter((p) => p[1] !== null) : [];
  if (!pts.length) {
    g.fillStyle = "#8b949e"; g.font = "14px system-ui"; g.textAlign = "center";
    g.fillText(c ? "this run has no rewards (a live robot's runs)" : "no training run yet", w / 2, h / 2); return;
  }
  const L = 52, R = 12, T = 12, B = 28;
  const e0 = pts[0][0], e1 = Math.max(pts[pts.length - 1][0], e0 + 1);
  let r0 = Math.min(...pts.map((p) => p[1])), r1 = Math.max(...pts.map((p) => p[1]));
  if (r1 - r0 < 1e-6) { r0 -= 1; r1 += 1; }
  const X = (e) => L + (e - e0) / (e1 - e0) * (w - L - R), Y = (r) => T + (1 - (r - r0) / (r1 - r0)) * (h - T - B);
  g.font = "11px system-ui"; g.fillStyle = "#8b949e"; g.strokeStyle = "#1f2630"; g.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const r = r0 + (r1 - r0) * i / 4, y = Y(r);
    g.beginPath(); g.moveTo(L, y); g.lineTo(w - R, y); g.stroke();
    g.textAlign = "right"; g.fillText(fmt(r, Math.abs(r1 - r0) < 10 ? 1 : 0), L - 6, y + 4);
  }
  for (let i = 0; i <= 5; i++) {
    const e = e0 + (e1 - e0) * i / 5;
    g.textAlign = "center"; g.fillText(Math.round(e), X(e), h - 10);
  }
  if (r0 < 0 && r1 > 0) { g.strokeStyle = "#3b4654"; g.beginPath(); g.moveTo(L, Y(0)); g.lineTo(w - R, Y(0)); g.stroke(); }
  const dot = pts.length > 2000 ? 1.5 : 2.5;
  for (const p of pts) { g.fillStyle = COLORS[p[3]] + "99"; g.fillRect(X(p[0]) - dot / 2, Y(p[1]) - dot / 2, dot, dot); }
  g.strokeStyle = "#f0f6fc"; g.lineWidth = 2.5; g.beginPath();
  let started = false;
  for (const p of pts) if (p[2] !== null) { started ? g.lineTo(X(p[0]), Y(p[2])) : g.moveTo(X(p[0]), Y(p[2])); started = true; }
  g.stroke();
  g.textAlign = "left"; g.fillStyle = "#f0f6fc"; g.fillText(`moving average (${c.window} episodes)`, L + 8, T + 12);
  g.fillStyle = "#8b949e"; g.fillText("episode", w - R - 48, h - 10 - 12);
}
$("#run-select").onchange = (e) => { state.runId = e.target.value; state.page = 0; refreshRuns(); };

// ------------------------------------------------------------------ episodes

async function refreshEpisodes() {
  if (!state.runId) return;
  const q = new URLSearchParams({ offset: state.page * state.pageSize, limit: state.pageSize, order: "desc" });
  if (state.outcome) q.append("outcome", state.outcome);
  const page = await api(`/api/runs/${encodeURIComponent(state.runId)}/episodes?${q}`);
  const pages = Math.max(1, Math.ceil(page.total / state.pageSize));
  $("#page-info").textContent = `${state.page + 1} / ${pages} · ${page.total}`;
  $("#episodes-table tbody").innerHTML = page.items.map((e) => `
    <tr data-id="${e.id}" class="${state.episode && state.episode.id === e.id ? "sel" : ""}">
      <td>${e.episode}${e.greedy ? " ★" : ""}</td><td><span class="pill ${esc(e.outcome)}">${esc(e.outcome)}</span></td>
      <td>${fmt(e.reward, 1)}</td><td>${e.length}</td><td>${fmt(e.time_s, 1)}</td><td>${esc(e.scenario)}</td>
      <td>${e.seed}</td><td>${fmt(e.epsilon, 2)}</td></tr>`).join("");
  $("#episodes-table tbody").querySelectorAll("tr").forEach((tr) => (tr.onclick = () => showEpisode(+tr.dataset.id)));
  const base = `/api/runs/${encodeURIComponent(state.runId)}`;
  const fq = state.outcome ? `?outcome=${state.outcome}` : "";
  $("#export-csv").href = `${base}/export.csv${fq}`; $("#export-json").href = `${base}/export.json${fq}`;
  if (!state.episode && page.items.length) showEpisode(page.items[0].id);
}
$("#prev").onclick = () => { if (state.page > 0) { state.page--; refreshEpisodes(); } };
$("#next").onclick = () => { state.page++; refreshEpisodes().catch(() => state.page--); };
$("#outcome-filter").onchange = (e) => { state.outcome = e.target.value; state.page = 0; refreshEpisodes(); };

async function showEpisode(id) {
  const e = await api(`/api/episodes/${id}`);
  state.episode = e;
  $("#episode-title").textContent = `${e.run_id} #${e.episode} · ${e.scenario} seed ${e.seed} · ${e.outcome}`;
  document.querySelectorAll("#episodes-table tbody tr").forEach((tr) => tr.classList.toggle("sel", +tr.dataset.id === id));
  drawEpisode();
}

function drawEpisode() {
  const e = state.episode; if (!e) return;
  const { g, w, h } = prep($("#episode-canvas"));
  const wd = e.world || {};
  const traj = e.trajectory.map((p) => [p[1], p[2], p[3], p[0]]);
  const tracks = (wd.obstacles || []).map((o) => (o.track || []).map((p) => [p[1], p[2]]));
  const box = wd.bounds ? [[wd.bounds[0][0] - 0.5, wd.bounds[0][1] - 0.5], [wd.bounds[1][0] + 0.5, wd.bounds[1][1] + 0.5]]
                        : extent([traj, wd.planned_path, ...tracks], 1.0);
  const v = view(box, w, h, 16);
  drawGrid(g, v, box); drawBounds(g, v, wd.bounds);
  for (const wl of wd.walls || []) drawBox(g, v, wl.size, wl.position, wl.yaw, "#30363d", "#484f58");
  (wd.obstacles || []).forEach((o, i) => {
    const tr = tracks[i];
    if (!tr.length) return;
    polyline(g, v, tr, "rgba(210,153,34,.5)", 1.5, [3, 3]);
    drawBox(g, v, o.size, tr[0], 0, "rgba(210,153,34,.12)", "rgba(210,153,34,.5)");
    drawBox(g, v, o.size, tr[tr.length - 1], 0, "rgba(210,153,34,.35)", "#d29922");
  });
  polyline(g, v, wd.planned_path, "#4fc3f7", 2, [8, 5]);
  for (const goal of wd.goals || []) drawGoal(g, v, goal, wd.goal_tolerance);
  // executed path coloured by time: blue early -> orange late
  for (let i = 1; i < traj.length; i++) {
    const f = i / traj.length;
    g.strokeStyle = `hsl(${210 - 180 * f}, 90%, 60%)`; g.lineWidth = 3;
    g.beginPath(); g.moveTo(v.x(traj[i - 1][0]), v.y(traj[i - 1][1])); g.lineTo(v.x(traj[i][0]), v.y(traj[i][1])); g.stroke();
  }
  if (traj.length) drawRobot(g, v, traj[traj.length - 1], COLORS[e.outcome]);
  // rewards per step
  const s = prep($("#reward-spark"));
  const rw = e.rewards;
  if (rw.length > 1) {
    let a = Math.min(...rw), b = Math.max(...rw); if (b - a < 1e-9) { a -= 1; b += 1; }
    s.g.strokeStyle = "#f0f6fc"; s.g.lineWidth = 1.5; s.g.beginPath();
    rw.forEach((r, i) => { const x = 4 + i / (rw.length - 1) * (s.w - 8), y = 4 + (1 - (r - a) / (b - a)) * (s.h - 8); i ? s.g.lineTo(x, y) : s.g.moveTo(x, y); });
    s.g.stroke();
    s.g.fillStyle = "#8b949e"; s.g.font = "11px system-ui"; s.g.fillText(`reward per step (${fmt(a, 2)} … ${fmt(b, 2)})`, 8, 14);
  } else {
    s.g.fillStyle = "#8b949e"; s.g.font = "11px system-ui"; s.g.fillText("no per-step rewards in this record", 8, 14);
  }
  const m = e.metrics || {};
  $("#episode-metrics").innerHTML = [
    ["reward", fmt(e.reward, 2)], ["steps", e.length], ["time", `${fmt(e.time_s, 1)} s`],
    ["path length", m.path_length_m !== undefined ? `${fmt(m.path_length_m)} m` : "–"],
    ["area to plan", m.path_area_m2 !== undefined ? `${fmt(m.path_area_m2)} m²` : "–"],
    ["min clearance", m.min_clearance_m !== undefined ? `${fmt(m.min_clearance_m)} m` : "–"],
  ].map(([k, val]) => `<span>${k} <b>${val}</b></span>`).join("");
}

// ------------------------------------------------------------------ evaluations vs Table 3

let paper = null;
async function refreshEvaluations() {
  if (!paper) paper = await api("/api/evaluations/paper");
  const planner = $("#planner-select").value;
  const evals = await api(`/api/evaluations?planner=${encodeURIComponent(planner)}`);
  const latest = {};
  for (const ev of evals) if (!latest[ev.scenario]) latest[ev.scenario] = ev; // newest first
  const cmp = (ours, theirs, lowerBetter) => {
    if (!ours || ours.mean === null || !theirs || theirs.mean === null) return "";
    return (lowerBetter ? ours.mean <= theirs.mean : ours.mean >= theirs.mean) ? "better" : "worse";
  };
  $("#eval-table tbody").innerHTML = paper.rows.map((p) => {
    const o = latest[p.scenario];
    const okCls = o ? (o.reached / o.n_runs >= p.reached / p.runs ? "better" : "worse") : "";
    return `<tr data-scenario="${esc(p.scenario)}"><td title="global plan ${p.plan_length_m} m (Table 3)">${esc(p.scenario)}</td>
      <td>${p.reached}/${p.runs}</td><td>${pm(p.time_s)}</td><td>${pm(p.path_area_m2)}</td>
      <td class="${okCls}">${o ? `${o.reached}/${o.n_runs}` : "–"}</td>
      <td class="${o ? cmp(o.time_s, p.time_s, true) : ""}">${o ? pm(o.time_s) : "–"}</td>
      <td class="${o ? cmp(o.path_area_m2, p.path_area_m2, true) : ""}">${o ? pm(o.path_area_m2) : "–"}</td></tr>`;
  }).join("");
}
$("#planner-select").onchange = refreshEvaluations;

$("#eval-form").onsubmit = async (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  const body = { scenario: f.get("scenario"), planner: f.get("planner"), runs: +f.get("runs") };
  if (f.get("model")) body.model = f.get("model");
  const job = await act("/api/evaluations", body);
  if (job) { toast(`evaluation started: ${job.job_id}`); refreshJobs(); }
};
$("#train-form").onsubmit = async (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  const job = await act("/api/training", { agent: f.get("agent"), episodes: +f.get("episodes"), seed: +f.get("seed") });
  if (job) { toast(`training started: ${job.job_id}`); refreshJobs(); }
};

// ------------------------------------------------------------------ jobs

async function refreshJobs() {
  const jobs = await api("/api/jobs");
  $("#jobs-table tbody").innerHTML = jobs.slice(0, 8).map((j) => `<tr>
    <td title="${esc(j.argv.join(" "))}">${esc(j.job_id)}</td><td><span class="pill ${esc(j.state)}">${esc(j.state)}</span></td>
    <td>${new Date(j.started * 1000).toLocaleTimeString()}</td>
    <td>${j.state === "running" ? `<button class="ghost" data-stop="${esc(j.job_id)}">stop</button>` : (j.returncode ?? "")}</td></tr>`).join("")
    || `<tr><td colspan="4" style="color:#8b949e">none yet</td></tr>`;
  document.querySelectorAll("[data-stop]").forEach((b) => (b.onclick = async () => {
    if (await act(`/api/jobs/${encodeURIComponent(b.dataset.stop)}/stop`, {})) { toast("stopping"); refreshJobs(); }
  }));
}

// ------------------------------------------------------------------ start

async function main() {
  for (const sc of await api("/api/scenarios")) state.scenarios[sc.name] = sc;
  $("#eval-scenario").innerHTML = Object.keys(state.scenarios).filter((n) => n.startsWith("scn"))
    .map((n) => `<option>${esc(n)}</option>`).join("");
  connectLive();
  const loop = async (fn, ms) => { try { await fn(); } catch (e) { console.warn(e); } setTimeout(() => loop(fn, ms), ms); };
  loop(refreshRuns, 2000);
  loop(refreshEvaluations, 5000);
  loop(refreshJobs, 3000);
  window.addEventListener("resize", () => { renderLive(); drawCurve(); drawEpisode(); });
}
main();
