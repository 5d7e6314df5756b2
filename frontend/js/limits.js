// Every limit a field offers comes from the server (GET /api/limits), so the page never allows
// what the server refuses. A numeric field names its limit with data-limit="form.field"
// (e.g. "simulate.trials"); readField() reads it in the clinician's words, accepting a decimal
// comma, marks an invalid entry and, on blur, puts back the last valid value.

import { get } from "./api.js";
import { BOUNDS } from "./dofs.js";

/** The server's answer: {params, simulate, train, optimize, frontier, live, task}. */
export const limits = {};

/** "0,25" or "0.25" -> 0.25; "" or anything else -> NaN. */
export function parseNumber(text) {
  const t = String(text).trim().replace(",", ".");
  return /^[+-]?(\d+\.?\d*|\.\d+)(e[+-]?\d+)?$/i.test(t) ? Number(t) : NaN;
}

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
  return (label && label.textContent.trim()) || input.getAttribute("aria-label") || input.name;
}

/**
 * Read a limited field: {ok, value, message}. An invalid entry is marked (aria-invalid and the
 * message as its title) until it is corrected or blurred.
 */
export function readField(input) {
  const limit = limitOf(input);
  const value = parseNumber(input.value);
  let message = "";
  if (input.value.trim() === "") message = `${labelOf(input)}: enter ${limit ? describeLimit(limit) : "a number"}.`;
  else if (!Number.isFinite(value)) message = `${labelOf(input)}: "${input.value}" is not a number.`;
  else if (limit && !withinLimit(value, limit)) message = `${labelOf(input)}: enter ${describeLimit(limit)} (you typed ${input.value}).`;
  markField(input, message);
  return { ok: !message, value, message };
}

/** Mark a field invalid with the message (or clear the mark with ""). */
export function markField(input, message) {
  if (message) {
    input.setAttribute("aria-invalid", "true");
    input.title = message;
  } else {
    input.removeAttribute("aria-invalid");
    input.title = "";
  }
}

/** Keep a field's last valid value; on blur an invalid entry reverts to it. */
export function guardField(input, lastValid = () => input.dataset.valid) {
  input.addEventListener("focus", () => {
    if (readField(input).ok) input.dataset.valid = input.value;
  });
  input.addEventListener("input", () => readField(input));
  input.addEventListener("blur", () => {
    if (!readField(input).ok && lastValid() !== undefined) {
      input.value = lastValid();
      markField(input, "");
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
export async function loadLimits() {
  Object.assign(limits, await get("/api/limits"));
  const { threshold, gain } = limits.params;
  BOUNDS.threshold.min = threshold.min;
  // An exclusive maximum: the slider stops one step below it.
  BOUNDS.threshold.max = threshold.max_exclusive ? +(threshold.max - BOUNDS.threshold.step).toFixed(6) : threshold.max;
  BOUNDS.gain.min = gain.min;
  BOUNDS.gain.max = gain.max_exclusive ? +(gain.max - BOUNDS.gain.step).toFixed(6) : gain.max;
  for (const input of document.querySelectorAll("input[data-limit]")) applyToInput(input);
}
