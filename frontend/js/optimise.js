// Optimise (per DOF or uniform) as a job with a progress bar, then a before/after table and an
// explicit, audited Apply (a PUT of the whole set against the version it was computed from).

import { followJob, post } from "./api.js";
import { DIRECTIONS, dofLabel, pairAt } from "./dofs.js";
import { state, on, decoderPath, setParams } from "./state.js";
import { settled } from "./tune.js";
import { $, fmt, guarded, h, progressLine } from "./ui.js";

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
  if (before || after) {
    for (const [key, title, digits] of [["intended_rmse", "Intended RMSE", 3], ["unintended_rmse", "Unintended RMSE", 3], ["hold_s", "Hold (s)", 2]]) {
      rows.push(h("tr", { class: "metric-row", dataset: { metric: key } },
        h("th", { scope: "row", colspan: 2 }, title),
        h("td", { class: "num", colspan: 2 }, `${fmt(before && before[key], digits)} → ${fmt(after && after[key], digits)}`),
        h("td", { class: "muted", colspan: 2 }, kf && kf !== before ? `plain KF ${fmt(kf[key], digits)}` : "")));
    }
  }
  body.replaceChildren(...rows);
  const caption = $("#optimise-table caption");
  const took = Number.isFinite(result.timing_s) ? ` in ${result.timing_s.toFixed(2)} s` : "";
  caption.textContent = `Before and after optimisation (${result.mode || "per_dof"}${took})`;
  box.hidden = false;
}

async function optimise(button) {
  const bar = progressLine("optimise");
  const mode = document.querySelector('input[name="optimise-mode"]:checked').value;
  await guarded(button, "optimise-error", async () => {
    if (!state.decoderId) throw new Error("Train or pick a decoder first.");
    proposal = null;
    renderProposal();
    bar.show(0, "queued");
    try {
      await settled();
      const protocol = $("#optimise-protocol").value;
      const job = await post(decoderPath("/optimize"), protocol ? { mode, protocol } : { mode });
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
 * parameter version (POST .../params/apply; audited with source "optimiser"). */
export async function applyJobResult(jobId, point = undefined) {
  await settled();
  const body = point === undefined ? { job: jobId } : { job: jobId, point };
  const answer = await post(decoderPath("/params/apply"), body);
  if (answer && answer.dofs) setParams(answer, "apply");
  return answer;
}

async function apply(button) {
  await guarded(button, "optimise-error", async () => {
    if (!proposal) return;
    await applyJobResult(proposal.job.id);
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
