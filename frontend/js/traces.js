// Live traces, readable (issue 19 §1): one row per DOF, tall enough to read (ROW_PX), on a
// fixed ±1 scale with gridlines at ±0.5; raw (thin grey), output (blue), command (orange,
// dashed, on top: where they agree you see both) and target (green, dotted) apart at a
// glance; each DOF's dead zone (threshold ÷ gain per direction, on the raw estimate's scale)
// shaded behind; Pause freezes the picture to hover and zoom while the hand goes on.

import { CONFIG, baseLayout, plotly } from "./charts.js";
import { dofLabel } from "./dofs.js";
import { state, on } from "./state.js";
import { $, h } from "./ui.js";
import { term } from "./words.js";

export const ROW_PX = 74; // height per DOF row
const WINDOW_S = 10;
const RATE = 30;
// [key, legend, colour, width, dash]; drawn in this order (the command on top of the output).
export const SERIES = [
  ["raw", "raw estimate", "#9ca3af", 1.2, "solid"],
  ["output", "output", "#2563eb", 2.4, "solid"],
  ["command", "command", "#ea580c", 2, "dash"],
  ["target", "target", "#16a34a", 2, "dot"],
];
const BAND = "#fde68a";

const axisKey = (d) => (d === 0 ? "yaxis" : `yaxis${d + 1}`);
const axisRef = (d) => (d === 0 ? "y" : `y${d + 1}`);

function dofNames(live) {
  if (state.params && state.params.dofs) return state.params.dofs.map((d) => d.name);
  if (live.lastTick) return live.lastTick.output.map((_, i) => `DOF ${i}`);
  return [];
}

function chartVisible() {
  const dock = $("#hand-dock");
  return dock && getComputedStyle(dock).display !== "none";
}

/** The parameters the hand runs on: a gesture's values not yet stored (tune.js's preview of
 * the version shown), else the version shown. */
function shownParams() {
  const p = state.preview;
  return p && state.params && p.decoder === state.decoderId && p.version === state.params.version ? p : state.params;
}

/** Where the raw estimate must go before the DOF moves: [lower, upper] per DOF (null: none). */
export function deadZones(params) {
  if (!params || !params.dofs) return [];
  return params.dofs.map((dof) => {
    if (!dof.enabled) return { off: true, lo: -1, hi: 1 };
    const edge = (t, g) => (g > 0 ? Math.min(1, t / g) : 1); // gain 0: that direction is off
    return { off: false, lo: -edge(dof.threshold.neg, dof.gain.neg), hi: edge(dof.threshold.pos, dof.gain.pos) };
  });
}

function bandShapes(names) {
  const zones = deadZones(shownParams());
  return names.map((_, d) => {
    const z = zones[d];
    if (!z) return null;
    return {
      type: "rect", xref: "paper", x0: 0, x1: 1, yref: axisRef(d), y0: z.lo, y1: z.hi, layer: "below",
      fillcolor: z.off ? "#e5e7eb" : BAND, opacity: z.off ? 0.6 : 0.55, line: { width: 0 },
    };
  }).filter(Boolean);
}

function rowLabels(names) {
  const zones = deadZones(shownParams());
  const title = (name) => dofLabel(name).title.split(" (")[0];
  return names.map((name, d) => {
    const z = zones[d];
    const zone = !z ? "" : z.off ? " · switched off" : ` · dead zone ${z.lo.toFixed(2)} … +${z.hi.toFixed(2)}`;
    return { key: axisKey(d), text: `<b>${title(name)}</b>${zone.replace(/-/g, "−")}` };
  });
}

function layout(names, paused) {
  const n = Math.max(1, names.length);
  const top = 26; // px for the legend
  const bottom = 34;
  const height = n * ROW_PX + top + bottom;
  const gap = 10 / height;
  const plot = 1 - gap * (n - 1);
  const lay = baseLayout({
    height,
    margin: { l: 34, r: 8, t: top, b: bottom },
    legend: { orientation: "h", x: 0, y: 1, yanchor: "bottom", font: { size: 11 } },
    hovermode: paused ? "x unified" : false,
    uirevision: paused ? "paused" : "live",
    showlegend: true,
  });
  lay.annotations = [];
  const labels = rowLabels(names);
  names.forEach((_, d) => {
    const hi = 1 - d * (plot / n + gap);
    lay[axisKey(d)] = {
      domain: [Math.max(0, hi - plot / n), hi], range: [-1.15, 1.15], fixedrange: true,
      tickvals: [-1, -0.5, 0, 0.5, 1], ticktext: ["−1", "", "0", "", "+1"], tickfont: { size: 10 },
      showgrid: true, gridcolor: "#e5e7eb", zeroline: true, zerolinecolor: "#6b7280", zerolinewidth: 1,
    };
    lay.annotations.push({
      text: labels[d].text, xref: "paper", yref: "paper", x: 0.005, y: hi, xanchor: "left", yanchor: "top",
      showarrow: false, font: { size: 11, color: "#1f2937" }, bgcolor: "rgba(255,255,255,0.75)",
    });
  });
  lay.xaxis = { title: { text: "time (s)", standoff: 4 }, anchor: axisRef(n - 1), fixedrange: !paused, autorange: true, showgrid: true, gridcolor: "#f3f4f6" };
  lay.shapes = bandShapes(names);
  return lay;
}

function emptyTraces(names) {
  const data = [];
  names.forEach((_, d) => {
    for (const [key, title, color, width, dash] of SERIES) {
      data.push({
        type: "scatter", mode: "lines", x: [], y: [], name: title, legendgroup: key, showlegend: d === 0,
        yaxis: axisRef(d), line: { color, width, dash }, hovertemplate: `${title} %{y:.2f}<extra></extra>`,
      });
    }
  });
  // A legend entry for the shaded band (no data).
  data.push({ type: "scatter", mode: "markers", x: [null], y: [null], name: "dead zone", legendgroup: "band",
    marker: { symbol: "square", size: 12, color: BAND, line: { width: 1, color: "#d97706" } }, hoverinfo: "skip" });
  return data;
}

export async function resetTraces(live) {
  live.names = dofNames(live);
  const el = $("#live-chart");
  el.style.height = `${Math.max(1, live.names.length) * ROW_PX + 60}px`;
  await plotly().react(el, emptyTraces(live.names), layout(live.names, live.paused), { ...CONFIG, displayModeBar: live.paused });
  live.drawn = false;
}

/** Draw what arrived since the last flush (or everything kept when the chart was hidden). */
export function flushTraces(live) {
  if (!window.Plotly || !chartVisible() || live.paused) return;
  const el = $("#live-chart");
  const names = dofNames(live);
  if (!names.length || live.resetting) return;
  if (!el.data || names.join() !== (live.names || []).join()) {
    live.resetting = true;
    resetTraces(live).finally(() => { live.resetting = false; });
    return;
  }
  const ticks = live.drawn ? live.buffer : live.history;
  live.buffer = [];
  if (!ticks.length) return;
  const x = [];
  const y = [];
  const indices = [];
  names.forEach((_, d) => {
    SERIES.forEach(([key], s) => {
      indices.push(d * SERIES.length + s);
      x.push(ticks.map((t) => t.t));
      y.push(ticks.map((t) => (t[key] ? t[key][d] : null)));
    });
  });
  if (!live.drawn) el.data.forEach((trace) => { if (trace.legendgroup !== "band") { trace.x = []; trace.y = []; } });
  plotly().extendTraces(el, { x, y }, indices, Math.round(WINDOW_S * RATE));
  live.drawn = true;
}

/** Move the dead-zone bands and row labels to the parameters in use (no redraw of the data). */
function updateBands(live) {
  const el = $("#live-chart");
  if (!window.Plotly || !el.data || !live.names || !live.names.length) return;
  const update = { shapes: bandShapes(live.names) };
  rowLabels(live.names).forEach((label, d) => { update[`annotations[${d}].text`] = label.text; });
  plotly().relayout(el, update);
}

function setPaused(live, paused) {
  live.paused = paused;
  const button = $("#traces-pause");
  button.textContent = paused ? "Resume" : "Pause";
  button.setAttribute("aria-pressed", String(paused));
  $("#traces-paused").hidden = !paused;
  const el = $("#live-chart");
  el.classList.toggle("paused", paused);
  if (!window.Plotly || !el.data) return;
  plotly().relayout(el, { hovermode: paused ? "x unified" : false, "xaxis.fixedrange": !paused, "xaxis.autorange": true });
  if (!paused) live.drawn = false; // redraw the kept window, then follow again
}

/** The traces' head: the legend in words, and Pause / Resume. */
export function setupTraces(live) {
  live.paused = false;
  const head = $(".traces-head");
  if (head && !$("#traces-pause")) {
    head.replaceChildren(
      h("span", { class: "muted small traces-legend" },
        "Live traces: ", term("raw", "raw"), " · ", term("output", "output"), " · ", term("command", "command"),
        " · ", term("target", "target"), " · ", term("deadzone", "dead zone")),
      h("span", { class: "muted small", id: "traces-paused", hidden: true, role: "status" },
        "Paused — the hand goes on; hover to read values, drag to zoom."),
      h("button", { type: "button", id: "traces-pause", class: "secondary small", "aria-pressed": "false" }, "Pause"),
    );
    $("#traces-pause").addEventListener("click", () => setPaused(live, !live.paused));
  }
  on("params", () => updateBands(live));
  on("preview", () => updateBands(live));
}
