"""Accounts in a real browser (issue 15): sign in with a username and password, see who is
signed in, change the password, sign out; the page covers itself when signed out. On the
shared server (tests/browser_support.py): its accounts, ines and vance, are its own."""

from __future__ import annotations

import httpx
import pytest

from browser_support import (  # noqa: F401 - fixtures
    VIEWPORT,
    api,
    browser,
    live_server,
    screenshot,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_sign_in_who_password_change_and_sign_out(browser, live_server, api):  # noqa: F811
    r = api.post("/api/users", json={"username": "ines", "role": "clinician",
                                     "password": "ines first pw"})
    assert r.status_code == 201, r.text
    context = browser.new_context(viewport=VIEWPORT)
    errors: list[str] = []
    try:
        page = context.new_page()
        page.set_default_timeout(30_000)
        page.on("pageerror", lambda err: errors.append(str(err)))
        page.goto(f"{live_server.url}/")
        page.wait_for_selector("body[data-ready='1']")
        # Not signed in: the cover hides the page, and says how to get in.
        expect(page.locator("#signin")).to_be_visible()
        expect(page.locator("#global-error")).to_contain_text("Not signed in")
        expect(page.locator("#account")).to_be_hidden()
        page.fill("#signin-username", "ines")
        page.fill("#signin-password", "not her password")
        page.click("#signin-button")
        expect(page.locator("#signin-error")).to_have_text("username or password is wrong")
        screenshot(page, "sign-in", docs=True)
        page.fill("#signin-password", "ines first pw")
        page.click("#signin-button")
        page.wait_for_selector("body[data-ready='1'][data-signed-in='1']")
        expect(page.locator("#signin")).to_be_hidden()
        expect(page.locator("#account-name")).to_have_text("ines")
        expect(page.locator("#account-who .role")).to_have_text("clinician")
        expect(page.locator("#global-error")).to_be_hidden()
        expect(page.locator("#view-sessions")).to_be_visible()
        session = next(c for c in context.cookies() if c["name"] == "handtune_session")
        assert session["httpOnly"] and session["sameSite"] == "Strict"
        screenshot(page, "account-signed-in", docs=True)

        # Change the password: the current one is asked for, the new one twice.
        page.click("#password-open")
        expect(page.locator("#password-current")).to_be_visible()
        page.fill("#password-current", "ines first pw")
        page.fill("#password-new", "ines second pw")
        page.fill("#password-repeat", "ines second pw!")
        page.click("#password-save")
        expect(page.locator("#password-error")).to_have_text("The two new passwords differ.")
        page.fill("#password-repeat", "ines second pw")
        page.click("#password-save")
        expect(page.locator("#password-dialog")).to_be_hidden()
        expect(page.locator("#account-who")).to_contain_text("password changed")
        with httpx.Client(base_url=live_server.url) as other:
            assert other.post("/api/auth/login", json={
                "username": "ines", "password": "ines first pw"}).status_code == 401
            assert other.post("/api/auth/login", json={
                "username": "ines", "password": "ines second pw"}).status_code == 200
        expect(page.locator("#account-name")).to_have_text("ines")  # this browser stays in

        # Sign out: the cover comes back and the session cookie is gone.
        page.click("#sign-out")
        expect(page.locator("#signin")).to_be_visible()
        expect(page.locator("#signin-why")).to_have_text("You signed out.")
        assert not [c for c in context.cookies() if c["name"] == "handtune_session"]
        # The server agrees: nobody is signed in in this browser.
        assert page.evaluate("fetch('/api/auth/me').then((r) => r.status)") == 401
        events = api.get("/api/audit", params={"kind": "event", "user": "ines"}).json()
        assert [e["path"] for e in events][:1] == ["auth.login"]
        assert "users.password" in [e["path"] for e in events]
        assert [e["path"] for e in events][-1] == "auth.logout"
        assert errors == [], f"uncaught errors in the page: {errors}"
    finally:
        context.close()


def test_a_viewer_is_told_and_offered_no_changes(browser, live_server, api):  # noqa: F811
    r = api.post("/api/users", json={"username": "vance", "role": "viewer",
                                     "password": "vera viewer pw"})
    assert r.status_code == 201, r.text
    context = browser.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        page.set_default_timeout(30_000)
        page.goto(f"{live_server.url}/")
        page.wait_for_selector("body[data-ready='1']")
        page.fill("#signin-username", "vance")
        page.fill("#signin-password", "vera viewer pw")
        page.click("#signin-button")
        page.wait_for_selector("body[data-ready='1'][data-signed-in='1']")
        expect(page.locator("#account-who .role")).to_have_text("viewer")
        expect(page.locator("#viewer-role")).to_be_visible()
        for form in ("#upload-form", "#simulate-form"):
            expect(page.locator(form)).to_be_hidden()
        page.click("#tab-tune")
        expect(page.locator("#reset-defaults")).to_be_hidden()
        # The rows are read-only, with the reason (test_browser_roles walks every view).
        expect(page.locator("#dof-rows")).to_have_attribute("data-refused-role", "clinician")
        expect(page.locator("#dof-rows-refused")).to_contain_text("needs the role")
        # What the page does not offer, the server refuses too.
        status = page.evaluate("""fetch('/api/sessions/simulate', {method: 'POST',
            headers: {'Content-Type': 'application/json'}, body: '{}'}).then((r) => r.status)""")
        assert status == 403
    finally:
        context.close()
