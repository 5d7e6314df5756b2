"""Issue 25 in the fitting report: the latest optimisation's predicted intended change with its
interval, the change measured on the test trials (nested: never seen by the search), and
every parameter on a search bound with what it does, in the HTML and the PDF (one set of
blocks draws both). On a real uvicorn server."""

from __future__ import annotations

import html as html_module
import time

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.report.optimisation import bound_rows, optimisation_facts


def _wait(client: httpx.Client, job_id: str) -> dict:
    deadline = time.monotonic() + 120
    while (job := client.get(f"/api/jobs/{job_id}").json())["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
    assert job["state"] == "done", job
    return job


@pytest.fixture(scope="module")
def optimised(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("report-opt") / "data", port=0,
                        job_executor="thread", live=True, viser_port=None, frontend_dir=None)
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=120
    ) as client:
        r = client.post("/api/sessions/simulate",
                        json={"preset": "amputee-emg", "seed": 2, "trials": 4, "hold_s": 1.0})
        assert r.status_code == 201, r.text
        job = client.post(f"/api/sessions/{r.json()['id']}/decoders",
                          json={"channels": 8}).json()["id"]
        decoder = _wait(client, job)["result"]["decoder"]
        r = client.post(f"/api/decoders/{decoder}/optimize",
                        json={"protocol": "nested", "max_intended_increase": 0.05,
                              "criterion": "cv", "nested_tuning": "training",
                              "stages": ["competition"]})
        assert r.status_code == 202, r.text
        result = _wait(client, r.json()["id"])["result"]
        yield client, decoder, result


def test_the_api_result_carries_prediction_measurement_and_flags(optimised):
    _, _, result = optimised
    assert result["nested_tuning"] == "training" and result["constraint"]["criterion"] == "cv"
    p = result["predicted"]
    assert p["interval"][0] <= p["intended_change"] <= p["interval"][1]
    assert result["measured"]["honest"] is True
    kf = result["before"]["kf"]["intended_rmse"]
    assert result["measured"]["intended_change"] == pytest.approx(
        result["after"]["intended_rmse"] / kf - 1)
    assert isinstance(result["on_bounds"], list) and result["reachable"] is True


def test_report_shows_the_latest_optimisation(optimised):
    client, decoder, result = optimised
    page = client.get(f"/api/decoders/{decoder}/report", params={"format": "html"})
    assert page.status_code == 200
    text = html_module.unescape(page.text)
    p, m = result["predicted"], result["measured"]
    for expected in ("Latest optimisation", "predicted on new trials",
                     f"intended {100 * p['intended_change']:+.1f} %",
                     f"interval {100 * p['interval'][0]:+.1f} % to {100 * p['interval'][1]:+.1f} %",
                     "measured on the test trials",
                     f"intended {100 * m['intended_change']:+.1f} %", "never seen by the search",
                     "intended-movement limit", "held to cv"):
        assert expected in text, expected
    for b in result["on_bounds"]:
        assert b["effect"] in text
    pdf = client.get(f"/api/decoders/{decoder}/report")
    assert pdf.status_code == 200 and pdf.content.startswith(b"%PDF-")


def test_bound_and_reach_rows_say_what_they_do_to_the_dof():
    result = {
        "protocol": "paper", "intended_weight": 1.0, "reachable": False,
        "on_bounds": [{"dof": "index_flex", "direction": "pos", "parameter": "threshold",
                       "value": 0.5, "bound": "high", "effect": "the largest dead zone"}],
        "reach": [{"dof": "thumb_abd", "direction": "neg", "reachable": False,
                   "peak_output": 0.41, "required": 0.95}],
        "constraint": {"max_intended_increase": 0.05, "met": False, "criterion": "cv-bound",
                       "intended_change": 0.08, "fallback": "limit-not-met"},
        "measured": {"intended_change": 0.02, "unintended_change": -0.3, "honest": False},
    }
    rows = bound_rows(result)
    assert rows[0] == ["Index flexion", "flexion", "threshold", "0.500", "high",
                       "the largest dead zone"]
    assert rows[1][:3] == ["Thumb abduction", "adduction", "reach"]
    assert "peak output 0.41 of the 0.95 needed" in rows[1][5]
    facts = dict(optimisation_facts(result))
    assert facts["every cued movement reachable"] == "no"
    assert "closest to it" in facts["fallback"]
    assert facts["measured on the test trials"].startswith("intended +2.0 %, unintended -30.0 %")
    assert "optimistic" in facts["measured on the test trials"]
