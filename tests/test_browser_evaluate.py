"""The Evaluate view in a real browser (issue 7 §4): the test trials' metrics, box plots and
the output against the cue per DOF, for a decoder trained through the API. Screenshot:
evaluate (docs)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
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


def test_evaluate_metrics_and_traces(browser, live_server, api):  # noqa: F811 - fixtures
    decoder = ensure_decoder(api)
    n_dofs = len(decoder["dof_names"])
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#tab-evaluate")
        page.wait_for_selector("#evaluate-chart .scatterlayer .trace")
        # per DOF the cue and the outputs (plain KF, default MKF, current parameters)
        assert page.locator("#evaluate-chart .scatterlayer .trace").count() >= 3 * n_dofs
        expect(page.locator("#metrics-table tbody tr")).to_have_count(3)
        page.wait_for_selector("#box-chart .boxlayer .trace")
        screenshot(page, "evaluate", docs=True, full_page=True)
        dashboard.check_no_errors()
