"""The Optimise panel's objective, output stages and intended-movement limit, and the control
modes the Tune rows read from GET /api/limits, in a real browser (issue 17). Screenshot:
tune-optimise-stages."""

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

pytestmark = pytest.mark.browser

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_optimise_with_objective_stages_and_limit(browser, live_server, api):  # noqa: F811
    decoder = ensure_decoder(api)
    did = decoder["id"]
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")  # the software-rendered hand slows every frame
        first = decoder["dof_names"][0]
        for mode in ("position", "velocity", "leaky", "latching"):  # from GET /api/limits
            expect(page.locator(f"#mode-{first}-{mode}")).to_have_count(1)
        page.check('input[name="optimise-objective"][value="per-dof"]')
        page.check('input[name="optimise-stage"][value="competition"]')
        page.fill("#optimise-max-increase", "-3")
        page.click("#optimise-button")
        expect(page.locator("#optimise-error")).to_contain_text("percentage")
        page.fill("#optimise-max-increase", "5")
        page.click("#optimise-button")
        expect(page.locator("#optimise-result")).to_be_visible(timeout=180_000)
        summary = page.locator("#optimise-summary")
        expect(summary).to_contain_text("per-dof objective")
        expect(summary).to_contain_text("intended within +5")
        expect(page.locator("#optimise-table tr.stage-row")).to_have_count(
            len(decoder["dof_names"]))
        jobs = api.get("/api/jobs", params={"kind": "optimize"}).json()
        mine = [j for j in jobs if j["subject"] == did]
        request = mine[0]["request"]
        assert request["objective"] == "per-dof" and request["stages"] == ["competition"]
        assert request["max_intended_increase"] == pytest.approx(0.05)
        page.locator("#optimise-card").scroll_into_view_if_needed()
        screenshot(page, "tune-optimise-stages")
        assert page.evaluate(UNLABELLED) == [], "controls without a label"
        dashboard.check_no_errors()
