"""The live part in a real browser (issue 7 §4): start the simulated participant from the dock,
move a threshold slider with the keyboard and check through the API that the parameter and the
audit changed and that the live output follows; the viser canvas renders and the hand moves
(pixel difference of two screenshots); the hand-matching task in the Live view. The decoder is
trained through the API; each test starts the loop it needs and stops it. Screenshots: tune
(the main screen, live) and live (docs)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    arrays,
    browser,
    ensure_decoder,
    frame_image,
    give_reason,
    live_server,
    open_dashboard,
    screenshot,
    start_live,
    stop_live,
    ticks,
    wait_for,
)
from handtune.decoder import modify

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect
Image = pytest.importorskip("PIL.Image")
ImageChops = pytest.importorskip("PIL.ImageChops")
pytest.importorskip("websockets.sync.client")


@pytest.fixture()
def decoder_id(api) -> Iterator[str]:  # noqa: F811 - fixture
    """The decoder, with no loop running before or after the test."""
    did = ensure_decoder(api)["id"]
    stop_live(api)
    yield did
    stop_live(api)


def _task_started(response) -> bool:
    """The answer to the page's POST /api/live/task (the task it started)."""
    return response.request.method == "POST" and response.url.split("?")[0].endswith(
        "/api/live/task")


def test_a_keyboard_threshold_change_reaches_the_live_output(
    browser, live_server, api, decoder_id  # noqa: F811 - fixtures
):
    did = decoder_id
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")  # no 3D hand here: it slows every frame of the page
        expect(page.locator("#viewer-off")).to_be_visible()

        # -- start the simulated participant from the dock ------------------------------------
        page.select_option("#live-source", "simulator")
        page.click("#live-start")
        give_reason(page)  # the prefilled reason (issue 15)
        expect(page.locator("#live-state")).to_contain_text("running", timeout=15_000)
        assert api.get("/api/live").json()["state"] == "running"

        # Pick the DOF whose positive filter state most often sits where the current parameters
        # give output 0: there a threshold of 0 gives output > 0, so the change must show.
        params0 = api.get(f"/api/decoders/{did}/params").json()
        history = api.get(f"/api/decoders/{did}/params/history").json()
        thresholds0, gains0 = arrays(params0)
        before = ticks(live_server, 1.5)
        assert len(before) > 15, f"live stream: {len(before)} ticks in 1.5 s"
        raw = np.array([t["raw"] for t in before])
        held = (raw > 0.005) & (modify(raw, thresholds0, gains0) == 0) & (gains0[:, 0] > 0)
        counts = held.sum(axis=0)
        d = int(np.argmax(counts))
        name = params0["dofs"][d]["name"]
        assert counts[d] > 0, f"no DOF's filter state sat below its threshold: max {raw.max(0)}"

        # The keyboard: three steps right, then Home (-> 0).
        number = page.locator(f"#threshold-{name}-pos-number")
        start = float(number.input_value())
        page.locator(f"#threshold-{name}-pos").focus()
        for _ in range(3):
            page.keyboard.press("ArrowRight")
        expect(number).to_have_value(f"{min(round(start + 0.03, 2), 0.94):.2f}")
        page.keyboard.press("Home")
        expect(number).to_have_value("0.00")
        page.evaluate("window.handtune.settled()")

        def changed():
            p = api.get(f"/api/decoders/{did}/params").json()
            return p if p["dofs"][d]["threshold"]["pos"] == 0.0 else None

        params1 = wait_for(changed, 10, f"{name}.threshold.pos = 0 through the API")
        assert params1["version"] > params0["version"]
        audit = api.get("/api/audit",
                        params={"decoder": did, "since": history[-1]["created"]}).json()
        rows = [r for r in audit if r["path"] == f"{name}.threshold.pos" and r["source"] == "page"]
        assert rows, f"no audit row from the page for {name}.threshold.pos: {audit[-5:]}"
        assert rows[0]["old"] == pytest.approx(start, abs=0.005) and rows[-1]["new"] == 0.0
        assert rows[-1]["version"] == params1["version"]
        expect(page.locator("#tune-version")).to_contain_text(f"version {params1['version']}")

        # The live output now follows the new threshold: output = modify(raw) with the new
        # set, and it moves where the old set held it at 0.
        thresholds1, gains1 = arrays(params1)
        differs = 0
        for _ in range(8):  # the state may sit where both sets agree for a while: look ~8 s
            after = ticks(live_server, 1.0)[3:]  # a fresh stream: every tick is past the change
            raw1 = np.array([t["raw"] for t in after])
            output1 = np.array([t["output"] for t in after])
            # The stream rounds to 6 decimals; the gain (up to ~3) amplifies raw's rounding.
            np.testing.assert_allclose(
                output1[:, d], modify(raw1, thresholds1, gains1)[:, d], atol=2e-5
            )
            old_rule = modify(raw1, thresholds0, gains0)[:, d]
            differs += int(np.sum(np.abs(output1[:, d] - old_rule) > 1e-3))
            if differs:
                break
        assert differs, f"the live output of {name} did not change with its threshold"
        dashboard.check_no_errors()


def test_the_viser_hand_renders_and_moves(browser, live_server, api, decoder_id):  # noqa: F811
    start_live(api, decoder_id)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        expect(page.locator("#view-tune")).to_be_visible()  # the main screen, hand on
        # Started through the API: the page sees it at its next poll (every 2 s).
        expect(page.locator("#live-state")).to_contain_text("running", timeout=30_000)
        frame = page.frame_locator("#viewer-frame")
        expect(frame.locator("canvas").first).to_be_visible(timeout=30_000)
        page.wait_for_timeout(500)  # the scene's first frames
        box = page.locator("#viewer-frame").bounding_box()
        shot = screenshot(page, "tune", docs=True)  # the main screen, live
        first = (
            Image.open(shot)
            .convert("RGB")
            .crop(
                (
                    round(box["x"]),
                    round(box["y"]),
                    round(box["x"] + box["width"]),
                    round(box["y"] + box["height"]),
                )
            )
        )
        extrema = first.convert("L").getextrema()
        assert extrema[1] - extrema[0] > 40, f"the viewer looks blank (grey levels {extrema})"
        moved = 0.0
        for _ in range(8):  # the participant rests between movements: look for up to ~6 s
            page.wait_for_timeout(750)
            later = frame_image(page).resize(first.size)
            diff = np.asarray(ImageChops.difference(first, later).convert("L"))
            moved = float((diff > 24).mean())
            if moved > 0.002:
                break
        assert moved > 0.002, f"the hand did not move: {moved:.4%} of the viewer's pixels changed"
        page.wait_for_selector("#live-chart .scatterlayer .trace")
        # Software WebGL here (SwiftShader): the viewer paces itself (frontend/js/viewer_pace.js).
        viewer = next(f for f in page.frames if "/viewer/" in f.url)
        pace = viewer.evaluate("window.handtuneViewerPace")
        assert pace["software"] and "SwiftShader" in pace["renderer"], pace
        assert pace["fps"] == 12
        before = viewer.evaluate("[window.handtuneViewerPace.frames, performance.now()]")
        page.wait_for_timeout(3000)
        after = viewer.evaluate("[window.handtuneViewerPace.frames, performance.now()]")
        rate = (after[0] - before[0]) / ((after[1] - before[1]) / 1000)
        assert 2 < rate <= 12.5, f"the hand drew {rate:.1f} frames/s (cap 12; it moves at 30 Hz)"
        antialias = viewer.evaluate(
            "Array.from(document.querySelectorAll('canvas')).map((c) => c.getContext('webgl2'))"
            ".filter(Boolean).map((gl) => gl.getContextAttributes().antialias)")
        assert antialias and not any(antialias), antialias
        dashboard.check_no_errors()


def test_hand_matching_task_and_stop(browser, live_server, api, decoder_id):  # noqa: F811
    """The task in simulated time (seconds, not minutes) while the participant runs; then the
    Live view's Stop."""
    start_live(api, decoder_id)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")  # the task needs no 3D hand
        expect(page.locator("#viewer-off")).to_be_visible()
        page.click("#tab-live")
        expect(page.locator("#view-live")).to_be_visible()
        expect(page.locator("#live-state")).to_contain_text("running", timeout=30_000)
        page.fill("#task-trials", "1")
        page.fill("#task-duration", "2")
        page.fill("#task-rest", "0.5")
        page.select_option("#task-clock", "virtual")
        with page.expect_response(_task_started) as started:
            page.click("#task-button")
        task = started.value.json()["id"]
        # the scores of this task (the page opens on the decoder's last one, if any)
        expect(page.locator("#task-which")).to_contain_text(f"Task {task},", timeout=60_000)
        scores = page.locator("#task-table tbody tr")
        expect(scores).to_have_count(2, timeout=60_000)
        expect(page.locator('#task-table tr[data-condition="kf"]')).to_contain_text("16")
        page.locator("#task-table").scroll_into_view_if_needed()
        screenshot(page, "live", docs=True)

        page.click("#live-stop")
        expect(page.locator("#live-state")).not_to_contain_text("running", timeout=10_000)
        assert api.get("/api/live").json()["state"] != "running"
        dashboard.check_no_errors()
