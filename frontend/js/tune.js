// Tune view: one row per DOF — threshold and gain per direction (range + number, labelled,
// keyboard-operable), position/velocity mode, enable switch. One gesture is one version (issue
// 27): every step of a drag, a burst of arrow-key presses or typing goes to the live loop at
// once (POST …/params/{dof}/preview, nothing stored), so the hand and the traces follow each
// step; the gesture is one PATCH of that DOF once it settles (SETTLE_MS quiet, the pointer let
// go, the control left, Enter in the box). Reset to defaults reverts to the trained version.
// Below the directions, a collapsed "stages" line per DOF opens the output stages the server
// describes (GET /api/limits, params.stage_registry; no stage is named here): a box per number
// stage with its limits, "off" for a stage that can be null, a DOF picker for a link. A stage
// value is a typed value: checked against the server's limits, then one PATCH at once.

import { get, patch, post } from "./api.js";
import { BOUNDS, DIRECTIONS, FIELDS, dofLabel } from "./dofs.js";
import { describeLimit, limits, markField, parseNumber, stageRegistry, withinLimit } from "./limits.js";
import { NoReason, askReason, sessionReason, startEditing } from "./reason.js";
import { state, on, emit, decoderPath, setParams, reloadParams } from "./state.js";
import { $, clearError, confirmAction, guarded, h, showError } from "./ui.js";

const SETTLE_MS = 700; // quiet this long after the last step: the gesture is over

/** Per DOF: {timer, pending: partial body, sent: the body of the PATCH on its way,
 * inflight: Promise|null, previewing: Promise|null, again: another preview is due} */
const queues = new Map();

const dofPath = (decoder, dof, suffix = "") =>
  `/api/decoders/${encodeURIComponent(decoder)}/params/${encodeURIComponent(dof)}${suffix}`;

const controlId = (dof, field, dir, kind) => `${field}-${dof}-${dir}${kind === "number" ? "-number" : ""}`;

function clamp(field, value) {
  const b = BOUNDS[field];
  return Math.min(b.max, Math.max(b.min, value));
}

/** One pair of range + number inputs for (dof, field, direction), kept in step. */
function parameterControl(dofName, field, dir) {
  const b = BOUNDS[field];
  const label = dofLabel(dofName);
  const name = `${label.title.split(" (")[0]} — ${label[dir]} ${field}`;
  const rangeId = controlId(dofName, field, dir, "range");
  const numberId = controlId(dofName, field, dir, "number");
  const range = h("input", {
    type: "range", id: rangeId, min: b.min, max: b.max, step: b.step,
    dataset: { dof: dofName, field, dir }, "aria-label": name,
  });
  const number = h("input", {
    type: "text", id: numberId, inputmode: "decimal",
    dataset: { dof: dofName, field, dir }, "aria-label": `${name} (value)`,
  });
  range.addEventListener("input", () => {
    number.value = Number(range.value).toFixed(b.digits);
    schedule(dofName, { [field]: { [dir]: Number(range.value) } });
  });
  // A drag ends when the pointer lets go: commit now. A key press also fires "change", but
  // the next press may follow: that gesture ends after SETTLE_MS, or when the slider is left.
  range.addEventListener("pointerdown", () => { range.dataset.dragging = "1"; });
  range.addEventListener("change", () => {
    if (range.dataset.dragging) schedule(dofName, {}, 0);
    delete range.dataset.dragging;
  });
  range.addEventListener("blur", () => { if (queues.get(dofName)?.timer) schedule(dofName, {}, 0); });
  const errorId = `dof-${dofName}-error`;
  const limit = () => limits.params[field];
  number.addEventListener("input", () => {
    const value = parseNumber(number.value);
    markField(number, withinLimit(value, limit()) ? "" : `${name}: enter ${describeLimit(limit())}.`);
  });
  number.addEventListener("change", () => {
    const value = parseNumber(number.value);
    if (!withinLimit(value, limit())) {
      const typed = number.value.trim() ? ` (you typed ${number.value.trim()})` : "";
      showError(errorId, new Error(`${name}: enter ${describeLimit(limit())}${typed}. The value in use stays ${range.value}.`));
      return;
    }
    clearError(errorId);
    markField(number, "");
    range.value = String(value);
    schedule(dofName, { [field]: { [dir]: value } }, 0); // typed and committed: send at once
  });
  // An invalid entry never stays in the box: on blur it shows the value in use again.
  number.addEventListener("blur", () => {
    if (!withinLimit(parseNumber(number.value), limit())) {
      number.value = Number(range.value).toFixed(b.digits);
      markField(number, "");
    }
  });
  return h(
    "span",
    { class: `param param-${field}` },
    h("label", { for: rangeId, class: "param-label" }, field === "threshold" ? "threshold" : "gain"),
    range,
    number,
  );
}

const stageId = (dof, stage, suffix = "") => `stage-${dof}-${stage}${suffix}`;

/** A stage value as typed or shown: up to 6 significant digits, no trailing zeros. */
const short = (value) => String(Number(Number(value).toPrecision(6)));

/** Whether a stage's value does something (not null, not its off value). */
function stageOn(stage, value) {
  if (value === null || value === undefined) return false;
  const off = stage.kind === "number" && "off" in stage ? stage.off : stage.default;
  return value !== off && value !== (stage.default ?? null);
}

/** "stages: latch C 12, dominate 2.1" (the server's short headings) or "stages: off". */
function stagesSummary(dof) {
  const on = stageRegistry().filter((s) => stageOn(s, dof[s.name])).map((s) =>
    `${s.heading || s.name} ${s.kind === "dof" ? dofLabel(dof[s.name]).title.split(" (")[0] : short(dof[s.name])}`);
  return `stages: ${on.length ? on.join(", ") : "off"}`;
}

/** One number stage: its box (limits from the server, data-limit="params.<name>"), and for a
 * stage that can be null an "off" checkbox; an empty box is off too. */
function numberStage(dofName, stage, name) {
  const id = stageId(dofName, stage.name);
  const limit = () => ({ type: "number", ...limits.params[stage.name] });
  const allowed = () => `${describeLimit(limit())}${stage.nullable ? ", or empty for off" : ""}`;
  const box = h("input", {
    type: "text", id, inputmode: "decimal", class: "stage-value",
    dataset: { dof: dofName, stage: stage.name, limit: `params.${stage.name}` },
    "aria-label": `${name} — ${stage.label}`, "aria-description": allowed(),
    placeholder: stage.nullable ? "off" : "",
  });
  const off = stage.nullable ? h("input", {
    type: "checkbox", id: stageId(dofName, stage.name, "-off"), dataset: { dof: dofName, stage: stage.name },
  }) : null;
  const inUse = () => {
    const dof = state.params && state.params.dofs.find((d) => d.name === dofName);
    return dof ? dof[stage.name] ?? null : null;
  };
  const errorId = `dof-${dofName}-error`;
  const refused = (value) => {
    if (stage.nullable && box.value.trim() === "") return "";
    return withinLimit(value, limit()) ? "" : `${name} — ${stage.label}: enter ${allowed()}.`;
  };
  box.addEventListener("input", () => markField(box, refused(parseNumber(box.value))));
  box.addEventListener("change", () => {
    const typed = box.value.trim();
    if (stage.nullable && typed === "") {
      markField(box, "");
      clearError(errorId);
      if (inUse() !== null) schedule(dofName, { [stage.name]: null }, 0);
      if (off) off.checked = true;
      return;
    }
    const value = parseNumber(typed);
    const message = refused(value);
    if (message) {
      const held = inUse();
      showError(errorId, new Error(`${message.replace(/\.$/, "")} (you typed ${typed}). The value in use stays ${held === null ? "off" : short(held)}.`));
      return;
    }
    clearError(errorId);
    markField(box, "");
    if (off) off.checked = false;
    schedule(dofName, { [stage.name]: value }, 0); // typed and committed: send at once
  });
  // An invalid entry never stays in the box: on blur it shows the value in use again.
  box.addEventListener("blur", () => {
    if (!refused(parseNumber(box.value))) return;
    const held = inUse();
    box.value = held === null ? "" : short(held);
    if (off) off.checked = held === null;
    markField(box, "");
  });
  if (off) {
    off.addEventListener("change", () => {
      if (off.checked) {
        box.value = "";
        markField(box, "");
        clearError(errorId);
        schedule(dofName, { [stage.name]: null }, 0);
      } else if (box.value.trim() === "") {
        // On needs a value: the box asks for one; left empty, the stage stays off.
        box.focus();
        markField(box, `${name} — ${stage.label}: type ${describeLimit(limit())} to switch it on.`);
        box.addEventListener("blur", () => { if (box.value.trim() === "") { off.checked = true; markField(box, ""); } }, { once: true });
      }
    });
  }
  return [box, off && h("label", { class: "stage-off", for: off.id }, off, " off")];
}

/** A stage whose value names another DOF: a picker of the other DOFs, or none. */
function dofStage(dofName, stage, name, names) {
  const select = h("select", {
    id: stageId(dofName, stage.name), class: "stage-value", dataset: { dof: dofName, stage: stage.name },
    "aria-label": `${name} — ${stage.label}`,
    onchange: (ev) => schedule(dofName, { [stage.name]: ev.currentTarget.value || null }, 0),
  },
  h("option", { value: "" }, "none"),
  ...names.filter((n) => n !== dofName).map((n) => h("option", { value: n }, dofLabel(n).title.split(" (")[0])));
  return [select];
}

/** The DOF's output stages, collapsed to one line that says which are on. */
function stagesBlock(dofName, names) {
  const registry = stageRegistry();
  if (!registry.length) return null;
  const name = dofLabel(dofName).title.split(" (")[0];
  const items = registry.map((stage) => {
    const controls = stage.kind === "dof" ? dofStage(dofName, stage, name, names) : numberStage(dofName, stage, name, names);
    return h("span", { class: "stage", title: stage.description },
      h("label", { for: stageId(dofName, stage.name), class: "stage-label" }, stage.label),
      ...controls);
  });
  return h("details", { class: "dof-stages", id: stageId(dofName, "all") },
    h("summary", { title: "Output stages of this DOF: open to see and set them" },
      h("span", { id: stageId(dofName, "all", "-summary") }, "stages: off")),
    h("div", { class: "stage-grid" }, ...items));
}

/** Write the stage values in use into the controls (a control being edited keeps its text). */
function fillStages(dof) {
  for (const stage of stageRegistry()) {
    const control = document.getElementById(stageId(dof.name, stage.name));
    if (!control) continue;
    const value = dof[stage.name] ?? null;
    if (document.activeElement !== control) {
      control.value = value === null ? "" : stage.kind === "dof" ? value : short(value);
      if (control.tagName === "INPUT") markField(control, "");
    }
    const off = document.getElementById(stageId(dof.name, stage.name, "-off"));
    if (off && document.activeElement !== control) off.checked = value === null;
  }
  const summary = document.getElementById(stageId(dof.name, "all", "-summary"));
  if (summary) summary.textContent = stagesSummary(dof);
}

function dofRow(dof, names) {
  const label = dofLabel(dof.name);
  const name = dof.name;
  const modeName = `mode-${name}`;
  const enabled = h("input", {
    type: "checkbox", role: "switch", id: `enabled-${name}`, dataset: { dof: name },
    onchange: (ev) => schedule(name, { enabled: ev.currentTarget.checked }, 0),
  });
  const modes = ((limits.params && limits.params.modes) || ["position", "velocity"]).map((mode) =>
    h("label", { class: "seg" },
      h("input", {
        type: "radio", name: modeName, value: mode, id: `mode-${name}-${mode}`,
        onchange: (ev) => ev.currentTarget.checked && schedule(name, { mode }, 0),
      }),
      h("span", {}, mode)),
  );
  const lines = DIRECTIONS.map((dir) =>
    h("div", { class: "dir-line" },
      h("span", { class: "dir-name" }, h("span", { "aria-hidden": "true" }, dir === "pos" ? "+ " : "− "), label[dir]),
      ...FIELDS.map((field) => parameterControl(name, field, dir))),
  );
  return h(
    "fieldset",
    { class: "dof-row", id: `dof-${name}`, dataset: { dof: name } },
    h("legend", { class: "sr-only" }, `${label.title} (${name})`),
    h("div", { class: "dof-head" },
      h("span", { class: "dof-title", "aria-hidden": "true" }, label.title, h("code", { class: "muted small" }, ` ${name}`)),
      h("label", { class: "switch", for: `enabled-${name}` }, enabled, h("span", {}, "enabled")),
      h("fieldset", { class: "segmented" }, h("legend", { class: "sr-only" }, `${label.title} control mode`), ...modes)),
    ...lines,
    stagesBlock(name, names),
    h("p", { class: "error", id: `dof-${name}-error`, role: "alert", hidden: true }),
  );
}

/** Write server values into the controls, except those with an edit still on its way. */
function fillRow(dof) {
  const q = queues.get(dof.name);
  const busy = q && (q.timer || q.inflight || Object.keys(q.pending).length);
  const row = document.getElementById(`dof-${dof.name}`);
  if (!row) return;
  row.classList.toggle("disabled", !dof.enabled);
  if (busy) return;
  for (const field of FIELDS) {
    for (const dir of DIRECTIONS) {
      const value = dof[field] ? Number(dof[field][dir]) : NaN;
      const range = document.getElementById(controlId(dof.name, field, dir, "range"));
      const number = document.getElementById(controlId(dof.name, field, dir, "number"));
      if (!Number.isFinite(value)) continue;
      if (document.activeElement !== range) range.value = String(clamp(field, value));
      if (document.activeElement !== number) number.value = value.toFixed(BOUNDS[field].digits);
    }
  }
  document.getElementById(`enabled-${dof.name}`).checked = Boolean(dof.enabled);
  const radio = document.getElementById(`mode-${dof.name}-${dof.mode}`) || document.getElementById(`mode-${dof.name}-position`);
  if (radio) radio.checked = true;
  fillStages(dof);
}

function render({ params }) {
  const rows = $("#dof-rows");
  const has = Boolean(state.decoderId && params && params.dofs);
  $("#tune-empty").hidden = Boolean(state.decoderId);
  $("#reset-defaults").disabled = !has;
  $("#tune-version").textContent = has ? `parameter version ${params.version}` : "";
  if (!has) {
    rows.replaceChildren();
    return;
  }
  const names = params.dofs.map((d) => d.name).join(",");
  if (rows.dataset.names !== names || rows.dataset.decoder !== state.decoderId) {
    // Another decoder: a gesture still settling on the one before is stored now, not lost.
    for (const [name, q] of queues) {
      if (q.timer) { clearTimeout(q.timer); q.timer = null; flush(name); }
    }
    queues.clear();
    const all = params.dofs.map((d) => d.name);
    rows.replaceChildren(...params.dofs.map((d) => dofRow(d, all)));
    rows.dataset.names = names;
    rows.dataset.decoder = state.decoderId;
  }
  params.dofs.forEach(fillRow);
}

function merge(into, partial) {
  for (const [key, value] of Object.entries(partial)) {
    if (value && typeof value === "object") into[key] = { ...(into[key] || {}), ...value };
    else into[key] = value;
  }
  return into;
}

/** Queue a partial change of one DOF: the hand takes it at once (a preview), and it is stored
 * as a version after ``delay`` ms of quiet (SETTLE_MS within a gesture, 0 when it ended). */
function schedule(dofName, partial, delay = SETTLE_MS) {
  let q = queues.get(dofName);
  if (!q) {
    q = { decoder: state.decoderId, timer: null, pending: {}, sent: null, inflight: null, previewing: null, again: false };
    queues.set(dofName, q);
  }
  merge(q.pending, partial);
  if (Object.keys(partial).length && delay > 0) preview(dofName);
  clearTimeout(q.timer);
  q.timer = setTimeout(() => { q.timer = null; flush(dofName); }, delay);
}

/** What the DOF will be once its edits are stored (the stored values, then the PATCH on its
 * way, then the edits waiting), for the preview and the traces' dead-zone bands. */
function unsaved(dofName) {
  const q = queues.get(dofName);
  return merge(merge({}, (q && q.sent) || {}), (q && q.pending) || {});
}

function showPreview() {
  if (!state.params) return;
  const dofs = state.params.dofs.map((d) => {
    const change = unsaved(d.name);
    return Object.keys(change).length ? merge(merge({}, d), change) : d;
  });
  state.preview = { ...state.params, dofs, decoder: state.decoderId };
  emit("preview", state.preview);
}

/** Send the DOF's unsaved values to the live loop now, one request at a time per DOF (the
 * latest values go when the one on its way has answered). */
function preview(dofName) {
  const q = queues.get(dofName);
  showPreview();
  if (q.previewing) {
    q.again = true;
    return;
  }
  q.again = false;
  const decoder = q.decoder;
  q.previewing = post(dofPath(decoder, dofName, "/preview"), unsaved(dofName))
    .catch((err) => { if (decoder === state.decoderId) showError(`dof-${dofName}-error`, err); })
    .finally(() => {
      q.previewing = null;
      if (q.again && decoder === state.decoderId) preview(dofName);
    });
}

async function flush(dofName) {
  const q = queues.get(dofName);
  if (!q || q.inflight || !Object.keys(q.pending).length) return;
  const body = q.pending;
  q.pending = {};
  q.sent = body;
  const decoder = q.decoder; // the decoder the gesture was made on, even if another is picked now
  const errorId = `dof-${dofName}-error`;
  const path = dofPath(decoder, dofName);
  // Every PATCH carries this editing session's reason (the prefilled field, issue 15).
  // A gesture left behind by picking another decoder keeps the reason field as it stands.
  const reason = decoder === state.decoderId ? sessionReason(decoder)
    : Promise.resolve((document.getElementById("tune-reason")?.value || "").trim().slice(0, 500) || null);
  q.inflight = Promise.all([q.previewing, reason])
    .then(([, reason]) => {
      if (!reason) throw new NoReason();
      return patch(path, { ...body, reason });
    })
    .then((answer) => {
      clearError(errorId);
      if (decoder !== state.decoderId) return;
      if (answer && Array.isArray(answer.dofs)) setParams(answer, "page");
      else if (answer && answer.name && state.params) {
        // The answer is the DOF alone (with the new version): splice it into the set.
        const dofs = state.params.dofs.map((d) => (d.name === answer.name ? { ...d, ...answer } : d));
        setParams({ version: answer.version ?? state.params.version + 1, dofs }, "page");
      }
    })
    .catch(async (err) => {
      showError(errorId, err);
      // Drive the hand with what the server holds again, and show it: the edit did not take.
      q.sent = null;
      if (!Object.keys(q.pending).length) {
        await post(dofPath(decoder, dofName, "/preview"), {}).catch(() => {});
      }
      if (decoder === state.decoderId) await reloadParams("error").catch(() => {});
    })
    .finally(() => {
      q.inflight = null;
      q.sent = null;
      if (decoder === state.decoderId) showPreview();
      if (Object.keys(q.pending).length) flush(dofName);
      else if (state.params) {
        const dof = state.params.dofs.find((d) => d.name === dofName);
        if (dof && !q.timer) fillRow(dof);
      }
    });
}

/** Resolve when no DOF has an edit waiting or on its way (for tests and before a PUT). */
export async function settled() {
  for (;;) {
    const busy = [...queues.values()].filter((q) => q.timer || q.inflight || q.previewing || Object.keys(q.pending).length);
    if (!busy.length) return;
    await Promise.all(busy.map((q) => q.inflight || q.previewing || new Promise((r) => setTimeout(r, 50))));
  }
}

/** Reset to defaults = revert to the first version, the one training wrote (MKF defaults). */
async function resetDefaults(button) {
  const ok = await confirmAction("Reset to defaults?", "Every DOF goes back to the trained defaults (threshold 0.2, gain 1; uncued directions off). The change is recorded and can be reverted.", "Reset");
  if (!ok) return;
  const reason = await askReason("Reason for the reset", "reset to defaults", "The hand uses the trained defaults at once.");
  if (!reason) return;
  await guarded(button, "tune-error", async () => {
    await settled();
    const history = await get(decoderPath("/params/history"));
    const versions = (Array.isArray(history) ? history : history.versions || []).map((v) => Number(v.version)).filter(Number.isFinite);
    if (!versions.length) throw new Error("No parameter history to reset to.");
    const answer = await post(decoderPath("/params/revert"), { version: Math.min(...versions), reason });
    if (answer && answer.dofs) setParams(answer, "reset");
    else await reloadParams("reset");
  });
}

export function setupTune() {
  on("params", render);
  on("decoder", () => startEditing(state.decoderId));
  $("#reset-defaults").addEventListener("click", (ev) => resetDefaults(ev.currentTarget));
}
