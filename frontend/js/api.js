// The REST client: every call the page makes goes through here, so every failure becomes an
// ApiError carrying the server's own words (its `detail`) for the place the action was taken.

const SOURCE_HEADER = { "X-Handtune-Source": "page" };

// Accounts (issue 15): every request says how long the person has been idle on the page
// (X-Handtune-Idle, seconds), so that background polls never keep an idle session signed in;
// a 401 tells the sign-in cover (auth.js) to show. Both are set by auth.js.
let idleSeconds = () => 0;
let onUnauthorized = () => {};

/** auth.js: the idle clock, and what to do when the server says "not signed in". */
export function configureSession({ idle, unauthorized }) {
  if (idle) idleSeconds = idle;
  if (unauthorized) onUnauthorized = unauthorized;
}

function idleHeader() {
  return { "X-Handtune-Idle": Math.max(0, idleSeconds()).toFixed(1) };
}

export class ApiError extends Error {
  /** @param {number} status HTTP status (0: no answer) @param {string} code @param {string} detail */
  constructor(status, code, detail) {
    super(detail);
    this.name = "ApiError";
    this.status = status;
    this.code = code;
    this.detail = detail;
  }
}

/** Turn an error body into one sentence: `detail` as a string, or FastAPI's list of issues. */
function describe(body, text, status, statusText) {
  const detail = body && typeof body === "object" ? body.detail : undefined;
  if (typeof detail === "string" && detail) return detail;
  if (Array.isArray(detail)) {
    return detail
      .map((d) => {
        const where = Array.isArray(d.loc) ? d.loc.filter((p) => p !== "body").join(".") : "";
        return where ? `${where}: ${d.msg}` : String(d.msg ?? JSON.stringify(d));
      })
      .join("; ");
  }
  if (detail && typeof detail === "object") return JSON.stringify(detail);
  if (status === 401) return "Not signed in: sign in with your username and password (or open the address `handtune serve` printed).";
  const snippet = (text || "").trim().slice(0, 200);
  return `The server answered ${status} ${statusText || ""}${snippet ? `: ${snippet}` : ""}`.trim();
}

async function parse(resp) {
  const text = await resp.text();
  let body = null;
  if (text) {
    try {
      body = JSON.parse(text);
    } catch {
      body = null;
    }
  }
  if (!resp.ok) {
    const code = body && typeof body.error === "string" ? body.error : `http_${resp.status}`;
    const error = new ApiError(resp.status, code, describe(body, text, resp.status, resp.statusText));
    if (resp.status === 401) onUnauthorized(error);
    throw error;
  }
  return body;
}

/**
 * Call the API. `body` (an object) is sent as JSON, `rawJson` (a string) as it is; mutating
 * calls say they come from the page (X-Handtune-Source, for the audit log).
 * @returns {Promise<any>} the decoded JSON answer (null when empty)
 */
export async function api(method, path, { body, rawJson, headers = {}, signal } = {}) {
  const init = { method, credentials: "same-origin", headers: { Accept: "application/json", ...idleHeader(), ...headers }, signal };
  if (method !== "GET" && method !== "HEAD") Object.assign(init.headers, SOURCE_HEADER);
  if (body !== undefined || rawJson !== undefined) {
    // rawJson: a JSON text sent as it is (an imported decoder document).
    init.headers["Content-Type"] = "application/json";
    init.body = rawJson !== undefined ? rawJson : JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, init);
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(0, "network", `Cannot reach the server (${err && err.message ? err.message : err}).`);
  }
  return parse(resp);
}

export const get = (path, opts) => api("GET", path, opts);
export const post = (path, body, opts = {}) => api("POST", path, { ...opts, body });
export const put = (path, body, opts = {}) => api("PUT", path, { ...opts, body });
export const patch = (path, body, opts = {}) => api("PATCH", path, { ...opts, body });
export const del = (path, opts) => api("DELETE", path, opts);

/**
 * Upload a file as multipart field `field` with upload progress (fetch cannot report it).
 * @param {(fraction: number, loaded: number, total: number) => void} onProgress
 */
export function upload(path, file, onProgress, field = "file") {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    xhr.withCredentials = true;
    xhr.setRequestHeader("Accept", "application/json");
    xhr.setRequestHeader("X-Handtune-Source", "page");
    xhr.setRequestHeader("X-Handtune-Idle", idleHeader()["X-Handtune-Idle"]);
    xhr.upload.onprogress = (ev) => {
      if (ev.lengthComputable && onProgress) onProgress(ev.loaded / ev.total, ev.loaded, ev.total);
    };
    xhr.onload = () => {
      let body = null;
      try {
        body = xhr.responseText ? JSON.parse(xhr.responseText) : null;
      } catch {
        body = null;
      }
      if (xhr.status >= 200 && xhr.status < 300) {
        if (onProgress) onProgress(1, file.size, file.size);
        resolve(body);
      } else {
        const code = body && typeof body.error === "string" ? body.error : `http_${xhr.status}`;
        const error = new ApiError(xhr.status, code, describe(body, xhr.responseText, xhr.status, xhr.statusText));
        if (xhr.status === 401) onUnauthorized(error);
        reject(error);
      }
    };
    xhr.onerror = () => reject(new ApiError(0, "network", "The upload was interrupted: the server closed the connection."));
    xhr.onabort = () => reject(new ApiError(0, "aborted", "The upload was cancelled."));
    const form = new FormData();
    form.append(field, file, file.name);
    xhr.send(form);
  });
}

const TERMINAL = new Set(["done", "failed"]);

/**
 * Follow a job to its end: server-sent events from /api/jobs/{id}/events, falling back to
 * polling /api/jobs/{id} if the stream fails. Resolves with the finished job; rejects with an
 * ApiError holding the job's message when it failed.
 * @param {{id: string}} job the 202 answer
 * @param {(job: object) => void} onProgress called with every update
 */
export function followJob(job, onProgress, { pollMs = 400 } = {}) {
  return new Promise((resolve, reject) => {
    let settled = false;
    let source = null;
    let timer = null;
    const finish = (j) => {
      if (settled) return;
      if (onProgress) onProgress(j);
      if (!TERMINAL.has(j.state)) return;
      settled = true;
      if (source) source.close();
      if (timer) clearTimeout(timer);
      if (j.state === "done") resolve(j);
      else reject(new ApiError(200, "job_failed", j.message || `The ${j.kind || ""} job failed.`.replace("  ", " ")));
    };
    const poll = async () => {
      if (settled) return;
      try {
        finish(await get(`/api/jobs/${encodeURIComponent(job.id)}`));
      } catch (err) {
        settled = true;
        reject(err);
        return;
      }
      if (!settled) timer = setTimeout(poll, pollMs);
    };
    if (job && TERMINAL.has(job.state)) {
      finish(job);
      return;
    }
    if (typeof EventSource === "undefined") {
      poll();
      return;
    }
    source = new EventSource(`/api/jobs/${encodeURIComponent(job.id)}/events`, { withCredentials: true });
    const onMessage = (ev) => {
      try {
        const data = JSON.parse(ev.data);
        finish({ ...job, ...data });
      } catch {
        /* a keep-alive or non-JSON line: ignore */
      }
    };
    source.onmessage = onMessage;
    for (const name of ["progress", "job", "done", "failed", "state"]) source.addEventListener(name, onMessage);
    source.onerror = () => {
      // The stream ended without a terminal state, or never opened: ask directly instead.
      if (settled) return;
      source.close();
      source = null;
      poll();
    };
  });
}
