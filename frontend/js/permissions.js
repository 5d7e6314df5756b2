// What the signed-in role may not do (issue 27): GET /api/auth/me answers `refused`,
// {"METHOD /path": role needed} with path parameters as {}, read from the server's own role
// table. Every control that calls a route carries it, data-action="DELETE /api/sessions/{}";
// when the role may not call it, the control is not offered at all (hidden by CSS, whatever
// else shows or hides it), or, with data-refused="read-only", shown read-only (its fields
// disabled, its buttons gone) with the reason beside it. The page holds no role table of
// its own.

import { h } from "./ui.js";

let me = null;

/** The role a route needs when the signed-in account may not call it, else null. */
export function needs(action) {
  return (me && me.refused && me.refused[action]) || null;
}

/** "Changing a parameter needs the role 'clinician'; you are signed in as a viewer." */
export function reason(action, what = "This") {
  const role = needs(action);
  if (!role) return "";
  const article = /^[aeiou]/.test(me.role) ? "an" : "a";
  return `${what.charAt(0).toUpperCase()}${what.slice(1)} needs the role \u201c${role}\u201d; you are signed in as ${me.username}, ${article} ${me.role}. Ask an administrator for the role.`;
}

function readOnly(el, action) {
  const why = reason(action, el.dataset.what || "changing this");
  for (const field of el.querySelectorAll("input, select, textarea")) {
    if (field.dataset.local !== undefined || field.disabled) continue;
    field.disabled = true;
    field.title = why;
  }
  const id = `${el.id || "control"}-refused`;
  if (!document.getElementById(id)) {
    const note = h("p", { class: "notice refused-note small", id, role: "note" }, `Read-only: ${why}`);
    if (el.tagName === "FORM" || el.tagName === "FIELDSET") el.prepend(note);
    else el.before(note);
  }
}

/** Mark every control in `root` (and root itself) that calls a route the role may not call. */
export function applyPermissions(root = document.body) {
  if (!me || !root || root.nodeType !== 1) return;
  const els = root.matches("[data-action]") ? [root, ...root.querySelectorAll("[data-action]")] : root.querySelectorAll("[data-action]");
  for (const el of els) {
    const role = needs(el.dataset.action);
    if (!role) continue;
    el.dataset.refusedRole = role;
    if (el.dataset.refused === "read-only") readOnly(el, el.dataset.action);
    else if (el.matches("input, select, textarea")) {
      el.disabled = true;
      el.title = reason(el.dataset.action, el.dataset.what || el.getAttribute("aria-label") || "changing this");
    }
  }
  // Fields added later inside a read-only container (the Tune rows) are read-only too.
  for (const box of document.querySelectorAll('[data-refused="read-only"][data-refused-role]')) {
    readOnly(box, box.dataset.action);
  }
}

/** Start: the account from GET /api/auth/me; controls added later are marked as they come. */
export function setupPermissions(account) {
  me = account;
  document.body.dataset.refusedAny = me && me.refused && Object.keys(me.refused).length ? "1" : "0";
  if (document.body.dataset.refusedAny !== "1") return; // an administrator: nothing to mark
  applyPermissions(document.body);
  let queued = false;
  new MutationObserver((mutations) => {
    if (queued) return;
    const html = mutations.some((m) => [...m.addedNodes].some((n) => n.nodeType === 1 && !(n instanceof SVGElement)));
    if (!html) return;
    queued = true;
    queueMicrotask(() => { queued = false; applyPermissions(document.body); });
  }).observe(document.body, { childList: true, subtree: true });
}
