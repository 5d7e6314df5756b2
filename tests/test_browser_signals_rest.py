"""The Signals view on a simulated participant's feature frames (issue 27 item 5): once the
API says the monitor has settled, the summary says how many channels are flagged, without a
switch toggled or the view reopened, and a participant at rest has at most 2 % of its 720
channels flagged (neural firing rates legitimately 0, EMG envelopes judged on their level).
Screenshot: signals-simulator."""

from __future__ import annotations

import re

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    dashboard,
    live_server,
    screenshot,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_the_summary_follows_the_monitor_and_a_resting_participant_is_not_flagged(
        dashboard, api):  # noqa: F811
    page = dashboard.page
    page.click("#tab-signals")
    expect(page.locator("#view-signals")).to_be_visible()
    page.select_option("#signals-source", "simulator")
    page.select_option("#signals-preset", "amputee-emg")
    page.fill("#signals-seed", "0")
    page.click("#signals-start")
    expect(page.locator("#signals-state")).to_have_text("running", timeout=30_000)
    expect(page.locator("#signals-channels .signal-row")).to_have_count(720)
    wait_for(lambda: api.get("/api/signals").json()["settled"], 60, "the monitor settled")
    # the page says so by itself: nothing toggled, the view not reopened
    summary = page.locator("#signals-summary")
    expect(summary).to_contain_text("flagged", timeout=10_000)
    expect(summary).not_to_contain_text("settling")
    flagged = int(re.search(r"(\d+) flagged", summary.text_content()).group(1))
    status = api.get("/api/signals").json()
    assert len(status["channels"]) == 720
    assert flagged <= 0.02 * 720
    assert sum(1 for c in status["channels"] if c["flags"]) <= 0.02 * 720
    screenshot(page, "signals-simulator", full_page=False)
    api.post("/api/signals/stop")
    dashboard.check_no_errors()
