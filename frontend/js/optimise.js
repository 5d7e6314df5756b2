// Optimise (per DOF or uniform) as a job with a progress bar, then a before/after table and an
// explicit, audited Apply (a PUT of the whole set against the version it was computed from).

import { followJob, post } from "./api.js";
import { DIRECTIONS, dofLabel, pairAt } from "./dofs.js";
import { limits, parseNumber, stageInfo, stageValueText, withinLimit } from "./limits.js";
import { askReason } from "./reason.js";
import { state, on, decoderPath, setParams } from "./state.js";
import { settled } from "./tune.js";
import { $, fmt, guarded, h, progressLine } from "./ui.js";
import { compare, showVerdicts, verdictBox } from "./verdict.js";
import { term } from "./words.js";

let proposal = null; // {job, result}: a finished optimisation not yet applied

/** The result's `before` / `after` scores: {kf, mkf, current}, each {intended_rmse, ...}. */
function metricsOf(result, which, filter = "current") {
  const m = result[which];
  if (!m || typeof m !== "object") return null;
  return m[filter] && typeof m[filter] === "object" ? m[filter] : m;
}

function renderProposal() {
  const box = $("#optimise-result");
  if (!proposal) {
    box.hidden = true;
    return;
  }
  const { result } = proposal;
  const head = $("#optimise-table thead");
  const body = $("#optimise-table tbody");
  head.replaceChildren(
    h("tr", {},
      h("th", { scope: "col" }, "DOF"), h("th", { scope: "col" }, "Direction"),
      h("th", { scope: "col", class: "num" }, "Threshold before"), h("th", { scope: "col", class: "num" }, "after"),
      h("th", { scope: "col", class: "num" }, "Gain before"), h("th", { scope: "col", class: "num" }, "after")),
  );
  const rows = [];
  state.params.dofs.forEach((dof, d) => {
    const t = pairAt(result.thresholds, d);
    const g = pairAt(result.gains, d);
    for (const dir of DIRECTIONS) {
      const changed = (a, b) => (Math.abs(a - b) > 5e-4 ? "changed" : "");
      rows.push(h("tr", {},
        dir === "pos" ? h("th", { scope: "row", rowspan: 2 }, dofLabel(dof.name).title) : null,
        h("td", {}, dofLabel(dof.name)[dir]),
        h("td", { class: "num" }, fmt(dof.threshold[dir], 3)),
        h("td", { class: `num ${changed(dof.threshold[dir], t[dir])}` }, fmt(t[dir], 3)),
        h("td", { class: "num" }, fmt(dof.gain[dir], 3)),
        h("td", { class: `num ${changed(dof.gain[dir], g[dir])}` }, fmt(g[dir], 3))));
    }
  });
  const before = metricsOf(result, "before");
  const after = metricsOf(result, "after");
  const kf = metricsOf(result, "before", "kf");
  // A proposal that leaves a cued movement out of reach is never better on intended movement.
  const unreachable = (result.reach || []).filter((r) => !r.reachable);
  const blocked = (list) => list.map((v) => (v.metric === "intended_rmse" && unreachable.length ? {
    ...v, verdict: "worse",
    text: `intended movement: ${unreachable.map((r) => `${dofLabel(r.dof).title} ${r.direction === "pos" ? "+" : "−"}`).join(", ")} cannot reach the cue (peak output ${unreachable.map((r) => fmt(r.peak_output, 2)).join(", ")})`,
  } : v));
  const verdicts = before && after ? blocked(compare(before, after)) : [];
  if (before || after) {
    for (const [key, title, digits, glossary] of [["intended_rmse", "Intended RMSE", 3, "intended"], ["unintended_rmse", "Unintended RMSE", 3, "unintended"], ["hold_s", "Hold (s)", 2, "hold"]]) {
      const v = verdicts.find((x) => x.metric === key);
      rows.push(h("tr", { class: "metric-row", dataset: { metric: key } },
        h("th", { scope: "row", colspan: 2 }, term(glossary, title)),
        h("td", { class: `num${v ? ` verdict-cell ${v.verdict}` : ""}`, colspan: 2 }, `${fmt(before && before[key], digits)} → ${fmt(after && after[key], digits)}`),
        h("td", { class: "muted", colspan: 2 }, kf && kf !== before ? `plain KF ${fmt(kf[key], digits)}` : "")));
    }
  }
  const stages = result.stages || null;
  if (stages) {
    state.params.dofs.forEach((dof, d) => {
      // Every tuned stage the result names, described by the server (GET /api/limits).
      const text = Object.entries(stages).filter(([, values]) => values).map(([name, values]) => {
        const stage = stageInfo(name);
        return `${stage.label} ${stageValueText(stage, values[d])}`;
      }).join(", ");
      rows.push(h("tr", { class: "stage-row", dataset: { dof: dof.name } },
        h("th", { scope: "row", colspan: 2 }, `${dofLabel(dof.name).title}: stages`),
        h("td", { colspan: 4 }, text)));
    });
  }
  body.replaceChildren(...rows);
  // In words and colour: what the proposal does against what is in use, and against the KF.
  showVerdicts("optimise-verdict", [
    verdicts.length ? verdictBox("Proposed parameters against the parameters in use", verdicts, { id: "optimise-verdict-current" }) : null,
    after && kf && kf !== before ? verdictBox("Proposed parameters against the plain KF", blocked(compare(kf, after)), { id: "optimise-verdict-kf" }) : null,
  ]);
  const parts = [`${result.objective_kind || "pooled"} objective`, `intended weight ${fmt(result.intended_weight, 3)}`];
  if (result.mode === "gate") {
    parts.push("movement gate and latch, no dead zone: offline the latch slows the recording's quick cued ramps, so the intended error here overstates what it costs online, where in the simulated blinded task it cost about none and held longest (check it in the hand-matching task)");
  }
  const c = result.constraint;
  if (c) {
    const limit = `intended within +${fmt(100 * c.max_intended_increase, 1)} % of the plain KF`;
    parts.push(`${limit}: ${c.met ? "met" : "not met"} on the tuning trials (${fmt(100 * c.intended_change, 1)} %)` +
      (c.met_on_scored === undefined || c.intended_change_on_scored === null ? "" :
        `, ${c.met_on_scored ? "met" : "not met"} on the test trials (${fmt(100 * c.intended_change_on_scored, 1)} %)`));
    if (c.fallback === "no-unintended-cut") parts.push("no proposal within the limit is predicted to cut unintended movement: this is the least bad one, not a better one");
    if (c.fallback === "limit-not-met") parts.push("no proposal is predicted to stay within the limit: this is the closest to it");
    if (c.fallback === "limit-not-met" && result.mode === "gate") parts.push("the gate mode's latch (set, not searched) costs about 8–10 % intended error offline by itself: tick the latching filter under Output stages to have it searched within the limit instead");
  }
  // Every proposal: what the cross-validation predicts on new trials, and what the test
  // trials measured (honest only when the search never saw them: the nested protocol).
  const p = result.predicted || (c && c.predicted);
  if (p) {
    const interval = (v) => (v ? ` (${Math.round(100 * p.level)} % interval ${fmt(100 * v[0], 1)} to ${fmt(100 * v[1], 1)} %)` : "");
    parts.push(`predicted on new trials: intended ${fmt(100 * p.intended_change, 1)} %${interval(p.interval)}` +
      (p.unintended_change === undefined || p.unintended_change === null ? "" : `, unintended ${fmt(100 * p.unintended_change, 1)} %${interval(p.unintended_interval)}`) +
      ` against the plain KF, ${p.folds}-fold cross-validation`);
  }
  const m = result.measured;
  if (m && m.intended_change !== null) {
    parts.push(`measured on the test trials: intended ${fmt(100 * m.intended_change, 1)} %` +
      (m.unintended_change === null ? "" : `, unintended ${fmt(100 * m.unintended_change, 1)} %`) +
      (m.honest ? " (never seen by the search)" : " (the search tuned on them: optimistic)"));
  }
  for (const r of result.reach || []) {
    if (!r.reachable) parts.push(`${dofLabel(r.dof).title} ${r.direction === "pos" ? "+" : "−"} cannot reach its cue: peak output ${fmt(r.peak_output, 2)} of the ${fmt(r.required, 2)} needed`);
  }
  for (const b of result.on_bounds || []) {
    parts.push(`${dofLabel(b.dof).title} ${b.direction === "pos" ? "+" : "−"} ${b.parameter} ${fmt(b.value, 3)} on the search's ${b.bound} bound: ${b.effect}`);
  }
  $("#optimise-summary").textContent = parts.join("; ");
  const caption = $("#optimise-table caption");
  const took = Number.isFinite(result.timing_s) ? ` in ${result.timing_s.toFixed(2)} s` : "";
  caption.textContent = `Before and after optimisation (${result.mode || "per_dof"}${took})`;
  box.hidden = false;
}

async function optimise(button) {
  const bar = progressLine("optimise");
  const mode = document.querySelector('input[name="optimise-mode"]:checked').value;
  const objective = document.querySelector('input[name="optimise-objective"]:checked').value;
  const stages = [...document.querySelectorAll('input[name="optimise-stage"]:checked')].map((el) => el.value);
  await guarded(button, "optimise-error", async () => {
    if (!state.decoderId) throw new Error("Train or pick a decoder first.");
    const typed = $("#optimise-max-increase").value.trim();
    let maxIncrease = null;
    if (typed) {
      const percent = parseNumber(typed);
      const limit = limits.optimize && limits.optimize.max_intended_increase;
      if (!Number.isFinite(percent) || (limit && !withinLimit(percent / 100, limit))) {
        throw new Error(`Intended movement limit: enter a percentage from 0${limit ? ` to ${100 * limit.max}` : ""} (you typed ${typed}), or leave it empty.`);
      }
      maxIncrease = percent / 100;
    }
    if (stages.length && mode === "uniform") throw new Error("Output stages are tuned per DOF: choose the movement gate or the per DOF mode.");
    proposal = null;
    renderProposal();
    bar.show(0, "queued");
    try {
      await settled();
      const protocol = $("#optimise-protocol").value;
      const request = { objective, stages, max_intended_increase: maxIncrease };
      if (mode) request.mode = mode; // none: the server's recommendation for this decoder
      if (protocol) request.protocol = protocol;
      const job = await post(decoderPath("/optimize"), request);
      const done = await followJob(job, (j) => bar.show(j.progress ?? 0, j.message || j.state));
      const result = done.result;
      if (!result || !result.thresholds) throw new Error("The optimisation finished without thresholds in its result.");
      proposal = { job: done, result };
      renderProposal();
    } finally {
      bar.hide();
    }
  });
}

/** Apply a finished optimisation job's result, or one point of a frontier job, as a new
 * parameter version (POST .../params/apply; audited with source "optimiser" and the reason
 * the clinician confirms, prefilled with `label`). Resolves null when cancelled. */
export async function applyJobResult(jobId, point = undefined, label = undefined) {
  const what = label || (point === undefined ? `optimisation job ${jobId}` : `frontier point ${point + 1} of job ${jobId}`);
  const reason = await askReason("Apply to the hand", `apply ${what}`,
    "The new thresholds and gains drive the hand at once.");
  if (!reason) return null;
  await settled();
  const body = point === undefined ? { job: jobId, reason } : { job: jobId, point, reason };
  const answer = await post(decoderPath("/params/apply"), body);
  if (answer && answer.dofs) setParams(answer, "apply");
  return answer;
}

async function apply(button) {
  await guarded(button, "optimise-error", async () => {
    if (!proposal) return;
    const mode = proposal.result && proposal.result.mode ? ` (${proposal.result.mode})` : "";
    const answer = await applyJobResult(proposal.job.id, undefined, `optimisation job ${proposal.job.id}${mode}`);
    if (!answer) return; // cancelled: the proposal stays
    proposal = null;
    renderProposal();
  });
}

export function setupOptimise() {
  $("#optimise-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    optimise($("#optimise-button"));
  });
  $("#optimise-apply").addEventListener("click", (ev) => apply(ev.currentTarget));
  $("#optimise-discard").addEventListener("click", () => { proposal = null; renderProposal(); });
  on("decoder", () => { proposal = null; renderProposal(); });
  on("params", ({ origin }) => { if (proposal && origin !== "apply") renderProposal(); });
}
