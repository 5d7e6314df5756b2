// Which decoder drives the hand, on every view (GET /api/live, every second, also sent to the
// live bar as the "live" event): a green banner
// while a loop runs, red at once when the loop holds the hand at rest in a fault (with Resume
// and Stop), and in Tune a persistent notice when the decoder being edited is not the one
// driving the hand, with a one-click switch to it.

import { get, post } from "./api.js";
import { emit, on, selectDecoder, state } from "./state.js";
import { decoderLabel } from "./train.js";
import { $, guarded, versionWords } from "./ui.js";

const POLL_MS = 1000;

/** The last GET /api/live answer. */
export const driving = { status: null };

const isActive = (s) => Boolean(s && (s.state === "running" || s.state === "fault") && s.decoder);

function nameOf(id) {
  const d = state.decoders.find((x) => x.id === id);
  return d ? decoderLabel(d) : id;
}

function render() {
  const s = driving.status;
  const banner = $("#driving");
  const active = isActive(s);
  banner.hidden = !active;
  banner.dataset.state = active ? s.state : "";
  $("#driving-resume").hidden = !(active && s.state === "fault");
  $("#driving-stop").hidden = !active;
  if (active) {
    const who = `decoder ${nameOf(s.decoder)}, parameter version ${versionWords(s.params_version)}`;
    $("#driving-text").textContent = s.state === "fault"
      ? `FAULT — the hand is held at rest: ${s.fault || "bad input"}. It stays at rest until you resume or stop. (${who})`
      : `The hand is driven by ${who}.`;
  }
  const notice = $("#tune-not-driving");
  const other = active && state.decoderId && s.decoder !== state.decoderId;
  notice.hidden = !other;
  if (other) {
    $("#tune-not-driving-text").textContent =
      `You are editing decoder ${nameOf(state.decoderId)}. It is NOT driving the hand: decoder ${nameOf(s.decoder)} is. Changes here do not move the hand.`;
  }
}

export async function pollDriving() {
  let status;
  try {
    status = await get("/api/live");
  } catch {
    return; // the global error banner reports a server that does not answer
  }
  emit("live", status); // one answer for the banner and the live bar: they never disagree
}

/** At boot: open the running decoder when a loop drives the hand. */
export function runningDecoder() {
  return isActive(driving.status) ? driving.status.decoder : null;
}

export function setupDriving() {
  $("#tune-switch").addEventListener("click", (ev) =>
    guarded(ev.currentTarget, "global-error", async () => {
      const id = runningDecoder();
      if (id) await selectDecoder(id);
    }));
  $("#driving-resume").addEventListener("click", (ev) =>
    guarded(ev.currentTarget, "global-error", async () => {
      emit("live", await post("/api/live/resume", {}));
    }));
  $("#driving-stop").addEventListener("click", (ev) =>
    guarded(ev.currentTarget, "global-error", async () => {
      emit("live", await post("/api/live/stop", {}));
    }));
  on("live", (status) => { driving.status = status; render(); });
  on("decoder", render);
  on("decoders", render);
  setInterval(pollDriving, POLL_MS);
}
