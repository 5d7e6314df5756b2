// The participant's page (/patient): what to do now, large. The hand comes from the viser
// viewer (GET /api/viewer), which the live process drives with the recording's cue; without a
// viewer a bar per joint shows the same cue. The trial, movement, phase and countdown come
// from the WebSocket /api/recordings/ws, or from polling GET /api/recordings/current.

import { movementWords, phaseWords } from "./cue_words.js";

const DOFS = ["thumb flexion", "thumb abduction", "index flexion", "middle flexion", "wrist flexion", "wrist pronation"];
const view = { ws: null, retry: 0, last: null, pollTimer: null, receivedAt: 0, bars: false };
window.handtunePatient = view; // for tests

const $ = (id) => document.getElementById(id);

function render(r) {
  view.last = r;
  view.receivedAt = performance.now();
  document.body.dataset.phase = r ? r.phase : "";
  if (!r) {
    $("patient-trial").textContent = "waiting for the recording…";
    return;
  }
  if (r.state === "done") {
    $("patient-trial").textContent = "Finished — thank you!";
    $("patient-movement").textContent = "";
    $("patient-phase").textContent = "";
    $("patient-count").textContent = "";
  } else if (r.state === "cancelled" || r.state === "failed") {
    $("patient-trial").textContent = "The recording has stopped.";
    $("patient-movement").textContent = "";
    $("patient-phase").textContent = "";
    $("patient-count").textContent = "";
  } else {
    $("patient-trial").textContent = `trial ${r.trial} of ${r.n_trials}`;
    $("patient-movement").textContent = movementWords(r.movement);
    $("patient-phase").textContent = r.phase === "rest" || r.phase === "settling" ? "relax — get ready" : phaseWords(r.phase);
    tick();
  }
  $("patient-progress-fill").style.width = `${(100 * (r.progress || 0)).toFixed(1)}%`;
  drawBars(r.cue || []);
}

/** The countdown between messages: the seconds left, counted down locally. */
function tick() {
  const r = view.last;
  if (!r || r.state !== "running") return;
  const gone = (performance.now() - view.receivedAt) / 1000;
  const left = (r.phase === "rest" || r.phase === "settling") && Number.isFinite(r.starts_in_s) ? r.starts_in_s : r.phase_left_s;
  const shown = Number.isFinite(left) ? Math.max(0, left - gone) : null;
  $("patient-count").textContent = shown === null || r.phase === "paused" ? "" : `${Math.ceil(shown)}`;
}

function drawBars(cue) {
  const svg = $("patient-bars");
  if (!view.bars) return; // the hand is shown instead
  const ns = "http://www.w3.org/2000/svg";
  const parts = [];
  DOFS.forEach((name, i) => {
    const y = 20 + i * 52;
    const v = Math.max(-1, Math.min(1, Number(cue[i]) || 0));
    const mid = 360;
    const w = Math.abs(v) * 220;
    parts.push(["text", { x: 10, y: y + 26, "font-size": 20 }, name]);
    parts.push(["rect", { x: mid - 220, y, width: 440, height: 36, fill: "#e5e7eb", rx: 6 }]);
    parts.push(["rect", { x: v >= 0 ? mid : mid - w, y, width: w, height: 36, fill: "#2563eb", rx: 6 }]);
  });
  svg.replaceChildren(...parts.map(([tag, attrs, text]) => {
    const el = document.createElementNS(ns, tag);
    for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
    if (text) el.textContent = text;
    return el;
  }));
}

async function poll() {
  try {
    const resp = await fetch("/api/recordings/current", { credentials: "same-origin", headers: { Accept: "application/json" } });
    render(resp.ok ? await resp.json() : null);
  } catch {
    /* the server restarts: try again */
  }
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/api/recordings/ws`);
  view.ws = ws;
  ws.onopen = () => {
    view.retry = 0;
    if (view.pollTimer) clearInterval(view.pollTimer);
    view.pollTimer = null;
  };
  ws.onmessage = (ev) => {
    try { render(JSON.parse(ev.data)); } catch { /* not JSON */ }
  };
  ws.onclose = () => {
    view.ws = null;
    if (!view.pollTimer) view.pollTimer = setInterval(poll, 500);
    setTimeout(connect, Math.min(5000, 500 * 2 ** view.retry++));
  };
}

// The whole hand in the frame, whatever the screen's shape: the clinician's camera (the same
// direction, handtune/viewer/server.py) further back and aimed between the fingertips and
// the wrist, its distance grown as the screen gets narrower (the field of view is vertical,
// so a narrow screen sees less across). Viser takes these from the address.
const CAMERA = { lookAt: [0.02, 0.0, 0.02], direction: [0.13, 0.31, 0.16], scale: 1.25, aspect: 1.6 };
let handBase = null;
let handAspect = null;

function cameraFor(aspect) {
  const k = CAMERA.scale * Math.max(1, CAMERA.aspect / Math.max(aspect, 0.3));
  const at = CAMERA.lookAt;
  const position = at.map((v, i) => v + k * CAMERA.direction[i]);
  return {
    initialCameraLookAt: at.map((v) => v.toFixed(3)).join(","),
    initialCameraPosition: position.map((v) => v.toFixed(3)).join(","),
    initialCameraUp: "0,0,1",
  };
}

function frameHand() {
  if (!handBase) return;
  const stage = document.querySelector(".patient-stage");
  const aspect = stage.clientWidth / Math.max(1, stage.clientHeight);
  if (handAspect && Math.abs(aspect / handAspect - 1) < 0.1) return; // about the same shape
  handAspect = aspect;
  const target = new URL(handBase);
  for (const [key, value] of Object.entries(cameraFor(aspect))) target.searchParams.set(key, value);
  $("patient-hand").src = target.toString();
}

async function loadHand() {
  try {
    const resp = await fetch("/api/viewer", { credentials: "same-origin" });
    const { url } = resp.ok ? await resp.json() : { url: null };
    if (!url) throw new Error("no viewer");
    const target = new URL(url, location.href);
    if (["0.0.0.0", "::", "[::]"].includes(target.hostname)) target.hostname = location.hostname;
    handBase = target.toString();
    frameHand();
    let resized = null;
    window.addEventListener("resize", () => { clearTimeout(resized); resized = setTimeout(frameHand, 1000); });
    $("patient-hand").hidden = false;
  } catch {
    view.bars = true; // no viewer: the same cue, as a bar per joint
    $("patient-bars").removeAttribute("hidden");
    if (view.last) drawBars(view.last.cue || []);
  }
}

loadHand();
poll();
connect();
setInterval(tick, 200);
