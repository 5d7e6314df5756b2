"""Which decoder drives the hand, on every view (issue 13 §1-2), in a real browser: the page
opens the running decoder; editing another one shows a persistent notice with a one-click
switch; a fault (garbage frames from a real LSL outlet on loopback) turns the banner red at
once, and Resume brings the hand back. Screenshots: tune-not-driving, live-fault (docs)."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    ensure_session,
    live_server,
    open_dashboard,
    screenshot,
    stop_live,
    train_decoder,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect
pylsl = pytest.importorskip("pylsl", reason="pylsl is not installed")


@pytest.fixture(scope="module")
def trained(live_server) -> tuple[str, str]:  # noqa: F811 - fixture
    """(older, newer) decoders of one session, trained once for the module's tests (neither
    changes them: they only start and stop loops on them)."""
    with live_server.client() as client:
        session = ensure_session(client)["id"]
        older = train_decoder(client, session)["id"]
        newer = train_decoder(client, session, seed=1)["id"]
    return older, newer


@pytest.fixture()
def two_decoders(api, trained) -> Iterator[tuple[str, str]]:  # noqa: F811 - fixture
    """(older, newer) decoders of one session; no loop runs before or after the test."""
    stop_live(api)
    yield trained
    stop_live(api)


def _live_poll(response) -> bool:
    """A poll of GET /api/live: driving.js's every second (which decoder drives the hand, the
    notice), live.js's every 2 s in Tune and Live."""
    return response.request.method == "GET" and response.url.split("?")[0].endswith("/api/live")


# Records from now on whether the notice was hidden, even for a moment between two checks (a
# record whose old value is not null: the attribute was there before the change).
WATCH_HIDDEN = """(notice) => {
  window.noticeWasHidden = notice.hidden;
  new MutationObserver((records) => {
    window.noticeWasHidden ||= notice.hidden || records.some((r) => r.oldValue !== null);
  }).observe(notice, { attributes: true, attributeFilter: ["hidden"], attributeOldValue: true });
}"""


def test_the_page_edits_the_decoder_that_drives_the_hand_or_says_it_does_not(
    browser, live_server, api, two_decoders  # noqa: F811 - fixtures
):
    older, newer = two_decoders
    r = api.post("/api/live/start", json={"decoder": older, "source": {"kind": "simulator"},
                                          "reason": "browser test"})
    assert r.status_code == 200, r.text
    version = r.json()["params_version"]
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")  # no 3D hand: software WebGL slows every frame here
        page.click("#tab-tune")
        # Tune opens the running decoder, not the newest one.
        expect(page.locator("#decoder-select")).to_have_value(older)
        banner = page.locator("#driving")
        expect(banner).to_be_visible()
        expect(page.locator("#driving-text")).to_contain_text(
            f"parameter version {version}")
        expect(page.locator("#tune-not-driving")).to_be_hidden()
        # Another decoder: a persistent notice that it is not driving the hand.
        page.select_option("#decoder-select", newer)
        notice = page.locator("#tune-not-driving")
        expect(notice).to_be_visible(timeout=15_000)
        expect(notice).to_contain_text("NOT driving the hand")
        # It stays while the page polls, never hidden (watched while we visit the other
        # views): three polls answered are at least two of driving.js's, the first long
        # rendered by the third.
        polls: list = []
        page.on("response", lambda r: polls.append(r) if _live_poll(r) else None)
        notice.evaluate(WATCH_HIDDEN)
        for view in ("sessions", "evaluate", "live"):  # the banner is on every view
            page.click(f"#tab-{view}")
            expect(banner).to_be_visible()
        page.click("#tab-tune")
        while len(polls) < 3:
            page.wait_for_event("response", _live_poll, timeout=5_000)
        expect(notice).to_be_visible()
        assert page.evaluate("window.noticeWasHidden") is False
        screenshot(page, "tune-not-driving", docs=True)
        page.click("#tune-switch")
        expect(page.locator("#decoder-select")).to_have_value(older)
        expect(notice).to_be_hidden()
        dashboard.check_no_errors()


class _Pusher:
    """A real LSL outlet of feature frames at 30 Hz; ``frame`` may be swapped at any time."""

    def __init__(self, frame: np.ndarray):
        self.name = f"handtune-browser-{uuid.uuid4().hex}"
        info = pylsl.StreamInfo(self.name, "Features", len(frame), 30.0, "float32", self.name)
        self.outlet = pylsl.StreamOutlet(info)
        self.frame = frame
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1 / 30):
            self.outlet.push_sample(self.frame.astype(np.float32).tolist())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


def test_a_fault_shows_at_once_and_resume_brings_the_hand_back(
    browser, live_server, api, two_decoders  # noqa: F811 - fixtures
):
    older, _ = two_decoders
    document = api.get(f"/api/decoders/{older}/export").json()
    plausible = np.asarray(document["input_range"], dtype=float).mean(axis=1)
    pusher = _Pusher(plausible)
    try:
        r = api.post("/api/live/start", json={
            "decoder": older, "source": {"kind": "lsl", "name": pusher.name, "timeout_s": 5},
            "reason": "browser test"})
        assert r.status_code == 200, r.text
        with open_dashboard(browser, live_server) as dashboard:
            page = dashboard.page
            page.click("#viewer-toggle")
            page.click("#tab-live")
            banner = page.locator("#driving")
            expect(banner).to_be_visible()
            expect(banner).not_to_have_attribute("data-state", "fault")
            pusher.frame = np.full(len(plausible), 3e38)  # garbage: implausible
            expect(banner).to_have_attribute("data-state", "fault", timeout=10_000)
            expect(page.locator("#driving-text")).to_contain_text("FAULT")
            expect(page.locator("#driving-resume")).to_be_visible()
            status = api.get("/api/live").json()
            assert status["state"] == "fault" and status["faults"]["implausible_frames"] > 0
            wait_for(lambda: api.get("/api/live").json()["last"]["command"] == [0.0] * 6,
                     5, "the hand at rest")
            screenshot(page, "live-fault", docs=True)
            pusher.frame = plausible
            page.click("#driving-resume")
            expect(banner).not_to_have_attribute("data-state", "fault", timeout=5000)
            assert api.get("/api/live").json()["state"] == "running"
            dashboard.check_no_errors()
    finally:
        stop_live(api)
        pusher.close()
