// Every limit a field offers comes from the server (GET /api/limits), so the page never allows
// what the server refuses. A numeric field names its limit with data-limit="form.field"
// (e.g. "simulate.trials"); readField() reads it in the clinician's words, accepting a decimal
// comma, marks an invalid entry and, on blur, puts back the last valid value. What is wrong is
// said under the field (and why the field exists, FIELD_WORDS); a value put back on blur is
// said there too, and the next submit is refused once, so that a click on the form's button
// (which blurs the field first) never goes on silently with a value nobody typed.

import { get } from "./api.js";
import { BOUNDS } from "./dofs.js";
import { fmt, h } from "./ui.js";

/** The server's answer: {params, simulate, train, optimize, frontier, live, task}. */
export const limits = {};

/** "0,25" or "0.25" -> 0.25, "−1" (a typographic minus) -> -1; "" or anything else -> NaN. */
export function parseNumber(text) {
  const t = String(text).trim().replace(",", ".").replace(/^[\u2212\u2013]/, "-");
  return /^[+-]?(\d+\.?\d*|\.\d+)(e[+-]?\d+)?$/i.test(t) ? Number(t) : NaN;
}

/** Why each limited field exists, in the clinician's words (shown with what is wrong). */
export const FIELD_WORDS = {
  "simulate.seed": "the seed picks the simulated participant: the same seed gives the same session",
  "simulate.trials": "how many times each movement is cued",
  "simulate.hold_s": "how long each cued position is held",
  "train.channels": "how many recorded signals the decoder keeps (the paper kept 48)",
  "train.seed": "the split seed fixes which half of the trials trains the decoder",
  "task.trials": "repetitions of every movement under each condition",
  "task.duration_s": "how long each target is shown",
  "task.rest_s": "the pause at rest between targets",
  "task.target": "how far each moved DOF goes, as a fraction of its range (0.5 = half)",
  "task.window": "how close to the target counts as on target (0.05 = ±5 % of the range)",
};

function limitOf(input) {
  const [form, field] = (input.dataset.limit || "").split(".");
  return limits[form] && limits[form][field];
}

/** What a limit allows, in words: "a whole number from 1 to 8". */
export function describeLimit(limit) {
  const kind = limit.type === "integer" ? "a whole number" : "a number";
  const lo = limit.min !== undefined ? `${limit.min_exclusive ? "above" : "from"} ${limit.min}` : "";
  const hi = limit.max !== undefined ? `${limit.max_exclusive ? "below" : "up to"} ${limit.max}` : "";
  return [kind, lo, hi].filter(Boolean).join(" ");
}

/** Whether `value` keeps `limit`. */
export function withinLimit(value, limit) {
  if (!Number.isFinite(value)) return false;
  if (limit.type === "integer" && !Number.isInteger(value)) return false;
  if (limit.min !== undefined && (limit.min_exclusive ? value <= limit.min : value < limit.min)) return false;
  if (limit.max !== undefined && (limit.max_exclusive ? value >= limit.max : value > limit.max)) return false;
  return true;
}

function labelOf(input) {
  const label = input.id && document.querySelector(`label[for="${input.id}"]`);
  return (label && label.textContent.replace(/\?$/, "").trim()) || input.getAttribute("aria-label") || input.name;
}

/** Check a limited field and mark it: {ok, value, message}. */
function check(input) {
  const limit = limitOf(input);
  const value = parseNumber(input.value);
  const typed = input.value.trim();
  const allowed = limit ? describeLimit(limit) : "a number";
  const why = FIELD_WORDS[input.dataset.limit];
  let message = "";
  if (typed === "") message = `${labelOf(input)}: enter ${allowed}.`;
  else if (!Number.isFinite(value)) message = `${labelOf(input)}: "${typed}" is not a number; enter ${allowed}.`;
  else if (limit && !withinLimit(value, limit)) message = `${labelOf(input)}: enter ${allowed} (you typed ${typed}).`;
  if (message && why) message = `${message.replace(/\.$/, "")} — ${why}.`;
  markField(input, message);
  return { ok: !message, value, message, allowed, typed };
}

/**
 * Read a limited field when its form is submitted: {ok, value, message}. An invalid entry is
 * refused; so is, once, a value put back on blur (the click on the form's button blurred it).
 */
export function readField(input) {
  const reverted = input.dataset.reverted;
  if (reverted) {
    delete input.dataset.reverted;
    return { ok: false, value: parseNumber(input.value), message: `${reverted} Press again to go on with ${input.value}.` };
  }
  return check(input);
}

function messageOf(input) {
  let el = input.id ? document.getElementById(`${input.id}-msg`) : null;
  if (!el && input.id && input.parentNode) {
    el = document.createElement("p");
    el.id = `${input.id}-msg`;
    el.className = "field-msg";
    el.setAttribute("role", "alert");
    el.hidden = true;
    input.after(el);
    const described = (input.getAttribute("aria-describedby") || "").split(" ").filter(Boolean);
    input.setAttribute("aria-describedby", [...described, el.id].join(" "));
  }
  return el;
}

/** Mark a field invalid with the message (or clear the mark with ""), said under the field. */
export function markField(input, message, { reverted = false } = {}) {
  if (message) {
    input.setAttribute("aria-invalid", "true");
    input.title = message;
  } else {
    input.removeAttribute("aria-invalid");
    input.title = "";
  }
  const el = input.dataset.limit ? messageOf(input) : null;
  if (el) {
    el.textContent = message || (reverted ? input.dataset.reverted || "" : "");
    el.classList.toggle("reverted", Boolean(!message && reverted));
    el.hidden = !el.textContent;
  }
}

/** Keep a field's last valid value; on blur an invalid entry reverts to it, and says so. */
export function guardField(input, lastValid = () => input.dataset.valid) {
  input.addEventListener("focus", () => {
    delete input.dataset.reverted;
    if (check(input).ok) input.dataset.valid = input.value;
  });
  input.addEventListener("input", () => { delete input.dataset.reverted; check(input); });
  input.addEventListener("blur", () => {
    const result = check(input);
    if (!result.ok && lastValid() !== undefined) {
      input.value = lastValid();
      const typed = result.typed ? ` (you typed ${result.typed})` : "";
      input.dataset.reverted = `${labelOf(input)}: enter ${result.allowed}${typed}; the value in use, ${input.value}, was put back.`;
      markField(input, "", { reverted: true });
    } else if (result.ok) {
      input.dataset.valid = input.value;
    }
  });
}

function applyToInput(input) {
  const limit = limitOf(input);
  if (!limit) return;
  // type=number would refuse a decimal comma before we see it: the fields are text with a
  // decimal keyboard, and the limits are checked here and on the server.
  input.type = "text";
  input.inputMode = limit.type === "integer" ? "numeric" : "decimal";
  if (limit.min !== undefined) input.dataset.min = limit.min;
  if (limit.max !== undefined) input.dataset.max = limit.max;
  input.setAttribute("aria-description", `${describeLimit(limit)}`);
  input.dataset.valid = input.value;
  guardField(input);
}

/** Fetch the limits, set the parameter bounds and the forms' fields. Call once at boot. */
/** The output stages the server describes (GET /api/limits, params.stage_registry), in its order. */
export function stageRegistry() {
  return (limits.params && limits.params.stage_registry) || [];
}

/** The stages the optimiser can tune. */
export function tunableStages() {
  return stageRegistry().filter((s) => s.tunable);
}

/** One stage's description by name (a name the server does not describe: its name as label). */
export function stageInfo(name) {
  return stageRegistry().find((s) => s.name === name) || { name, label: name, heading: name, nullable: false };
}

/** One stage value in words: off (null, or a non-nullable stage at its default) or 3 digits. */
export function stageValueText(stage, value) {
  if (value === null || value === undefined) return stage.nullable ? "off" : "—";
  return fmt(value, 3);
}

function buildStageChoices() {
  const box = document.querySelector("#optimise-stages");
  if (!box) return;
  const legend = box.querySelector("legend");
  box.replaceChildren(...[legend, ...tunableStages().map((s) => h("label", {},
    h("input", { type: "checkbox", name: "optimise-stage", value: s.name }), ` ${s.label}`))].filter(Boolean));
}

export async function loadLimits() {
  Object.assign(limits, await get("/api/limits"));
  buildStageChoices();
  const { threshold, gain } = limits.params;
  BOUNDS.threshold.min = threshold.min;
  // An exclusive maximum: the slider stops one step below it.
  BOUNDS.threshold.max = threshold.max_exclusive ? +(threshold.max - BOUNDS.threshold.step).toFixed(6) : threshold.max;
  BOUNDS.gain.min = gain.min;
  BOUNDS.gain.max = gain.max_exclusive ? +(gain.max - BOUNDS.gain.step).toFixed(6) : gain.max;
  for (const input of document.querySelectorAll("input[data-limit]")) applyToInput(input);
}
