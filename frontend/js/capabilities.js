// What a decoder can and cannot do on this page. A decoder imported without its training session
// (no session in this store) can be tuned, drive the hand and be exported, but optimising, the
// trade-off and evaluating need that session's test trials: the page says so where it matters
// (Train, Tune, Evaluate) and turns those buttons off, instead of letting the server answer 409.

import { on, state } from "./state.js";
import { $, h } from "./ui.js";

/** {hasSession, can: [...], cannot: [...]} in words, for a decoder row (GET /api/decoders/{id}). */
export function capabilities(d) {
  if (!d) return null;
  const hasSession = Boolean(d.session);
  if (hasSession) return { hasSession, can: [], cannot: [] };
  return {
    hasSession,
    can: [
      "tune every threshold, gain, mode and switch (each change is a version in the history)",
      "drive the hand from the participant's live signals (LSL) or from the replay of a stored session with the same channels",
      "run the hand-matching task with the paper's 16 movements on a live source",
      "export it, and make its report (without offline metrics)",
    ],
    cannot: [
      "Optimise, the trade-off and Evaluate: they score the session's test trials, which are not here",
      "the simulator or the replay of its own session, and the task with the training session's movements",
    ],
    remedy: "Upload the session it was trained on (the same recording), then import the decoder again: it links to it and everything works.",
  };
}

function notice(id, d, c) {
  return h("div", { class: "notice warn capabilities", id, role: "note" },
    h("p", { class: "capabilities-title" },
      `Decoder ${d.id} was ${d.origin === "imported" ? "imported" : "stored"} without its training session.`),
    h("div", { class: "can" }, "It can:", h("ul", {}, ...c.can.map((t) => h("li", {}, t)))),
    h("div", { class: "cannot" }, "It cannot:", h("ul", {}, ...c.cannot.map((t) => h("li", {}, t)))),
    h("p", { class: "small" }, c.remedy));
}

function place(id, anchor, where, d, c) {
  const old = document.getElementById(id);
  if (old) old.remove();
  if (!anchor || !c || c.hasSession) return;
  anchor[where](notice(id, d, c));
}

function render() {
  const d = state.decoder;
  const c = capabilities(d);
  const offline = !c || c.hasSession;
  place("decoder-capabilities", $("#train-result-list"), "after", d, c);
  place("tune-capabilities", $("#dof-rows"), "before", d, c);
  place("evaluate-capabilities", $("#evaluate-status"), "after", d, c);
  for (const sel of ["#optimise-button", "#frontier-button", "#evaluate-refresh"]) {
    const button = $(sel);
    if (!button) continue;
    button.disabled = !offline;
    button.title = offline ? "" : "Needs the decoder's training session (see the note above).";
  }
}

export function setupCapabilities() {
  on("decoder", render);
}
