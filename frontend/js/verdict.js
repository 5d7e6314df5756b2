// Honest verdicts: wherever two parameter sets are compared (Optimise, the trade-off,
// Evaluate, the hand-matching task) say in words and colour which is better on intended
// movement, on cross-talk and on hold time, and by how much. Colour is never the only sign:
// each line starts with the word (better, worse, about the same).

import { h } from "./ui.js";
import { term } from "./words.js";

/** [key, name in words, true when higher is better, glossary key] */
export const METRICS = [
  ["intended_rmse", "intended movement", false, "intended"],
  ["unintended_rmse", "cross-talk", false, "crosstalk"],
  ["hold_s", "hold time", true, "hold"],
];
const SAME_PCT = 5; // a relative change below this is "about the same" (offline, one score each)

const minus = (text) => String(text).replace(/(^|[\s(])-(?=\d)/g, "$1−"); // a minus sign, not a hyphen
const num = (v, digits = 3) => (Number.isFinite(v) ? Number(v.toPrecision(digits)).toString() : "—");

/** How much b differs from a, in words: "34 % less error", "2.6 times the error", "0.09 s longer". */
function amount(metric, a, b) {
  if (metric === "hold_s") {
    const d = b - a;
    return `${Math.abs(d).toFixed(2)} s ${d > 0 ? "longer" : "shorter"} (${a.toFixed(2)} → ${b.toFixed(2)} s)`;
  }
  const span = `error ${num(a)} → ${num(b)}`;
  if (a === 0) return span;
  const ratio = b / a;
  if (ratio >= 2) return `${ratio.toFixed(1)} times the error (${span})`;
  if (ratio <= 0.5 && b > 0) return `${Math.round((1 - ratio) * 100)} % less error (${span})`;
  const pct = Math.round(Math.abs(ratio - 1) * 100);
  return `${pct} % ${ratio < 1 ? "less" : "more"} error (${span})`;
}

/**
 * Compare two metric sets ({intended_rmse, unintended_rmse, hold_s}) from `cand`'s side:
 * [{metric, name, verdict: "better" | "worse" | "same" | "none", text}].
 */
export function compare(ref, cand) {
  return METRICS.map(([key, name, higher, glossary]) => {
    const a = ref ? ref[key] : null;
    const b = cand ? cand[key] : null;
    if (!Number.isFinite(a) || !Number.isFinite(b)) return { metric: key, name, glossary, verdict: "none", text: `${name}: not computed` };
    const diff = b - a;
    const pct = a !== 0 ? (100 * diff) / Math.abs(a) : diff === 0 ? 0 : Infinity;
    const small = key === "hold_s" ? Math.abs(diff) < 0.05 : Math.abs(pct) < SAME_PCT;
    if (diff === 0 || small) {
      return { metric: key, name, glossary, verdict: "same", text: `${name}: about the same (${key === "hold_s" ? `${a.toFixed(2)} → ${b.toFixed(2)} s` : `error ${num(a)} → ${num(b)}`})` };
    }
    const better = (diff > 0) === higher;
    return { metric: key, name, glossary, verdict: better ? "better" : "worse", text: minus(`${name}: ${amount(key, a, b)}`) };
  });
}

/** "better on intended movement; worse on cross-talk and hold time." */
export function summary(verdicts) {
  const by = (v) => verdicts.filter((x) => x.verdict === v).map((x) => x.name);
  const list = (names) => (names.length > 1 ? `${names.slice(0, -1).join(", ")} and ${names[names.length - 1]}` : names[0]);
  const parts = [];
  if (by("better").length) parts.push(`better on ${list(by("better"))}`);
  if (by("worse").length) parts.push(`worse on ${list(by("worse"))}`);
  if (by("same").length) parts.push(`about the same on ${list(by("same"))}`);
  if (by("no clear difference").length) parts.push(`no clear difference on ${list(by("no clear difference"))}`);
  let text = parts.join("; ");
  if (by("better").length && by("worse").length) text += " — a trade: weigh what matters for this participant";
  return text ? `${text.charAt(0).toUpperCase()}${text.slice(1)}.` : "";
}

const LABEL = { better: "better", worse: "worse", same: "about the same", none: "—", "no clear difference": "no clear difference", "not computed": "—" };

/**
 * A verdict box: a title ("Proposed against in use"), one coloured line per metric, and a
 * one-sentence summary. `verdicts` from compare() or the server's task statistics.
 */
export function verdictBox(title, verdicts, { id, note } = {}) {
  const items = verdicts.map((v) => {
    const kind = String(v.verdict).replace(/ /g, "-");
    return h("li", { class: `verdict ${kind}`, dataset: { metric: v.metric, verdict: v.verdict } },
      h("span", { class: "chip" }, LABEL[v.verdict] ?? v.verdict),
      h("span", { class: "verdict-text" }, v.text),
      v.glossary ? term(v.glossary, "") : null);
  });
  return h("div", { class: "verdict-box", id, role: "group", "aria-label": title },
    h("p", { class: "verdict-title" }, title),
    h("ul", { class: "verdicts" }, ...items),
    h("p", { class: "verdict-sum" }, summary(verdicts)),
    note ? h("p", { class: "muted small" }, note) : null);
}

/** Put verdict boxes in `container` (an element or id), replacing what was there. */
export function showVerdicts(container, boxes) {
  const el = typeof container === "string" ? document.getElementById(container) : container;
  if (!el) return;
  el.replaceChildren(...boxes.filter(Boolean));
  el.hidden = !boxes.filter(Boolean).length;
}
