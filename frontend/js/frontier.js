// The intended / unintended trade-off (issue 9 §4): a scatter of the frontier's points with the
// KF and the default MKF marked and dominated points faded; clicking a point shows its
// parameters and Apply sets them; the point whose parameters are in use stays highlighted.
// Beside today's curve, the same weights with the tunable stages tuned too (issue 25):
// point k of the stages curve is index points.length + k, the index Apply sends.

import { followJob, post } from "./api.js";
import { COLORS, CONFIG, baseLayout, plotly } from "./charts.js";
import { DIRECTIONS, dofLabel, pairAt, sameParameters } from "./dofs.js";
import { describeLimit, limits, markField, parseNumber, stageInfo, stageValueText, tunableStages, withinLimit } from "./limits.js";
import { applyJobResult } from "./optimise.js";
import { state, on, decoderPath } from "./state.js";
import { $, fmt, guarded, h, progressLine } from "./ui.js";
import { compare, showVerdicts, verdictBox } from "./verdict.js";

/** The second curve's stages: every stage the server can tune (GET /api/limits). */
export const compareStages = () => tunableStages().map((s) => s.name);
const STAGES_COLOR = "#7c3aed";

let frontier = null; // the job's result: {kf, mkf, points: [...], stages_points?: [...]}
let frontierJob = null; // its job id (Apply names the job and the point)
let chosen = null; // index of the point clicked (into allPoints())

/** Today's points, then the stages curve's: the index space of ``chosen`` and Apply. */
function allPoints() {
  if (!frontier) return [];
  return [...frontier.points, ...(frontier.stages_points || [])];
}

function isStagesPoint(index) {
  return index >= frontier.points.length;
}

function sameStages(params, stages) {
  if (!stages) return true; // a point that tuned no stage leaves them as they are
  return params.dofs.every((dof, d) => Object.entries(stages).every(([name, values]) => {
    if (!values) return true;
    const stage = stageInfo(name);
    const want = values[d] ?? stage.default ?? null;
    const have = dof[name] ?? stage.default ?? null;
    return want === null || have === null ? want === have : Math.abs(want - have) < 1e-6;
  }));
}

function inUseIndex() {
  if (!frontier || !state.params) return -1;
  return allPoints().findIndex((p) => sameParameters(state.params, p.thresholds, p.gains) && sameStages(state.params, p.stages));
}

function stagesText(p) {
  if (!p.stages) return "";
  // Per tuned stage, on how many DOFs it does something (not null, not its off value).
  const parts = Object.entries(p.stages).filter(([, values]) => values).map(([name, values]) => {
    const stage = stageInfo(name);
    const on = values.filter((v) => v !== null && v !== (stage.default ?? null)).length;
    return `${stage.heading || name} on ${on} DOF${on === 1 ? "" : "s"}`;
  });
  return parts.length ? ` — ${parts.join(", ")}` : "";
}

function pointText(p) {
  return `weight ${p.intended_weight}: intended ${fmt(p.intended_rmse)}, unintended ${fmt(p.unintended_rmse)}` +
    `${p.beats_kf ? " — beats the KF on both" : ""}${p.dominated ? " (dominated)" : ""}${stagesText(p)}`;
}

function curveTrace(pts, offset, name, color, symbol) {
  return {
    type: "scatter", mode: "lines+markers+text", name,
    x: pts.map((p) => p.intended_rmse), y: pts.map((p) => p.unintended_rmse),
    text: pts.map((p) => `w=${p.intended_weight}`), textposition: "top center",
    customdata: pts.map((_, i) => offset + i), hovertext: pts.map(pointText), hoverinfo: "text",
    line: { color, width: 1, dash: offset ? "dot" : "solid" },
    marker: {
      size: 13, color,
      opacity: pts.map((p) => (p.dominated ? 0.25 : 1)),
      symbol: pts.map((p) => (p.beats_kf ? "star" : symbol)),
      line: { width: 1, color: "#ffffff" },
    },
  };
}

async function draw() {
  const el = $("#frontier-chart");
  if (!frontier) {
    el.hidden = true;
    return;
  }
  el.hidden = false;
  const pts = allPoints();
  const used = inUseIndex();
  const staged = frontier.stages_points || [];
  const data = [curveTrace(frontier.points, 0, staged.length ? "today's parameters" : "optimised points", COLORS.current, "circle")];
  if (staged.length) {
    data.push(curveTrace(staged, frontier.points.length, `with ${(frontier.compare_stages || compareStages()).join(" and ")}`, STAGES_COLOR, "square"));
  }
  if (frontier.kf) {
    data.push({
      type: "scatter", mode: "markers+text", name: "plain KF", x: [frontier.kf.intended_rmse], y: [frontier.kf.unintended_rmse],
      text: ["KF"], textposition: "bottom center", hoverinfo: "name+x+y",
      marker: { size: 14, symbol: "x", color: COLORS.cue },
    });
  }
  const mkf = frontier.mkf || frontier.default || null;
  if (mkf) {
    data.push({
      type: "scatter", mode: "markers+text", name: "default MKF", x: [mkf.intended_rmse], y: [mkf.unintended_rmse],
      text: ["MKF"], textposition: "bottom center", hoverinfo: "name+x+y",
      marker: { size: 13, symbol: "diamond", color: COLORS.mkf },
    });
  }
  if (used >= 0) {
    data.push({
      type: "scatter", mode: "markers", name: "in use", hoverinfo: "skip", customdata: [used],
      x: [pts[used].intended_rmse], y: [pts[used].unintended_rmse],
      marker: { size: 24, symbol: "circle-open", color: "#16a34a", line: { width: 3 } },
    });
  }
  if (chosen !== null && chosen !== used) {
    data.push({
      type: "scatter", mode: "markers", name: "selected", hoverinfo: "skip", customdata: [chosen],
      x: [pts[chosen].intended_rmse], y: [pts[chosen].unintended_rmse],
      marker: { size: 22, symbol: "circle-open", color: "#111827", line: { width: 2 } },
    });
  }
  const layout = baseLayout({
    height: 320,
    xaxis: { title: { text: "intended RMSE (lower is better)" }, zeroline: false },
    yaxis: { title: { text: "unintended RMSE" }, zeroline: false },
    margin: { l: 56, r: 12, t: 28, b: 44 },
  });
  await plotly().react(el, data, layout, CONFIG);
  if (!el.dataset.bound) {
    el.on("plotly_click", (ev) => {
      // Any trace that carries a point's index (the points, the "in use" and "selected" rings).
      const point = ev.points && ev.points.find((p) => Number.isInteger(p.customdata));
      if (point) select(point.customdata);
    });
    el.dataset.bound = "1";
  }
}

function select(index) {
  chosen = index;
  const p = allPoints()[index];
  $("#frontier-detail").hidden = false;
  $("#frontier-detail-title").textContent = `${pointLabel(index)}: ${pointText(p)}`;
  const tuned = Object.entries(p.stages || {}).filter(([, values]) => values); // the point's stages, as the server named them
  $("#frontier-detail-table thead").replaceChildren(
    h("tr", {}, h("th", { scope: "col" }, "DOF"),
      ...DIRECTIONS.flatMap((dir) => [h("th", { scope: "col", class: "num" }, `threshold ${dir === "pos" ? "+" : "−"}`), h("th", { scope: "col", class: "num" }, `gain ${dir === "pos" ? "+" : "−"}`)]),
      ...tuned.map(([name]) => h("th", { scope: "col", class: "num" }, stageInfo(name).heading || name))),
  );
  const stageCells = (d) => tuned.map(([name, values]) => h("td", { class: "num" }, stageValueText(stageInfo(name), values[d])));
  $("#frontier-detail-table tbody").replaceChildren(
    ...state.params.dofs.map((dof, d) => {
      const t = pairAt(p.thresholds, d);
      const g = pairAt(p.gains, d);
      return h("tr", {}, h("th", { scope: "row" }, dofLabel(dof.name).title),
        ...DIRECTIONS.flatMap((dir) => [h("td", { class: "num" }, fmt(t[dir], 3)), h("td", { class: "num" }, fmt(g[dir], 3))]),
        ...stageCells(d));
    }),
  );
  $("#frontier-apply").disabled = index === inUseIndex();
  // In words and colour: this point against the references and against the point in use.
  const used = inUseIndex();
  const mkf = frontier.mkf || frontier.default || null;
  showVerdicts("frontier-verdict", [
    used >= 0 && used !== index ? verdictBox("This point against the point in use", compare(allPoints()[used], p), { id: "frontier-verdict-used" }) : null,
    frontier.kf ? verdictBox("This point against the plain KF", compare(frontier.kf, p), { id: "frontier-verdict-kf" }) : null,
    mkf ? verdictBox("This point against the default MKF", compare(mkf, p), { id: "frontier-verdict-mkf" }) : null,
  ]);
  draw();
}

function pointLabel(index) {
  return isStagesPoint(index) ? `Point ${index - frontier.points.length + 1} with stages` : `Point ${index + 1}`;
}

/**
 * The weights typed: "0.5, 1, 1.5" or, with decimal commas, "0,5; 1; 1,5" (or "0,5 1 1,5").
 * A comma is a decimal comma when the items are separated by ";" or spaces and no item
 * has a point. Each is checked against the server's limits (GET /api/limits).
 */
export function parseWeights(text) {
  const t = String(text).trim();
  let items = t.split(/\s*;\s*|\s+|,\s+/).filter(Boolean);
  const decimalComma = items.length > 1 && !t.includes(".") && items.every((i) => (i.match(/,/g) || []).length <= 1);
  if (!decimalComma) items = items.flatMap((i) => i.split(",")).filter(Boolean);
  return items.map(parseNumber);
}

function readWeights() {
  const input = $("#frontier-weights");
  const text = input.value.trim();
  const weights = parseWeights(text);
  const spec = (limits.frontier && limits.frontier.weights) || { items: { type: "number", min: 0, min_exclusive: true } };
  const item = spec.items || {};
  const bad = weights.find((w) => !withinLimit(w, item));
  let message = "";
  if (!weights.length) message = "Intended weights: enter one or more weights, e.g. 0.5, 1, 2.";
  else if (bad !== undefined) message = `Intended weights: each must be ${describeLimit(item)} (you typed "${text}"; decimal commas: separate the weights with ";").`;
  else if (spec.max_length && weights.length > spec.max_length) message = `Intended weights: at most ${spec.max_length} weights (you typed ${weights.length}).`;
  else if (new Set(weights).size !== weights.length) message = "Intended weights: each weight once (a repeated one would be computed twice).";
  markField(input, message);
  if (message) throw new Error(message);
  return weights;
}

async function compute(button) {
  const bar = progressLine("frontier");
  await guarded(button, "frontier-error", async () => {
    if (!state.decoderId) throw new Error("Train or pick a decoder first.");
    bar.show(0, "queued");
    try {
      const job = await post(decoderPath("/frontier"), { weights: readWeights(), compare_stages: compareStages() });
      const done = await followJob(job, (j) => bar.show(j.progress ?? 0, j.message || j.state));
      const result = done.result || {};
      if (!Array.isArray(result.points)) throw new Error("The frontier job finished without points in its result.");
      frontier = result;
      frontierJob = done.id;
      chosen = null;
      $("#frontier-detail").hidden = true;
      await draw();
    } finally {
      bar.hide();
    }
  });
}

export function setupFrontier() {
  $("#frontier-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    compute($("#frontier-button"));
  });
  $("#frontier-apply").addEventListener("click", async (ev) => {
    const button = ev.currentTarget;
    await guarded(null, "frontier-error", async () => {
      if (chosen === null) return;
      button.disabled = true;
      try {
        const p = allPoints()[chosen];
        const what = isStagesPoint(chosen) ? `frontier point ${chosen - frontier.points.length + 1} with ${(frontier.compare_stages || compareStages()).join(" and ")}` : `frontier point ${chosen + 1}`;
        await applyJobResult(frontierJob, chosen, `${what} (intended weight ${p.intended_weight}) of job ${frontierJob}`);
      } finally {
        button.disabled = chosen === inUseIndex();
      }
      await draw();
    });
  });
  on("decoder", () => {
    frontier = null;
    chosen = null;
    $("#frontier-detail").hidden = true;
    draw();
  });
  on("params", () => { if (frontier) draw(); });
}
