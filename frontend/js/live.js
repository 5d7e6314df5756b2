// The live side: the viser hand (iframe at GET /api/viewer's url), start/stop of a source,
// the loop's statistics, and live traces of raw / output / command per DOF from the WebSocket
// /api/live/ws, drawn by traces.js with plotly's extendTraces a few times a second (not once
// per tick).

import { get, post } from "./api.js";
import { COLORS, CONFIG, axisRef, plotly, stackedLayout } from "./charts.js";
import { askReason } from "./reason.js";
import { emit, state, on } from "./state.js";
import { flushTraces, setupTraces } from "./traces.js";
import { term } from "./words.js";
import { $, clearError, fmt, guarded, h, showError, versionWords } from "./ui.js";

const WINDOW_S = 10;
const FLUSH_MS = 150;
// Plotly redraws the whole chart at each flush (tens of ms where the computer is slow): the
// next flush waits DRAW_SHARE times as long as this one took, so the traces never take more
// than a quarter of the page's time from a typed value or the hand.
const DRAW_SHARE = 3;
const live = {
  ws: null,
  retry: 0,
  names: [],
  buffer: [], // ticks not yet drawn
  history: [], // the last WINDOW_S of ticks (to redraw after the chart was hidden)
  drawn: false,
  resetting: false,
  lastTick: null,
  ticks: 0,
  status: null,
};
// For tests and scripts: the last tick received and the count.
window.handtuneLive = live;

function onTick(msg) {
  if (!msg || !Array.isArray(msg.output)) return;
  if (live.lastTick && msg.t < live.lastTick.t) {
    // A new loop (its clock starts at 0): start the traces afresh.
    live.history = [];
    live.buffer = [];
    live.drawn = false;
  }
  live.lastTick = msg;
  live.ticks += 1;
  live.buffer.push(msg);
  live.history.push(msg);
  const keep = WINDOW_S * 30;
  if (live.history.length > keep * 1.5) live.history.splice(0, live.history.length - keep);
  if (live.buffer.length > keep) live.buffer.splice(0, live.buffer.length - keep);
}

function connect() {
  if (live.ws && live.ws.readyState <= 1) return;
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/api/live/ws`);
  live.ws = ws;
  ws.onopen = () => { live.retry = 0; clearError("live-error"); };
  ws.onmessage = (ev) => {
    try {
      const msg = JSON.parse(ev.data);
      if (msg && msg.type === "state") live.status = msg;
      else onTick(msg);
    } catch {
      /* not JSON: ignore */
    }
  };
  ws.onclose = (ev) => {
    live.ws = null;
    if (ev.code === 4401 || ev.code === 1008) {
      showError("live-error", new Error("The live stream refused the connection: not signed in (sign in again)."));
      return;
    }
    // Reconnect with a growing delay: the server may be restarting.
    const delay = Math.min(5000, 250 * 2 ** live.retry++);
    setTimeout(connect, delay);
  };
}

function drawTraces() {
  const started = performance.now();
  try {
    flushTraces(live);
  } finally {
    setTimeout(drawTraces, Math.max(FLUSH_MS, DRAW_SHARE * (performance.now() - started)));
  }
}

// ---- viewer ------------------------------------------------------------------------------

const VIEWER_KEY = "handtune.viewer";

function viewerOn() {
  return localStorage.getItem(VIEWER_KEY) !== "off";
}

/** The 3D hand on or off (remembered). Off hides the viewer, and the browser stops drawing
 * a hidden frame: a computer without a graphics card, which renders it in software, then
 * spends its time on the page instead. On again is instant (the viewer stays connected). */
function setViewer(on) {
  localStorage.setItem(VIEWER_KEY, on ? "on" : "off");
  showViewer(on);
  if (on) loadViewer();
}

function showViewer(on) {
  $("#viewer-toggle").checked = on;
  $("#viewer-off").hidden = on;
  $("#viewer-frame").classList.toggle("paused", !on);
}

async function loadViewer() {
  const frame = $("#viewer-frame");
  if (frame.dataset.loaded || !viewerOn()) return;
  clearError("viewer-error");
  try {
    const { url } = await get("/api/viewer");
    if (!url) throw new Error("The server has no viewer running.");
    if (!viewerOn()) return; // switched off meanwhile
    // "0.0.0.0" or "localhost" in the answer: use the host the page was opened on.
    const target = new URL(url, location.href);
    if (["0.0.0.0", "::", "[::]"].includes(target.hostname)) target.hostname = location.hostname;
    frame.src = target.toString();
    frame.dataset.loaded = "1";
  } catch (err) {
    showError("viewer-error", err);
  }
}

// ---- source and statistics -----------------------------------------------------------------

function sourceFields() {
  const kind = $("#live-source").value;
  $("#live-replay-field").hidden = kind !== "replay";
  $("#live-lsl-field").hidden = kind !== "lsl" && kind !== "lsl-raw";
}

function sourceBody() {
  const kind = $("#live-source").value;
  const source = { kind };
  if (kind === "replay" && $("#live-replay-session").value) source.session = $("#live-replay-session").value;
  if (kind === "lsl" || kind === "lsl-raw") {
    const name = $("#live-lsl-name").value.trim();
    if (!name) throw new Error("LSL: enter the stream's name (or type).");
    // lsl-raw: the raw streams' type (EMG and neural share it), or name=<one stream>
    if (kind === "lsl-raw" && !name.startsWith("name=")) source.type = name;
    else source.name = name.replace(/^name=/, "");
  }
  return source;
}

function renderStatus(s) {
  live.status = s;
  const fault = Boolean(s && s.state === "fault");
  const running = s && (s.state === "running" || fault || s.running === true);
  const pill = $("#live-state");
  const kind = s && s.source ? (typeof s.source === "string" ? s.source : s.source.kind) : "";
  pill.textContent = fault ? "FAULT: hand at rest" : running ? `running${kind ? `: ${kind}` : ""}` : (s && s.state) || "stopped";
  pill.classList.toggle("on", Boolean(running) && !fault);
  pill.classList.toggle("fault", fault);
  $("#live-stop").disabled = !running;
  const facts = [["State", pill.textContent]];
  if (s) {
    if (s.decoder) facts.push(["Decoder", String(s.decoder)]);
    if (Number.isFinite(s.rate_hz)) facts.push(["Update rate (Hz)", fmt(s.rate_hz, 1)]);
    if (s.params_version !== undefined && s.params_version !== null) facts.push([term("version", "Parameter version"), versionWords(s.params_version)]);
    if (s.error) facts.push(["Error", String(s.error)]);
    // GET /api/live: {state, source: {kind, ...}, ticks: {count, late, dropped, cost_mean_ms, ...}, faults}
    const stats = s.ticks && typeof s.ticks === "object" ? s.ticks : s.stats || {};
    for (const [key, title, digits, glossary] of [["count", "Updates (ticks)", 0, "ticks"], ["late", "Late updates", 0, "late"], ["dropped", "Dropped updates", 0, "dropped"],
      ["cost_mean_ms", "Update cost, mean (ms)", 2, "cost"], ["cost_p99_ms", "Update cost, slowest 1 % (ms)", 2, "cost"], ["jitter_p99_ms", "Period jitter p99 (ms)", 2, "jitter"]]) {
      if (Number.isFinite(stats[key])) facts.push([term(glossary, title), fmt(stats[key], digits)]);
    }
    const faults = s.faults || s.fault_counters;
    if (faults && typeof faults === "object") {
      const text = Object.entries(faults).filter(([, v]) => Number(v) > 0).map(([k, v]) => `${k.replace(/_/g, " ")} ${v}`).join(", ");
      facts.push([term("faults", "Faults"), text || "none"]);
    }
    if (s.clients !== undefined) facts.push(["Stream clients", String(s.clients)]);
  }
  facts.push(["Frames received here", String(live.ticks)]);
  // Same facts as last time: change the values only (an open explanation stays open).
  const list = $("#live-stats");
  const keys = facts.map(([k]) => (typeof k === "string" ? k : k.firstChild.textContent)).join("|");
  if (list.dataset.keys === keys) {
    list.querySelectorAll("dd").forEach((dd, i) => { dd.textContent = facts[i][1]; });
    return;
  }
  list.dataset.keys = keys;
  list.replaceChildren(...facts.flatMap(([k, v]) => [h("dt", {}, k), h("dd", {}, v)]));
}

async function pollStatus() {
  try {
    emit("live", await get("/api/live"));
    clearError("live-stats-error");
  } catch (err) {
    showError("live-stats-error", err);
  }
}

async function start(button) {
  if (!state.decoderId) return showError("live-error", new Error("Train or pick a decoder first."));
  const kind = $("#live-source").value;
  const reason = await askReason("Start the hand", `live session (${kind})`,
    "The decoder drives the hand from now on.");
  if (!reason) return undefined;
  await guarded(button, "live-error", async () => {
    const answer = await post("/api/live/start", { decoder: state.decoderId, source: sourceBody(), reason });
    emit("live", answer && answer.state ? answer : await get("/api/live"));
    connect();
  });
}

async function stop(button) {
  await guarded(button, "live-error", async () => {
    const answer = await post("/api/live/stop", {});
    emit("live", answer && answer.state ? answer : await get("/api/live"));
  });
}

function renderSessionOptions() {
  const select = $("#live-replay-session");
  const keep = select.value;
  select.replaceChildren(h("option", { value: "" }, "the decoder's own"),
    ...state.sessions.map((s) => h("option", { value: s.id }, `${s.participant ?? (s.meta && s.meta.participant) ?? "session"} (${String(s.id).slice(0, 8)})`)));
  select.value = keep;
}

export function setupLive() {
  $("#live-source").addEventListener("change", sourceFields);
  $("#viewer-toggle").addEventListener("change", (ev) => setViewer(ev.currentTarget.checked));
  showViewer(viewerOn());
  $("#live-form").addEventListener("submit", (ev) => { ev.preventDefault(); start($("#live-start")); });
  $("#live-stop").addEventListener("click", (ev) => stop(ev.currentTarget));
  sourceFields();
  on("sessions", renderSessionOptions);
  on("view", (view) => {
    if (view === "tune" || view === "live" || view === "record") { // record: the hand plays the cue
      loadViewer();
      const chart = $("#live-chart");
      if (window.Plotly && chart.offsetParent !== null) { // Record shows the hand alone
        plotly().Plots.resize(chart);
        live.drawn = false; // redraw the kept window once visible
      }
    }
    if (view === "live") pollStatus();
  });
  connect();
  setupTraces(live);
  drawTraces();
  on("live", renderStatus); // the banner's poll (driving.js), so both show the same state
}
