// AMBER operator console: live state over /ws, commands over the JSON API.
// No framework and nothing fetched from elsewhere: the page works on an isolated network.
"use strict";

const state = {
  progress: null,
  pose: null,
  scan: [],
  rows: new Map(), // point_id -> row of the mission shown
  missionId: "",
  map: null,
  mapImage: null,
  auth: null, // "Basic ..." header once logged in
  requireLogin: false,
  missions: [],
};

const $ = (id) => document.getElementById(id);

function setMessage(text, kind) {
  const el = $("message");
  el.textContent = text;
  el.className = kind || "";
}

// ------------------------------------------------------------------ API
async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  if (state.auth) headers["Authorization"] = state.auth;
  const response = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  let data = null;
  try { data = await response.json(); } catch (e) { data = null; }
  if (!response.ok) {
    const message = (data && data.message) || response.statusText;
    const error = new Error(`${response.status}: ${message}`);
    error.status = response.status;
    throw error;
  }
  return data;
}

async function refreshMissions() {
  try {
    const data = await api("GET", "/api/missions");
    state.missions = data.missions;
    renderMissions();
  } catch (e) {
    setMessage(`mission list: ${e.message}`, "error");
  }
}

async function command(path, body, done) {
  try {
    const progress = await api("POST", path, body);
    setMessage(done(progress), "ok");
    showProgress(progress);
    refreshMissions();
  } catch (e) {
    setMessage(e.status === 401 ? `log in first (${e.message})` :
               e.status === 403 ? `refused: ${e.message}` : e.message, "error");
  }
}

function parseList(text) {
  return text.split(/[,\s]+/).filter((s) => s.length).map(Number);
}

$("start-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const walls = $("spec-walls").value.trim();
  const spec = {
    walls: walls === "all" || walls === "" ? "all" : parseList(walls),
    spacing: Number($("spec-spacing").value),
    heights: parseList($("spec-heights").value),
    dwell: Number($("spec-dwell").value),
  };
  command("/api/missions", { spec, mission_id: $("spec-id").value.trim() },
          (p) => `mission ${p.mission_id} accepted (${p.state})`);
});

$("login").addEventListener("submit", async (event) => {
  event.preventDefault();
  const user = $("user").value;
  const auth = "Basic " + btoa(unescape(encodeURIComponent(`${user}:${$("password").value}`)));
  try {
    const previous = state.auth;
    state.auth = auth;
    try {
      await api("POST", "/api/login");
    } catch (e) {
      state.auth = previous;
      throw e;
    }
    $("login-state").textContent = `logged in as ${user}`;
    setMessage(`logged in as ${user}`, "ok");
  } catch (e) {
    setMessage(`login failed: ${e.message}`, "error");
  }
});

// Rows are updated in place (not rebuilt), so a button does not vanish under the
// pointer when a progress update arrives; a row's buttons change only with its state.
const ACTIVE = new Set(["planning", "running", "paused"]);
const RESUMABLE = new Set(["canceled", "failed"]);

function actionsFor(m) {
  return ACTIVE.has(m.state) ? "cancel" : RESUMABLE.has(m.state) ? "resume" : "none";
}

function renderMissions() {
  const body = document.querySelector("#missions tbody");
  const existing = new Map([...body.children].map((tr) => [tr.dataset.mission, tr]));
  const keep = new Set();
  for (const m of state.missions) {
    let tr = existing.get(m.mission_id);
    if (!tr) {
      tr = document.createElement("tr");
      tr.dataset.mission = m.mission_id;
      for (let i = 0; i < 5; i++) tr.appendChild(document.createElement("td"));
    }
    const cells = tr.children;
    cells[0].textContent = m.mission_id;
    cells[1].textContent = m.state;
    cells[2].textContent = `${doneOf(m.points)}/${m.points.planned}`;
    cells[3].textContent = m.detail;
    const kind = actionsFor(m);
    if (tr.dataset.actions !== kind) {
      tr.dataset.actions = kind;
      const td = cells[4];
      td.replaceChildren();
      if (kind === "cancel") {
        td.appendChild(button("cancel", () => command(`/api/missions/${m.mission_id}/cancel`, undefined,
          (p) => `mission ${p.mission_id}: ${p.state}`)));
      } else if (kind === "resume") {
        td.appendChild(button("resume", () => command(`/api/missions/${m.mission_id}/resume`, undefined,
          (p) => `mission ${p.mission_id}: ${p.state}`)));
      }
      td.appendChild(button("show", () => showMission(m.mission_id)));
    }
    body.appendChild(tr); // moves an existing row into list order
    keep.add(m.mission_id);
  }
  for (const [id, tr] of existing) if (!keep.has(id)) tr.remove();
}

function button(label, onClick) {
  const b = document.createElement("button");
  b.textContent = label;
  b.className = `action-${label}`;
  b.addEventListener("click", onClick);
  return b;
}

const doneOf = (points) => points.measured + points.unreachable + points.skipped;

async function showMission(missionId) {
  state.missionId = missionId;
  state.rows = new Map();
  try {
    const data = await api("GET", `/api/missions/${missionId}/rows`);
    for (const row of data.rows) state.rows.set(row.point_id, row);
  } catch (e) {
    setMessage(e.message, "error");
  }
  drawHeatmaps();
  drawMap();
}

// ------------------------------------------------------------------ progress
function showProgress(p) {
  if (!p) return;
  state.progress = p;
  if (p.mission_id !== state.missionId) {
    state.missionId = p.mission_id;
    state.rows = new Map();
    drawHeatmaps();
  }
  const station = p.station >= 0 ? `, station ${p.station + 1}/${p.stations}` : "";
  const wall = p.wall_id >= 0 ? `, wall ${p.wall_id}` : "";
  $("progress-text").textContent = `${p.mission_id}: ${p.state}${station}${wall} — ${p.detail}`;
  $("progress-text").dataset.state = p.state;
  $("progress-bar").style.width = `${(100 * p.fraction).toFixed(1)}%`;
  $("progress-counts").textContent =
    `${(100 * p.fraction).toFixed(1)} % — ${doneOf(p.points)}/${p.points.planned} points: ` +
    `measured ${p.points.measured}, unreachable ${p.points.unreachable}, skipped ${p.points.skipped}`;
  $("progress-counts").dataset.done = String(doneOf(p.points));
  $("progress-counts").dataset.measured = String(p.points.measured);
  const listed = state.missions.find((m) => m.mission_id === p.mission_id);
  if (!listed || listed.state !== p.state) {
    refreshMissions();
  } else if (doneOf(listed.points) !== doneOf(p.points) || listed.detail !== p.detail) {
    Object.assign(listed, p);
    renderMissions();
  }
}

// ------------------------------------------------------------------ map
function loadMap(info) {
  if (!info) return;
  state.map = info;
  const image = new Image();
  image.onload = () => { state.mapImage = image; drawMap(); };
  image.src = `/api/map.png?w=${info.width}&h=${info.height}`;
}

function mapTransform(canvas) {
  const m = state.map;
  const width = m.width * m.resolution, height = m.height * m.resolution;
  const scale = Math.min(canvas.width / width, canvas.height / height);
  return {
    scale,
    x: (x) => (x - m.origin[0]) * scale,
    y: (y) => canvas.height - (y - m.origin[1]) * scale,
  };
}

function drawMap() {
  const canvas = $("map");
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = "#ccc";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!state.map) return;
  const t = mapTransform(canvas);
  if (state.mapImage) {
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(state.mapImage, t.x(state.map.origin[0]), t.y(state.map.origin[1] + state.map.height * state.map.resolution),
      state.map.width * state.map.resolution * t.scale, state.map.height * state.map.resolution * t.scale);
  }
  ctx.fillStyle = "#d03030";
  for (const [x, y] of state.scan) ctx.fillRect(t.x(x) - 1, t.y(y) - 1, 2, 2);
  const [lo, hi] = doseRange();
  for (const row of state.rows.values()) {
    if (row.status === "measured") {
      ctx.fillStyle = colour(row.dose_rate_usv_h, lo, hi);
      ctx.beginPath();
      ctx.arc(t.x(row.x), t.y(row.y), 3, 0, 2 * Math.PI);
      ctx.fill();
    } else {
      cross(ctx, t.x(row.x), t.y(row.y), 3);
    }
  }
  if (state.pose) {
    const { x, y, yaw } = state.pose;
    const px = t.x(x), py = t.y(y);
    ctx.save();
    ctx.translate(px, py);
    ctx.rotate(-yaw);
    ctx.strokeStyle = "#17a035";
    ctx.lineWidth = 2;
    const hx = 0.45 * t.scale, hy = 0.325 * t.scale;
    ctx.strokeRect(-hx, -hy, 2 * hx, 2 * hy);
    ctx.beginPath(); ctx.moveTo(0, 0); ctx.lineTo(hx * 1.4, 0); ctx.stroke();
    ctx.restore();
  }
}

function cross(ctx, x, y, r) {
  ctx.strokeStyle = "#000";
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.moveTo(x - r, y - r); ctx.lineTo(x + r, y + r);
  ctx.moveTo(x + r, y - r); ctx.lineTo(x - r, y + r);
  ctx.stroke();
}

// ------------------------------------------------------------------ heatmaps
// Log dose → colour on a dark-to-bright scale (black, purple, orange, yellow).
const STOPS = [[0, [0, 0, 4]], [0.35, [120, 28, 109]], [0.7, [237, 105, 37]], [1, [252, 255, 164]]];

function colour(dose, lo, hi) {
  const l = Math.log10(Math.max(dose, 1e-4));
  const f = hi > lo ? Math.min(1, Math.max(0, (l - lo) / (hi - lo))) : 0.5;
  for (let i = 1; i < STOPS.length; i++) {
    if (f <= STOPS[i][0]) {
      const [f0, c0] = STOPS[i - 1], [f1, c1] = STOPS[i];
      const k = (f - f0) / (f1 - f0);
      const c = c0.map((v, j) => Math.round(v + k * (c1[j] - v)));
      return `rgb(${c[0]},${c[1]},${c[2]})`;
    }
  }
  return "rgb(252,255,164)";
}

function doseRange() {
  let lo = Infinity, hi = -Infinity;
  for (const row of state.rows.values()) {
    if (row.status !== "measured") continue;
    const l = Math.log10(Math.max(row.dose_rate_usv_h, 1e-4));
    lo = Math.min(lo, l); hi = Math.max(hi, l);
  }
  return Number.isFinite(lo) ? [lo, hi] : [0, 1];
}

function step(values) {
  const sorted = [...new Set(values.map((v) => v.toFixed(3)))].map(Number).sort((a, b) => a - b);
  let best = Infinity;
  for (let i = 1; i < sorted.length; i++) best = Math.min(best, sorted[i] - sorted[i - 1]);
  return Number.isFinite(best) ? best : 0.2;
}

function drawHeatmaps() {
  const holder = $("heatmaps");
  const walls = new Map();
  for (const row of state.rows.values()) {
    if (!walls.has(row.wall_id)) walls.set(row.wall_id, []);
    walls.get(row.wall_id).push(row);
  }
  if (!walls.size) {
    holder.innerHTML = '<p class="note">Heatmaps fill as the measurements arrive.</p>';
    return;
  }
  holder.querySelector("p.note")?.remove();
  const [lo, hi] = doseRange();
  for (const [wallId, rows] of [...walls.entries()].sort((a, b) => a[0] - b[0])) {
    let figure = holder.querySelector(`[data-wall="${wallId}"]`);
    if (!figure) {
      figure = document.createElement("div");
      figure.dataset.wall = String(wallId);
      figure.className = "heatmap";
      figure.innerHTML = `<canvas width="600" height="170"></canvas><div class="caption"></div>`;
      holder.appendChild(figure);
    }
    const canvas = figure.querySelector("canvas");
    const ctx = canvas.getContext("2d");
    const us = rows.map((r) => r.u), vs = rows.map((r) => r.v);
    const du = step(us), dv = step(vs);
    const u0 = Math.min(...us) - du / 2, u1 = Math.max(...us) + du / 2;
    const v0 = Math.min(...vs) - dv / 2, v1 = Math.max(...vs) + dv / 2;
    const margin = 30;
    const sx = (canvas.width - margin - 5) / Math.max(u1 - u0, 1e-3);
    const sy = (canvas.height - 25) / Math.max(v1 - v0, 1e-3);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    let measured = 0;
    for (const r of rows) {
      const x = margin + (r.u - du / 2 - u0) * sx, y = 5 + (v1 - r.v - dv / 2) * sy;
      if (r.status === "measured") {
        measured++;
        ctx.fillStyle = colour(r.dose_rate_usv_h, lo, hi);
        ctx.fillRect(x, y, Math.max(1, du * sx), Math.max(1, dv * sy));
      } else {
        cross(ctx, x + (du * sx) / 2, y + (dv * sy) / 2, 4);
      }
    }
    ctx.fillStyle = "#334";
    ctx.font = "11px sans-serif";
    ctx.fillText(`${v1.toFixed(1)} m`, 0, 14);
    ctx.fillText(`${v0.toFixed(1)} m`, 0, canvas.height - 22);
    ctx.fillText(`u ${u0.toFixed(2)} m`, margin, canvas.height - 6);
    ctx.fillText(`${u1.toFixed(2)} m`, canvas.width - 50, canvas.height - 6);
    figure.dataset.measured = String(measured);
    figure.querySelector(".caption").textContent =
      `wall ${wallId}: ${measured} measured, ${rows.length - measured} not — colour: log dose ` +
      `${(10 ** lo).toPrecision(3)} to ${(10 ** hi).toPrecision(3)} µSv/h`;
  }
}

// ------------------------------------------------------------------ live events
function handle(event) {
  switch (event.type) {
    case "snapshot":
      state.requireLogin = event.require_login;
      $("login").style.display = event.require_login ? "flex" : "none";
      if (event.progress) showProgress(event.progress);
      state.rows = new Map();
      for (const row of event.rows) state.rows.set(row.point_id, row);
      state.pose = event.pose;
      state.scan = event.scan || [];
      if (event.map) loadMap(event.map);
      drawHeatmaps();
      drawMap();
      break;
    case "progress":
      showProgress(event.progress);
      break;
    case "row":
      if (event.row.mission_id !== state.missionId) {
        state.missionId = event.row.mission_id;
        state.rows = new Map();
      }
      state.rows.set(event.row.point_id, event.row);
      scheduleDraw(true);
      break;
    case "pose":
      state.pose = event.pose;
      scheduleDraw(false);
      break;
    case "scan":
      state.scan = event.points;
      scheduleDraw(false);
      break;
    case "map":
      loadMap(event.map);
      break;
  }
}

let drawPending = false, heatmapPending = false;
function scheduleDraw(heatmaps) {
  heatmapPending = heatmapPending || heatmaps;
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    drawMap();
    if (heatmapPending) { heatmapPending = false; drawHeatmaps(); }
  });
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const socket = new WebSocket(`${scheme}://${location.host}/ws`);
  socket.onopen = () => { $("connection").textContent = "live"; $("connection").className = "badge on"; };
  socket.onmessage = (message) => handle(JSON.parse(message.data));
  socket.onclose = () => {
    $("connection").textContent = "disconnected — retrying";
    $("connection").className = "badge off";
    setTimeout(connect, 2000);
  };
}

connect();
refreshMissions();
