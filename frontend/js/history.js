// Version history from the audit trail (GET .../params/history: every version with the audit
// rows that made it): who, when, why, what changed, and Revert (itself a new, audited version).

import { get, post } from "./api.js";
import { askReason } from "./reason.js";
import { state, on, decoderPath, setParams, reloadParams } from "./state.js";
import { settled } from "./tune.js";
import { $, clearError, debounce, fmt, fmtTime, guarded, h, showError } from "./ui.js";

const asList = (body, key) => (Array.isArray(body) ? body : body && Array.isArray(body[key]) ? body[key] : []);

function changeText(row) {
  const path = row.parameter ?? row.path ?? row.param ?? "";
  const show = (v) => (typeof v === "number" ? fmt(v, 3) : v === undefined || v === null ? "—" : typeof v === "object" ? JSON.stringify(v) : String(v));
  return `${path}: ${show(row.old)} → ${show(row.new)}`;
}

async function load() {
  const body = $("#history-table tbody");
  if (!state.decoderId) {
    body.replaceChildren();
    return;
  }
  const id = state.decoderId;
  clearError("history-error");
  try {
    // Each version carries the audit rows that made it ({path, old, new}).
    const history = await get(decoderPath("/params/history"));
    if (id !== state.decoderId) return;
    const versions = asList(history, "versions").slice().sort((a, b) => b.version - a.version);
    const current = state.params ? state.params.version : null;
    const oldest = Math.min(...versions.map((x) => Number(x.version)));
    body.replaceChildren(
      ...versions.map((v) => {
        const changes = Array.isArray(v.changes) ? v.changes : [];
        const first = changes[0] || {};
        const source = v.source ?? first.source ?? "—";
        const reason = v.reason ?? first.reason ?? "";
        const isCurrent = Number(v.version) === Number(current);
        const items = changes.map((r) => h("li", {}, changeText(r)));
        const SHOWN = 4;
        const what = h("td", { class: "changes" },
          reason ? h("p", { class: "reason" }, reason) : null,
          changes.length
            ? h("ul", {}, ...items.slice(0, SHOWN))
            : h("span", { class: "muted" }, Number(v.version) === oldest ? "trained defaults" : "no change"),
          changes.length > SHOWN
            ? h("details", {}, h("summary", {}, `${changes.length - SHOWN} more`), h("ul", {}, ...items.slice(SHOWN)))
            : null);
        return h("tr", { class: isCurrent ? "current" : "", dataset: { version: v.version } },
          h("td", { class: "num" }, v.version, isCurrent ? h("span", { class: "pill small" }, "in use") : null),
          h("td", { class: "nowrap" }, fmtTime(v.created ?? v.time ?? first.time)),
          h("td", {}, source, v.actor || first.actor ? h("span", { class: "muted small" }, ` (${v.actor ?? first.actor})`) : null),
          what,
          h("td", {}, isCurrent ? "" : h("button", {
            type: "button", class: "secondary small", "aria-label": `Revert to version ${v.version}`,
            dataset: { action: "POST /api/decoders/{}/params/revert" },
            onclick: (ev) => revert(v.version, ev.currentTarget),
          }, "Revert")));
      }),
    );
  } catch (err) {
    showError("history-error", err);
  }
}

async function revert(version, button) {
  const reason = await askReason(`Revert to version ${version}`, `revert to version ${version}`,
    "A new version equal to the old one; the hand uses it at once.");
  if (!reason) return;
  await guarded(button, "history-error", async () => {
    await settled();
    const answer = await post(decoderPath("/params/revert"), { version, reason });
    if (answer && answer.dofs) setParams(answer, "revert");
    else await reloadParams("revert");
  });
}

export function setupHistory() {
  const refresh = debounce(load, 400);
  on("params", () => { if (!$("#history-card").open) return; refresh(); });
  $("#history-card").addEventListener("toggle", () => { if ($("#history-card").open) load(); });
}
