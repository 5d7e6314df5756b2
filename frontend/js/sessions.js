// Sessions view: upload (with progress), simulate a demo participant, list, preview, delete.

import { del, followJob, get, patch, post, upload } from "./api.js";
import { COLORS, CONFIG, axisRef, plotly, stackedLayout } from "./charts.js";
import { limits, readField } from "./limits.js";
import { askReason } from "./reason.js";
import { state, on, refreshSessions, refreshDecoders, selectDecoder } from "./state.js";
import { $, clearError, confirmAction, fmtDuration, fmtTime, guarded, h, progressLine, showError } from "./ui.js";

/** The fields a session answer may carry, read tolerantly (top level or under meta). */
export function sessionFacts(s) {
  const meta = s.meta && typeof s.meta === "object" ? s.meta : {};
  const counts = s.channel_counts || s.channels_by_kind || s.channels || meta.channel_counts || {};
  return {
    participant: s.participant ?? meta.participant ?? "—",
    date: s.date ?? meta.date ?? s.created_at ?? s.created ?? null,
    recorded: s.date ?? meta.date ?? null,
    created: s.created ?? s.created_at ?? null,
    source: s.source ?? null,
    notes: s.notes ?? null,
    counts: typeof counts === "object" ? counts : {},
    channels: s.n_channels ?? Object.values(counts).reduce((a, b) => a + Number(b || 0), 0),
    trials: s.n_trials ?? s.trials ?? "—",
    duration: s.duration_s ?? null,
    name: s.name ?? s.filename ?? meta.name ?? null,
  };
}

export function sessionLabel(s) {
  const f = sessionFacts(s);
  const when = f.created ? fmtTime(f.created).slice(0, 16) : f.date ? fmtTime(f.date).slice(0, 10) : "";
  return `${f.participant}${when ? ` · ${when}` : ""} · ${f.trials} trials${f.source ? ` · ${f.source}` : ""} (${String(s.id)})`;
}

const SOURCES = {
  upload: "uploaded session file",
  simulate: "simulated on this page",
  demo: "demo participant (handtune demo or serve --demo)",
  import: "imported .mat or NinaPro file",
  recording: "raw recording, features computed here",
  recorded: "cued recording made in handtune (Record view)",
};

function channelText(counts) {
  const parts = Object.entries(counts)
    .filter(([, n]) => Number(n) > 0)
    .map(([kind, n]) => `${n} ${kind === "emg" ? "EMG" : kind}`);
  return parts.length ? parts.join(", ") : "—";
}

function renderTable() {
  const body = $("#sessions-table tbody");
  body.replaceChildren();
  $("#sessions-empty").hidden = state.sessions.length > 0;
  for (const s of state.sessions) {
    const f = sessionFacts(s);
    const row = h(
      "tr",
      { dataset: { session: s.id } },
      h("td", {}, h("strong", {}, f.participant), f.name ? h("span", { class: "muted small" }, ` ${f.name}`) : null,
        h("div", { class: "session-id" }, s.id)),
      h("td", { class: "nowrap" }, f.created ? fmtTime(f.created).slice(0, 16) : "—"),
      h("td", {}, f.source ? h("span", { class: "source-pill", dataset: { source: f.source }, title: SOURCES[f.source] || f.source }, f.source) : "—"),
      h("td", { class: "nowrap" }, f.recorded ? fmtTime(f.recorded).slice(0, 16) : "—"),
      h("td", {}, channelText(f.counts)),
      h("td", { class: "num" }, f.trials),
      h("td", { class: "num" }, f.duration !== null ? fmtDuration(f.duration) : "—"),
      h("td", { class: "notes" }, f.notes || h("span", { class: "muted" }, "—")),
      h(
        "td",
        { class: "row-actions" },
        h("button", { type: "button", class: "secondary small", onclick: () => preview(s), "aria-label": `Preview session of ${f.participant}` }, "Preview"),
        h("button", { type: "button", class: "small", dataset: { action: "POST /api/sessions/{}/decoders" }, onclick: () => trainFrom(s), "aria-label": `Train a decoder on the session of ${f.participant}` }, "Train…"),
        h("button", { type: "button", class: "secondary small", dataset: { action: "PATCH /api/sessions/{}" }, onclick: () => editRow(s), "aria-label": `Edit participant and notes of session ${s.id}` }, "Edit"),
        h("button", { type: "button", class: "danger small", dataset: { action: "DELETE /api/sessions/{}" }, onclick: (ev) => remove(s, ev.currentTarget), "aria-label": `Delete session of ${f.participant}` }, "Delete"),
      ),
    );
    body.append(row);
  }
}

/** An inline form under the session's row: participant and notes (PATCH, audited, with a reason). */
function editRow(s) {
  const body = $("#sessions-table tbody");
  const row = body.querySelector(`tr[data-session="${CSS.escape(s.id)}"]`);
  if (!row) return;
  const open = body.querySelector("tr.session-edit-row");
  if (open) {
    open.previousElementSibling && open.previousElementSibling.classList.remove("editing");
    open.remove();
    if (open.dataset.session === s.id) return;
  }
  const f = sessionFacts(s);
  const lengths = limits.session || {};
  const id = `session-edit-${s.id}`;
  const participant = h("input", { type: "text", id: `${id}-participant`, value: f.participant === "—" ? "" : f.participant,
    maxlength: lengths.participant ? lengths.participant.max_length : 120 });
  const notes = h("textarea", { id: `${id}-notes`, maxlength: lengths.notes ? lengths.notes.max_length : 2000, rows: 3 });
  notes.value = f.notes || "";
  const error = h("p", { class: "error", id: `${id}-error`, role: "alert", hidden: true });
  const save = h("button", { type: "submit", class: "small" }, "Save");
  const cancel = h("button", { type: "button", class: "secondary small", onclick: () => { row.classList.remove("editing"); form.closest("tr").remove(); } }, "Cancel");
  const form = h("form", { class: "session-edit", novalidate: true, "aria-label": `Participant and notes of session ${s.id}` },
    h("label", { for: participant.id }, "Participant"), participant,
    h("label", { for: notes.id }, "Notes"), notes,
    h("span", {}), h("div", { class: "actions" }, save, cancel), h("span", {}), error);
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const tooLong = [[participant, "Participant", lengths.participant], [notes, "Notes", lengths.notes]]
      .find(([el, , limit]) => limit && el.value.trim().length > limit.max_length);
    if (tooLong) return showError(error, new Error(`${tooLong[1]}: at most ${tooLong[2].max_length} characters (you typed ${tooLong[0].value.trim().length}).`));
    const reason = await askReason("Why change this session?", "name the session", "Recorded in the audit log with the old and new values.");
    if (!reason) return;
    await guarded(save, error, async () => {
      await patch(`/api/sessions/${encodeURIComponent(s.id)}`, { participant: participant.value.trim(), notes: notes.value.trim(), reason });
      await refreshSessions();
    });
  });
  const editor = h("tr", { class: "session-edit-row", dataset: { session: s.id } }, h("td", { colspan: 9 }, form));
  row.classList.add("editing");
  row.after(editor);
  participant.focus();
}

function trainFrom(s) {
  $("#train-session").value = s.id;
  location.hash = "#train";
}

async function remove(s, button) {
  const f = sessionFacts(s);
  const decoders = state.decoders.filter((d) => d.session === s.id).length;
  const also = decoders ? ` and the ${decoders === 1 ? "decoder" : `${decoders} decoders`} trained on it` : "";
  const ok = await confirmAction(
    "Delete this session?",
    `The session of ${f.participant} (${f.trials} trials)${also} will be removed from the store. The audit trail keeps its rows.`,
  );
  if (!ok) return;
  await guarded(button, "sessions-error", async () => {
    await del(`/api/sessions/${encodeURIComponent(s.id)}`);
    if ($("#session-preview-card").dataset.session === s.id) $("#session-preview-card").hidden = true;
    await refreshSessions();
    const left = await refreshDecoders();
    if (state.decoderId && !left.some((d) => d.id === state.decoderId)) {
      await selectDecoder(left.length ? left[left.length - 1].id : null);
    }
  });
}

/** Plot a session's cue per DOF with a few feature channels (downsampled by the server). */
async function preview(s) {
  const card = $("#session-preview-card");
  card.hidden = false;
  card.dataset.session = s.id;
  $("#session-preview-title").textContent = `Session preview — ${sessionFacts(s).participant}`;
  clearError("session-preview-error");
  try {
    const traces = await get(`/api/sessions/${encodeURIComponent(s.id)}/traces?max_points=1500`);
    const t = traces.t_s || [];
    // cue and features are {name: values}; DOFs in the session's order.
    const names = Object.keys(traces.cue || {});
    const data = names.map((name, i) => ({
      x: t, y: traces.cue[name], name: "cue", legendgroup: "cue", showlegend: i === 0,
      line: { color: COLORS.cue, width: 1.5 }, yaxis: axisRef(i), type: "scatter", mode: "lines",
    }));
    const features = Object.entries(traces.features || {}).slice(0, 8);
    const rows = [...names];
    if (features.length) {
      rows.push(`features (${features.length} shown, z-scored)`);
      const k = names.length;
      features.forEach(([channel, values], j) => {
        data.push({
          x: t, y: zscore(values), name: channel, yaxis: axisRef(k), type: "scatter", mode: "lines",
          line: { width: 1 }, opacity: 0.7, legendgroup: "features", showlegend: j === 0 ? true : false,
        });
      });
    }
    const layout = stackedLayout(rows, { yRange: [-1.05, 1.05] });
    if (features.length) {
      const key = `yaxis${rows.length}`;
      layout[key] = { ...layout[key], range: [-3, 6], tickvals: [0] };
    }
    const rate = traces.rate_hz || 30;
    layout.shapes = (traces.trials || []).map(([a, b]) => ({
      type: "rect", xref: "x", yref: "paper", x0: a / rate, x1: b / rate, y0: 0, y1: 1,
      fillcolor: "#fde68a", opacity: 0.18, line: { width: 0 },
    }));
    await plotly().react("session-preview-chart", data, layout, CONFIG);
  } catch (err) {
    showError("session-preview-error", err);
  }
}

function zscore(values) {
  const n = values.length || 1;
  const mean = values.reduce((a, b) => a + b, 0) / n;
  const sd = Math.sqrt(values.reduce((a, b) => a + (b - mean) ** 2, 0) / n) || 1;
  return values.map((v) => (v - mean) / sd);
}

function setupUpload() {
  const form = $("#upload-form");
  const bar = progressLine("upload");
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const input = $("#upload-file");
    $("#upload-status").textContent = "";
    const file = input.files && input.files[0];
    if (!file) {
      showError("upload-error", new Error("Choose a session file first."));
      return;
    }
    await guarded($("#upload-button"), "upload-error", async () => {
      bar.show(0, file.name);
      try {
        const session = await upload("/api/sessions", file, (f, loaded, total) =>
          bar.show(f, `${(loaded / 1048576).toFixed(1)} of ${(total / 1048576).toFixed(1)} MiB`),
        );
        $("#upload-status").textContent = `Stored ${file.name}: ${sessionFacts(session).trials} trials.`;
        form.reset();
        await refreshSessions();
      } finally {
        bar.hide();
      }
    });
  });
}

function setupSimulate() {
  $("#simulate-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    $("#simulate-status").textContent = "";
    const fields = ["#simulate-seed", "#simulate-trials", "#simulate-hold"].map((id) => readField($(id)));
    const bad = fields.find((f) => !f.ok);
    if (bad) return showError("simulate-error", new Error(bad.message));
    const [seed, trials, hold] = fields.map((f) => f.value);
    await guarded($("#simulate-button"), "simulate-error", async () => {
      $("#simulate-status").textContent = "Simulating…";
      const answer = await post("/api/sessions/simulate", { preset: $("#simulate-preset").value, seed, trials, hold_s: hold });
      // The answer is the session (201) or, should simulation run as a job, a job (202).
      let session = answer;
      if (answer && answer.kind && answer.state) {
        const job = await followJob(answer, (j) => {
          $("#simulate-status").textContent = `Simulating… ${Math.round((j.progress || 0) * 100)} %`;
        });
        const id = job.result && (job.result.session || job.result.id);
        session = await get(`/api/sessions/${encodeURIComponent(id)}`);
      }
      const f = sessionFacts(session);
      $("#simulate-status").textContent = `Simulated ${f.participant}: ${f.trials} trials.`;
      await refreshSessions();
    });
  });
}

export function setupSessions() {
  setupUpload();
  setupSimulate();
  $("#sessions-refresh").addEventListener("click", (ev) =>
    guarded(ev.currentTarget, "sessions-error", async () => {
      await refreshSessions();
      await refreshDecoders();
    }),
  );
  on("sessions", renderTable);
}
