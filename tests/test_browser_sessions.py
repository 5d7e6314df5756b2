"""The Sessions view in a real browser (issue 7 §4): an invalid upload shows the API's error
where the upload was made; the simulate form refuses what the server's limits refuse; a
simulated demo participant is listed and previewed. And signing in (issue 7 §4): without the
token the page says how to sign in; the token in the address sets the cookie and leaves the
address bar, and the cookie alone signs in afterwards (moved here from test_browser_signin:
both need a store without a decoder, one server for the two). The store starts empty and no
test adds a decoder (this module's own server). Screenshots: sessions-upload-error, sessions
(docs)."""

from __future__ import annotations

import re

import pytest

from browser_support import (  # noqa: F401 - fixtures
    VIEWPORT,
    api,
    browser,
    dashboard,
    live_server,
    open_dashboard,
    screenshot,
)

pytestmark = pytest.mark.browser

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


# -- signing in (the store without a decoder) --------------------------------------------------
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
    with open_dashboard(browser, live_server) as signed_in:
        page = signed_in.page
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
        signed_in.check_no_errors()


# -- the Sessions view ---------------------------------------------------------------------------
def test_sessions_upload_simulate_and_preview(dashboard, api):  # noqa: F811 - fixtures
    page = dashboard.page
    assert api.get("/api/sessions").json() == []
    expect(page.locator("#view-sessions")).to_be_visible()  # no decoder yet: Sessions first

    # -- an invalid upload shows the API's error where the upload was made ----------------------
    page.set_input_files(
        "#upload-file",
        files=[
            {
                "name": "broken.npz",
                "mimeType": "application/octet-stream",
                "buffer": b"this is not a zip archive",
            }
        ],
    )
    page.click("#upload-button")
    error = page.locator("#upload-error")
    expect(error).to_be_visible()
    expect(error).to_contain_text("zip")
    screenshot(page, "sessions-upload-error", docs=True)
    assert api.get("/api/sessions").json() == []

    # -- the trials field refuses what the server refuses, naming the server's limit ------------
    limit = api.get("/api/limits").json()["simulate"]["trials"]
    assert (limit["type"], limit["min"], limit["max"], limit["max_exclusive"]) == (
        "integer", 1, 8, False)
    trials = page.locator("#simulate-trials")
    trials.fill("20")
    expect(trials).to_have_attribute("aria-invalid", "true")
    expect(trials).to_have_attribute("title", re.compile(rf"up to {limit['max']}\b.*typed 20"))
    trials.press("Enter")  # submit the form with 20 in the field
    refusal = page.locator("#simulate-error")
    expect(refusal).to_be_visible()
    expect(refusal).to_contain_text(f"up to {limit['max']}")
    expect(refusal).to_contain_text("you typed 20")
    assert api.get("/api/sessions").json() == [], "the refused form reached the server"

    # -- simulate a demo participant ------------------------------------------------------------
    page.fill("#simulate-trials", "2")
    expect(trials).not_to_have_attribute("aria-invalid", "true")
    page.fill("#simulate-hold", "3")
    page.click("#simulate-button")
    row = page.locator("#sessions-table tbody tr")
    expect(row).to_have_count(1)
    expect(row).to_contain_text("192 neural, 528 EMG")
    expect(row).to_contain_text("26")  # 13 movements x 2 trials
    expect(refusal).to_be_hidden()
    [stored] = api.get("/api/sessions").json()
    assert stored["n_trials"] == 26
    row.get_by_role("button", name="Preview").click()
    page.wait_for_selector("#session-preview-chart .scatterlayer .trace")
    screenshot(page, "sessions", docs=True, full_page=True)
    dashboard.check_no_errors()


def test_clicking_simulate_refuses_an_invalid_trials_entry(dashboard, api):  # noqa: F811
    # The click blurs the field, which puts the value in use back (issue 19 §2): the submit is
    # then refused once, saying what was typed and what was put back.
    page = dashboard.page
    before = {s["id"] for s in api.get("/api/sessions").json()}
    max_trials = api.get("/api/limits").json()["simulate"]["trials"]["max"]
    page.fill("#simulate-trials", str(max_trials + 1))
    page.click("#simulate-button")  # the click blurs the field first
    refusal = page.locator("#simulate-error")
    # Whichever comes first: the refusal, or a simulation the click started.
    expect(page.locator("#simulate-error:not([hidden]), #simulate-status:has-text('Simulated')")
           ).to_be_visible(timeout=60_000)
    added = [s["id"] for s in api.get("/api/sessions").json() if s["id"] not in before]
    for ident in added:  # leave the store as it was for this module's other test
        assert api.delete(f"/api/sessions/{ident}").status_code == 204
    assert added == [], f"clicking Simulate with {max_trials + 1} trials simulated a session"
    expect(refusal).to_contain_text(f"up to {max_trials} (you typed {max_trials + 1})")
    dashboard.check_no_errors()
