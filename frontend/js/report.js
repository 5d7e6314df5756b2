// Report view: the fitting report of the selected decoder (GET /api/decoders/{id}/report), shown
// as HTML in a frame — the same blocks as the PDF — with Download PDF and Print.

import { ApiError } from "./api.js";
import { state, on } from "./state.js";
import { $, clearError, showError } from "./ui.js";

let loaded = null; // the decoder id and parameter version the frame shows

function path(id, query) {
  return `/api/decoders/${encodeURIComponent(id)}/report${query ? `?${query}` : ""}`;
}

async function load(force = false) {
  const frame = $("#report-frame");
  const id = state.decoderId;
  $("#report-pdf").hidden = !id;
  $("#report-print").disabled = !id;
  if (!id) {
    $("#report-what").textContent = "";
    $("#report-status").textContent = "No decoder yet: train one first.";
    frame.srcdoc = "";
    loaded = null;
    return;
  }
  const version = state.params ? state.params.version : null;
  const key = `${id}@${version}`;
  if (!force && loaded === key) return;
  loaded = key;
  clearError("report-error");
  $("#report-what").textContent = `decoder ${id}, parameter version ${version ?? "?"}`;
  $("#report-pdf").href = path(id, "download=true");
  $("#report-pdf").setAttribute("download", `handtune-report-${id}.pdf`);
  $("#report-status").textContent = "Making the report (the offline metrics are computed afresh)…";
  try {
    const resp = await fetch(path(id, "format=html"), { credentials: "same-origin", headers: { Accept: "text/html" } });
    const text = await resp.text();
    if (!resp.ok) {
      let detail = text;
      try { detail = JSON.parse(text).detail || text; } catch { /* not JSON */ }
      throw new ApiError(resp.status, `http_${resp.status}`, detail);
    }
    if (state.decoderId !== id) return;
    frame.srcdoc = text;
    $("#report-status").textContent = `Made ${new Date().toISOString().replace("T", " ").slice(0, 16)} UTC. Download the PDF to file it in the patient's record.`;
  } catch (err) {
    loaded = null;
    $("#report-status").textContent = "";
    showError("report-error", err);
  }
}

export function setupReport() {
  $("#report-refresh").addEventListener("click", () => load(true));
  $("#report-print").addEventListener("click", () => {
    const win = $("#report-frame").contentWindow;
    if (win) win.print();
  });
  on("view", (view) => { if (view === "report") load(); });
  on("decoder", () => { loaded = null; if (state.view === "report") load(); });
  on("params", () => { if (state.view === "report") load(); });
}

// For tests: the report the frame shows.
window.handtuneReport = { load };
