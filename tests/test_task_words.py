"""One verdict of a hand-matching task, said alike by the API, the report (PDF and HTML) and the
page (issue 27, item 1): a task whose hold times are 0 s in most trials of both conditions has
equal medians, while the rank test finds that the current parameters hold in more trials.
The verdict is computed once (``handtune.evaluate.taskstats``) and shown as it is: "better"
with what the data show, never "no clear difference" beside p < 0.05, and the report's
offline-against-task note never contradicts it.

The server runs in this process (``serve_in_thread``) so that the test can keep a finished task
with known trials in its store and watch what the PDF draws."""

from __future__ import annotations

import time

import httpx
import pytest

from browser_support import LiveServer, browser, open_dashboard, screenshot  # noqa: F401
from handtune import report
from handtune.api import Settings
from handtune.api.server import serve_in_thread

KF_HOLDS = [0.0] * 20
CURRENT_HOLDS = [0.0] * 11 + [0.30, 0.50, 0.40, 0.60, 0.35, 0.45, 0.50, 0.30, 0.40]
TOKEN = "task-words-token"


def _trials() -> list[dict]:
    trials = []
    for condition, holds in (("kf", KF_HOLDS), ("current", CURRENT_HOLDS)):
        for i, hold in enumerate(holds):
            trials.append({"index": len(trials), "block": i % 2, "repetition": i // 16,
                           "condition": condition, "movement": "index_flex+",
                           "window_s": [1.0, 6.0], "intended_rmse": 0.20 + 0.003 * (i % 7),
                           "unintended_rmse": 0.05 + 0.002 * (i % 5), "hold_s": hold})
    return trials


def _task(decoder: str) -> dict:
    trials = _trials()
    conditions = {}
    for c in ("kf", "current"):
        rows = [t for t in trials if t["condition"] == c]
        conditions[c] = {"n_trials": len(rows), **{m: sum(t[m] for t in rows) / len(rows)
                         for m in ("intended_rmse", "unintended_rmse", "hold_s")}}
    return {"id": "task-words-1", "state": "done", "decoder": decoder, "clock": "virtual",
            "progress": 1.0, "n_trials": len(trials), "duration_s": 280.0,
            "created": "2026-12-24T00:00:00Z", "finished": "2026-12-24T00:05:00Z",
            "error": None, "config": {"target": 0.5, "window": 0.05},
            "result": {"conditions": conditions, "trials": trials, "lag_s": 0.4}}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("words") / "data", port=0,
                        job_executor="thread", live=True, viser_port=None, token=TOKEN)
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=120
    ) as client:
        r = client.post("/api/sessions/simulate",
                        json={"preset": "amputee-emg", "seed": 1, "trials": 2, "hold_s": 2.0})
        assert r.status_code == 201, r.text
        job = client.post(f"/api/sessions/{r.json()['id']}/decoders", json={}).json()["id"]
        deadline = time.monotonic() + 60
        while (answer := client.get(f"/api/jobs/{job}").json())["state"] not in ("done",
                                                                                  "failed"):
            assert time.monotonic() < deadline, answer
            time.sleep(0.05)
        decoder = answer["result"]["decoder"]
        report.record_task(running.app.state.store, _task(decoder))
        yield running, client, decoder


def _hold_verdict(client: httpx.Client, decoder: str) -> dict:
    tasks = client.get(f"/api/decoders/{decoder}/tasks").json()
    assert [t["id"] for t in tasks] == ["task-words-1"]
    verdicts = tasks[0]["result"]["statistics"]["verdicts"]
    return next(v for v in verdicts if v["metric"] == "hold_s")


def test_api_and_report_say_the_same_words(served, monkeypatch):
    _, client, decoder = served
    hold = _hold_verdict(client, decoder)
    # The medians are equal, the rank test is not: the verdict goes with the test.
    assert hold["median_a"] == hold["median_b"] == 0.0
    assert hold["significant"] and hold["p_adjusted"] < 0.05
    assert (hold["verdict"], hold["better"]) == ("better", "current")
    assert "a hold in 9 of 20 trials with the current parameters, in 0 of 20 with the plain KF" \
        in hold["text"]
    assert "no clear difference" not in hold["text"]

    html = client.get(f"/api/decoders/{decoder}/report", params={"format": "html"}).text
    assert hold["text"] in html.replace("&#x27;", "'")

    import reportlab.platypus

    drawn: list[str] = []

    class Recording(reportlab.platypus.Paragraph):
        def __init__(self, text, *args, **kwargs):
            drawn.append(text)
            super().__init__(text, *args, **kwargs)

    monkeypatch.setattr(reportlab.platypus, "Paragraph", Recording)
    pdf = client.get(f"/api/decoders/{decoder}/report")
    assert pdf.status_code == 200 and pdf.content.startswith(b"%PDF-")
    plain = [t.replace("&gt;", ">").replace("&lt;", "<").replace("&amp;", "&") for t in drawn]
    assert hold["text"] in plain
    # What the report says of the task against the offline score agrees with the verdict.
    notes = [t for t in plain if t.startswith("The task disagrees")]
    for note in notes:
        if "hold time (" in note:
            assert "hold time (offline worse, in the task better)" in note
    assert "in the task worse" not in " ".join(notes)
    assert ("The task disagrees" in html) == bool(notes)


@pytest.mark.browser
def test_the_page_shows_the_same_words(served, browser):  # noqa: F811
    running, client, decoder = served
    hold = _hold_verdict(client, decoder)
    server = LiveServer(running.url, TOKEN, 0, running.app.state.settings.data_dir, None)
    with open_dashboard(browser, server) as dashboard:
        page = dashboard.page
        page.click("#tab-live")
        item = page.locator('#task-verdict-kf-current li[data-metric="hold_s"]')
        item.wait_for()
        assert item.get_attribute("data-verdict") == "better"
        assert item.locator(".verdict-text").inner_text() == hold["text"]
        html = client.get(f"/api/decoders/{decoder}/report", params={"format": "html"}).text
        note = page.locator("#task-interpretation[data-state]")
        note.wait_for(state="attached")  # the page has compared the offline score
        assert (note.get_attribute("data-state") == "clash") == ("The task disagrees" in html)
        if note.get_attribute("data-state") == "clash":
            assert "in the task better" in note.inner_text()
        page.locator("#task-results").scroll_into_view_if_needed()
        screenshot(page, "task-words-equal-medians")
        dashboard.check_no_errors()
