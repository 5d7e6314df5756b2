// Boot: drop the token from the address bar (the server has set the cookie), wire the views,
// load sessions and decoders, and open on the main screen — Tune beside the live hand — when a
// decoder exists, else on Sessions. Views are addressed by the hash (#sessions, #tune, ...).

import { setupAccounts } from "./accounts.js";
import { askToSignIn, currentAccount, setupAccount, watchActivity } from "./auth.js";
import { setupAudit } from "./audit.js";
import { pollDriving, runningDecoder, setupDriving } from "./driving.js";
import { setupEvaluate } from "./evaluate.js";
import { setupFrontier } from "./frontier.js";
import { setupHistory } from "./history.js";
import { loadLimits } from "./limits.js";
import { setupLive } from "./live.js";
import { setupOptimise } from "./optimise.js";
import { setupRecord } from "./record.js";
import { setupSessions } from "./sessions.js";
import { setupSignals } from "./signals.js";
import { state, emit, on, refreshDecoders, refreshSessions, selectDecoder } from "./state.js";
import { setupCapabilities } from "./capabilities.js";
import { setupReport } from "./report.js";
import { setupTask } from "./task.js";
import { setupTrain, decoderLabel } from "./train.js";
import { setupTune, settled } from "./tune.js";
import { $, $$, clearError, h, showGlobalError } from "./ui.js";
import { setupWords } from "./words.js";

const VIEWS = ["sessions", "signals", "record", "train", "tune", "evaluate", "live", "report", "accounts"];

// A view whose tab the role is not offered (permissions.js marks it) is not shown either.
const offered = (view) => VIEWS.includes(view) && !document.getElementById(`tab-${view}`).dataset.refusedRole;

function show(view) {
  if (!offered(view)) view = state.decoderId ? "tune" : "sessions";
  state.view = view;
  document.body.dataset.view = view;
  for (const v of VIEWS) {
    document.getElementById(`view-${v}`).hidden = v !== view;
    const tab = document.getElementById(`tab-${v}`);
    tab.setAttribute("aria-selected", String(v === view));
    tab.tabIndex = v === view ? 0 : -1;
  }
  emit("view", view);
}

function setupTabs() {
  const tabs = $$('[role="tab"]');
  for (const tab of tabs) {
    tab.addEventListener("click", () => { location.hash = `#${tab.dataset.view}`; });
    tab.addEventListener("keydown", (ev) => {
      // Arrow keys move between tabs (WAI-ARIA tabs pattern).
      const shown = tabs.filter((t) => offered(t.dataset.view));
      const i = shown.indexOf(tab);
      const next = ev.key === "ArrowRight" ? i + 1 : ev.key === "ArrowLeft" ? i - 1 : null;
      if (next === null) return;
      ev.preventDefault();
      const target = shown[(next + shown.length) % shown.length];
      target.focus();
      location.hash = `#${target.dataset.view}`;
    });
  }
  window.addEventListener("hashchange", () => show(location.hash.slice(1)));
}

function renderDecoderOptions() {
  const select = $("#decoder-select");
  select.replaceChildren(
    ...(state.decoders.length ? state.decoders.map((d) => h("option", { value: d.id }, decoderLabel(d))) : [h("option", { value: "" }, "none yet")]),
  );
  select.value = state.decoderId || "";
}

function setupDecoderPicker() {
  const select = $("#decoder-select");
  select.addEventListener("change", () =>
    selectDecoder(select.value).catch(showGlobalError));
  on("decoders", renderDecoderOptions);
  on("decoder", () => { select.value = state.decoderId || ""; });
}

async function boot() {
  const url = new URL(location.href);
  if (url.searchParams.has("token")) {
    // The server set an HttpOnly cookie when it answered this URL; keep the token out of
    // the address bar, history and screenshots.
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname + url.search + url.hash);
  }
  // Who is signed in, before anything of a patient loads (issue 15).
  let me = null;
  try {
    me = await currentAccount();
  } catch (err) {
    showGlobalError(err);
  }
  setupAccount(me);
  if (!me) {
    showGlobalError(new Error("Not signed in: sign in with your username and password, or open the address `handtune serve` printed (it ends in ?token=…)."));
    askToSignIn();
    document.body.dataset.ready = "1";
    return;
  }
  const frame = document.getElementById("viewer-frame");
  frame.addEventListener("load", () => {
    try { watchActivity(frame.contentWindow); } catch { /* another origin: not ours */ }
  });
  setupTabs();
  setupDecoderPicker();
  setupSessions();
  setupSignals(); // Signals -> Record -> Train -> Tune
  setupRecord();
  setupTrain();
  setupTune();
  setupOptimise();
  setupFrontier();
  setupHistory();
  setupEvaluate();
  setupLive();
  setupTask();
  setupReport();
  setupAccounts();
  setupCapabilities();
  setupWords(); // the "?" explanations of the terms the views show
  setupDriving();
  setupAudit();
  try {
    await loadLimits(); // before any field or slider is offered
    await Promise.all([refreshSessions(), refreshDecoders(), pollDriving()]);
    clearError("global-error");
    // Tune opens the decoder that drives the hand, else the newest.
    const latest = state.decoders[state.decoders.length - 1];
    const id = runningDecoder() || (latest && latest.id);
    if (id) await selectDecoder(id);
  } catch (err) {
    showGlobalError(err);
  }
  show(location.hash.slice(1));
  document.body.dataset.ready = "1";
}

// For tests and scripts: the shared state and a promise that edits have reached the server.
window.handtune = { state, settled, selectDecoder };

boot();
