"""The Train view in a real browser (issue 7 §4): from a session's row to a trained decoder
with its lag and selected channels. The session is simulated through the API (the Sessions
test simulates one through the page). Screenshot: train (docs)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
    TRAIN,
    api,
    browser,
    ensure_session,
    live_server,
    open_dashboard,
    screenshot,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_train_from_a_session_row(browser, live_server, api):  # noqa: F811 - fixtures
    session = ensure_session(api)
    before = {d["id"] for d in api.get("/api/decoders").json()}
    with open_dashboard(browser, live_server) as dashboard:  # after the session exists
        page = dashboard.page
        page.click("#tab-sessions")
        row = page.locator(f'#sessions-table tbody tr[data-session="{session["id"]}"]')
        row.get_by_role("button", name="Train").click()
        expect(page.locator("#view-train")).to_be_visible()
        expect(page.locator("#train-session")).to_have_value(session["id"])
        expect(page.locator("#train-channels")).to_have_value(str(TRAIN["channels"]))
        page.click("#train-button")

        def trained() -> list[dict]:
            return [d for d in api.get("/api/decoders").json() if d["id"] not in before]

        new = wait_for(trained, 120, "the decoder the page trained")[0]["id"]
        # the page shows it (before, it may show the facts of another decoder of the store)
        page.wait_for_function(
            "(id) => (window.handtune.state.decoder || {}).id === id", arg=new, timeout=60_000)
        lag = page.locator('#train-result-list dd[data-fact="lag"]')
        expect(lag).to_contain_text("samples", timeout=60_000)
        expect(
            page.locator('#train-result-list dd[data-fact="selected-channels"]')
        ).to_contain_text("48")
        screenshot(page, "train", docs=True)
        added = [d for d in api.get("/api/decoders").json() if d["id"] not in before]
        assert [d["session"] for d in added] == [session["id"]]
        assert len(added[0]["selected_channels"]) == 48
        expect(lag).to_contain_text(f"{added[0]['lag_samples']} samples")
        dashboard.check_no_errors()
