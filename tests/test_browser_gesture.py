"""One gesture, one version (issue 27, item 6): ten arrow-key presses on a threshold slider
make one parameter version once they settle, while the hand and the traces follow each press
(the page previews every step on the live loop, ``POST …/params/{dof}/preview``, and the
dead-zone band moves with it). Screenshot: gesture-one-version."""

from __future__ import annotations

import json

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    ensure_decoder,
    live_server,
    open_dashboard,
    screenshot,
    start_live,
    stop_live,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

CHART = "document.getElementById('live-chart')"


def test_ten_key_presses_are_one_version_and_the_traces_follow_each(
        browser, live_server, api):  # noqa: F811 - fixtures
    decoder = ensure_decoder(api)
    did = decoder["id"]
    stop_live(api)
    start_live(api, did)
    try:
        with open_dashboard(browser, live_server) as dashboard:
            page = dashboard.page
            page.click("#viewer-toggle")  # software WebGL slows the page; the traces are the point
            page.wait_for_selector("#live-chart .scatterlayer .trace")
            before = api.get(f"/api/decoders/{did}/params").json()
            history = api.get(f"/api/decoders/{did}/params/history").json()
            first = before["dofs"][0]
            name, gain = first["name"], first["gain"]["pos"]
            start = first["threshold"]["pos"]
            answers: list = []  # the preview calls' responses, read outside the handler
            page.on("response", lambda r: answers.append(r)
                    if r.url.endswith(f"/params/{name}/preview") else None)

            def previews() -> list[tuple[float, bool]]:
                return [(json.loads(r.request.post_data or "{}").get("threshold", {}).get("pos"),
                         r.ok and r.json()["applied"]) for r in list(answers)]

            page.locator(f"#threshold-{name}-pos").focus()
            band = f"() => {CHART}.layout.shapes[0].y1"
            for i in range(1, 11):
                page.keyboard.press("ArrowRight")
                value = round(start + 0.01 * i, 2)
                # The traces follow this press: the band is at the new threshold / gain.
                wait_for(lambda v=value: abs(page.evaluate(band) - min(1, v / gain)) < 1e-9,
                         10, f"the dead-zone band after press {i}")
            end = round(start + 0.10, 2)
            expect(page.locator(f"#threshold-{name}-pos-number")).to_have_value(f"{end:.2f}")
            # The hand follows too: the live loop took the last step before anything is stored.
            wait_for(lambda: (end, True) in previews(), 10, "the loop to take the last press")
            assert all(applied for _, applied in previews()), previews()
            assert all(start < v <= end for v, _ in previews()), previews()

            def stored():
                p = api.get(f"/api/decoders/{did}/params").json()
                return p if p["dofs"][0]["threshold"]["pos"] == end else None

            after = wait_for(stored, 15, "the gesture stored as a version")
            page.evaluate("() => window.handtune.settled()")
            new = api.get(f"/api/decoders/{did}/params/history").json()[len(history):]
            assert [v["version"] for v in new] == [before["version"] + 1], new
            assert new[0]["changes"] == [
                {"path": f"{name}.threshold.pos", "old": start, "new": end}]
            assert after["version"] == before["version"] + 1
            # The stored version replaces the preview in the loop.
            wait_for(lambda: api.get("/api/live").json().get("params_version")
                     == after["version"], 10, "the loop on the stored version")
            expect(page.locator("#tune-version")).to_contain_text(f"version {after['version']}")
            screenshot(page, "gesture-one-version")
            dashboard.check_no_errors()
    finally:
        stop_live(api)
