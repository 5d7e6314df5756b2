// Small DOM helpers shared by the views: element building, error and progress display.

/** Build an element: h("td", {class: "num"}, "1.0"). Attributes starting with "on" are listeners. */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith("on") && typeof value === "function") el.addEventListener(key.slice(2), value);
    else if (key === "class") el.className = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else if (key in el && typeof value !== "string") el[key] = value;
    else el.setAttribute(key, value === true ? "" : String(value));
  }
  for (const child of children.flat()) {
    if (child === undefined || child === null || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return el;
}

export const $ = (selector, root = document) => root.querySelector(selector);
export const $$ = (selector, root = document) => Array.from(root.querySelectorAll(selector));

/** Show an error where the action was taken (the element is a role=alert paragraph). */
export function showError(target, err) {
  const el = typeof target === "string" ? document.getElementById(target) : target;
  if (!el) return;
  const text = err && err.detail ? err.detail : err && err.message ? err.message : String(err);
  el.textContent = text;
  el.hidden = false;
  if (err && err.status === 401) showGlobalError(err);
}

export function clearError(target) {
  const el = typeof target === "string" ? document.getElementById(target) : target;
  if (!el) return;
  el.textContent = "";
  el.hidden = true;
}

export function showGlobalError(err) {
  const el = document.getElementById("global-error");
  const text = err && err.detail ? err.detail : String(err && err.message ? err.message : err);
  el.textContent = err && err.status === 401
    ? `Not signed in: sign in with your username and password, or open the address that \`handtune serve\` printed (it ends in ?token=…). The server said: ${text}`
    : text;
  el.hidden = false;
}

/** Run `action` with `button` disabled; errors go to `errorTarget` and are not rethrown. */
export async function guarded(button, errorTarget, action) {
  if (errorTarget) clearError(errorTarget);
  if (button) button.disabled = true;
  try {
    return await action();
  } catch (err) {
    if (errorTarget) showError(errorTarget, err);
    else showGlobalError(err);
    return undefined;
  } finally {
    if (button) button.disabled = false;
  }
}

/** A progress line: {show(fraction, text), hide()} over <progress id=…> and its text. */
export function progressLine(prefix) {
  const line = document.getElementById(`${prefix}-progress-line`);
  const bar = document.getElementById(`${prefix}-progress`);
  const text = document.getElementById(`${prefix}-progress-text`);
  return {
    show(fraction, message = "") {
      line.hidden = false;
      const f = Number.isFinite(fraction) ? Math.max(0, Math.min(1, fraction)) : 0;
      bar.value = f;
      text.textContent = `${Math.round(f * 100)} %${message ? ` — ${message}` : ""}`;
    },
    hide() {
      line.hidden = true;
    },
  };
}

/** A modal confirmation (native <dialog>): resolves true when confirmed. */
export function confirmAction(title, text, okLabel = "Delete") {
  const dialog = document.getElementById("confirm-dialog");
  document.getElementById("confirm-title").textContent = title;
  document.getElementById("confirm-text").textContent = text;
  document.getElementById("confirm-ok").textContent = okLabel;
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
    dialog.returnValue = "cancel";
    dialog.showModal();
  });
}

export function fmt(value, digits = 3) {
  if (value === null || value === undefined || Number.isNaN(value)) return "—";
  if (typeof value !== "number") return String(value);
  return value.toFixed(digits);
}

export function fmtDuration(seconds) {
  if (!Number.isFinite(seconds)) return "—";
  const m = Math.floor(seconds / 60);
  const s = Math.round(seconds - 60 * m);
  return m ? `${m} min ${String(s).padStart(2, "0")} s` : `${s} s`;
}

export function fmtTime(iso) {
  if (!iso) return "—";
  if (typeof iso === "string" && /^\d{4}-\d{2}-\d{2}$/.test(iso)) return iso; // a date alone
  const d = new Date(typeof iso === "number" ? iso * 1000 : iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toISOString().replace("T", " ").slice(0, 19);
}

/** Call `fn` once `ms` after the last call (the arguments of the last call). */
export function debounce(fn, ms) {
  let timer = null;
  return (...args) => {
    clearTimeout(timer);
    timer = setTimeout(() => fn(...args), ms);
  };
}

/** The loop's parameter version in words: 7, or "7 with a change not yet stored" for the
 * preview of a gesture (POST …/params/{dof}/preview labels it "preview of 7"). */
export function versionWords(version) {
  const preview = /^preview of (\d+)$/.exec(String(version ?? ""));
  return preview ? `${preview[1]} with a change not yet stored` : String(version ?? "?");
}
