"""The Tune rows' output stages in a real browser: per DOF a collapsed "stages" line opens a
control for every stage the server's registry lists (GET /api/limits, params.stage_registry),
with the server's limits; a typed value is one PATCH, an out-of-range one is refused on the
page naming the limit and nothing is sent, a nullable stage switched off is stored as null,
a link picks another DOF. Screenshot: tune-stages (1280 x 800)."""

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


def _shown(number: float) -> str:
    """A limit as the page prints it (JS: 32, 1000000, 0.95)."""
    return str(int(number)) if float(number).is_integer() else str(number)


def test_set_a_dofs_stages_on_the_page(browser, live_server, api):  # noqa: F811
    did = ensure_decoder(api)["id"]
    registry = api.get("/api/limits").json()["params"]["stage_registry"]
    stages = {s["name"]: s for s in registry}
    # a non-nullable number stage and a nullable one, as the server describes them
    plain = stages.get("dominance") or next(
        s for s in registry if s["kind"] == "number" and not s["nullable"])
    nullable = stages.get("latch") or next(
        s for s in registry if s["kind"] == "number" and s["nullable"])
    link = next((s for s in registry if s["kind"] == "dof"), None)
    params_path = f"/api/decoders/{did}/params"
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")  # the software-rendered hand slows every frame
        in_use = api.get(params_path).json()
        index = 1
        dof = in_use["dofs"][index]
        name = dof["name"]
        details = page.locator(f"#stage-{name}-all")
        summary = page.locator(f"#stage-{name}-all-summary")
        # collapsed by default: one line saying what is on
        assert details.evaluate("(el) => el.open") is False
        expect(summary).to_contain_text("stages: ")
        for stage in registry:
            expect(page.locator(f"#stage-{name}-{stage['name']}")).to_be_hidden()
        page.click(f"#stage-{name}-all > summary")
        for stage in registry:  # every stage the registry lists, nothing the page names
            expect(page.locator(f"#stage-{name}-{stage['name']}")).to_be_visible()
            expect(page.locator(f"label[for='stage-{name}-{stage['name']}']")).to_have_text(
                stage["label"])
        patches: list[str] = []
        page.on("request", lambda r: patches.append(r.url) if r.method == "PATCH" else None)

        # a value in range: one PATCH at once, a new version, the summary says it
        box = page.locator(f"#stage-{name}-{plain['name']}")
        value = 2.5 if plain["max"] >= 2.5 else plain["max"] / 2
        box.fill(str(value).replace(".", ","))  # a decimal comma, as everywhere
        expect(box).not_to_have_attribute("aria-invalid", "true")
        box.press("Enter")
        page.evaluate("window.handtune.settled()")
        after = api.get(params_path).json()
        assert after["dofs"][index][plain["name"]] == pytest.approx(value)
        assert after["version"] == in_use["version"] + 1
        assert len(patches) == 1 and patches[0].endswith(f"/params/{name}"), patches
        history = api.get(f"{params_path}/history").json()
        assert history[-1]["source"] == "page"
        assert [c["path"] for c in history[-1]["changes"]] == [f"{name}.{plain['name']}"]
        expect(summary).to_contain_text(f"{plain['heading']} {_shown(value)}")

        # out of range: refused on the page with the server's limit, nothing sent
        too_big = plain["max"] + 8
        box.fill(_shown(too_big))
        expect(box).to_have_attribute("aria-invalid", "true")
        message = page.locator(f"#stage-{name}-{plain['name']}-msg")
        expect(message).to_be_visible()
        expect(message).to_contain_text(f"up to {_shown(plain['max'])}")
        box.press("Enter")
        error = page.locator(f"#dof-{name}-error")
        expect(error).to_contain_text(f"up to {_shown(plain['max'])}")
        expect(error).to_contain_text(f"you typed {_shown(too_big)}")
        box.blur()
        expect(box).to_have_value(_shown(value))  # the value in use again
        page.evaluate("window.handtune.settled()")
        assert len(patches) == 1, "an out-of-range stage value was sent"
        assert api.get(params_path).json() == after

        # a nullable stage: its exclusive minimum refused, a value stored, then off -> null
        latch = page.locator(f"#stage-{name}-{nullable['name']}")
        off = page.locator(f"#stage-{name}-{nullable['name']}-off")
        if dof[nullable["name"]] is None:
            expect(off).to_be_checked()
        latch.fill(_shown(nullable["min"]))
        expect(latch).to_have_attribute("aria-invalid", "true")
        expect(page.locator(f"#stage-{name}-{nullable['name']}-msg")).to_contain_text(
            f"above {_shown(nullable['min'])}")
        latch.fill("12")
        latch.press("Enter")
        page.evaluate("window.handtune.settled()")
        on = api.get(params_path).json()
        assert on["dofs"][index][nullable["name"]] == 12
        assert on["version"] == after["version"] + 1
        expect(off).not_to_be_checked()
        expect(summary).to_contain_text(f"{nullable['heading']} 12")
        if link is not None:  # another DOF to follow, picked from the others
            other = in_use["dofs"][0]["name"]
            page.select_option(f"#stage-{name}-{link['name']}", other)
            page.evaluate("window.handtune.settled()")
            assert api.get(params_path).json()["dofs"][index][link["name"]] == other
            page.select_option(f"#stage-{name}-{link['name']}", "")
            page.evaluate("window.handtune.settled()")
            assert api.get(params_path).json()["dofs"][index][link["name"]] is None
        # the screenshot with a stage on and the block open
        page.locator(f"#dof-{name}").scroll_into_view_if_needed()
        screenshot(page, "tune-stages")
        screenshot(page.locator(f"#dof-{name}"), "tune-stages-row")
        before_off = api.get(params_path).json()
        off.check()
        page.evaluate("window.handtune.settled()")
        stored = api.get(params_path).json()
        assert stored["dofs"][index][nullable["name"]] is None
        assert stored["version"] == before_off["version"] + 1
        expect(latch).to_have_value("")
        expect(summary).not_to_contain_text(f"{nullable['heading']} 12")
        # the other DOFs were never touched
        assert [d for i, d in enumerate(stored["dofs"]) if i != index] == [
            d for i, d in enumerate(in_use["dofs"]) if i != index]
        assert page.evaluate(UNLABELLED) == [], "controls without a label"
        dashboard.check_no_errors()
