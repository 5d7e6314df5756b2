"""Issue 19 on a real uvicorn server: sessions you can tell apart (PATCH participant and notes,
audited), the hand-matching task's statistics and CSV export, and the fitting report as PDF
and HTML."""

from __future__ import annotations

import csv
import io
import time

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread


def _settings(data_dir, **kwargs) -> Settings:
    base = {"data_dir": data_dir, "port": 0, "job_executor": "thread", "live": True,
            "viser_port": None, "frontend_dir": None}
    return Settings(**{**base, **kwargs})


def _wait(client: httpx.Client, job_id: str) -> dict:
    deadline = time.monotonic() + 60
    while (job := client.get(f"/api/jobs/{job_id}").json())["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
    assert job["state"] == "done", job
    return job


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = _settings(tmp_path_factory.mktemp("report") / "data")
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=120
    ) as client:
        r = client.post("/api/sessions/simulate",
                        json={"preset": "amputee-emg", "seed": 1, "trials": 2, "hold_s": 2.0})
        assert r.status_code == 201, r.text
        session = r.json()
        job = client.post(f"/api/sessions/{session['id']}/decoders", json={}).json()["id"]
        decoder = _wait(client, job)["result"]["decoder"]
        yield client, session, decoder


@pytest.fixture(scope="module")
def task(server):
    client, _, decoder = server
    body = {"decoder": decoder, "trials": 1, "duration_s": 2, "rest_s": 0.5, "clock": "virtual",
            "conditions": ["kf", "current"], "seed": 3}
    r = client.post("/api/live/task", json=body)
    assert r.status_code == 202, r.text
    answer = r.json()
    deadline = time.monotonic() + 90
    while answer["state"] == "running":
        assert time.monotonic() < deadline, answer
        time.sleep(0.1)
        answer = client.get(f"/api/live/task/{answer['id']}").json()
    assert answer["state"] == "done", answer
    return answer


def test_sessions_say_where_they_come_from_and_can_be_named(server):
    client, session, _ = server
    assert session["source"] == "simulate" and session["notes"] is None
    assert session["id"].startswith("ses-") and session["created"]
    r = client.patch(f"/api/sessions/{session['id']}",
                     json={"participant": "  P-017 ", "notes": "visit 2, left arm",
                           "reason": "name the session"})
    assert r.status_code == 200, r.text
    assert r.json()["participant"] == "P-017" and r.json()["notes"] == "visit 2, left arm"
    listed = {s["id"]: s for s in client.get("/api/sessions").json()}[session["id"]]
    assert listed["participant"] == "P-017" and listed["notes"] == "visit 2, left arm"
    rows = [a for a in client.get("/api/audit", params={"kind": "event"}).json()
            if a["path"].startswith(f"session.{session['id']}.")]
    assert {a["path"].rsplit(".", 1)[1] for a in rows} == {"participant", "notes"}
    assert all(a["reason"] == "name the session" for a in rows)
    assert client.get("/api/audit/verify").json()["ok"] is True
    # a field left out stays; "" clears; unchanged values make no audit row
    r = client.patch(f"/api/sessions/{session['id']}", json={"notes": ""})
    assert r.json()["notes"] is None and r.json()["participant"] == "P-017"
    before = len(client.get("/api/audit", params={"kind": "event"}).json())
    client.patch(f"/api/sessions/{session['id']}", json={"participant": "P-017"})
    assert len(client.get("/api/audit", params={"kind": "event"}).json()) == before


def test_session_patch_is_validated(server):
    client, session, _ = server
    for body in ({"participant": 7}, {"notes": "x" * 2001}, {"seed": 1}):
        r = client.patch(f"/api/sessions/{session['id']}", json=body)
        assert r.status_code == 422, (body, r.text)
    assert client.patch("/api/sessions/ses-nope", json={"notes": "x"}).status_code == 404
    limits = client.get("/api/limits").json()
    assert limits["session"]["notes"]["max_length"] == 2000
    assert limits["frontier"]["weights"]["items"]["min_exclusive"] is True


def test_a_letters_only_seed_is_refused(server):
    client, _, _ = server
    r = client.post("/api/sessions/simulate", json={"preset": "amputee-emg", "seed": "abc"})
    assert r.status_code == 422 and "seed" in r.json()["detail"]


def test_task_result_has_the_papers_statistics(task):
    stats = task["result"]["statistics"]
    assert stats["conditions"] == ["kf", "current"]
    assert set(stats["metrics"]) == {"intended_rmse", "unintended_rmse", "hold_s"}
    for metric in stats["metrics"].values():
        assert metric["kruskal"]["test"] == "kruskal"
        assert {"a", "b", "p_adjusted", "significant"} <= set(metric["pairs"][0])
        assert set(metric["describe"]) == {"kf", "current"}
    assert len(stats["verdicts"]) == 3
    for v in stats["verdicts"]:
        assert v["verdict"] in ("better", "worse", "no clear difference", "not computed")
        assert v["text"]
    assert stats["summary"][0].startswith("current parameters against plain KF")


def test_task_csv_export(server, task):
    client, _, decoder = server
    r = client.get(f"/api/live/task/{task['id']}/csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"]
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[1][:5] == ["index", "block", "repetition", "condition", "movement"]
    trials = [row for row in rows[2:] if row and row[0].isdigit()]
    assert len(trials) == task["n_trials"]
    assert client.get("/api/live/task/nope/csv").status_code == 404
    stored = client.get(f"/api/decoders/{decoder}/tasks").json()
    assert [t["id"] for t in stored] == [task["id"]]
    assert stored[0]["result"]["statistics"]["verdicts"]


def test_report_pdf_and_html(server, task):
    client, session, decoder = server
    r = client.get(f"/api/decoders/{decoder}/report")
    assert r.status_code == 200, r.text[:500]
    assert r.headers["content-type"] == "application/pdf"
    assert r.content.startswith(b"%PDF-") and len(r.content) > 20_000
    assert "inline" in r.headers["content-disposition"]
    assert "attachment" in client.get(
        f"/api/decoders/{decoder}/report", params={"download": "true"}
    ).headers["content-disposition"]
    page = client.get(f"/api/decoders/{decoder}/report", params={"format": "html"})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    html = page.text
    for text in ("Decoder fitting report", "Participant and session", "Parameters in use",
                 "Parameter history", "Offline metrics on the test trials", "Hand-matching task",
                 "Head of the audit chain", decoder, session["id"], task["id"],
                 "data:image/png;base64,", "trained defaults"):
        assert text in html, text
    head = client.get("/api/audit").json()[-1]["hash"]
    assert head in html
    assert client.get("/api/decoders/dec-nope/report").status_code == 404
    assert client.get(f"/api/decoders/{decoder}/report",
                      params={"format": "docx"}).status_code == 422


def test_report_of_an_imported_decoder_without_its_session(server, tmp_path):
    client, _, decoder = server
    document = client.get(f"/api/decoders/{decoder}/export").json()
    document["session"] = None
    r = client.post("/api/decoders/import", json=document)
    assert r.status_code == 201, r.text
    imported = r.json()
    assert imported["session"] is None and imported["origin"] == "imported"
    html = client.get(f"/api/decoders/{imported['id']}/report", params={"format": "html"}).text
    assert "imported without its training session" in html
    assert "No offline evaluation" in html
    assert client.get(f"/api/decoders/{imported['id']}/report").content.startswith(b"%PDF-")


def test_the_report_names_the_output_stages_in_use(server):
    client, _, decoder = server
    base = f"/api/decoders/{decoder}/params"
    html = client.get(f"/api/decoders/{decoder}/report", params={"format": "html"}).text
    assert "Output stages in use" not in html  # all off: no table
    dofs = client.get(base).json()["dofs"]
    r = client.patch(f"{base}/{dofs[0]['name']}", json={"gate": 0.1, "latch": 40.0})
    assert r.status_code == 200, r.text
    html = client.get(f"/api/decoders/{decoder}/report", params={"format": "html"}).text
    assert "Output stages in use" in html
    assert "latching filter 40; movement gate 0.1" in html
    assert client.get(f"/api/decoders/{decoder}/report").content.startswith(b"%PDF-")
    r = client.patch(f"{base}/{dofs[0]['name']}", json={"gate": 0.0, "latch": None})
    assert r.status_code == 200, r.text
