"""Fields in a real browser (issue 19 §2, §5): every limit from the server, an invalid entry
marked and explained under the field in the clinician's words, put back to the value in use on
blur (and said so), a letters-only seed refused, a decimal comma and a typographic minus read.
Screenshot: field-invalid (docs)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    dashboard,
    ensure_decoder,
    live_server,
    open_dashboard,
    screenshot,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_every_limited_field_takes_its_limit_from_the_server(dashboard, api):  # noqa: F811
    page = dashboard.page
    ensure_decoder(api)  # the Tune rows' stage boxes are limited fields too
    page.reload()
    page.wait_for_selector("body[data-ready='1'] #dof-rows .dof-row")
    limits = api.get("/api/limits").json()
    fields = page.evaluate("""() => Array.from(document.querySelectorAll('input[data-limit]'))
        .map((el) => [el.id, el.dataset.limit, el.type, el.getAttribute('aria-description')])""")
    assert {f[1] for f in fields} >= {"simulate.seed", "simulate.trials", "simulate.hold_s",
                                      "train.channels", "train.seed", "task.trials",
                                      "task.duration_s", "task.rest_s", "task.target",
                                      "task.window"}
    # every number stage of the server's registry, on every DOF
    number_stages = {f"params.{s['name']}" for s in limits["params"]["stage_registry"]
                     if s["kind"] == "number"}
    assert number_stages and {f[1] for f in fields} >= number_stages
    n_dofs = page.locator("#dof-rows .dof-row").count()
    assert sum(f[1] in number_stages for f in fields) == n_dofs * len(number_stages)
    for ident, key, kind, description in fields:
        form, name = key.split(".")
        limit = limits[form][name]
        assert kind == "text", ident  # type=number would refuse a decimal comma
        top = limit["max"]
        shown = str(int(top)) if float(top).is_integer() else str(top)  # as JS prints it
        assert shown in description, (ident, description)
    dashboard.check_no_errors()


def test_an_invalid_entry_is_explained_and_put_back(dashboard, api):  # noqa: F811
    page = dashboard.page
    page.click("#tab-sessions")
    trials = page.locator("#simulate-trials")
    message = page.locator("#simulate-trials-msg")
    trials.fill("1e9")
    expect(trials).to_have_attribute("aria-invalid", "true")
    expect(message).to_be_visible()
    expect(message).to_contain_text("enter a whole number from 1 up to 8 (you typed 1e9)")
    expect(message).to_contain_text("how many times each movement is cued")
    screenshot(page.locator("#simulate-form"), "field-invalid", docs=True)
    trials.blur()
    expect(trials).to_have_value("4")  # the value in use
    expect(trials).not_to_have_attribute("aria-invalid", "true")
    expect(message).to_contain_text("the value in use, 4, was put back")

    # a letters-only seed is refused by the page (never silently 0) and by the server
    before = {s["id"] for s in api.get("/api/sessions").json()}
    seed = page.locator("#simulate-seed")
    seed.fill("abc")
    expect(page.locator("#simulate-seed-msg")).to_contain_text('"abc" is not a number')
    seed.press("Enter")
    expect(page.locator("#simulate-error")).to_contain_text('"abc" is not a number')
    assert {s["id"] for s in api.get("/api/sessions").json()} == before
    r = api.post("/api/sessions/simulate", json={"seed": "abc"})
    assert r.status_code == 422 and "seed" in r.json()["detail"]

    # a decimal comma and a typographic minus are numbers (the minus then out of range)
    hold = page.locator("#simulate-hold")
    hold.fill("2,5")
    expect(hold).not_to_have_attribute("aria-invalid", "true")
    hold.fill("−1")
    expect(page.locator("#simulate-hold-msg")).to_contain_text("you typed −1")
    hold.fill("2,5")
    dashboard.check_no_errors()


def test_a_parameter_box_refuses_1e9_and_shows_the_value_in_use(browser, live_server, api):  # noqa: F811
    did = ensure_decoder(api)["id"]
    with open_dashboard(browser, live_server) as board:
        page = board.page
        page.click("#viewer-toggle")
        dof = api.get(f"/api/decoders/{did}/params").json()["dofs"][1]
        number = page.locator(f"#gain-{dof['name']}-pos-number")
        number.fill("1e9")
        expect(number).to_have_attribute("aria-invalid", "true")
        number.press("Enter")
        expect(page.locator(f"#dof-{dof['name']}-error")).to_contain_text("you typed 1e9")
        number.blur()
        expect(number).to_have_value(f"{dof['gain']['pos']:.2f}")
        assert api.get(f"/api/decoders/{did}/params").json()["dofs"][1] == dof
        board.check_no_errors()
