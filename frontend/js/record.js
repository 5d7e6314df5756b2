// Record view: a cued recording of the training session (docs/clinician-guide.md, "Record
// the training session"). The viser hand (and the participant's page, /patient) plays the
// cue; this view starts the recording (POST /api/recordings) on the source of the signal
// check, follows it (GET /api/recordings/{id}, twice a second), pauses, resumes, redoes the
// last trial or cancels it, and when it is stored offers the next step: train on it, or
// recalibrate (train keeping a decoder's parameters) and compare old and new on the new
// recording's test trials (GET /api/sessions/{id}/comparison).

import { followJob, get, post } from "./api.js";
import { MOVEMENTS, movementWords, phaseWords } from "./cue_words.js";
import { refreshDecoders, refreshSessions, on, selectDecoder, state } from "./state.js";
import { decoderLabel } from "./train.js";
import { signals, refresh as refreshSignals, sourceBody } from "./signals.js";
import { limits } from "./limits.js";
import { $, clearError, fmt, guarded, h, progressLine, showError } from "./ui.js";

const POLL_MS = 500;

export const record = { current: null, timer: null, sessionId: null };
window.handtuneRecord = record; // for tests and scripts

function number(id, name, { integer = false } = {}) {
  const text = $(id).value.trim();
  const value = integer ? Number.parseInt(text, 10) : Number.parseFloat(text);
  if (!Number.isFinite(value) || value < 0 || (integer && String(value) !== text)) {
    throw new Error(`${name}: enter a ${integer ? "whole " : ""}number (got “${text}”).`);
  }
  return value;
}

/** The training session's phases as the server's defaults (GET /api/limits, "record": the
 * simulator's and the API's one set), in the fields the clinician has not changed. */
function fillDefaults() {
  const defaults = limits.record || {};
  for (const [id, key] of [["#record-trials", "trials"], ["#record-hold", "hold_s"], ["#record-rest", "rest_s"], ["#record-ramp", "ramp_s"]]) {
    const input = $(id);
    const value = defaults[key] && defaults[key].default;
    if (value !== undefined && input.value === input.defaultValue) input.value = input.defaultValue = String(value);
  }
}

function requestBody() {
  const movements = [...document.querySelectorAll('#record-movements input[type="checkbox"]')]
    .filter((box) => box.checked).map((box) => box.value);
  if (!movements.length) throw new Error("Movements: tick at least one.");
  const running = signals.status && signals.status.state === "running" && signals.status.source;
  const source = running ? sourceOfStatus(signals.status.source) : sourceBody();
  const body = {
    source,
    movements,
    trials: number("#record-trials", "Trials per movement", { integer: true }),
    hold_s: number("#record-hold", "Hold"),
    rest_s: number("#record-rest", "Rest"),
    ramp_s: number("#record-ramp", "Ramp"),
    order: $("#record-order").value,
    clock: $("#record-clock").value,
  };
  const participant = $("#record-participant").value.trim();
  if (participant) body.participant = participant;
  const notes = $("#record-notes").value.trim();
  if (notes) body.notes = notes;
  if ($("#record-append").value) body.append_to = $("#record-append").value;
  return body;
}

/** The request's source from GET /api/signals's description of the monitored one. */
function sourceOfStatus(src) {
  const out = { kind: src.kind };
  for (const key of ["name", "type", "session", "preset", "seed", "stream_seed", "reaction_ticks", "correction", "integral"]) {
    if (src[key] !== undefined && src[key] !== null) out[key] = src[key];
  }
  if (out.kind === "lsl" && src.stream && !out.name && !out.type) out.name = src.stream;
  return out;
}

function renderSourceText() {
  const s = signals.status;
  const el = $("#record-source-text");
  if (s && s.state === "running" && s.source) {
    el.textContent = `Source: the one being checked (${s.source.kind}${s.source.type ? ` type ${s.source.type}` : ""}${s.source.name ? ` name ${s.source.name}` : ""}${s.source.preset ? ` ${s.source.preset} #${s.source.seed}` : ""}).`;
    const excluded = s.channels.filter((c) => c.excluded).map((c) => c.name);
    $("#record-excluded").textContent = excluded.length
      ? `Excluded (training skips them): ${excluded.join(", ")}.`
      : "No channel excluded.";
  } else {
    el.textContent = "No signal check runs: the recording uses the source chosen in Signals (start the check there first to see the channels).";
    $("#record-excluded").textContent = "";
  }
}

function renderAppendOptions() {
  const select = $("#record-append");
  const keep = select.value;
  select.replaceChildren(h("option", { value: "" }, "— a new session —"),
    ...state.sessions.map((s) => h("option", { value: s.id }, `${s.participant || s.id} · ${s.n_trials} trials`)));
  if (keep) select.value = keep;
}

function renderRecalibrateOptions() {
  const select = $("#record-recalibrate-from");
  select.replaceChildren(...state.decoders.map((d) => h("option", { value: d.id }, decoderLabel(d))));
  if (state.decoderId) select.value = state.decoderId;
  $("#record-recalibrate").disabled = !state.decoders.length;
}

function renderRun(r) {
  record.current = r;
  const card = $("#record-run");
  card.hidden = !r;
  if (!r) return;
  const active = r.state === "running" && r.phase !== "saving";
  $("#record-title").textContent = `Recording ${r.id}`;
  $("#record-state").textContent = r.state;
  $("#record-state").classList.toggle("on", r.state === "running");
  $("#record-trial-text").textContent = `trial ${r.trial} of ${r.n_trials}`;
  $("#record-movement").textContent = movementWords(r.movement);
  let countdown = "";
  if (r.phase === "rest" || r.phase === "settling") {
    if (Number.isFinite(r.starts_in_s)) countdown = `next: ${movementWords(r.movement)} in ${fmt(r.starts_in_s, 1)} s`;
  } else if (Number.isFinite(r.phase_left_s) && r.phase_left_s > 0) {
    countdown = `${fmt(r.phase_left_s, 1)} s`;
  }
  $("#record-phase").textContent = phaseWords(r.phase);
  $("#record-countdown").textContent = countdown;
  progressLine("record").show(r.progress, `${r.trials_done} of ${r.n_trials} trials kept${r.redos ? ` · ${r.redos} redone` : ""}${r.pauses ? ` · ${r.pauses} paused` : ""}`);
  const paused = r.phase === "paused";
  $("#record-controls").hidden = !active;
  $("#record-pause").hidden = paused;
  $("#record-resume").hidden = !paused;
  // Paused by the source checks: say why; resume waits until the source can be recorded from.
  const reason = paused && r.reason ? r.reason : null;
  $("#record-reason").hidden = !reason;
  $("#record-reason").textContent = reason
    ? `Paused by the source: ${reason.message}. The trial in progress was thrown away; redo the last kept trial, resume, or cancel.${r.resume_blocked ? ` Resume waits: ${r.resume_blocked}.` : ""}`
    : "";
  $("#record-resume").disabled = Boolean(paused && r.resume_blocked);
  $("#record-resume").title = paused && r.resume_blocked ? `cannot resume: ${r.resume_blocked}` : "";
  $("#record-start").disabled = r.state === "running";
  const done = r.state === "done";
  $("#record-done").hidden = !done;
  if (r.error) showError("record-run-error", new Error(r.error));
  else clearError("record-run-error");
  if (done) {
    record.sessionId = r.session;
    $("#record-done-text").textContent = `Stored as session ${r.session}: ${r.trials_done} trials (${r.redos} redone, ${r.discarded_frames} frames thrown away).`;
  } else if (r.state === "cancelled") {
    $("#record-phase").textContent = "cancelled: nothing was kept";
  }
}

async function poll() {
  const r = record.current;
  if (!r) return;
  try {
    const next = await get(`/api/recordings/${encodeURIComponent(r.id)}`);
    const justDone = next.state === "done" && r.state !== "done";
    renderRun(next);
    if (justDone) await refreshSessions();
    if (next.state !== "running") stopPolling();
  } catch (err) {
    showError("record-run-error", err);
  }
}

function startPolling() {
  stopPolling();
  record.timer = setInterval(poll, POLL_MS);
}

function stopPolling() {
  if (record.timer) clearInterval(record.timer);
  record.timer = null;
}

function command(name) {
  return (ev) => guarded(ev.currentTarget, "record-run-error", async () => {
    renderRun(await post(`/api/recordings/${encodeURIComponent(record.current.id)}/${name}`, {}));
  });
}

async function train(body) {
  const line = progressLine("recal");
  const job = await post(`/api/sessions/${encodeURIComponent(record.sessionId)}/decoders`, body);
  const done = await followJob(job, (j) => line.show(j.progress, j.message || j.state));
  line.hide();
  await refreshDecoders();
  return done.result.decoder;
}

async function recalibrate() {
  const old = $("#record-recalibrate-from").value;
  if (!old) throw new Error("Recalibrate: pick the decoder whose parameters to keep.");
  const fresh = await train({ parameters_from: old });
  const cmp = await get(`/api/sessions/${encodeURIComponent(record.sessionId)}/comparison?decoders=${encodeURIComponent(old)},${encodeURIComponent(fresh)}`);
  const table = $("#record-compare");
  table.hidden = false;
  table.querySelector("tbody").replaceChildren(...cmp.decoders.map((d) => h("tr", {},
    h("th", { scope: "row" }, `${d.id === old ? "old" : "new"} · ${d.id.slice(0, 12)}`),
    h("td", { class: "num" }, fmt(d.kf.intended_rmse)), h("td", { class: "num" }, fmt(d.kf.unintended_rmse)),
    h("td", { class: "num" }, fmt(d.current.intended_rmse)), h("td", { class: "num" }, fmt(d.current.unintended_rmse)))));
  await selectDecoder(fresh);
}

function renderMovements() {
  const box = $("#record-movements");
  box.append(...MOVEMENTS.map((m) => h("label", {}, h("input", { type: "checkbox", value: m, checked: true }), ` ${movementWords(m)}`)));
}

export function setupRecord() {
  renderMovements();
  on("sessions", renderAppendOptions);
  on("decoders", renderRecalibrateOptions);
  on("decoder", renderRecalibrateOptions);
  on("view", async (view) => {
    if (view !== "record") return;
    fillDefaults();
    await refreshSignals();
    renderSourceText();
    if (!record.current) {
      try {
        const current = await get("/api/recordings/current");
        renderRun(current);
        if (current.state === "running") startPolling();
      } catch {
        /* none yet */
      }
    }
  });
  $("#record-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    guarded($("#record-start"), "record-error", async () => {
      renderRun(await post("/api/recordings", requestBody()));
      startPolling();
    });
  });
  $("#record-pause").addEventListener("click", command("pause"));
  $("#record-resume").addEventListener("click", command("resume"));
  $("#record-redo").addEventListener("click", command("redo"));
  $("#record-cancel").addEventListener("click", command("cancel"));
  $("#record-train").addEventListener("click", () => {
    // "Train on it": the session just recorded, not the one the Train view had picked before
    if (record.sessionId) $("#train-session").value = record.sessionId;
    location.hash = "#train";
  });
  $("#record-recalibrate").addEventListener("click", (ev) =>
    guarded(ev.currentTarget, "record-run-error", recalibrate));
}
