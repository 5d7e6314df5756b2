"""The audit trail on the page (issue 14): when the trail fails verification the dashboard
says so on every view, with what is wrong, and an admin acknowledges it there with a reason;
then the banner goes and parameter changes are accepted again."""

from __future__ import annotations

import sqlite3

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    dashboard,
    ensure_decoder,
    live_server,
    open_dashboard,
)

pytestmark = pytest.mark.browser

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_a_broken_trail_shows_and_an_admin_acknowledges_it(browser, live_server, api):  # noqa: F811
    decoder = ensure_decoder(api)
    did = decoder["id"]
    r = api.patch(f"/api/decoders/{did}/params/thumb_flex", json={"threshold": {"pos": 0.31}})
    assert r.status_code == 200, r.text
    version = r.json()["version"]
    with sqlite3.connect(live_server.data_dir / "handtune.db") as raw:
        raw.execute("UPDATE param_versions SET dofs = replace(dofs, '0.31', '0.01') "
                    "WHERE decoder_id = ? AND version = ?", (did, version))
    assert api.get("/api/audit/verify").json()["ok"] is False  # checked again: locked
    assert api.patch(f"/api/decoders/{did}/params/thumb_flex",
                     json={"threshold": {"pos": 0.32}}).status_code == 423
    with open_dashboard(browser, live_server) as board:
        page = board.page
        banner = page.locator("#audit-locked")
        expect(banner).to_be_visible()
        expect(banner).to_contain_text("failed verification")
        expect(banner).to_contain_text(f"parameter version {did}/{version}")
        page.fill("#audit-ack-reason", "test edit of the stored version, reviewed")
        page.click("#audit-ack")
        expect(banner).to_be_hidden()
        board.check_no_errors()
    assert api.get("/api/audit/verify").json()["ok"] is True
    assert api.patch(f"/api/decoders/{did}/params/thumb_flex",
                     json={"threshold": {"pos": 0.32}}).status_code == 200
