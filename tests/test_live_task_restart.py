"""A finished hand-matching task after a server restart (issue 27 item 7): GET
/api/live/task/{id} answers it from the store, as its CSV export does, with the same trials
and statistics; an unknown task is still 404."""

from __future__ import annotations

import time

import httpx

from handtune.api import Settings
from handtune.api.server import serve_in_thread


def _settings(data_dir) -> Settings:
    return Settings(data_dir=data_dir, port=0, job_executor="thread", live=True,
                    viser_port=None, frontend_dir=None)


def _until(client: httpx.Client, path: str, done, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        body = client.get(path).json()
        if done(body):
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.1)


def test_a_finished_task_is_answered_after_a_restart(tmp_path):
    data = tmp_path / "data"
    with serve_in_thread(_settings(data)) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=120) as client:
        sid = client.post("/api/sessions/simulate", json={"preset": "amputee-emg", "seed": 2,
                                                           "trials": 2, "hold_s": 1.0}).json()["id"]
        job = client.post(f"/api/sessions/{sid}/decoders", json={}).json()["id"]
        decoder = _until(client, f"/api/jobs/{job}",
                         lambda j: j["state"] in ("done", "failed"))["result"]["decoder"]
        r = client.post("/api/live/task", json={
            "decoder": decoder, "trials": 1, "duration_s": 1.5, "rest_s": 0.3,
            "clock": "virtual", "conditions": ["kf", "current"], "seed": 4})
        assert r.status_code == 202, r.text
        before = _until(client, f"/api/live/task/{r.json()['id']}",
                        lambda t: t["state"] != "running")
        assert before["state"] == "done"
        csv_before = client.get(f"/api/live/task/{before['id']}/csv").text
    with serve_in_thread(_settings(data)) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=120) as client:
        r = client.get(f"/api/live/task/{before['id']}")
        assert r.status_code == 200, r.text
        after = r.json()
        assert after["state"] == "done" and after["id"] == before["id"]
        assert after["n_trials"] == before["n_trials"] > 0
        assert after["result"]["statistics"] == before["result"]["statistics"]
        assert after["result"]["trials"] == before["result"]["trials"]
        assert client.get(f"/api/live/task/{before['id']}/csv").text == csv_before
        r = client.get("/api/live/task/tsk-nope")
        assert r.status_code == 404 and "no such task" in r.json()["detail"]
