// Accounts view, for administrators (issue 27; docs/clinician-guide.md, "Accounts"): every
// account with its role, whether it is enabled, its latest sign-in, the browsers signed in and
// its API tokens (GET /api/users); add an account (POST /api/users), change its role, disable
// or enable it, reset its password (PATCH /api/users/{name}), see who signed in when and its
// tokens (GET /api/users/{name}/sign-ins, /tokens), revoke tokens (POST …/tokens/revoke) and
// sign it out everywhere (POST …/sign-out). Every change carries the view's reason field and
// is recorded in the audit log with the signed-in administrator. The tab is offered only to a
// role that may call GET /api/users (data-action, permissions.js).

import { get, patch, post } from "./api.js";
import { account } from "./auth.js";
import { on, state } from "./state.js";
import { $, clearError, confirmAction, fmtTime, guarded, h, showError } from "./ui.js";

const ROLES = ["viewer", "clinician", "admin"];
const ROLE_TEXT = {
  viewer: "viewer: looks at everything, changes nothing",
  clinician: "clinician: records, trains, tunes, runs the hand",
  admin: "admin: a clinician who also manages accounts",
};

export const accounts = { list: [], open: null };
window.handtuneAccounts = accounts; // for tests and scripts

function defaultReason() {
  return `account administration ${new Date().toISOString().slice(0, 10)}`;
}

/** The reason every change carries: the view's field (emptied: the prefilled text again). */
function reason() {
  const field = $("#accounts-reason");
  if (!field.value.trim()) field.value = defaultReason();
  return field.value.trim().slice(0, 500);
}

function done(text) {
  const el = $("#accounts-status");
  el.textContent = text;
}

const isMe = (name) => Boolean(account.me && account.me.username === name);

function roleSelect(u) {
  const select = h("select", { "aria-label": `role of ${u.username}`, dataset: { action: "PATCH /api/users/{}", what: "changing a role" } },
    ...ROLES.map((r) => h("option", { value: r, title: ROLE_TEXT[r], selected: r === u.role }, r)));
  select.addEventListener("change", () => guarded(select, "accounts-error", async () => {
    try {
      await patch(`/api/users/${encodeURIComponent(u.username)}`, { role: select.value, reason: reason() });
      done(`${u.username} is now ${select.value === "admin" ? "an" : "a"} ${select.value}.`);
    } finally {
      await refresh();
    }
  }));
  return select;
}

function actionButton(label, id, handler, cls = "secondary small") {
  const button = h("button", { type: "button", class: cls, id }, label);
  button.addEventListener("click", () => guarded(button, "accounts-error", handler));
  return button;
}

function renderTable() {
  const body = $("#accounts-table tbody");
  body.replaceChildren(...accounts.list.map((u) => {
    const name = encodeURIComponent(u.username);
    const toggle = actionButton(u.disabled ? "Enable" : "Disable", `account-toggle-${u.username}`, async () => {
      if (!u.disabled) {
        const ok = await confirmAction(`Disable ${u.username}?`,
          `${isMe(u.username) ? "This is your own account: you will be signed out. " : ""}Its browsers are signed out at once and its API tokens stop working while it stays disabled. Enable it again at any time.`, "Disable");
        if (!ok) return;
      }
      await patch(`/api/users/${name}`, { disabled: !u.disabled, reason: reason() });
      done(`${u.username} ${u.disabled ? "enabled" : "disabled"}.`);
      await refresh();
    });
    toggle.dataset.action = "PATCH /api/users/{}";
    const row = h("tr", { dataset: { username: u.username }, class: u.disabled ? "disabled" : "" },
      h("th", { scope: "row" }, u.username, isMe(u.username) ? h("span", { class: "muted small" }, " (you)") : ""),
      h("td", {}, roleSelect(u)),
      h("td", {}, h("span", { class: `pill ${u.disabled ? "" : "on"}` }, u.disabled ? "disabled" : "enabled")),
      h("td", {}, u.password_set ? "set" : h("span", { class: "muted" }, "none (token link only)")),
      h("td", {}, u.last_sign_in ? fmtTime(u.last_sign_in) : h("span", { class: "muted" }, "never")),
      h("td", { class: "num" }, String(u.open_sessions ?? "—")),
      h("td", { class: "num" }, String(u.tokens ?? "—")),
      h("td", { class: "actions-cell" },
        actionButton("Sign-ins and tokens", `account-open-${u.username}`, () => openDetail(u.username)),
        actionButton("Reset password", `account-password-${u.username}`, () => resetPassword(u.username)),
        toggle));
    return row;
  }));
  $("#accounts-empty").hidden = accounts.list.length > 0;
}

export async function refresh() {
  try {
    accounts.list = await get("/api/users");
    clearError("accounts-error");
    renderTable();
    if (accounts.open) await renderDetail(accounts.open);
  } catch (err) {
    showError("accounts-error", err);
  }
}

// ---- one account: who signed in when, its tokens --------------------------------------------

async function openDetail(username) {
  accounts.open = username;
  await renderDetail(username);
  $("#account-detail").scrollIntoView({ block: "nearest" });
}

async function renderDetail(username) {
  const name = encodeURIComponent(username);
  const [signins, tokens] = await Promise.all([get(`/api/users/${name}/sign-ins?limit=20`), get(`/api/users/${name}/tokens`)]);
  $("#account-detail").hidden = false;
  $("#account-detail-title").textContent = `${username}: sign-ins and API tokens`;
  $("#account-signins tbody").replaceChildren(...signins.map((s) => h("tr", {},
    h("td", {}, fmtTime(s.created)), h("td", {}, s.with), h("td", {}, s.address || "—"),
    h("td", {}, fmtTime(s.last_seen)),
    h("td", {}, s.ended ? `${fmtTime(s.ended)} — ${s.end_reason || ""}` : h("span", { class: "pill on" }, "signed in")))));
  $("#account-signins-empty").hidden = signins.length > 0;
  const live = tokens.filter((t) => !t.revoked);
  $("#account-tokens tbody").replaceChildren(...tokens.map((t) => h("tr", { dataset: { token: t.id } },
    h("td", {}, t.name), h("td", {}, fmtTime(t.created)), h("td", {}, t.last_used ? fmtTime(t.last_used) : "never"),
    h("td", {}, t.revoked ? `revoked ${fmtTime(t.revoked)}` : actionButton("Revoke", `token-revoke-${t.id}`, async () => {
      const ok = await confirmAction(`Revoke the token “${t.name}”?`, `Scripts using it are refused from their next call; browsers signed in with it are signed out.`, "Revoke");
      if (!ok) return;
      await post(`/api/users/${name}/tokens/revoke`, { ids: [t.id], reason: reason() });
      done(`Token “${t.name}” of ${username} revoked.`);
      await refresh();
    }, "danger small")))));
  $("#account-tokens-empty").hidden = tokens.length > 0;
  $("#account-revoke-all").disabled = live.length === 0;
  const open = signins.filter((s) => !s.ended).length;
  $("#account-sign-out").disabled = open === 0 && !isMe(username);
}

async function revokeAll() {
  const username = accounts.open;
  const ok = await confirmAction(`Revoke every token of ${username}?`, "Its scripts are refused from their next call; browsers signed in with a token link are signed out. New tokens can be made by the account.", "Revoke all");
  if (!ok) return;
  const revoked = await post(`/api/users/${encodeURIComponent(username)}/tokens/revoke`, { reason: reason() });
  done(`${revoked.length} token${revoked.length === 1 ? "" : "s"} of ${username} revoked.`);
  await refresh();
}

async function signOutEverywhere() {
  const username = accounts.open;
  const ok = await confirmAction(`Sign ${username} out everywhere?`, `${isMe(username) ? "Your other browsers are signed out; this one stays. " : "Every browser of the account is signed out at once. "}Its API tokens keep working (revoke them to stop those).`, "Sign out");
  if (!ok) return;
  const r = await post(`/api/users/${encodeURIComponent(username)}/sign-out`, { reason: reason() });
  done(`${username}: ${r.ended} browser${r.ended === 1 ? "" : "s"} signed out.`);
  await refresh();
}

// ---- reset a password ----------------------------------------------------------------------

function resetPassword(username) {
  const dialog = $("#account-password-dialog");
  dialog.dataset.username = username;
  $("#account-password-title").textContent = `A new password for ${username}`;
  $("#account-password-new").value = "";
  $("#account-password-repeat").value = "";
  clearError("account-password-error");
  dialog.showModal();
  $("#account-password-new").focus();
}

async function savePassword(ev) {
  ev.preventDefault();
  const dialog = $("#account-password-dialog");
  const username = dialog.dataset.username;
  const next = $("#account-password-new").value;
  if (next !== $("#account-password-repeat").value) {
    showError("account-password-error", new Error("The two passwords differ."));
    return;
  }
  await guarded($("#account-password-save"), "account-password-error", async () => {
    await patch(`/api/users/${encodeURIComponent(username)}`, { password: next, reason: reason() });
    dialog.close();
    done(`${username} has a new password${isMe(username) ? "; your other browsers are signed out" : "; the account's browsers are signed out"}. Give it to them in person.`);
    await refresh();
  });
}

// ---- add an account ------------------------------------------------------------------------

async function addAccount(ev) {
  ev.preventDefault();
  const username = $("#account-add-name").value.trim();
  const role = $("#account-add-role").value;
  const password = $("#account-add-password").value;
  clearError("account-add-error");
  if (!username || !password) {
    showError("account-add-error", new Error("Enter a username and a password."));
    return;
  }
  if (password !== $("#account-add-repeat").value) {
    showError("account-add-error", new Error("The two passwords differ."));
    return;
  }
  await guarded($("#account-add-button"), "account-add-error", async () => {
    await post("/api/users", { username, role, password, reason: reason() });
    for (const id of ["account-add-name", "account-add-password", "account-add-repeat"]) $(`#${id}`).value = "";
    done(`Account ${username} added (${role}).`);
    await refresh();
  });
}

export function setupAccounts() {
  $("#accounts-reason").value = defaultReason();
  $("#account-add-form").addEventListener("submit", addAccount);
  $("#accounts-refresh").addEventListener("click", (ev) => guarded(ev.currentTarget, "accounts-error", refresh));
  $("#account-revoke-all").addEventListener("click", (ev) => guarded(ev.currentTarget, "accounts-error", revokeAll));
  $("#account-sign-out").addEventListener("click", (ev) => guarded(ev.currentTarget, "accounts-error", signOutEverywhere));
  $("#account-detail-close").addEventListener("click", () => { accounts.open = null; $("#account-detail").hidden = true; });
  $("#account-password-form").addEventListener("submit", savePassword);
  $("#account-password-cancel").addEventListener("click", () => $("#account-password-dialog").close());
  on("view", (view) => { if (view === "accounts") refresh(); });
  if (state.view === "accounts") refresh();
}
