"""The fitting report in a real browser (issue 19 §6): the Report view shows the report as HTML
(participant, session, decoder, parameters with their history, offline metrics and figures,
task results, the audit chain's head), Download PDF gives the same as a PDF, whose pages are
turned into images with pdftoppm (poppler-utils) to look at. Screenshots: report (the view),
report-page-1 … (the PDF's pages; docs)."""

from __future__ import annotations

import os
import shutil
import subprocess
import time

import pytest

from browser_support import (  # noqa: F401 - fixtures
    REPO,
    SCREENSHOTS,
    api,
    browser,
    ensure_simulated_decoder,
    live_server,
    open_dashboard,
    screenshot,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

SECTIONS = ("Participant and session", "Decoder", "Parameters in use", "Parameter history",
            "Offline metrics on the test trials", "Hand-matching task", "Audit", "Words used")


def pdf_pages(pdf: bytes, name: str) -> list[str]:
    """The PDF's pages as PNG screenshots ``<name>-<n>.png`` (pdftoppm), also into the docs
    with HANDTUNE_DOCS_SCREENSHOTS=1; [] without pdftoppm."""
    if shutil.which("pdftoppm") is None:
        return []
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    source = SCREENSHOTS / f"{name}.pdf"
    source.write_bytes(pdf)
    for old in SCREENSHOTS.glob(f"{name}-*.png"):
        old.unlink()
    subprocess.run(["pdftoppm", "-r", "70", "-png", str(source), str(SCREENSHOTS / name)],
                   check=True, timeout=120)
    pages = sorted(SCREENSHOTS.glob(f"{name}-*.png"))
    if os.environ.get("HANDTUNE_DOCS_SCREENSHOTS") == "1":
        target = REPO / "docs" / "screenshots"
        for old in target.glob(f"{name}-*.png"):
            old.unlink()
        for page in pages:
            # pdftoppm numbers pages with leading zeros when there are ten or more
            shutil.copy(page, target / f"{name}-{int(page.stem.rsplit('-', 1)[1])}.png")
    return [p.name for p in pages]


def run_task(api, did: str) -> dict:  # noqa: F811 - fixture name
    """A short hand-matching task in simulated time, done."""
    r = api.post("/api/live/task", json={"decoder": did, "trials": 1, "duration_s": 2,
                                          "rest_s": 0.5, "clock": "virtual",
                                          "conditions": ["kf", "current"], "seed": 2})
    assert r.status_code == 202, r.text
    task = r.json()
    deadline = time.monotonic() + 120
    while task["state"] == "running":
        assert time.monotonic() < deadline, task
        time.sleep(0.2)
        task = api.get(f"/api/live/task/{task['id']}").json()
    assert task["state"] == "done", task
    return task


def test_the_report_view_and_its_pdf(browser, live_server, api):  # noqa: F811
    decoder = ensure_simulated_decoder(api)
    did = decoder["id"]
    session = api.get(f"/api/sessions/{decoder['session']}").json()
    # a history worth reading (who, when, why) and a task with its statistics
    r = api.patch(f"/api/sessions/{session['id']}",
                  json={"participant": "P-017", "notes": "fitting visit 2", "reason": "name"})
    assert r.status_code == 200, r.text
    name = decoder["dof_names"][0]
    r = api.patch(f"/api/decoders/{did}/params/{name}",
                  json={"threshold": {"pos": 0.3}, "reason": "thumb moves at rest"})
    assert r.status_code == 200, r.text
    task = run_task(api, did)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")
        page.click("#tab-report")
        report = page.frame_locator("#report-frame")
        expect(report.locator("h1")).to_have_text("Decoder fitting report", timeout=60_000)
        for heading in SECTIONS:
            expect(report.locator("h2", has_text=heading).first).to_be_visible()
        body = report.locator("body")
        expect(body).to_contain_text(did)
        expect(body).to_contain_text(session["id"])
        expect(body).to_contain_text("trained defaults")  # version 1 in the history
        expect(body).to_contain_text("thumb moves at rest")  # why version 2 was made
        expect(body).to_contain_text("P-017")
        expect(body).to_contain_text(task["id"])
        expect(body).to_contain_text("Current parameters against the plain KF")
        expect(body).to_contain_text("Head of the audit chain")
        expect(report.locator("figure img").first).to_be_visible()
        expect(report.locator("li[data-verdict]").first).to_be_visible()
        expect(page.locator("#report-status")).to_contain_text("Download the PDF")
        screenshot(page, "report", docs=True)

        # -- Download PDF: the same report as a PDF ---------------------------------------------
        href = page.locator("#report-pdf").get_attribute("href")
        assert href == f"/api/decoders/{did}/report?download=true"
        answer = page.request.get(f"{live_server.url}{href}")
        assert answer.status == 200 and answer.headers["content-type"] == "application/pdf"
        assert "attachment" in answer.headers["content-disposition"]
        pdf = answer.body()
        assert pdf.startswith(b"%PDF-")
        pages = pdf_pages(pdf, "report-page")
        if shutil.which("pdftoppm"):
            assert len(pages) >= 2, pages
            text = subprocess.run(["pdftotext", "-layout", str(SCREENSHOTS / "report-page.pdf"),
                                   "-"], capture_output=True, text=True, check=True).stdout
            for heading in SECTIONS:
                assert heading in text, heading
            assert did in text and "page 1 of" in text
        dashboard.check_no_errors()
