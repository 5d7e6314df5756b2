"""Signals, Record and the participant's page in a real browser (issue 16): a simulated
participant streams raw EMG and neural voltage over LSL in real time with three broken
channels, following the cue of the recording handtune runs; the Signals view shows one level
bar per channel and flags exactly the broken ones, the exclude switch and a raw trace work;
the Record view records a short cued session with its progress, the participant's page shows
the trial and the hand, and the session is stored with the excluded channel. Screenshots:
signals, record, patient (docs)."""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    live_server,
    open_dashboard,
    screenshot,
    wait_for,
)
from handtune.signals.monitor import WINDOW_BINS

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect
pylsl = pytest.importorskip("pylsl")

FAULTS = {"emg3": "flat", "emg7": "clipped", "emg12": "mains50"}
# The viser viewer has drawn n frames: its pace script counts them in software WebGL (at most
# 12 a second, handtune/viewer/pace.js; viser draws on demand, and at least once a second);
# with a GPU nothing is counted and nothing slows it, so there is nothing to wait for.
VIEWER_DREW = """(n) => { const p = window.handtuneViewerPace;
  return Boolean(p) && (!p.software || p.frames >= n); }"""
# Every phase the participant's page shows from now on, with the movement shown with it: "move"
# lasts one 0.3 s ramp a trial, too short to catch reliably by looking now and then.
WATCH_PHASES = """() => {
  const phase = document.getElementById("patient-phase");
  const movement = document.getElementById("patient-movement");
  const shown = window.phasesShown = [];
  const note = () => {
    const now = [phase.textContent, movement.textContent];
    const last = shown[shown.length - 1];
    if (!last || last[0] !== now[0] || last[1] !== now[1]) shown.push(now);
  };
  note();
  new MutationObserver(note).observe(phase, { childList: true, characterData: true, subtree: true });
}"""
# Every text the elements of these ids show from now on (window.textsShown[id]): a 6-trial
# recording lasts ~13 s, and on a busy machine a trial or a 1 s hold has passed before the test
# looks, so the test asks what was shown, not what shows now.
WATCH_TEXTS = """(ids) => {
  const shown = window.textsShown = {};
  for (const id of ids) {
    const el = document.getElementById(id);
    const seen = shown[id] = [];
    const note = () => {
      const now = el.textContent.trim();
      if (seen[seen.length - 1] !== now) seen.push(now);
    };
    note();
    new MutationObserver(note).observe(el, { childList: true, characterData: true, subtree: true });
  }
}"""
SHOWED = """([id, text]) => (window.textsShown[id] || []).some((t) => t.includes(text))"""


class Streamer:
    """The participant: real-time raw LSL streams that follow handtune's cue (read from
    GET /api/recordings/current fifteen times a second)."""

    def __init__(self, client, stream_type: str):
        from handtune.simulate import Participant
        from handtune.simulate.raw_stream import (
            CueFollower,
            RawParticipantStream,
            lsl_stream_infos,
        )

        p = Participant.from_preset("amputee-emg", 2)
        self.stream = RawParticipantStream(p, neural_electrodes=8, faults=FAULTS)
        self.follower = CueFollower(p)
        infos = lsl_stream_infos(self.stream, name=stream_type, stream_type=stream_type)
        self.outlets = {i.name().rsplit("-", 1)[1]: pylsl.StreamOutlet(i) for i in infos}
        self.rates = {i.name().rsplit("-", 1)[1]: i.nominal_srate() for i in infos}
        self.client = client
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        cue, k, t0 = np.zeros(6), 0, time.perf_counter()
        lsl0 = pylsl.local_clock()
        while not self._stop.is_set():
            if k % 2 == 0:
                r = self.client.get("/api/recordings/current")
                state = r.json() if r.status_code == 200 else None
                cue = np.array(state["cue"]) if state and state["state"] == "running" \
                    else np.zeros(6)
            for kind, x in self.stream.frame(self.follower.step(cue)).items():
                # stamped on the amplifier's schedule (its last sample's time), as a real one
                # does: a thread the busy machine holds up sends late, never with a gap
                self.outlets[kind].push_chunk(x, lsl0 + (k + 1) / 30 - 1 / self.rates[kind])
            k += 1
            time.sleep(max(0.0, t0 + k / 30 - time.perf_counter()))

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5)


def wait_viewer_frames(iframe, frames: int, *, from_now: bool = False) -> None:
    """Wait until the viser viewer in the ``iframe`` element (a locator) has drawn ``frames``
    frames since it loaded, or ``from_now`` (see :data:`VIEWER_DREW`). Polled on a timer:
    Playwright's animation-frame polling there would go through the pace script and count."""
    frame = iframe.element_handle().content_frame()
    frame.wait_for_function("() => Boolean(window.handtuneViewerPace)", polling=100,
                            timeout=30_000)
    start = frame.evaluate("window.handtuneViewerPace.frames") if from_now else 0
    frame.wait_for_function(VIEWER_DREW, arg=start + frames, polling=100, timeout=30_000)


def test_signals_record_and_the_participant_page(browser, live_server, api):  # noqa: F811
    stream_type = f"exg-{uuid.uuid4().hex[:6]}"
    streamer = Streamer(api, stream_type)
    try:
        with open_dashboard(browser, live_server,
                            viewport={"width": 1440, "height": 900}) as dashboard:
            page = dashboard.page
            page.click("#tab-signals")
            expect(page.locator("#view-signals")).to_be_visible()
            page.select_option("#signals-source", "lsl-raw")
            page.fill("#signals-lsl", stream_type)
            page.click("#signals-start")
            expect(page.locator("#signals-state")).to_have_text("running", timeout=30_000)
            rows = page.locator("#signals-channels .signal-row")
            expect(rows).to_have_count(8 + 32)
            # the broken channels are flagged, and only they
            for name, flag in (("emg3", "flat"), ("emg7", "saturated"), ("emg12", "mains")):
                expect(page.locator(f'.signal-row[data-name="{name}"] .flag')).to_have_text(
                    flag, timeout=30_000)
            # a whole new window (WINDOW_BINS level updates, 1 s) judged after the three flags
            # showed: no other channel is flagged on it either
            seq = api.get("/api/signals").json()["seq"]
            page.wait_for_function(
                "n => (window.handtuneSignals.levels || {}).seq >= n",
                arg=seq + WINDOW_BINS, timeout=10_000)
            flagged = page.eval_on_selector_all(
                ".signal-row.flagged", "rows => rows.map(r => r.dataset.name)")
            assert sorted(flagged) == ["emg12", "emg3", "emg7"]
            # switch emg3 off; trace emg5 and neural1
            page.click('.signal-row[data-name="emg3"] input[role="switch"]')
            expect(page.locator('.signal-row[data-name="emg3"]')).to_have_class(
                "signal-row kind-emg flagged excluded")
            page.check('.signal-row[data-name="emg5"] input[aria-label="trace emg5"]')
            page.check('.signal-row[data-name="neural1"] input[aria-label="trace neural1"]')
            page.wait_for_selector("#signals-traces .scatterlayer .trace")
            # both traces drawn (an envelope of two lines each), not only the first one's
            page.wait_for_function(
                "() => (document.getElementById('signals-traces').data || []).length === 4",
                timeout=10_000)
            screenshot(page, "signals", docs=True, full_page=True)
            assert [c["name"] for c in api.get("/api/signals").json()["channels"]
                    if c["excluded"]] == ["emg3"]

            # -- record a short cued session -------------------------------------------------
            page.click("#signals-next")
            expect(page.locator("#view-record")).to_be_visible()
            expect(page.locator("#record-excluded")).to_contain_text("emg3")
            page.fill("#record-participant", "demo participant")
            # a short cue (the server takes rest >= 0.3 s, ramp >= 0.1 s: RecordRequest); the
            # 1 s hold leaves the page's polls (every 0.5 s) a whole hold to show
            page.fill("#record-trials", "2")
            page.fill("#record-hold", "1")
            page.fill("#record-rest", "0.5")
            page.fill("#record-ramp", "0.3")
            boxes = page.locator('#record-movements input[type="checkbox"]')
            for i in range(3, 13):  # three movements
                boxes.nth(i).uncheck()
            page.fill("#record-notes", "demo: three movements, two trials each")
            page.evaluate(WATCH_TEXTS, ["record-trial-text", "record-phase"])
            page.click("#record-start")
            expect(page.locator("#record-run")).to_be_visible()
            # the participant's page, a click away (on a second screen), opened as the recording
            # starts: its hand loads while the first trial plays (it is checked below)
            with page.context.expect_page() as opened:
                page.click("#record-patient-link")
            patient = opened.value
            patient.set_viewport_size({"width": 1280, "height": 800})
            patient.wait_for_selector("#patient-phase", state="attached")
            patient.evaluate(WATCH_PHASES)
            patient.evaluate(WATCH_TEXTS, ["patient-trial"])
            page.wait_for_function(SHOWED, arg=["record-trial-text", "trial 2 of 6"],
                                   polling=100, timeout=60_000)
            frame = page.frame_locator("#viewer-frame")
            expect(frame.locator("canvas").first).to_be_visible(timeout=30_000)
            page.wait_for_function(
                "([id, text]) => (window.textsShown[id] || []).includes(text)",
                arg=["record-phase", "hold"], polling=100, timeout=30_000)
            # the hand at its hold pose: two more frames drawn
            wait_viewer_frames(page.locator("#viewer-frame"), 2, from_now=True)
            screenshot(page, "record", docs=True)

            # -- the participant's page: the trial, the hand and what to do --------------------
            expect(patient.locator("#patient-hand")).to_be_visible(timeout=30_000)
            expect(patient.frame_locator("#patient-hand").locator("canvas").first
                   ).to_be_visible(timeout=30_000)
            patient.wait_for_function(SHOWED, arg=["patient-trial", "of 6"], polling=100,
                                      timeout=30_000)
            # the viewer's first frames after connecting (a second's worth at its software pace)
            wait_viewer_frames(patient.locator("#patient-hand"), 12)
            # it said "move", naming the movement (see WATCH_PHASES)
            _, movement = patient.wait_for_function(
                """() => window.phasesShown.find(([phase]) => phase === "move")""",
                timeout=30_000).json_value()
            assert movement.strip()
            screenshot(patient, "patient", docs=True)

            expect(page.locator("#record-done")).to_be_visible(timeout=120_000)
            expect(page.locator("#record-done-text")).to_contain_text("Stored as session")
            expect(patient.locator("#patient-trial")).to_contain_text("thank you")
            session_id = page.evaluate("window.handtuneRecord.sessionId")
            stored = api.get(f"/api/sessions/{session_id}").json()
            meta = stored["meta"]
            # the cue typed in the form, whole: 3 x 2 trials of 15 frames at rest, 9 of ramp,
            # 30 of hold and 9 of return, then a final rest of 15 (30 Hz)
            cue = meta["settings"]
            assert (cue["trials"], cue["rest_s"], cue["ramp_s"], cue["hold_s"]) == (2, 0.5, 0.3, 1)
            assert stored["n_trials"] == 6 and stored["n_samples"] == 6 * (15 + 9 + 30 + 9) + 15
            assert meta["participant"] == "demo participant"
            assert meta["excluded_channels"] == ["emg3"] and meta["raw"]["kept"]
            assert meta["notes"] == "demo: three movements, two trials each"
            page.click("#record-train")
            expect(page.locator("#view-train")).to_be_visible()
            assert page.input_value("#train-session") == session_id
            dashboard.check_no_errors()
    finally:
        streamer.stop()
        api.post("/api/signals/stop")
