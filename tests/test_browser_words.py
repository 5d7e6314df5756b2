"""Words in a real browser (issue 19 §5): every metric and abbreviation the page shows has a
short explanation behind a "?" (hover, focus or click; Escape hides it), and a field's name stays
its label's words. Screenshot: words-tooltip (docs)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
    UNLABELLED,
    api,
    browser,
    ensure_decoder,
    live_server,
    open_dashboard,
    screenshot,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

# (view, where, term) the page explains
EXPLAINED = [
    ("sessions", "#simulate-form", "seed"),
    ("sessions", "#sessions-table thead", "channels"),
    ("train", "#train-form", "channels"),
    ("train", "#train-form", "split"),
    ("train", "#train-form", "protocol"),
    ("tune", "#tune-words", "threshold"),
    ("tune", "#tune-words", "gain"),
    ("tune", "#tune-words", "mode"),
    ("tune", "#tune-words", "version"),
    ("tune", "#frontier-form", "weight"),
    ("tune", ".traces-head", "deadzone"),
    ("tune", ".traces-head", "raw"),
    ("evaluate", "#metrics-table thead", "intended"),
    ("evaluate", "#metrics-table thead", "unintended"),
    ("evaluate", "#metrics-table thead", "hold"),
    ("evaluate", "#metrics-table tbody", "kf"),
    ("evaluate", "#metrics-table tbody", "mkf"),
    ("live", "#task-form", "window"),
    ("live", "#task-form", "conditions"),
]


def test_every_metric_and_abbreviation_is_explained(browser, live_server, api):  # noqa: F811
    ensure_decoder(api)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")
        for view, where, key in EXPLAINED:
            page.click(f"#tab-{view}")
            if view == "evaluate":
                page.wait_for_selector("#metrics-table tbody tr", timeout=60_000)
            button = page.locator(f"{where} button.info[data-term='{key}']").first
            expect(button).to_be_visible()
            button.hover()
            tip = page.locator(f"#{button.get_attribute('aria-controls')}")
            expect(tip).to_be_visible()
            assert len(tip.inner_text()) > 30, (key, tip.inner_text())
            assert button.get_attribute("aria-label").startswith("What is")
            if (view, key) == ("evaluate", "unintended"):
                screenshot(page.locator("#view-evaluate .card").first, "words-tooltip", docs=True)
            page.keyboard.press("Escape")
            page.mouse.move(0, 0)
            expect(tip).to_be_hidden()
        # the "?" sits beside a label, not in it: the field's name is the label's words
        page.click("#tab-sessions")
        expect(page.locator("#simulate-form").get_by_label("Seed", exact=True)).to_have_attribute("id", "simulate-seed")
        assert page.evaluate(UNLABELLED) == []
        dashboard.check_no_errors()
