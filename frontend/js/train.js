// Train view: channels and seed, a training job with progress, the resulting decoder's lag and
// selected channels by kind; export, import and delete of decoders.

import { api, del, followJob, get, post } from "./api.js";
import { readField } from "./limits.js";
import { askReason } from "./reason.js";
import { sessionLabel } from "./sessions.js";
import { state, on, refreshDecoders, selectDecoder } from "./state.js";
import { $, clearError, confirmAction, fmt, fmtTime, guarded, h, progressLine, showError } from "./ui.js";

/** Facts about a decoder answer, read tolerantly. */
export function decoderFacts(d) {
  const rate = d.rate_hz ?? 30;
  const lagSamples = d.lag_samples ?? (typeof d.lag === "number" ? d.lag : null) ?? (Number.isFinite(d.lag_s) ? Math.round(d.lag_s * rate) : null);
  const lagMs = Number.isFinite(d.lag_ms) ? d.lag_ms : Number.isFinite(d.lag_s) ? d.lag_s * 1000 : Number.isFinite(lagSamples) ? (lagSamples / rate) * 1000 : null;
  const kinds = d.selected || d.channels_by_kind || d.channel_counts || d.selected_by_kind || d.channel_kinds_selected || null;
  let byKind = {};
  if (Array.isArray(kinds)) for (const k of kinds) byKind[k] = (byKind[k] || 0) + 1;
  else if (kinds && typeof kinds === "object") byKind = kinds;
  const split = d.split || {};
  const nTrain = split.n_train ?? (Array.isArray(split.train) ? split.train.length : d.n_train);
  const nTest = split.n_test ?? (Array.isArray(split.test) ? split.test.length : d.n_test);
  return {
    session: d.session ?? d.session_id ?? null,
    created: d.created_at ?? d.created ?? null,
    lagSamples,
    lagMs,
    byKind,
    nChannels: Array.isArray(d.channels) ? d.channels.length : d.n_channels ?? Object.values(byKind).reduce((a, b) => a + Number(b), 0),
    nTrain,
    nTest,
    timings: d.timings || d.timings_s || null,
    dofNames: d.dof_names || null,
  };
}

export function decoderLabel(d) {
  const f = decoderFacts(d);
  const when = f.created ? fmtTime(f.created).slice(5, 16) : String(d.id).slice(0, 8);
  return `${String(d.id).slice(0, 8)} · ${f.nChannels || "?"} ch · ${when}`;
}

function renderSessionOptions() {
  const select = $("#train-session");
  const keep = select.value;
  select.replaceChildren(...state.sessions.map((s) => h("option", { value: s.id }, sessionLabel(s))));
  if (!state.sessions.length) select.append(h("option", { value: "" }, "no sessions yet"));
  if (keep && state.sessions.some((s) => s.id === keep)) select.value = keep;
  else if (state.sessions.length) select.value = state.sessions[state.sessions.length - 1].id;
}

function renderDecoder() {
  const d = state.decoder;
  const list = $("#train-result-list");
  $("#train-result-empty").hidden = Boolean(d);
  list.hidden = !d;
  $("#train-result-actions").hidden = !d;
  if (!d) return;
  const f = decoderFacts(d);
  const kinds = Object.entries(f.byKind).map(([k, n]) => `${n} ${k === "emg" ? "EMG" : k}`).join(", ") || "—";
  const timings = f.timings && typeof f.timings === "object"
    ? Object.entries(f.timings).map(([k, v]) => `${k} ${Math.round(Number(v) * 1000)} ms`).join(", ")
    : "—";
  const rows = [
    ["Decoder", String(d.id)],
    ["Lag", f.lagSamples !== null ? `${f.lagSamples} samples (${fmt(f.lagMs, 0)} ms)` : "—"],
    ["Selected channels", `${f.nChannels} — ${kinds}`],
    ["Trials", f.nTrain !== undefined ? `${f.nTrain} train, ${f.nTest ?? "no"} test${f.nTest === undefined || f.nTest === null ? " (its session is not here)" : ""}` : "—"],
    ["Timings", timings],
  ];
  list.replaceChildren(...rows.flatMap(([k, v]) => [h("dt", {}, k), h("dd", { dataset: { fact: k.toLowerCase().replace(/ /g, "-") } }, v)]));
  $("#decoder-export").href = `/api/decoders/${encodeURIComponent(d.id)}/export`;
  $("#decoder-export").setAttribute("download", `decoder-${d.id}.json`);
  renderUnitLink();
  renderExports(d.id);
}

/** The signed export of the version being tuned (GET /api/decoders/{id}/export?version=N). */
function renderUnitLink() {
  const d = state.decoder;
  const version = (state.params && state.params.version) || (d && d.params_version);
  const link = $("#decoder-unit");
  link.hidden = !d || !version;
  if (!d || !version) return;
  link.href = `/api/decoders/${encodeURIComponent(d.id)}/export?version=${version}`;
  link.setAttribute("download", `${d.id}-v${version}.unit.json`);
  link.textContent = `Export v${version} signed for home`;
}

/** Which versions went home, when and by whom (GET /api/decoders/{id}/exports). */
async function renderExports(id) {
  let rows = [];
  try {
    rows = await get(`/api/decoders/${encodeURIComponent(id)}/exports`);
  } catch {
    rows = [];
  }
  if (!state.decoder || state.decoder.id !== id) return;
  $("#decoder-exports").hidden = !rows.length;
  $("#decoder-exports-list").replaceChildren(...rows.slice().reverse().map((e) => h("li", {
    dataset: { version: String(e.version) },
  }, `v${e.version} · ${fmtTime(e.time)} · by ${e.by} · key ${e.key_id} · sha256 ${String(e.sha256).slice(0, 12)}…`)));
}

function setupTrainForm() {
  const bar = progressLine("train");
  $("#train-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const session = $("#train-session").value;
    if (!session) return showError("train-error", new Error("Pick a training session first (Sessions view)."));
    const fields = ["#train-channels", "#train-seed"].map((id) => readField($(id)));
    const bad = fields.find((f) => !f.ok);
    if (bad) return showError("train-error", new Error(bad.message));
    const [channels, seed] = fields.map((f) => f.value);
    await guarded($("#train-button"), "train-error", async () => {
      bar.show(0, "queued");
      try {
        const job = await post(`/api/sessions/${encodeURIComponent(session)}/decoders`, {
          channels, seed, protocol: $("#train-protocol").value,
        });
        const done = await followJob(job, (j) => bar.show(j.progress ?? 0, j.message || j.state));
        const id = done.result && (done.result.decoder || done.result.id);
        await refreshDecoders();
        await selectDecoder(id);
      } finally {
        bar.hide();
      }
    });
  });
}

function setupDecoderActions() {
  $("#train-go-tune").addEventListener("click", () => { location.hash = "#tune"; });
  $("#decoder-unit").addEventListener("click", () => {
    // The browser downloads it; the export is then in the list (an audit row on the server).
    const id = state.decoder && state.decoder.id;
    if (id) setTimeout(() => renderExports(id), 1500);
  });
  on("params", () => renderUnitLink());
  $("#decoder-delete").addEventListener("click", async (ev) => {
    const d = state.decoder;
    if (!d) return;
    const ok = await confirmAction("Delete this decoder?", `Decoder ${d.id} and its parameter versions will be removed. The audit trail keeps its rows.`);
    if (!ok) return;
    await guarded(ev.currentTarget, "decoder-error", async () => {
      await del(`/api/decoders/${encodeURIComponent(d.id)}`);
      const rest = (await refreshDecoders()).filter((x) => x.id !== d.id);
      await selectDecoder(rest.length ? rest[rest.length - 1].id : null);
    });
  });
  $("#import-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    $("#import-status").textContent = "";
    const file = $("#import-file").files[0];
    if (!file) return showError("import-error", new Error("Choose a decoder JSON file first."));
    const reason = await askReason("Reason for the import", `import decoder from ${file.name}`,
      "Its thresholds and gains can drive the hand.");
    if (!reason) return;
    await guarded($("#import-button"), "import-error", async () => {
      const decoder = await api("POST", `/api/decoders/import?reason=${encodeURIComponent(reason)}`, { rawJson: await file.text() });
      $("#import-status").textContent = `Imported decoder ${decoder.id}.`;
      await refreshDecoders();
      await selectDecoder(decoder.id);
    });
  });
}

export function setupTrain() {
  setupTrainForm();
  setupDecoderActions();
  on("sessions", renderSessionOptions);
  on("decoder", () => { clearError("decoder-error"); renderDecoder(); });
}
