// Accounts on the page (issue 15, docs/security.md): the sign-in cover, who is signed in,
// sign-out, password change, the idle time-out and what a viewer is offered.
//
// The server signs a session out after `idle_timeout_s` without the person doing anything on
// the page (default 15 min). Every request carries the seconds since the last key press,
// click, touch, wheel or mouse move here (X-Handtune-Idle), so the page's background polls do
// not count as activity; the page also covers itself at the same moment, so nothing stays on
// screen, and a sign-in after that reloads it afresh.

import { configureSession, get, post } from "./api.js";
import { setupPermissions } from "./permissions.js";
import { $, clearError, h, showError } from "./ui.js";

export const account = { me: null };

let lastInput = Date.now();
let signedOutShown = false;
const ACTIVITY = ["pointerdown", "keydown", "wheel", "touchstart", "mousemove"];

const idleSeconds = () => (Date.now() - lastInput) / 1000;

function markActive() {
  lastInput = Date.now();
}

/** Listen for the person's activity in this document (and in the 3D hand's frame). */
export function watchActivity(target = window) {
  for (const name of ACTIVITY) target.addEventListener(name, markActive, { passive: true, capture: true });
}

function showSignIn(why) {
  const cover = $("#signin");
  $("#signin-why").textContent = why || "";
  cover.hidden = false;
  setTimeout(() => $("#signin-username").focus(), 0);
}

/** The server said 401 (or the page timed out): cover the page and ask to sign in. */
export function signedOut(why) {
  if (signedOutShown) return;
  signedOutShown = true;
  document.body.dataset.signedIn = "0";
  $("#account").hidden = true;
  showSignIn(why || "You are signed out. Sign in again to go on.");
}

function renderAccount(me) {
  account.me = me;
  document.body.dataset.role = me.role;
  document.body.dataset.signedIn = "1";
  $("#account").hidden = false;
  $("#account-who").replaceChildren(
    h("span", { class: "sr-only" }, "Signed in as "),
    h("strong", { id: "account-name" }, me.username),
    h("span", { class: "role" }, me.role),
  );
  $("#viewer-role").hidden = me.role !== "viewer";
  // What this role may not do is not offered, or shown read-only with the reason.
  setupPermissions(me);
}

async function signIn(ev) {
  ev.preventDefault();
  const button = $("#signin-button");
  clearError("signin-error");
  const username = $("#signin-username").value.trim();
  const password = $("#signin-password").value;
  if (!username || !password) {
    showError("signin-error", new Error("Enter your username and password."));
    return;
  }
  button.disabled = true;
  try {
    await post("/api/auth/login", { username, password });
    $("#signin-password").value = "";
    // A fresh page for whoever signed in: no state of the previous person stays.
    location.reload();
  } catch (err) {
    showError("signin-error", err);
    button.disabled = false;
  }
}

async function signOut() {
  try {
    await post("/api/auth/logout", {});
  } finally {
    signedOut("You signed out.");
  }
}

function openPasswordDialog() {
  const dialog = $("#password-dialog");
  for (const id of ["password-current", "password-new", "password-repeat"]) $(`#${id}`).value = "";
  clearError("password-error");
  const needsCurrent = Boolean(account.me && account.me.password_set);
  $("#password-current-field").hidden = !needsCurrent;
  $("#password-title").textContent = needsCurrent ? "Change your password" : "Set a password";
  dialog.showModal();
  (needsCurrent ? $("#password-current") : $("#password-new")).focus();
}

async function savePassword(ev) {
  ev.preventDefault();
  clearError("password-error");
  const current = $("#password-current").value;
  const next = $("#password-new").value;
  if (next !== $("#password-repeat").value) {
    showError("password-error", new Error("The two new passwords differ."));
    return;
  }
  const body = account.me && account.me.password_set ? { current, new: next } : { new: next };
  const button = $("#password-save");
  button.disabled = true;
  try {
    const me = await post("/api/auth/password", body);
    renderAccount(me);
    $("#password-dialog").close();
    $("#account-who").append(h("span", { class: "small", id: "password-done" }, " — password changed"));
    setTimeout(() => { const done = document.getElementById("password-done"); if (done) done.remove(); }, 6000);
  } catch (err) {
    showError("password-error", err);
  } finally {
    button.disabled = false;
  }
}

/** At boot: who is signed in, or null (then the page shows the sign-in cover). */
export async function currentAccount() {
  try {
    return await get("/api/auth/me");
  } catch (err) {
    if (err && err.status === 401) return null;
    throw err;
  }
}

export function setupAccount(me) {
  watchActivity(window);
  configureSession({
    idle: idleSeconds,
    unauthorized: (err) => signedOut(err && err.detail ? `Signed out: ${err.detail}` : undefined),
  });
  $("#signin-form").addEventListener("submit", signIn);
  $("#sign-out").addEventListener("click", signOut);
  $("#password-open").addEventListener("click", openPasswordDialog);
  $("#password-form").addEventListener("submit", savePassword);
  $("#password-cancel").addEventListener("click", () => $("#password-dialog").close());
  if (!me) return;
  renderAccount(me);
  // The page covers itself when the server's idle time-out has passed (a session only: a
  // token's cookie has none).
  if (me.via === "session" && Number.isFinite(me.idle_timeout_s)) {
    setInterval(() => {
      if (!signedOutShown && idleSeconds() > me.idle_timeout_s) {
        const minutes = me.idle_timeout_s >= 60 ? `${Math.round(me.idle_timeout_s / 60)} min` : `${me.idle_timeout_s} s`;
        post("/api/auth/logout", {}).catch(() => {});
        signedOut(`Signed out after ${minutes} without activity. Sign in again to go on.`);
      }
    }, 1000);
  }
}

/** Show the sign-in cover before anything else loads (nobody signed in yet). */
export function askToSignIn() {
  signedOutShown = true;
  document.body.dataset.signedIn = "0";
  showSignIn("");
}
