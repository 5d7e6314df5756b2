// The hand-matching task (issue 6 §5): start it on the running loop, follow it, and show the
// scores per condition (intended RMSE, unintended RMSE, hold duration).

import { get, post } from "./api.js";
import { readField } from "./limits.js";
import { sessionById, state } from "./state.js";
import { $, fmt, guarded, h, progressLine, showError } from "./ui.js";

const TITLES = { kf: "plain KF", current: "current parameters", mkf: "default MKF" };

function readForm() {
  const num = (id) => {
    const field = readField($(id));
    if (!field.ok) throw new Error(field.message);
    return field.value;
  };
  const body = {
    decoder: state.decoderId,
    trials: num("#task-trials"),
    duration_s: num("#task-duration"),
    rest_s: num("#task-rest"),
    target: num("#task-target"),
    window: num("#task-window"),
    conditions: Array.from(document.querySelectorAll('input[name="task-condition"]:checked')).map((c) => c.value),
  };
  if (!body.decoder) throw new Error("Train or pick a decoder first.");
  body.clock = $("#task-clock").value;
  if ($("#task-movements").value === "session") {
    const session = state.decoder && sessionById(state.decoder.session);
    if (!session || !session.movements || !session.movements.length) {
      throw new Error("Movements: this decoder's training session is not in the store; use the paper's 16.");
    }
    body.movements = session.movements.filter((m) => m && m !== "rest");
  }
  if (!body.conditions.length) throw new Error("Conditions: tick at least one.");
  return body;
}

/** Per condition {n, intended_rmse, unintended_rmse, hold_s}, from a summary or from the trials. */
export function summarise(report) {
  if (report.result && typeof report.result === "object") report = report.result;
  const summary = report.conditions || report.summary || report.per_condition;
  if (summary && !Array.isArray(summary) && typeof summary === "object") return summary;
  const trials = report.trials || [];
  const by = {};
  for (const t of trials) {
    const c = t.condition;
    if (!by[c]) by[c] = { n: 0, intended_rmse: 0, unintended_rmse: 0, hold_s: 0, _ni: 0, _nu: 0 };
    const b = by[c];
    b.n += 1;
    if (Number.isFinite(t.intended_rmse)) { b.intended_rmse += t.intended_rmse; b._ni += 1; }
    if (Number.isFinite(t.unintended_rmse)) { b.unintended_rmse += t.unintended_rmse; b._nu += 1; }
    if (Number.isFinite(t.hold_s)) b.hold_s += t.hold_s;
  }
  for (const b of Object.values(by)) {
    b.intended_rmse = b._ni ? b.intended_rmse / b._ni : null;
    b.unintended_rmse = b._nu ? b.unintended_rmse / b._nu : null;
    b.hold_s = b.n ? b.hold_s / b.n : null;
  }
  return by;
}

function renderScores(report) {
  const table = $("#task-table");
  const summary = summarise(report);
  const rows = Object.entries(summary).map(([cond, m]) =>
    h("tr", { dataset: { condition: cond } },
      h("th", { scope: "row" }, TITLES[cond] || cond),
      h("td", { class: "num" }, m.n ?? m.trials ?? m.n_trials ?? "—"),
      h("td", { class: "num" }, fmt(m.intended_rmse)),
      h("td", { class: "num" }, fmt(m.unintended_rmse)),
      h("td", { class: "num" }, fmt(m.hold_s, 2))));
  $("#task-table tbody").replaceChildren(...rows);
  table.hidden = rows.length === 0;
}

async function run(button) {
  const bar = progressLine("task");
  await guarded(button, "task-error", async () => {
    const body = readForm();
    $("#task-table").hidden = true;
    bar.show(0, "starting");
    try {
      let report = await post("/api/live/task", body);
      const id = report.id;
      // Scores come only at the end: while it runs nothing tells which condition is on.
      while (report.state === "running" || report.state === "queued") {
        bar.show(report.progress ?? 0, `${report.n_trials ?? "?"} trials, ${Math.round(report.duration_s ?? 0)} s${report.clock === "virtual" ? " of simulated time" : ""}`);
        await new Promise((r) => setTimeout(r, 500));
        report = await get(`/api/live/task/${encodeURIComponent(id)}`);
      }
      if (report.state !== "done") throw new Error(`The task ${report.state}${report.error ? `: ${report.error}` : "."}`);
      renderScores(report);
    } finally {
      bar.hide();
    }
  });
}

export function setupTask() {
  $("#task-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    run($("#task-button")).catch((err) => showError("task-error", err));
  });
}
