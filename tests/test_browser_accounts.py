"""Accounts on the page (issue 27 item 3): an administrator adds an account, changes its role,
sees who signed in when and with what, revokes a token, signs the account out everywhere,
resets its password and disables it, all in the Accounts view, and each change is in the audit
log with the administrator and the view's reason; a clinician is not offered the view at all.
Screenshot: accounts."""

from __future__ import annotations

import httpx
import pytest

from browser_support import (  # noqa: F401 - fixtures
    VIEWPORT,
    api,
    browser,
    dashboard,
    live_server,
    screenshot,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

PASSWORD = "nurse password 1"
REASON = "new nurse on ward 3"


def _sign_in(url: str, username: str, password: str) -> httpx.Client:
    client = httpx.Client(base_url=url, headers={"Origin": url}, timeout=30)
    r = client.post("/api/auth/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return client


def _events(api, path: str, account: str) -> list[dict]:  # noqa: F811
    rows = api.get("/api/audit", params={"kind": "event"}).json()
    return [r for r in rows if r["path"] == path and any(
        account in text for text in (r.get("note") or "", str(r.get("new")), str(r.get("old"))))]


def _confirm(page) -> None:
    expect(page.locator("#confirm-dialog")).to_be_visible()
    page.click("#confirm-ok")
    expect(page.locator("#confirm-dialog")).to_be_hidden()


def test_an_administrator_manages_accounts_on_the_page(dashboard, live_server, api):  # noqa: F811
    page, url = dashboard.page, live_server.url
    page.click("#tab-accounts")
    expect(page.locator("#view-accounts")).to_be_visible()
    expect(page.locator('#accounts-table tr[data-username="admin"]')).to_contain_text("(you)")
    page.fill("#accounts-reason", REASON)

    # add
    page.fill("#account-add-name", "nurse")
    page.select_option("#account-add-role", "clinician")
    page.fill("#account-add-password", PASSWORD)
    page.fill("#account-add-repeat", PASSWORD)
    page.click("#account-add-button")
    row = page.locator('#accounts-table tr[data-username="nurse"]')
    expect(row).to_contain_text("never")  # no sign-in yet
    assert {(u["username"], u["role"]) for u in api.get("/api/users").json()} >= {
        ("nurse", "clinician")}
    [added] = _events(api, "users.add", "nurse")
    assert (added["user"], added["source"], added["reason"]) == ("admin", "page", REASON)

    # role
    row.locator("select").select_option("viewer")
    expect(page.locator("#accounts-status")).to_have_text("nurse is now a viewer.")
    assert next(u for u in api.get("/api/users").json() if u["username"] == "nurse")[
        "role"] == "viewer"
    [role] = _events(api, "users.role", "nurse")
    assert (role["old"], role["new"], role["user"], role["reason"]) == (
        "clinician", "viewer", "admin", REASON)

    # who signed in when, with what: two browsers and a token
    first, second = _sign_in(url, "nurse", PASSWORD), _sign_in(url, "nurse", PASSWORD)
    token = first.post("/api/auth/tokens", json={"name": "ward script"}).json()
    page.click("#accounts-refresh")
    expect(row.locator("td").nth(4)).to_have_text("2")  # browsers signed in
    expect(row.locator("td").nth(5)).to_have_text("1")  # tokens
    page.click("#account-open-nurse")
    signins = page.locator("#account-signins tbody tr")
    expect(signins).to_have_count(2)
    expect(signins.first).to_contain_text("password")
    expect(signins.first).to_contain_text("127.0.0.1")
    expect(signins.first).to_contain_text("signed in")
    expect(page.locator("#account-tokens tbody tr")).to_contain_text("ward script")
    screenshot(page, "accounts", docs=True, full_page=True)

    # revoke the token: refused from the next call
    bearer = {"Authorization": f"Bearer {token['token']}"}
    assert httpx.get(f"{url}/api/auth/me", headers=bearer).status_code == 200
    page.click(f"#token-revoke-{token['id']}")
    _confirm(page)
    expect(page.locator("#account-tokens tbody tr")).to_contain_text("revoked")
    assert httpx.get(f"{url}/api/auth/me", headers=bearer).status_code == 401
    [revoked] = _events(api, "auth.token_revoked", "nurse")
    assert (revoked["user"], revoked["reason"], revoked["old"]["name"]) == (
        "admin", REASON, "ward script")

    # sign out everywhere: both browsers at once
    page.click("#account-sign-out")
    _confirm(page)
    expect(page.locator("#accounts-status")).to_have_text("nurse: 2 browsers signed out.")
    for client in (first, second):
        r = client.get("/api/auth/me")
        assert r.status_code == 401 and "signed out by an administrator" in r.json()["detail"]
    expect(signins.first).to_contain_text("signed out by an administrator")
    assert len(_events(api, "auth.logout", "nurse")) == 2

    # reset the password
    page.click("#account-password-nurse")
    page.fill("#account-password-new", "short")
    page.fill("#account-password-repeat", "short")
    page.click("#account-password-save")
    expect(page.locator("#account-password-error")).to_contain_text("at least 10")
    page.fill("#account-password-new", "a fresh one 2027")
    page.fill("#account-password-repeat", "a fresh one 2027")
    page.click("#account-password-save")
    expect(page.locator("#account-password-dialog")).to_be_hidden()
    third = _sign_in(url, "nurse", "a fresh one 2027")
    assert httpx.post(f"{url}/api/auth/login", json={"username": "nurse", "password": PASSWORD}
                      ).status_code == 401
    [password] = _events(api, "users.password", "nurse")
    assert (password["user"], password["reason"]) == ("admin", REASON)

    # disable: signed out at once, no sign-in; then enable again
    page.click("#account-toggle-nurse")
    _confirm(page)
    expect(row.locator(".pill")).to_have_text("disabled")
    assert third.get("/api/auth/me").status_code == 401
    assert httpx.post(f"{url}/api/auth/login", json={"username": "nurse",
                                                     "password": "a fresh one 2027"}
                      ).status_code == 403  # the right password, a disabled account
    page.click("#account-toggle-nurse")
    expect(row.locator(".pill")).to_have_text("enabled")
    changes = _events(api, "users.disabled", "nurse")
    assert [(e["old"], e["new"], e["user"], e["reason"]) for e in changes] == [
        (False, True, "admin", REASON), (True, False, "admin", REASON)]
    assert api.get("/api/audit/verify").json()["ok"] is True
    dashboard.check_no_errors()


def test_a_clinician_is_not_offered_the_accounts_view(browser, live_server, api):  # noqa: F811
    api.post("/api/users", json={"username": "doc", "role": "clinician", "password": PASSWORD})
    context = browser.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        page.goto(f"{live_server.url}/#accounts")
        page.wait_for_selector("body[data-ready='1']")
        page.fill("#signin-username", "doc")
        page.fill("#signin-password", PASSWORD)
        page.click("#signin-button")
        page.wait_for_selector("body[data-ready='1'][data-signed-in='1']")
        expect(page.locator("#tab-sessions")).to_be_visible()
        expect(page.locator("#tab-accounts")).to_be_hidden()
        # the address #accounts opens another view, not a refused one
        expect(page.locator("#view-accounts")).to_be_hidden()
        assert page.evaluate("document.body.dataset.view") in ("sessions", "tune")
    finally:
        context.close()
