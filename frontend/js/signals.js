// Signals view: check the electrodes before recording (docs/clinician-guide.md, "Check the
// signals"). Start the monitor on a source (POST /api/signals/start), then one row per
// channel: its level as a bar (relative to its kind's largest), the flags the server raised
// (flat, saturated, mains, noisy), an exclude switch (POST /api/signals/exclude; the recording
// stores it and training skips the channel) and a "trace" toggle for the raw traces
// (GET /api/signals/traces). Levels come over the WebSocket /api/signals/ws ten times a
// second (polling GET /api/signals when it is closed).

import { get, post } from "./api.js";
import { CONFIG, baseLayout, plotly } from "./charts.js";
import { on, state } from "./state.js";
import { $, clearError, fmt, guarded, h, showError } from "./ui.js";

const TRACE_MS = 500;
const MAX_TRACES = 4;
const FLAG_TEXT = {
  flat: "flat: no variance (disconnected or shorted?)",
  saturated: "saturated: stuck at the amplifier's limits (clipping)",
  mains: "mains: 50/60 Hz hum dominates (check the reference and ground)",
  noisy: "noisy: far above the other channels of its kind (raw: the broadband level; features: an EMG envelope's floor, or a firing rate of 50 Hz or more) — a poor contact?",
  no_data: "no data: the source has sent no sample for a second or more",
};

export const signals = {
  status: null, // GET /api/signals
  levels: null, // the latest WebSocket message
  ws: null,
  retry: 0,
  traced: new Set(),
  traceTimer: null,
  rows: new Map(), // channel index -> {row, bar, value, flags, exclude}
};
window.handtuneSignals = signals; // for tests and scripts

export function sourceBody() {
  const kind = $("#signals-source").value;
  if (kind === "lsl" || kind === "lsl-raw") {
    const text = $("#signals-lsl").value.trim();
    if (!text) throw new Error("LSL: enter the streams' type (or name=… for a stream's name).");
    return text.startsWith("name=") ? { kind, name: text.slice(5).trim() } : { kind, type: text };
  }
  if (kind === "simulator") {
    const seed = Number.parseInt($("#signals-seed").value, 10);
    return { kind, preset: $("#signals-preset").value, seed: Number.isFinite(seed) && seed >= 0 ? seed : 0 };
  }
  const session = $("#signals-session").value;
  if (!session) throw new Error("Replay: pick a stored session.");
  return { kind: "replay", session };
}

function sourceFields() {
  const kind = $("#signals-source").value;
  $("#signals-lsl-field").hidden = !(kind === "lsl" || kind === "lsl-raw");
  $("#signals-preset-field").hidden = kind !== "simulator";
  $("#signals-seed-field").hidden = kind !== "simulator";
  $("#signals-session-field").hidden = kind !== "replay";
}

function renderSessionOptions() {
  const select = $("#signals-session");
  const keep = select.value;
  select.replaceChildren(...state.sessions.map((s) =>
    h("option", { value: s.id }, `${s.participant || s.id} · ${s.n_trials} trials · ${s.id.slice(0, 10)}`)));
  if (keep) select.value = keep;
}

function describeSource(src) {
  if (!src) return "";
  if (src.kind === "lsl-raw") {
    const streams = (src.streams || []).map((s) => `${s.kind.toUpperCase()} ${s.channels} ch at ${s.rate_hz >= 1000 ? `${s.rate_hz / 1000} kHz` : `${s.rate_hz} Hz`}`);
    return `raw LSL ${src.type ? `type ${src.type}` : `name ${src.name}`}: ${streams.join(" + ")}`;
  }
  if (src.kind === "lsl") return `LSL features ${src.stream || src.type || src.name}`;
  if (src.kind === "simulator") return `simulated ${src.preset} #${src.seed}`;
  if (src.kind === "replay") return `replay of ${src.session}`;
  return src.kind;
}

function renderStatus(s) {
  signals.status = s;
  const running = s && s.state === "running";
  const pill = $("#signals-state");
  pill.textContent = s ? s.state : "stopped";
  pill.classList.toggle("on", Boolean(running));
  $("#signals-stop").disabled = !running;
  buildRows(s ? s.channels : []);
  applyLevels(s ? { levels: s.channels.map((c) => c.level), flags: s.channels.map((c) => c.flags), settled: s.settled } : null);
  renderSummary();
}

// The summary line, from the status and the latest levels (a WebSocket message says whether
// the flags are settled and which are raised, so it changes without a status call).
function renderSummary() {
  const s = signals.status;
  const msg = signals.levels;
  const summary = [];
  if (s && s.source) summary.push(describeSource(s.source));
  if (s && s.channels.length) {
    const flags = msg && Array.isArray(msg.flags) && msg.flags.length === s.channels.length ? msg.flags : s.channels.map((c) => c.flags);
    const settled = msg && typeof msg.settled === "boolean" ? msg.settled : s.settled;
    const flagged = flags.filter((f) => f && f.length).length;
    const excluded = s.channels.filter((c) => c.excluded).length;
    summary.push(`${s.channels.length} channels`, settled ? `${flagged} flagged` : "settling…", `${excluded} excluded`);
  }
  if (s && s.no_data) summary.push(`no data for ${fmt(s.last_sample_s, 1)} s`);
  else if (s && s.problem && s.problem.check !== "stall") summary.push(s.problem.message);
  if (s && s.recording) summary.push(`recording ${s.recording}`);
  if (s && s.error) summary.push(`error: ${s.error}`);
  $("#signals-summary").textContent = summary.join(" · ");
}

function buildRows(channels) {
  const grid = $("#signals-channels");
  const key = channels.map((c) => c.name).join("|");
  $("#signals-empty").hidden = channels.length > 0;
  if (grid.dataset.key === key) {
    for (const c of channels) {
      const r = signals.rows.get(c.index);
      if (r) r.exclude.checked = c.excluded;
      if (r) r.row.classList.toggle("excluded", c.excluded);
    }
    return;
  }
  grid.dataset.key = key;
  signals.rows.clear();
  const rows = channels.map((c) => {
    const bar = h("span", { class: "level-fill" });
    const value = h("span", { class: "level-value num" }, "—");
    const flags = h("span", { class: "flags" });
    const exclude = h("input", { type: "checkbox", role: "switch", "aria-label": `exclude ${c.name}`, dataset: { action: "POST /api/signals/exclude", what: `excluding ${c.name}` } });
    exclude.checked = c.excluded;
    exclude.addEventListener("change", () => guarded(exclude, "signals-error", async () => {
      renderStatus(await post("/api/signals/exclude", { channels: [c.name], excluded: exclude.checked }));
    }));
    const trace = h("input", { type: "checkbox", "aria-label": `trace ${c.name}` });
    trace.checked = signals.traced.has(c.index);
    trace.addEventListener("change", () => toggleTrace(c.index, trace));
    const row = h("div", { class: `signal-row kind-${c.kind}`, role: "listitem", dataset: { channel: String(c.index), name: c.name } },
      h("span", { class: "signal-name", title: `${c.kind}, ${c.rate_hz} Hz` }, c.name),
      h("span", { class: "level-bar", "aria-hidden": "true" }, bar),
      value, flags,
      h("label", { class: "switch small", title: "exclude: training skips this channel" }, exclude, h("span", {}, "exclude")),
      h("label", { class: "small", title: "show this channel's raw trace" }, trace, " trace"));
    row.classList.toggle("excluded", c.excluded);
    signals.rows.set(c.index, { row, bar, value, flags, exclude, kind: c.kind });
    return row;
  });
  grid.replaceChildren(...rows);
}

function applyLevels(msg) {
  if (!msg || !Array.isArray(msg.levels)) return;
  signals.levels = msg;
  // Bars are relative to the largest level of the channel's kind (log scale over 40 dB).
  const top = {};
  msg.levels.forEach((v, i) => {
    const r = signals.rows.get(i);
    if (r && Number.isFinite(v)) top[r.kind] = Math.max(top[r.kind] || 0, v);
  });
  const onlyFlagged = $("#signals-flagged-only").checked;
  msg.levels.forEach((v, i) => {
    const r = signals.rows.get(i);
    if (!r) return;
    const peak = top[r.kind] || 0;
    const frac = Number.isFinite(v) && v > 0 && peak > 0 ? Math.max(0, 1 + Math.log10(v / peak) / 2) : 0;
    r.bar.style.width = `${(100 * frac).toFixed(1)}%`;
    r.value.textContent = Number.isFinite(v) ? fmt(v, v >= 100 ? 0 : v >= 10 ? 1 : 2) : "—";
    const flags = (msg.flags && msg.flags[i]) || [];
    const key = flags.join(",");
    if (r.flags.dataset.key !== key) {
      r.flags.dataset.key = key;
      r.flags.replaceChildren(...flags.map((f) => h("span", { class: `flag flag-${f}`, title: FLAG_TEXT[f] || f }, f)));
    }
    r.row.classList.toggle("flagged", flags.length > 0);
    r.row.hidden = onlyFlagged && !flags.length;
  });
}

// ---- WebSocket ----------------------------------------------------------------------------

function connect() {
  if (signals.ws && signals.ws.readyState <= 1) return;
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/api/signals/ws`);
  signals.ws = ws;
  ws.onopen = () => { signals.retry = 0; };
  ws.onmessage = (ev) => {
    try {
      const msg = JSON.parse(ev.data);
      if (signals.status && msg.levels && msg.levels.length !== signals.status.channels.length) {
        refresh(); // another source: its channels first
      } else {
        applyLevels(msg);
        renderSummary();
      }
      if (msg.state && signals.status && msg.state !== signals.status.state) refresh();
    } catch {
      /* not JSON */
    }
  };
  ws.onclose = () => {
    signals.ws = null;
    if (state.view !== "signals" && state.view !== "record") return;
    setTimeout(connect, Math.min(5000, 250 * 2 ** signals.retry++));
  };
}

export async function refresh() {
  try {
    renderStatus(await get("/api/signals"));
    clearError("signals-error");
  } catch (err) {
    showError("signals-error", err);
  }
  return signals.status;
}

// ---- traces -------------------------------------------------------------------------------

function toggleTrace(index, box) {
  if (box.checked) {
    if (signals.traced.size >= MAX_TRACES) {
      box.checked = false;
      showError("signals-error", new Error(`At most ${MAX_TRACES} traces at once: clear one first.`));
      return;
    }
    signals.traced.add(index);
  } else {
    signals.traced.delete(index);
  }
  $("#signals-traces-card").hidden = signals.traced.size === 0;
  if (signals.traced.size) drawTraces();
}

async function drawTraces() {
  if (!signals.traced.size || state.view !== "signals") return;
  const P = plotly();
  try {
    const body = await get(`/api/signals/traces?channels=${[...signals.traced].join(",")}&seconds=2&max_points=800`);
    if (!P) return;
    const data = [];
    const layout = baseLayout({ showlegend: true, grid: { rows: body.traces.length, columns: 1, pattern: "independent" } });
    const colors = ["#2563eb", "#7c3aed", "#ea580c", "#16a34a"];
    body.traces.forEach((t, i) => {
      const axis = i === 0 ? "" : String(i + 1);
      const color = colors[i % colors.length];
      // the envelope of each point's samples: max and min, the band between them filled
      data.push({ x: t.t_s, y: t.hi, mode: "lines", line: { width: 1, color }, name: `${t.name} (${t.kind}, ${t.rate_hz >= 1000 ? `${t.rate_hz / 1000} kHz` : `${t.rate_hz} Hz`})`, xaxis: `x${axis}`, yaxis: `y${axis}`, showlegend: true });
      data.push({ x: t.t_s, y: t.lo, mode: "lines", line: { width: 1, color }, fill: "tonexty", fillcolor: `${color}55`, name: `${t.name} min`, xaxis: `x${axis}`, yaxis: `y${axis}`, showlegend: false });
      layout[`yaxis${axis}`] = { title: { text: "µV" }, zeroline: false };
      layout[`xaxis${axis}`] = { title: { text: i === body.traces.length - 1 ? "s before now" : "" } };
    });
    P.react("signals-traces", data, layout, CONFIG);
  } catch (err) {
    showError("signals-error", err);
  }
}

// ---- setup --------------------------------------------------------------------------------

export function setupSignals() {
  $("#signals-source").addEventListener("change", sourceFields);
  sourceFields();
  on("sessions", renderSessionOptions);
  $("#signals-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    guarded($("#signals-start"), "signals-error", async () => {
      renderStatus(await post("/api/signals/start", { source: sourceBody() }));
      connect();
    });
  });
  $("#signals-stop").addEventListener("click", (ev) =>
    guarded(ev.currentTarget, "signals-error", async () => renderStatus(await post("/api/signals/stop", {}))));
  $("#signals-flagged-only").addEventListener("change", () => applyLevels(signals.levels));
  $("#signals-traces-clear").addEventListener("click", () => {
    signals.traced.clear();
    for (const r of signals.rows.values()) r.row.querySelector('input[aria-label^="trace"]').checked = false;
    $("#signals-traces-card").hidden = true;
  });
  $("#signals-next").addEventListener("click", () => { location.hash = "#record"; });
  on("view", (view) => {
    if (view === "signals" || view === "record") {
      refresh();
      connect();
    }
  });
  signals.traceTimer = setInterval(drawTraces, TRACE_MS);
}
