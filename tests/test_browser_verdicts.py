"""Honest verdicts in a real browser (issue 19 §3): wherever two parameter sets are compared —
Optimise, the trade-off, Evaluate, the hand-matching task — the page says in words and colour
which is better on intended movement, on cross-talk and on hold time, and by how much; the task
with the paper's statistics and a CSV export. Screenshots: verdict-optimise, verdict-evaluate,
verdict-task (docs)."""

from __future__ import annotations

import csv
import io
import re

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    ensure_decoder,
    live_server,
    open_dashboard,
    screenshot,
    stop_live,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

GREEN, RED = "rgb(21, 128, 61)", "rgb(185, 28, 28)"
METRICS = ["intended_rmse", "unintended_rmse", "hold_s"]


def unstick(page) -> None:
    """Element screenshots scroll the page: keep the sticky top bar out of them."""
    page.add_style_tag(content=".topbar { position: static !important; }")


def check_box(page, box_id: str) -> list[str]:
    """A verdict box: one line per metric, a word and its colour agreeing; the verdicts."""
    box = page.locator(f"#{box_id}")
    expect(box).to_be_visible()
    lines = box.locator("li.verdict")
    expect(lines).to_have_count(3)
    verdicts = []
    for i, metric in enumerate(METRICS):
        line = lines.nth(i)
        assert line.get_attribute("data-metric") == metric
        verdict = line.get_attribute("data-verdict")
        chip = line.locator(".chip")
        colour = chip.evaluate("(el) => getComputedStyle(el).backgroundColor")
        if verdict == "better":
            assert colour == GREEN and chip.inner_text() == "better"
        elif verdict == "worse":
            assert colour == RED and chip.inner_text() == "worse"
        else:
            assert colour not in (GREEN, RED)
        text = line.locator(".verdict-text").inner_text()
        assert re.search(r"\d", text), f"{box_id} {metric}: no amount in {text!r}"
        verdicts.append(verdict)
    expect(box.locator(".verdict-sum")).not_to_be_empty()
    return verdicts


def test_optimise_frontier_and_evaluate_say_which_is_better(browser, live_server, api):  # noqa: F811
    ensure_decoder(api)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")
        # -- Optimise: the proposal against what is in use and against the plain KF -------------
        page.click("#optimise-button")
        expect(page.locator("#optimise-result")).to_be_visible(timeout=90_000)
        current = check_box(page, "optimise-verdict-current")
        check_box(page, "optimise-verdict-kf")
        # the before -> after cells carry the same colour as the words
        for metric, verdict in zip(METRICS, current):
            cell = page.locator(f"#optimise-table tr[data-metric='{metric}'] td.verdict-cell")
            expect(cell).to_have_class(re.compile(verdict))
        unstick(page)
        screenshot(page.locator("#optimise-card"), "verdict-optimise", docs=True)

        # -- the trade-off: a point against the references (decimal comma weights) ---------------
        page.fill("#frontier-weights", "0,5; 3")
        page.click("#frontier-button")
        points = page.locator("#frontier-chart .scatterlayer .trace").first.locator(".point")
        expect(points).to_have_count(2, timeout=90_000)
        points.first.scroll_into_view_if_needed()
        box = points.first.bounding_box()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        expect(page.locator("#frontier-detail-title")).to_contain_text("weight 0.5")
        check_box(page, "frontier-verdict-kf")
        check_box(page, "frontier-verdict-mkf")

        # -- Evaluate: the parameters in use against the plain KF and the default MKF ------------
        page.click("#tab-evaluate")
        page.wait_for_selector("#evaluate-chart .scatterlayer .trace", timeout=60_000)
        check_box(page, "evaluate-verdict-kf")
        check_box(page, "evaluate-verdict-mkf")
        screenshot(page.locator("#view-evaluate .cards").first, "verdict-evaluate", docs=True)
        dashboard.check_no_errors()


def test_the_task_result_has_statistics_verdicts_and_a_csv(browser, live_server, api):  # noqa: F811
    ensure_decoder(api)
    stop_live(api)
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.click("#viewer-toggle")
        page.click("#tab-live")
        page.fill("#task-trials", "1")
        page.fill("#task-duration", "2")
        page.fill("#task-rest", "0,5")  # a decimal comma
        page.select_option("#task-clock", "virtual")
        with page.expect_response(lambda r: r.request.method == "POST" and r.url.split("?")[0]
                                  .endswith("/api/live/task")) as started:
            page.click("#task-button")
        task = started.value.json()["id"]
        # this task's result (the page opens on the decoder's last one, if any)
        expect(page.locator("#task-which")).to_contain_text(f"Task {task},", timeout=120_000)
        expect(page.locator("#task-stats")).to_be_visible(timeout=120_000)
        box_id = "task-verdict-kf-current"
        expect(page.locator(f"#{box_id}")).to_contain_text("current parameters against the plain KF")
        lines = page.locator(f"#{box_id} li.verdict")
        expect(lines).to_have_count(3)
        for i in range(3):
            verdict = lines.nth(i).get_attribute("data-verdict")
            assert verdict in ("better", "worse", "no clear difference")
            text = lines.nth(i).inner_text()
            assert "median" in text and ("p = " in text or verdict == "no clear difference")
        expect(page.locator("#task-method")).to_contain_text("Kruskal–Wallis")
        # the CSV: one row per trial
        href = page.locator("#task-csv").get_attribute("href")
        answer = page.request.get(f"{live_server.url}{href}")
        assert answer.status == 200 and answer.headers["content-type"].startswith("text/csv")
        rows = list(csv.reader(io.StringIO(answer.text())))
        n_trials = len([r for r in rows[2:] if r and r[0].isdigit()])
        n_conditions = page.locator("#task-table tbody tr").count()
        assert n_conditions == 2 and n_trials == 16 * n_conditions  # the paper's 16, once each
        unstick(page)
        screenshot(page.locator("#task-results"), "verdict-task", docs=True)
        dashboard.check_no_errors()
