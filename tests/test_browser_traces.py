"""Readable live traces in a real browser (issue 19 §1): rows tall enough to read, a ±1 scale
with gridlines, raw / output / command / target styled apart, each DOF's dead zone drawn and
moved by a threshold change, and Pause to inspect. Screenshots: live-traces and
live-traces-paused (docs)."""

from __future__ import annotations

from collections.abc import Iterator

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


@pytest.fixture()
def running(api) -> Iterator[dict]:  # noqa: F811 - fixture
    decoder = ensure_decoder(api)
    stop_live(api)
    start_live(api, decoder["id"])
    yield decoder
    stop_live(api)


def _last_x(page) -> float:
    return page.evaluate(f"() => {{ const d = {CHART}.data[0].x; return d.length ? d[d.length - 1] : -1; }}")


def test_traces_are_readable_and_show_the_dead_zone(browser, live_server, api, running):  # noqa: F811
    did, names = running["id"], running["dof_names"]
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")  # software WebGL slows the page; the traces are the point
        page.wait_for_selector("#live-chart .scatterlayer .trace")
        wait_for(lambda: _last_x(page) > 2, 30, "two seconds of live traces")
        layout = page.evaluate(f"() => {CHART}.layout")
        # -- a readable scale and enough height per DOF ------------------------------------------
        height = page.evaluate(f"() => {CHART}.getBoundingClientRect().height")
        assert height / len(names) >= 70, f"{height / len(names):.0f} px per DOF"
        for d in range(len(names)):
            axis = layout["yaxis" if d == 0 else f"yaxis{d + 1}"]
            assert axis["tickvals"] == [-1, -0.5, 0, 0.5, 1] and axis["showgrid"] is True
            assert axis["range"][0] < -1 and axis["range"][1] > 1
        # -- raw, output, command and target apart at a glance -----------------------------------
        styles = page.evaluate(f"""() => {CHART}.data.filter((t) => t.yaxis === 'y')
            .map((t) => [t.name, t.line && t.line.color, t.line && t.line.width, t.line && t.line.dash])""")
        by_name = {name: (color, width, dash) for name, color, width, dash in styles}
        assert by_name["raw estimate"][1] < by_name["output"][1]  # raw is the thin grey line
        assert by_name["command"][2] == "dash" and by_name["output"][2] == "solid"
        assert by_name["target"][2] == "dot"
        assert len({v[0] for k, v in by_name.items() if k != "dead zone"}) == 4
        # -- the dead zone of each DOF: threshold / gain on the raw scale ------------------------
        params = api.get(f"/api/decoders/{did}/params").json()
        shapes = layout["shapes"]
        assert len(shapes) == len(names)
        first = params["dofs"][0]
        expected_hi = min(1, first["threshold"]["pos"] / first["gain"]["pos"])
        assert abs(shapes[0]["y1"] - expected_hi) < 1e-9
        expect(page.locator("#hand-dock")).to_contain_text("dead zone")
        screenshot(page.locator("#live-chart"), "live-traces", docs=True)  # the element, scrolled

        # -- a threshold typed on the page moves its band ----------------------------------------
        name = names[0]
        number = page.locator(f"#threshold-{name}-pos-number")
        number.fill("0,4")  # a decimal comma
        number.press("Enter")
        page.evaluate("() => window.handtune.settled()")
        wait_for(lambda: abs(page.evaluate(f"() => {CHART}.layout.shapes[0].y1")
                             - min(1, 0.4 / first["gain"]["pos"])) < 1e-9,
                 10, "the band to follow the new threshold")

        # -- Pause: the picture stands still, hover and zoom work; Resume follows again ----------
        page.click("#traces-pause")
        expect(page.locator("#traces-pause")).to_have_attribute("aria-pressed", "true")
        expect(page.locator("#traces-paused")).to_be_visible()
        frozen = _last_x(page)
        page.wait_for_timeout(1000)
        assert _last_x(page) == frozen, "the traces moved while paused"
        assert page.evaluate(f"() => {CHART}.layout.hovermode") == "x unified"
        assert page.evaluate(f"() => {CHART}.layout.xaxis.fixedrange") is False
        box = page.locator("#live-chart").bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + 60)
        screenshot(page.locator("#hand-dock"), "live-traces-paused", docs=True)
        page.click("#traces-pause")
        expect(page.locator("#traces-pause")).to_have_text("Pause")
        wait_for(lambda: _last_x(page) > frozen + 0.5, 10, "the traces to follow again")
        dashboard.check_no_errors()
