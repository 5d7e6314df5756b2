"""The Tune view, the main screen, in a real browser (issue 7 §4): with a decoder the page opens
on Tune beside the live hand; optimise and apply; pick and apply a frontier point; a typed
threshold is checked against the server's limits before it is sent. The decoder is trained
through the API. Screenshots: tune-optimise, tune-frontier, tune-1920, evaluate-1920 (docs)."""

from __future__ import annotations

import re

import pytest

from browser_support import (  # noqa: F401 - fixtures
    UNLABELLED,
    api,
    browser,
    ensure_decoder,
    give_reason,
    live_server,
    open_dashboard,
    screenshot,
    start_live,
    stop_live,
    wait_job,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def hand_off(page) -> None:
    """The 3D hand renders in software here and slows every frame of the page: switch it off
    (the dock's switch) where the test does not look at it."""
    page.click("#viewer-toggle")
    expect(page.locator("#viewer-off")).to_be_visible()


def test_tune_is_the_main_screen_with_a_decoder(browser, live_server, api):  # noqa: F811
    decoder = ensure_decoder(api)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        expect(page.locator("#view-tune")).to_be_visible()
        expect(page.locator("#hand-dock")).to_be_visible()
        expect(page.locator(".dof-row")).to_have_count(len(decoder["dof_names"]))
        viewer_url = api.get("/api/viewer").json()["url"]
        expect(page.locator("#viewer-frame")).to_have_attribute("src", viewer_url)
        assert page.evaluate(UNLABELLED) == [], "controls without a label"
        dashboard.check_no_errors()


def test_optimise_and_apply(browser, live_server, api):  # noqa: F811 - fixtures
    did = ensure_decoder(api)["id"]
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        hand_off(page)
        # the recommended mode is preselected and sends no mode: the server's gate mode
        expect(page.locator('input[name="optimise-mode"][value=""]')).to_be_checked()
        page.click("#optimise-button")
        expect(page.locator("#optimise-result")).to_be_visible(timeout=60_000)
        expect(page.locator("#optimise-table caption")).to_contain_text("(gate")
        expect(page.locator("#optimise-summary")).to_contain_text(
            "movement gate and latch, no dead zone")
        expect(page.locator(".stage-row").first).to_contain_text("latching filter 30")
        page.locator("#optimise-card").scroll_into_view_if_needed()
        screenshot(page, "tune-optimise", docs=True)
        version_before = api.get(f"/api/decoders/{did}/params").json()["version"]
        page.click("#optimise-apply")
        reason = give_reason(page)  # the prefilled reason (issue 15)
        expect(page.locator("#optimise-result")).to_be_hidden()
        history = api.get(f"/api/decoders/{did}/params/history").json()
        assert history[-1]["version"] == version_before + 1
        assert history[-1]["source"] == "optimiser" and history[-1]["changes"]
        assert history[-1]["reason"] == reason and "optimisation job" in reason
        in_use = api.get(f"/api/decoders/{did}/params").json()["dofs"]
        assert [d["latch"] for d in in_use] == [30.0] * len(in_use)
        assert all(d["threshold"] == {"pos": 0.0, "neg": 0.0} for d in in_use)
        expect(page.locator("#tune-version")).to_contain_text(f"version {version_before + 1}")
        dashboard.check_no_errors()


def test_pick_and_apply_a_frontier_point(browser, live_server, api):  # noqa: F811 - fixtures
    did = ensure_decoder(api)["id"]
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        hand_off(page)
        page.fill("#frontier-weights", "0.5, 3")  # two weights keep the test short
        page.click("#frontier-button")
        points = page.locator("#frontier-chart .scatterlayer .trace").first.locator(".point")
        expect(points).to_have_count(2, timeout=60_000)
        # beside today's curve, the same weights with latch and competition (issue 25)
        legend = page.locator("#frontier-chart .legendtext")
        expect(legend.filter(has_text="today's parameters")).to_be_visible()
        expect(legend.filter(has_text="with latch and competition")).to_be_visible()
        staged = page.locator("#frontier-chart .scatterlayer .trace").nth(1).locator(".point")
        expect(staged).to_have_count(2)
        points.first.scroll_into_view_if_needed()
        box = points.first.bounding_box()
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x, y)
        page.mouse.click(x, y)
        expect(page.locator("#frontier-detail")).to_be_visible()
        expect(page.locator("#frontier-detail-title")).to_contain_text("weight 0.5")
        version_before = api.get(f"/api/decoders/{did}/params").json()["version"]
        page.click("#frontier-apply")
        reason = give_reason(page)  # the prefilled reason (issue 15)
        expect(page.locator("#frontier-chart .legendtext", has_text="in use")).to_be_visible()
        last = api.get(f"/api/decoders/{did}/params/history").json()[-1]
        assert last["source"] == "optimiser" and "frontier" in (last["reason"] or "")
        assert last["reason"] == reason
        assert last["version"] == version_before + 1
        page.locator("#frontier-card").scroll_into_view_if_needed()
        screenshot(page, "tune-frontier", docs=True)
        dashboard.check_no_errors()


def test_a_typed_threshold_is_checked_before_it_is_sent(browser, live_server, api):  # noqa: F811
    did = ensure_decoder(api)["id"]
    limit = api.get("/api/limits").json()["params"]["threshold"]
    assert (limit["min"], limit["max"], limit["max_exclusive"]) == (0.0, 0.95, True)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        hand_off(page)
        in_use = api.get(f"/api/decoders/{did}/params").json()
        name = in_use["dofs"][0]["name"]
        value = in_use["dofs"][0]["threshold"]["pos"]
        number = page.locator(f"#threshold-{name}-pos-number")
        slider = page.locator(f"#threshold-{name}-pos")
        error = page.locator(f"#dof-{name}-error")
        expect(number).to_have_value(f"{value:.2f}")
        patches: list[str] = []
        page.on("request", lambda r: patches.append(r.url) if r.method == "PATCH" else None)

        for typed in ("1e9", "-1"):
            number.fill(typed)
            expect(number).to_have_attribute("aria-invalid", "true")
            expect(number).to_have_attribute("title", re.compile(rf"below {limit['max']}"))
            number.blur()  # the change is refused; the box shows the value in use again
            expect(error).to_be_visible()
            expect(error).to_contain_text(f"below {limit['max']}")
            expect(error).to_contain_text(f"you typed {typed}")
            expect(number).to_have_value(f"{value:.2f}")
            expect(number).not_to_have_attribute("aria-invalid", "true")
            assert float(slider.input_value()) == pytest.approx(value, abs=0.005)  # its step
            page.evaluate("window.handtune.settled()")
            assert api.get(f"/api/decoders/{did}/params").json() == in_use, (
                f"{typed!r} changed the parameters in use")
        assert patches == [], "an invalid threshold was sent to the server"

        # A decimal comma is a decimal point: "0,25" reaches the server as 0.25.
        target = 0.25 if value != 0.25 else 0.3
        typed = f"{target:.2f}".replace(".", ",")
        number.fill(typed)
        expect(number).not_to_have_attribute("aria-invalid", "true")
        number.press("Enter")
        page.evaluate("window.handtune.settled()")
        after = api.get(f"/api/decoders/{did}/params").json()
        assert len(patches) == 1 and patches[0].endswith(f"/params/{name}"), patches
        assert after["dofs"][0]["threshold"]["pos"] == target
        assert after["version"] == in_use["version"] + 1
        assert after["dofs"][1:] == in_use["dofs"][1:]
        history = api.get(f"/api/decoders/{did}/params/history").json()
        assert history[-1]["changes"] == [
            {"path": f"{name}.threshold.pos", "old": value, "new": target}]
        assert history[-1]["source"] == "page"
        expect(error).to_be_hidden()
        expect(page.locator("#tune-version")).to_contain_text(f"version {after['version']}")
        number.blur()
        assert float(number.input_value().replace(",", ".")) == target  # as typed or as held
        assert float(slider.input_value()) == pytest.approx(target)
        dashboard.check_no_errors()


def test_at_a_clinic_monitors_size(browser, live_server, api):  # noqa: F811 - fixtures
    """Tune (live, optimised parameters) and Evaluate at 1920 x 1080."""
    did = ensure_decoder(api)["id"]
    if api.get(f"/api/decoders/{did}/params/history").json()[-1]["source"] != "optimiser":
        job = api.post(f"/api/decoders/{did}/optimize", json={})
        assert job.status_code == 202, job.text
        wait_job(api, job.json()["id"])
        r = api.post(f"/api/decoders/{did}/params/apply", json={"job": job.json()["id"]})
        assert r.status_code == 200, r.text
    start_live(api, did)
    try:
        with open_dashboard(browser, live_server, {"width": 1920, "height": 1080}) as dashboard:
            page = dashboard.page
            hand_off(page)
            # Started through the API: the page sees it at its next poll (every 2 s).
            expect(page.locator("#live-state")).to_contain_text("running", timeout=30_000)
            expect(page.locator(".dof-row").first).to_be_visible()
            page.wait_for_selector("#live-chart .scatterlayer .trace")
            screenshot(page, "tune-1920", docs=True)
            page.click("#tab-evaluate")
            page.wait_for_selector("#evaluate-chart .scatterlayer .trace")
            expect(page.locator("#metrics-table tbody tr")).to_have_count(3)
            screenshot(page, "evaluate-1920", docs=True)
            dashboard.check_no_errors()
    finally:
        stop_live(api)
