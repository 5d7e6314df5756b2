// Why a change is made (issue 15): before a change that reaches the hand — applying an
// optimisation or a frontier point, a revert, an import, live start — the page asks for a
// reason, prefilled and editable, and the server records it in the audit log with the
// signed-in account. The Tune sliders PATCH often: their reason is the Tune view's field
// "Reason for these changes", prefilled once per editing session of a decoder (opening it)
// and sent with every PATCH; the person edits it whenever the purpose changes.

import { $, clearError, showError } from "./ui.js";

let pending = null; // the open dialog's promise (one at a time)
let editing = null; // the decoder whose editing session the Tune reason field belongs to

/** Ask for a reason (resolves to the text, or null when cancelled). */
export function askReason(title, prefill, explanation = "") {
  if (pending) return pending;
  const dialog = $("#reason-dialog");
  const input = $("#reason-input");
  $("#reason-title").textContent = title;
  $("#reason-text").textContent = explanation;
  input.value = prefill;
  clearError("reason-error");
  pending = new Promise((resolve) => {
    const onSubmit = (ev) => {
      if (ev.submitter && ev.submitter.value === "cancel") return; // the dialog closes
      if (!input.value.trim()) {
        ev.preventDefault();
        showError("reason-error", new Error("Give a reason (it is kept in the audit log)."));
      }
    };
    const form = $("#reason-form");
    form.addEventListener("submit", onSubmit);
    dialog.addEventListener("close", () => {
      form.removeEventListener("submit", onSubmit);
      pending = null;
      resolve(dialog.returnValue === "ok" && input.value.trim() ? input.value.trim().slice(0, 500) : null);
    }, { once: true });
    dialog.returnValue = "cancel";
    dialog.showModal();
    input.select();
  });
  return pending;
}

/** The Tune view's reason field, prefilled when an editing session of `decoderId` begins. */
export function startEditing(decoderId) {
  const field = document.getElementById("tune-reason");
  if (!field || decoderId === editing) return;
  editing = decoderId;
  const today = new Date().toISOString().slice(0, 10);
  field.value = `tuning session ${today}`;
}

/** The reason every PATCH of this editing session carries (the prefilled, editable field). */
export async function sessionReason(decoderId) {
  startEditing(decoderId);
  const field = document.getElementById("tune-reason");
  const text = field ? field.value.trim() : "";
  if (text) return text.slice(0, 500);
  startEditing(null);
  startEditing(decoderId); // emptied: the prefilled reason again
  return field ? field.value : null;
}

/** Thrown when a change is not made because no reason was given. */
export class NoReason extends Error {
  constructor() {
    super("Not changed: a reason is needed (it goes into the audit log).");
    this.name = "NoReason";
  }
}
