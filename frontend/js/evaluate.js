// Evaluate view: KF / MKF / current intended and unintended RMSE on the test trials (table and
// box plots), and per DOF the output of each against the cue for any test trial.

import { get } from "./api.js";
import { COLORS, CONFIG, axisRef, baseLayout, plotly, stackedLayout } from "./charts.js";
import { state, on, decoderPath } from "./state.js";
import { $, clearError, debounce, fmt, guarded, h, showError } from "./ui.js";
import { compare, showVerdicts, verdictBox } from "./verdict.js";
import { term } from "./words.js";

const CONDITIONS = [
  ["kf", "plain KF", COLORS.kf],
  ["mkf", "default MKF", COLORS.mkf],
  ["current", "current parameters", COLORS.current],
];

let evaluation = null;
let stale = true;

function renderMetrics() {
  const body = $("#metrics-table tbody");
  body.replaceChildren(
    ...CONDITIONS.filter(([key]) => evaluation[key]).map(([key, title]) => {
      const m = evaluation[key];
      return h("tr", { dataset: { condition: key } },
        h("th", { scope: "row" }, key === "current" ? title : term(key, title)),
        h("td", { class: "num" }, fmt(m.intended_rmse)),
        h("td", { class: "num" }, fmt(m.unintended_rmse)),
        h("td", { class: "num" }, fmt(m.hold_s, 2)));
    }),
  );
  // In words and colour: the parameters in use against the two references.
  const current = evaluation.current;
  showVerdicts("evaluate-verdict", current ? [
    evaluation.kf ? verdictBox("Parameters in use against the plain KF", compare(evaluation.kf, current), { id: "evaluate-verdict-kf" }) : null,
    evaluation.mkf ? verdictBox("Parameters in use against the default MKF", compare(evaluation.mkf, current), { id: "evaluate-verdict-mkf" }) : null,
  ] : []);
}

/** Per-trial RMSE values split into intended and unintended pairs for one condition. */
function perTrial(key) {
  const m = evaluation[key] || {};
  if (Array.isArray(m.trial_rmse) && Array.isArray(evaluation.intended)) {
    const intended = [];
    const unintended = [];
    m.trial_rmse.forEach((row, i) => row.forEach((v, d) => {
      if (v === null || !Number.isFinite(v)) return;
      (evaluation.intended[i][d] ? intended : unintended).push(v);
    }));
    return { intended, unintended, unit: "(trial, DOF) pairs" };
  }
  if (m.per_trial) return { intended: m.per_trial.intended || [], unintended: m.per_trial.unintended || [], unit: "trials" };
  // Only per-DOF means: a box over DOFs is still a fair picture of the spread.
  const per = m.per_dof || [];
  return {
    intended: per.map((p) => p.intended_rmse).filter(Number.isFinite),
    unintended: per.map((p) => p.unintended_rmse).filter(Number.isFinite),
    unit: "DOFs",
  };
}

async function renderBoxes() {
  const data = [];
  let unit = "";
  for (const [key, title, color] of CONDITIONS) {
    if (!evaluation[key]) continue;
    const p = perTrial(key);
    unit = p.unit;
    data.push(
      { type: "box", name: title, legendgroup: key, x: p.intended.map(() => "intended"), y: p.intended, marker: { color }, boxpoints: "outliers" },
      { type: "box", name: title, legendgroup: key, showlegend: false, x: p.unintended.map(() => "unintended"), y: p.unintended, marker: { color }, boxpoints: "outliers" },
    );
  }
  $("#box-title").textContent = unit === "DOFs" ? "RMSE per DOF (test trials)" : "RMSE per trial and DOF (test trials)";
  const layout = baseLayout({
    boxmode: "group", height: 300,
    yaxis: { title: { text: `RMSE per ${unit.replace(/s$/, "").replace("pairs", "pair")}` }, rangemode: "tozero" },
    margin: { l: 56, r: 12, t: 28, b: 36 },
  });
  await plotly().react("box-chart", data, layout, CONFIG);
}

function trialOptions() {
  const select = $("#evaluate-trial");
  const keep = select.value;
  const windows = (evaluation.traces && evaluation.traces.trial_windows_s) || [];
  const trials = evaluation.trials || windows.map((_, i) => i);
  const movements = evaluation.movements || evaluation.trial_movements || [];
  select.replaceChildren(
    ...windows.map((w, i) => h("option", { value: i },
      `trial ${trials[i]}${movements[i] ? ` — ${movements[i]}` : ""} (${fmt(w[0], 1)}–${fmt(w[1], 1)} s)`)),
  );
  if (keep && Number(keep) < windows.length) select.value = keep;
}

async function renderTrace() {
  const tr = evaluation.traces;
  if (!tr) return;
  const names = evaluation.dof_names || (state.params ? state.params.dofs.map((d) => d.name) : []);
  const t = tr.t_s || tr.t;
  const data = [];
  names.forEach((name, d) => {
    const y = axisRef(d);
    data.push({ type: "scatter", mode: "lines", x: t, y: tr.cue[d], name: "cue", legendgroup: "cue", showlegend: d === 0, yaxis: y, line: { color: COLORS.cue, width: 2, dash: "dot" } });
    for (const [key, title, color] of CONDITIONS) {
      if (!tr[key]) continue;
      data.push({ type: "scatter", mode: "lines", x: t, y: tr[key][d], name: title, legendgroup: key, showlegend: d === 0, yaxis: y, line: { color, width: key === "current" ? 2 : 1.5 } });
    }
  });
  const layout = stackedLayout(names);
  const windows = tr.trial_windows_s || [];
  const i = Number($("#evaluate-trial").value || 0);
  if (windows[i]) {
    const [a, b] = windows[i];
    const pad = Math.max(0.5, 0.25 * (b - a));
    layout.xaxis.range = [a - pad, b + pad];
    layout.shapes = [{ type: "rect", xref: "x", yref: "paper", x0: a, x1: b, y0: 0, y1: 1, fillcolor: "#fde68a", opacity: 0.25, line: { width: 0 } }];
  }
  await plotly().react("evaluate-chart", data, layout, CONFIG);
}

async function load(button) {
  if (!state.decoderId) {
    $("#evaluate-status").textContent = "No decoder yet: train one first.";
    return;
  }
  if (state.decoder && !state.decoder.session) {
    // Imported without its session: nothing to score (capabilities.js says what it can do).
    $("#evaluate-status").textContent = "Nothing to evaluate: this decoder's training session is not in the store.";
    showVerdicts("evaluate-verdict", []);
    $("#metrics-table tbody").replaceChildren();
    return;
  }
  await guarded(button, "evaluate-error", async () => {
    $("#evaluate-status").textContent = "Decoding the test trials…";
    const id = state.decoderId;
    const answer = await get(decoderPath("/evaluation?params=current&max_points=6000"));
    if (id !== state.decoderId) return;
    evaluation = answer;
    stale = false;
    const n = (evaluation.trials || []).length;
    $("#evaluate-status").textContent = `${n} test trials scored with parameter version ${state.params ? state.params.version : "?"}.`;
    renderMetrics();
    trialOptions();
    await Promise.all([renderBoxes(), renderTrace()]);
  });
  if (stale) $("#evaluate-status").textContent = "";
}

export function setupEvaluate() {
  $("#evaluate-refresh").addEventListener("click", (ev) => load(ev.currentTarget));
  $("#evaluate-trial").addEventListener("change", () => renderTrace().catch((err) => showError("evaluate-error", err)));
  const reload = debounce(() => { if (state.view === "evaluate") load(null); }, 600);
  on("decoder", () => { stale = true; evaluation = null; clearError("evaluate-error"); });
  on("params", () => { stale = true; reload(); });
  on("view", (view) => { if (view === "evaluate" && stale) load(null); });
}
