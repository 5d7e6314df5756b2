"""Sessions you can tell apart, in a real browser (issue 19 §4): id, stored time, source,
participant and notes in the list, participant and notes edited on the page (audited, with a
reason); an imported decoder without its session says what it can and cannot do, and the page
offers no Optimise or Evaluate for it. Screenshots: sessions-list, decoder-imported (docs)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    ensure_decoder,
    live_server,
    open_dashboard,
    screenshot,
    simulate_session,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_two_alike_sessions_differ_on_the_page_and_can_be_named(browser, live_server, api):  # noqa: F811
    a = simulate_session(api)
    b = simulate_session(api)  # the same settings: identical but for id and time
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#tab-sessions")
        rows = {s["id"]: page.locator(
                    f"#sessions-table tr[data-session='{s['id']}']:not(.session-edit-row)")
                for s in (a, b)}
        texts = []
        for session, row in ((a, rows[a["id"]]), (b, rows[b["id"]])):
            expect(row).to_contain_text(session["id"])
            expect(row.locator(".source-pill")).to_have_text("simulate")
            expect(row).to_contain_text(session["created"].replace("T", " ")[:16])
            texts.append(row.inner_text())
        assert texts[0] != texts[1]

        # -- name the second one and write a note, on the page ----------------------------------
        rows[b['id']].get_by_role("button", name="Edit").click()
        editor = page.locator(f"tr.session-edit-row[data-session='{b['id']}']")
        editor.get_by_label("Participant", exact=True).fill("P-017")
        editor.get_by_label("Notes", exact=True).fill("second visit; left arm")
        editor.get_by_role("button", name="Save").click()
        page.fill("#reason-input", "name the visit")
        page.click("#reason-ok")
        expect(rows[b['id']]).to_contain_text("P-017")
        expect(rows[b['id']].locator("td.notes")).to_have_text("second visit; left arm")
        stored = api.get(f"/api/sessions/{b['id']}").json()
        assert (stored["participant"], stored["notes"]) == ("P-017", "second visit; left arm")
        events = [r for r in api.get("/api/audit", params={"kind": "event"}).json()
                  if r["path"].startswith(f"session.{b['id']}.")]
        assert {r["path"].rsplit(".", 1)[1] for r in events} == {"participant", "notes"}
        assert {r["reason"] for r in events} == {"name the visit"}
        page.add_style_tag(content=".topbar { position: static !important; }")
        screenshot(page.locator("#sessions-table"), "sessions-list", docs=True)
        dashboard.check_no_errors()


def test_an_imported_decoder_without_its_session_says_what_it_can_do(browser, live_server, api):  # noqa: F811
    document = api.get(f"/api/decoders/{ensure_decoder(api)['id']}/export").json()
    document["session"] = None
    r = api.post("/api/decoders/import", json=document)
    assert r.status_code == 201, r.text
    imported = r.json()
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")
        page.select_option("#decoder-select", imported["id"])
        expect(page.locator("#tune-capabilities")).to_be_visible()
        expect(page.locator("#tune-capabilities")).to_contain_text("It cannot:")
        expect(page.locator("#optimise-button")).to_be_disabled()
        expect(page.locator("#frontier-button")).to_be_disabled()
        page.click("#tab-train")
        notice = page.locator("#decoder-capabilities")
        expect(notice).to_contain_text("without its training session")
        expect(notice).to_contain_text("It can:")
        expect(notice).to_contain_text("Optimise, the trade-off and Evaluate")
        page.add_style_tag(content=".topbar { position: static !important; }")
        screenshot(page.locator("#train-result"), "decoder-imported", docs=True)
        page.click("#tab-evaluate")
        expect(page.locator("#evaluate-capabilities")).to_be_visible()
        expect(page.locator("#evaluate-status")).to_contain_text("Nothing to evaluate")
        expect(page.locator("#evaluate-error")).to_be_hidden()  # no raw 409
        # back on a decoder with its session, the buttons come back
        page.click("#tab-tune")
        page.select_option("#decoder-select", document["exported_from"])
        expect(page.locator("#tune-capabilities")).to_have_count(0)
        expect(page.locator("#optimise-button")).to_be_enabled()
        dashboard.check_no_errors()
