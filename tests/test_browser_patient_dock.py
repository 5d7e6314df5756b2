"""The hand while a session is recorded (issue 27 item 7): the Record view's dock shows the hand
playing the cue, and not the live loop's Start and Stop, its "stopped" badge or its empty
traces; the participant's page (/patient) frames the whole hand, fingertips to forearm, on a
wide and on a tall screen. Screenshots: record-dock, patient-wide, patient-tall."""

from __future__ import annotations

import io

import numpy as np
import pytest

from browser_support import (  # noqa: F401 - fixtures
    SCREENSHOTS,
    api,
    browser,
    live_server,
    open_dashboard,
    screenshot,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

SOURCE = {"kind": "simulator", "preset": "amputee-emg", "seed": 0}
VIEWER_DREW = """(n) => { const p = window.handtuneViewerPace;
  return Boolean(p) && (!p.software || p.frames >= n); }"""


def _skin(png: bytes) -> np.ndarray:
    """(H, W) bool: the hand's skin colour (the procedural hand is one beige; the floor grid,
    the sky, the spheres and the overlay are grey, white or dark; the orange of a browser's
    notice is redder)."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return ((r - b > 35) & (r - b < 120) & (r - g > 5) & (r - g < 40) & (g - b > 10) & (r > 100))


def test_the_record_view_shows_the_hand_and_not_the_live_loop(browser, live_server, api):  # noqa: F811
    assert api.post("/api/signals/start", json={"source": SOURCE}).status_code == 200
    r = api.post("/api/recordings", json={"source": SOURCE, "trials": 1, "hold_s": 20,
                                          "movements": ["index_flex+"], "participant": "P-1"})
    assert r.status_code in (200, 201, 202), r.text
    try:
        with open_dashboard(browser, live_server) as dashboard:
            page = dashboard.page
            page.click("#tab-record")
            expect(page.locator("#view-record")).to_be_visible()
            expect(page.locator("#record-run")).to_be_visible(timeout=30_000)
            expect(page.locator("#record-state")).not_to_have_text("", timeout=30_000)
            expect(page.locator("#viewer-frame")).to_be_visible()
            expect(page.locator("#dock-record-note")).to_be_visible()
            expect(page.locator("#viewer-toggle")).to_be_visible()  # the 3D hand's switch
            for hidden in ("#live-start", "#live-stop", "#live-state", "#live-chart",
                           "#live-source"):
                expect(page.locator(hidden)).to_be_hidden()
            screenshot(page, "record-dock")
            # Tune still has the live loop's controls
            page.click("#tab-tune")
            expect(page.locator("#live-start")).to_be_visible()
            expect(page.locator("#dock-record-note")).to_be_hidden()
            dashboard.check_no_errors()
    finally:
        current = api.get("/api/recordings/current").json()
        if current and current.get("id") and current.get("state") not in ("done", "failed",
                                                                           "cancelled"):
            api.post(f"/api/recordings/{current['id']}/cancel", json={})
        api.post("/api/signals/stop")


@pytest.mark.parametrize(("name", "width", "height"), [("wide", 1280, 800), ("tall", 900, 1100)])
def test_the_participants_page_frames_the_whole_hand(browser, live_server, name, width,  # noqa: F811
                                                     height):
    with open_dashboard(browser, live_server, viewport={"width": width, "height": height}) as d:
        page = d.page
        page.goto(f"{live_server.url}/patient")
        expect(page.locator("#patient-hand")).to_be_visible(timeout=30_000)
        expect(page.frame_locator("#patient-hand").locator("canvas").first).to_be_visible(
            timeout=30_000)

        # the viewer's first frames (a second's worth at its software pace; see
        # test_browser_record.VIEWER_DREW), then the page as the participant sees it
        frame = page.locator("#patient-hand").element_handle().content_frame()
        frame.wait_for_function("() => Boolean(window.handtuneViewerPace)", polling=100,
                                timeout=30_000)
        frame.wait_for_function(VIEWER_DREW, arg=12, polling=100, timeout=30_000)
        def hand() -> tuple[np.ndarray, np.ndarray] | None:  # the hand's pixels, once drawn
            mask = _skin(page.screenshot())
            return np.nonzero(mask) if mask.sum() > 2000 else None

        rows, cols = wait_for(hand, 30, "the hand on the page")
        page.screenshot(path=str(SCREENSHOTS / f"patient-{name}.png"))
        margin = 0.02
        # nothing of the hand within 2 % of the left, right or bottom edge (a few stray
        # pixels of another colour aside: the quantiles of the hand's pixels)
        left, right = np.quantile(cols, [0.001, 0.999])
        assert left > margin * width and right < (1 - margin) * width, (left, right)
        assert np.quantile(rows, 0.999) < (1 - margin) * height, np.quantile(rows, 0.999)
