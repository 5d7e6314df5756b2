// The audit trail's state on every view (docs/design.md, "Audit trail"): GET /api/health has
// "audit": "locked" when the trail failed verification; then a red banner says so and what is wrong
// (GET /api/audit/status), parameter changes are refused by the server (423) meanwhile, and an
// admin can acknowledge the problems with a reason (POST /api/audit/acknowledge).

import { get, post } from "./api.js";
import { account } from "./auth.js";
import { needs } from "./permissions.js";
import { $, guarded, h } from "./ui.js";

const POLL_MS = 30000;

async function render() {
  const banner = $("#audit-locked");
  if (!banner) return;
  let health;
  try {
    health = await get("/api/health");
  } catch {
    return; // the global error banner reports a server that does not answer
  }
  if (health.audit !== "locked") {
    banner.hidden = true;
    banner.replaceChildren();
    return;
  }
  let status = null;
  try {
    status = await get("/api/audit/status");
  } catch {
    /* a viewer may read it; anything else: show what the health check said */
  }
  const problems = status ? status.problems : [];
  const list = h("ul", {}, ...problems.slice(0, 5).map((p) => h("li", {}, p.what)));
  const more = problems.length > 5 ? h("p", {}, `… and ${problems.length - 5} more`) : "";
  const children = [
    h("strong", {}, "The audit trail failed verification. "),
    "Parameter changes are locked until an administrator reviews and acknowledges it.",
    list, more,
  ];
  const me = account.me;
  if (me && status && !needs("POST /api/audit/acknowledge")) {
    const reason = h("input", { type: "text", id: "audit-ack-reason", maxlength: "500",
      placeholder: "what you found and did", "aria-label": "reason" });
    const button = h("button", { type: "button", id: "audit-ack", class: "small" }, "Acknowledge");
    button.addEventListener("click", (ev) => guarded(ev.currentTarget, "global-error", async () => {
      const text = reason.value.trim();
      if (!text) { reason.focus(); return; }
      await post("/api/audit/acknowledge", { reason: text, problems: problems.map((p) => p.key) });
      await render();
    }));
    children.push(h("div", { class: "audit-ack" }, reason, button));
  }
  banner.replaceChildren(...children);
  banner.hidden = false;
}

export function setupAudit() {
  render();
  setInterval(render, POLL_MS);
}
