// The page's shared state: the stored sessions and decoders, the decoder being tuned and its
// parameters. Views read it and listen for changes; only the functions here write it.

import { get } from "./api.js";

export const state = {
  sessions: [],
  decoders: [],
  decoderId: null,
  decoder: null, // GET /api/decoders/{id}
  params: null, // GET /api/decoders/{id}/params: {version, dofs: [...]}
  preview: null, // tune.js: the version shown with a gesture's values not yet stored
  view: null,
};

const listeners = new Map();

export function on(event, fn) {
  if (!listeners.has(event)) listeners.set(event, new Set());
  listeners.get(event).add(fn);
}

export function emit(event, payload) {
  for (const fn of listeners.get(event) || []) {
    try {
      fn(payload);
    } catch (err) {
      console.error(`listener for ${event} failed`, err);
    }
  }
}

/** The list answers are arrays; tolerate {items: [...]} too. */
const asList = (body) => (Array.isArray(body) ? body : body && Array.isArray(body.items) ? body.items : []);

export async function refreshSessions() {
  state.sessions = asList(await get("/api/sessions"));
  emit("sessions", state.sessions);
  return state.sessions;
}

export async function refreshDecoders() {
  state.decoders = asList(await get("/api/decoders"));
  emit("decoders", state.decoders);
  return state.decoders;
}

/** Make `id` the decoder the page works on (null: none) and load its details and parameters. */
export async function selectDecoder(id) {
  state.decoderId = id || null;
  state.decoder = null;
  state.params = null;
  if (state.decoderId) {
    const [decoder, params] = await Promise.all([
      get(`/api/decoders/${encodeURIComponent(id)}`),
      get(`/api/decoders/${encodeURIComponent(id)}/params`),
    ]);
    if (state.decoderId !== id) return; // another selection won meanwhile
    state.decoder = decoder;
    state.params = params;
  }
  emit("decoder", state.decoder);
  emit("params", { params: state.params, origin: "load" });
}

/** Store a parameter set the server answered with; `origin` says who caused it. */
export function setParams(params, origin = "server") {
  if (!params || !state.decoderId) return;
  if (state.params && Number.isFinite(state.params.version) && Number.isFinite(params.version) &&
      params.version < state.params.version) {
    return; // a late answer: a newer version is already shown
  }
  state.params = params;
  emit("params", { params, origin });
}

export async function reloadParams(origin = "server") {
  if (!state.decoderId) return null;
  const params = await get(`/api/decoders/${encodeURIComponent(state.decoderId)}/params`);
  state.params = params;
  emit("params", { params, origin });
  return params;
}

export function decoderPath(suffix = "") {
  return `/api/decoders/${encodeURIComponent(state.decoderId)}${suffix}`;
}

export function sessionById(id) {
  return state.sessions.find((s) => s.id === id) || null;
}
