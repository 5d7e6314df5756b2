// The hand-matching task (issue 6 §5): start it on the running loop, follow it, and show the
// scores per condition (intended RMSE, unintended RMSE, hold duration).

import { get, post } from "./api.js";
import { readField } from "./limits.js";
import { on, sessionById, state } from "./state.js";
import { $, fmt, guarded, h, progressLine, showError } from "./ui.js";
import { compare, showVerdicts, verdictBox } from "./verdict.js";
import { term } from "./words.js";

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
      h("th", { scope: "row" }, cond === "kf" || cond === "mkf" ? term(cond, TITLES[cond]) : TITLES[cond] || cond),
      h("td", { class: "num" }, m.n ?? m.trials ?? m.n_trials ?? "—"),
      h("td", { class: "num" }, fmt(m.intended_rmse)),
      h("td", { class: "num" }, fmt(m.unintended_rmse)),
      h("td", { class: "num" }, fmt(m.hold_s, 2))));
  $("#task-table tbody").replaceChildren(...rows);
  table.hidden = rows.length === 0;
  $("#task-which").textContent = `Task ${report.id}, finished ${report.finished ? new Date(report.finished).toLocaleString() : "now"}` +
    `${report.clock === "virtual" ? " (simulated participant)" : ""}; ${report.n_trials ?? rows.length} trials.`;
  $("#task-results").hidden = rows.length === 0;
  renderStatistics(report);
}

/** The decoder's last finished task (GET /api/decoders/{id}/tasks), so its verdict stays on
 * the page after a reload, for every role; none: the results card is hidden. */
async function showLastTask() {
  const id = state.decoderId;
  $("#task-results").hidden = true;
  if (!id) return;
  const tasks = await get(`/api/decoders/${encodeURIComponent(id)}/tasks`);
  if (id !== state.decoderId || !Array.isArray(tasks) || !tasks.length) return;
  renderScores(tasks[tasks.length - 1]);
}

const NAMES = { kf: "plain KF", mkf: "default MKF", current: "current parameters" };
const conditionName = (c) => NAMES[c] || (/^v\d+$/.test(c) ? `parameter version ${c.slice(1)}` : c);

/** The server's statistics (result.statistics): one verdict box per pair of conditions. */
function renderStatistics(report) {
  const box = $("#task-stats");
  const result = report.result || {};
  const stats = result.statistics;
  if (!stats) {
    box.hidden = true;
    return;
  }
  const pairs = new Map();
  for (const v of stats.verdicts || []) {
    const key = `${v.a}|${v.b}`;
    if (!pairs.has(key)) pairs.set(key, []);
    pairs.get(key).push({
      ...v,
      name: { intended_rmse: "intended movement", unintended_rmse: "cross-talk", hold_s: "hold time" }[v.metric],
      glossary: { intended_rmse: "intended", unintended_rmse: "crosstalk", hold_s: "hold" }[v.metric],
    });
  }
  showVerdicts("task-verdict", [...pairs.entries()].map(([key, verdicts]) => {
    const [a, b] = key.split("|");
    return verdictBox(`In the task: ${conditionName(b)} against the ${conditionName(a)}`, verdicts, {
      id: `task-verdict-${a}-${b}`,
      note: "\u201cbetter\u201d or \u201cworse\u201d only where the difference is significant (p < 0.05 after the adjustment); otherwise \u201cno clear difference\u201d.",
    });
  }));
  $("#task-method").replaceChildren("Statistics, as in the paper: outliers removed, ", term("kruskal"),
    " over the conditions, then ", term("ranksum"), " per pair; ", term("pvalue"), " values adjusted by Dunn–Šidák.");
  $("#task-csv").href = `/api/live/task/${encodeURIComponent(report.id)}/csv`;
  $("#task-csv").setAttribute("download", `task-${report.id}.csv`);
  box.hidden = false;
  interpret(report).catch(() => { /* the offline score is a bonus: no error for it */ });
}

/** When the task contradicts the offline score (current against the plain KF), say so and why. */
async function interpret(report) {
  const note = $("#task-interpretation");
  note.hidden = true;
  delete note.dataset.state; // "clash" or "agrees" once the offline score has been compared
  const stats = report.result.statistics;
  // The server's verdict, as the boxes above show it: "no clear difference" never clashes.
  const inTask = (stats.verdicts || []).filter((v) => v.a === "kf" && v.b === "current" && (v.verdict === "better" || v.verdict === "worse"));
  if (!inTask.length || !report.decoder) {
    note.dataset.state = "agrees";
    return;
  }
  const offline = await get(`/api/decoders/${encodeURIComponent(report.decoder)}/evaluation?params=current&max_points=10`);
  const off = Object.fromEntries(compare(offline.kf, offline.current).map((v) => [v.metric, v]));
  const clash = inTask.filter((v) => {
    const o = off[v.metric];
    return o && (o.verdict === "better" || o.verdict === "worse") && o.verdict !== v.verdict;
  });
  note.dataset.state = clash.length ? "clash" : "agrees";
  if (!clash.length) return;
  note.textContent = `The task disagrees with the offline score of the current parameters against the plain KF on ${clash.map((v) => `${off[v.metric].name} (offline ${off[v.metric].verdict}, in the task ${v.verdict})`).join("; ")}. ` +
    "Offline, recorded trials are replayed and the participant cannot react to the hand; in the task the participant sees the hand and corrects. " +
    "For what the participant will live with, trust the task; where intended movement suffers, try a smaller threshold or a larger gain, or another point of the trade-off.";
  note.hidden = false;
}

async function run(button) {
  const bar = progressLine("task");
  await guarded(button, "task-error", async () => {
    const body = readForm();
    $("#task-results").hidden = true;
    $("#task-table").hidden = true;
    $("#task-stats").hidden = true;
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
  on("decoder", () => showLastTask().catch((err) => showError("task-error", err)));
  $("#task-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    run($("#task-button")).catch((err) => showError("task-error", err));
  });
}
