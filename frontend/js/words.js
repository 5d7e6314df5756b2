// Words: a short explanation, in the clinician's words, for every metric and abbreviation the
// page shows. An element with data-term="rmse" (or built with term("rmse", "RMSE")) gets a small
// "?" button; hovering, focusing or clicking it shows the explanation (role=tooltip, linked by
// aria-describedby), Escape or a click elsewhere hides it.

import { h } from "./ui.js";

/** key -> [the term as shown, its explanation]. */
export const GLOSSARY = {
  kf: ["plain KF", "The plain Kalman filter: the decoder's estimate of each DOF as it comes, with no threshold and gain 1. The reference every change is compared with."],
  mkf: ["MKF", "Modified Kalman filter: the Kalman filter's estimate shaped per DOF and direction by a threshold and a gain (George et al.). \"Default MKF\" is threshold 0.2 and gain 1 on every trained direction."],
  okf: ["OKF", "Optimised Kalman filter: the MKF with the thresholds and gains the optimiser found for this participant."],
  dof: ["DOF", "Degree of freedom: one way the hand moves, e.g. thumb flexion or wrist pronation. The hand has six; each runs from −1 through 0 (rest) to +1."],
  rmse: ["RMSE", "Root-mean-square error: how far, on average, the hand was from the cue during a trial (0 = exactly on the cue, 1 = a full range off). Lower is better."],
  intended: ["Intended RMSE", "The error on the DOFs the cue asked to move: how well the hand follows the intended movement. Lower is better."],
  unintended: ["Unintended RMSE (cross-talk)", "The error on the DOFs that should have stayed at rest meanwhile: cross-talk and jitter. Lower is better."],
  crosstalk: ["cross-talk", "Movement of a DOF the participant did not mean to move, caused by the activity of another movement (unintended movement)."],
  hold: ["Hold (s)", "The longest time in a trial during which every DOF stayed within the window (±5 %) of its target, averaged over trials. Longer is better."],
  threshold: ["threshold", "A dead zone: while the estimate times the gain stays below it, the DOF stays at rest. Removes small, involuntary activity; a movement then starts later and rises more steeply."],
  gain: ["gain", "Multiplies the estimate before the threshold: above 1 the participant needs less effort for full range, below 1 more. 0 turns the direction off."],
  deadzone: ["dead zone", "The shaded band on a trace: where the raw estimate must leave it before the DOF moves (the threshold divided by the gain, each direction)."],
  mode: ["control mode", "Position: the output is where the DOF goes, and it returns to rest when the participant relaxes. Velocity: the output is a speed; the DOF stays where it is on relaxing. Leaky: a speed that drifts back to rest (at the DOF's leak, 1 per second). Latching: the furthest position reached stays until the output goes the other way."],
  lag: ["lag", "The participant's reaction delay, found from the data: how long after the cue the signals follow. Every score is corrected for it."],
  channels: ["channels", "The recorded signals (nerve firing rates, muscle EMG). Training keeps the ones that best explain the cue, whatever their kind."],
  seed: ["seed", "A number that fixes a random choice, so that the same number gives the same result again (which trials train, which simulated participant)."],
  split: ["split", "A random half of each movement's trials trains the decoder; the other half (the test trials) is kept apart to optimise and to score it."],
  protocol: ["protocol", "Paper: tune and score on the same test trials, as the paper did (looks better than it will be). Nested: tune on training trials only and score on test trials never used (the honest figure)."],
  version: ["parameter version", "Every change of thresholds, gains, modes or switches makes a new numbered version, recorded with who, when and why. Nothing is overwritten."],
  frontier: ["trade-off", "Each point is the best thresholds and gains for one balance between following intended movement and keeping the other DOFs still."],
  weight: ["intended weight", "How much more the optimiser cares about following intended movement than about keeping the other DOFs still (the latter weighs 1)."],
  dominated: ["dominated", "Another point is better on both intended movement and cross-talk, so there is no reason to choose this one."],
  raw: ["raw", "The filter's estimate before thresholds and gains (grey on the traces)."],
  output: ["output", "The estimate after thresholds and gains (blue): what the modification makes of the raw estimate."],
  command: ["command", "What is sent to the hand (orange, dashed): the output, or in velocity mode the position it has driven the DOF to."],
  target: ["target", "Where the DOF should be (green, during a task or the simulator's programme)."],
  ticks: ["updates (ticks)", "The loop reads the signals and moves the hand 30 times a second; each such update is a tick."],
  late: ["late updates", "Updates that started more than a tenth of a period (3 ms) late: harmless in small numbers."],
  dropped: ["dropped updates", "Updates that started more than half a period late and were skipped: the hand held its command once. Should stay near 0."],
  cost: ["update cost", "How long one update takes the computer (mean, and the slowest 1 % as p99). Well below 33 ms leaves room."],
  jitter: ["period jitter p99", "How unevenly the updates are spaced: 99 % of periods are within this many ms of 1/30 s. A few ms is normal."],
  faults: ["faults", "Frames of signals that were missing or invalid (not numbers, wrong length, implausible). The hand holds, then rests, while they last."],
  source: ["source", "Where the live signals come from: the simulator (a simulated participant, for practice), replay (a stored session played back in real time) or an LSL stream (the participant's live signals from the lab's recording system)."],
  lsl: ["LSL", "Lab Streaming Layer: how the lab's recording system sends the participant's live signals to handtune, by stream name."],
  replay: ["replay", "Plays a stored session's recorded signals back in real time, as if the participant were here."],
  simulator: ["simulator", "A simulated participant who follows targets and corrects from what the hand shows (for practice)."],
  pvalue: ["p", "The chance of a difference at least this large if the conditions were really alike. Below 0.05 (after the Dunn–Šidák adjustment for several comparisons) counts as a real difference."],
  kruskal: ["Kruskal–Wallis", "A test of whether any condition differs from the others, on the ranks of the trials' scores (the paper's test; outliers removed first)."],
  ranksum: ["rank-sum", "The Wilcoxon rank-sum test of two conditions' trials, adjusted by Dunn–Šidák for the number of pairs compared."],
  window: ["window", "How close to the target counts as \"on target\": ±0.05 is ±5 % of the range (the feedback spheres turn green)."],
  conditions: ["conditions", "The parameter sets the task compares, in blinded blocks: the participant is not told which is on."],
};

let counter = 0;

/** The explanation of a term ("" when unknown). */
export function explain(key) {
  return (GLOSSARY[key] && GLOSSARY[key][1]) || "";
}

function hideAll(except = null) {
  for (const tip of document.querySelectorAll(".term-tip:not([hidden])")) {
    if (tip !== except) {
      tip.hidden = true;
      const button = document.querySelector(`[aria-controls="${tip.id}"]`);
      if (button) button.setAttribute("aria-expanded", "false");
    }
  }
}

/** The "?" button and its tooltip for a term: [button, tip]. */
export function infoButton(key) {
  const [shown, text] = GLOSSARY[key] || [key, ""];
  const id = `term-tip-${key}-${++counter}`;
  const tip = h("span", { class: "term-tip", role: "tooltip", id, hidden: true }, text);
  const button = h("button", {
    type: "button", class: "info", "aria-label": `What is ${shown}?`, "aria-expanded": "false",
    "aria-controls": id, "aria-describedby": id, dataset: { term: key },
  }, "?");
  const show = () => { hideAll(tip); tip.hidden = false; button.setAttribute("aria-expanded", "true"); };
  const hide = () => { tip.hidden = true; button.setAttribute("aria-expanded", "false"); };
  button.addEventListener("mouseenter", show);
  button.addEventListener("mouseleave", () => { if (document.activeElement !== button) hide(); });
  button.addEventListener("focus", show);
  button.addEventListener("blur", hide);
  button.addEventListener("click", (ev) => { ev.preventDefault(); ev.stopPropagation(); tip.hidden ? show() : hide(); });
  button.addEventListener("keydown", (ev) => { if (ev.key === "Escape") hide(); });
  return [button, tip];
}

/** A term with its "?" (label defaults to the glossary's). */
export function term(key, label = undefined) {
  return h("span", { class: "term" }, label ?? (GLOSSARY[key] ? GLOSSARY[key][0] : key), ...infoButton(key));
}

/** Give every [data-term] element under root (that has none yet) its "?" button. */
export function decorate(root = document) {
  for (const el of root.querySelectorAll("[data-term]:not(button)")) {
    if (el.dataset.termDone) continue;
    el.dataset.termDone = "1";
    if (el.tagName === "LABEL") {
      // Beside the label, not inside it: the field's name stays the label's own words.
      const row = h("span", { class: "label-row" });
      el.replaceWith(row);
      row.append(el, ...infoButton(el.dataset.term));
      continue;
    }
    // Inside the element (a heading cell stays a cell): its words and the "?" together.
    const wrap = h("span", { class: "term" });
    wrap.append(...el.childNodes, ...infoButton(el.dataset.term));
    el.append(wrap);
  }
}

export function setupWords() {
  decorate();
  document.addEventListener("click", () => hideAll());
  document.addEventListener("keydown", (ev) => { if (ev.key === "Escape") hideAll(); });
}
