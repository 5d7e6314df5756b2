"""Signing in to the dashboard in a real browser (issue 7 §4): without the token the page says
how to sign in; the token in the address sets the cookie and leaves the address bar, and the
cookie alone signs in afterwards. The store is empty (this module's own server)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
    VIEWPORT,
    api,
    browser,
    live_server,
    open_dashboard,
)

pytestmark = pytest.mark.browser

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_without_the_token_the_page_says_how_to_sign_in(browser, live_server):  # noqa: F811
    stranger = browser.new_context(viewport=VIEWPORT)
    try:
        lost = stranger.new_page()
        lost.goto(f"{live_server.url}/")
        lost.wait_for_selector("body[data-ready='1']")
        expect(lost.locator("#global-error")).to_contain_text("Not signed in")
    finally:
        stranger.close()


def test_the_token_signs_in_then_the_cookie(browser, live_server, api):  # noqa: F811
    assert api.get("/api/decoders").json() == []
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        assert "token=" not in page.url
        expect(page.locator("#global-error")).to_be_hidden()
        expect(page.locator("#view-sessions")).to_be_visible()  # no decoder yet: Sessions first
        assert page.evaluate("typeof window.Plotly") == "object", "plotly.js did not load"
        [cookie] = [c for c in page.context.cookies() if c["name"] == "handtune_token"]
        assert cookie["value"] == live_server.token and cookie["httpOnly"]
        page.goto(f"{live_server.url}/")  # the cookie from the first visit signs us in
        page.wait_for_selector("body[data-ready='1']")
        expect(page.locator("#global-error")).to_be_hidden()
        expect(page.locator("#view-sessions")).to_be_visible()
        dashboard.check_no_errors()
