"""handtune.api against a real uvicorn server on a free port: the whole flow, access, jobs,
concurrency, restart."""

from __future__ import annotations

import io
import itertools
import json
import os
import stat
import threading
import time

import httpx
import numpy as np
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.simulate import simulate_session


@pytest.fixture(scope="module")
def session_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("sim") / "s.npz"
    simulate_session("amputee-emg", seed=2, trials=2, hold_s=1.0).save(path)
    return path.read_bytes()


def _settings(data_dir, **kwargs) -> Settings:
    base = {"data_dir": data_dir, "port": 0, "job_executor": "thread", "live": False,
            "frontend_dir": None}
    return Settings(**{**base, **kwargs})


def wait_job(client: httpx.Client, job_id: str, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["state"] in ("done", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish: {job}")


def upload(client: httpx.Client, data: bytes, name: str = "s.npz") -> httpx.Response:
    return client.post("/api/sessions", files={"file": (name, io.BytesIO(data),
                                                        "application/octet-stream")})


def train(client: httpx.Client, session_id: str, **body) -> dict:
    r = client.post(f"/api/sessions/{session_id}/decoders", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["id"])
    assert job["state"] == "done", job
    return client.get(f"/api/decoders/{job['result']['decoder']}").json()


@pytest.fixture()
def server(tmp_path):
    with serve_in_thread(_settings(tmp_path / "data")) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as client:
        yield running, client


def test_whole_flow(server, session_bytes):
    running, c = server
    r = upload(c, session_bytes, "../../participant 7.npz")
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["file"] == "participant 7.npz" and s["source"] == "upload"
    assert s["channels"] == {"neural": 192, "emg": 528} and s["n_trials"] == 26
    assert c.get("/api/sessions").json() == [s]
    assert c.get(f"/api/sessions/{s['id']}").json() == s

    traces = c.get(f"/api/sessions/{s['id']}/traces",
                   params={"start": 100, "stop": 700, "max_points": 100, "channels": "0,200"})
    assert traces.status_code == 200
    t = traces.json()
    assert t["step"] == 6 and len(t["t_s"]) == 100 and t["t_s"][0] == pytest.approx(100 / 30, abs=1e-4)
    assert set(t["cue"]) == set(s["dof_names"])
    assert set(t["features"]) == {"neural (mean)", "emg (mean)", "neural0", "emg8"}

    d = train(c, s["id"], channels=24, seed=3)
    assert d["session"] == s["id"] and d["channels"] == 24 and d["seed"] == 3
    assert d["selected"]["neural"] + d["selected"]["emg"] == len(d["selected_channels"]) == 24
    assert sorted(d["split"]["train"] + d["split"]["test"]) == list(range(26))
    assert d["lag_samples"] >= 0 and d["timings_s"]["total"] > 0 and d["params_version"] == 1
    assert c.get("/api/decoders", params={"session": s["id"]}).json() == [d]

    base = f"/api/decoders/{d['id']}/params"
    p1 = c.get(base)
    assert p1.headers["etag"] == '"1"' and p1.json()["version"] == 1
    assert [x["name"] for x in p1.json()["dofs"]] == s["dof_names"]

    page = {"X-Handtune-Source": "page", "X-Handtune-Actor": "clinician A"}
    r = c.patch(f"{base}/thumb_flex", json={"threshold": {"pos": 0.31}, "reason": "drift"},
                headers=page)
    assert r.status_code == 200 and r.json()["version"] == 2
    assert r.json()["dofs"][0]["threshold"] == {"pos": 0.31, "neg": 0.2}

    dofs = r.json()["dofs"]
    dofs[3]["gain"]["neg"] = 2.5
    dofs[4]["mode"] = "velocity"
    r = c.put(base, json={"dofs": dofs}, headers={"If-Match": '"2"'})
    assert r.status_code == 200 and r.json()["version"] == 3
    assert c.put(base, json={"dofs": dofs}, headers={"If-Match": "2"}).status_code == 412

    r = c.post(f"{base}/revert", json={"version": 1})
    assert r.status_code == 200 and r.json()["version"] == 4
    assert r.json()["dofs"] == p1.json()["dofs"]
    history = c.get(f"{base}/history").json()
    assert [h["version"] for h in history] == [1, 2, 3, 4]
    # The actor is the account the token belongs to; X-Handtune-Actor is only a note (issue 15).
    assert history[1]["actor"] == "admin" and history[1]["source"] == "page"
    first = c.get("/api/audit", params={"decoder": d["id"]}).json()[0]
    assert (first["user"], first["note"]) == ("admin", "clinician A")
    assert {ch["path"] for ch in history[2]["changes"]} == {"middle_flex.gain.neg",
                                                            "wrist_flex.mode"}

    # Optimise, look at it, apply it.
    r = c.post(f"/api/decoders/{d['id']}/optimize", json={"mode": "per_dof"})
    assert r.status_code == 202 and r.json()["state"] == "queued"
    job = wait_job(c, r.json()["id"])
    assert job["state"] == "done", job
    result = job["result"]
    assert result["applied_version"] is None and len(result["dofs"]) == 6
    objective = lambda m: m["intended_rmse"] + m["unintended_rmse"]
    assert objective(result["after"]) <= objective(result["before"]["mkf"]) + 1e-9
    r = c.post(f"{base}/apply", json={"job": job["id"]})
    assert r.status_code == 200 and r.json()["version"] == 5
    np.testing.assert_allclose([[x["threshold"]["pos"], x["threshold"]["neg"]]
                                for x in r.json()["dofs"]], result["thresholds"])

    ev = c.get(f"/api/decoders/{d['id']}/evaluation", params={"max_points": 200})
    assert ev.status_code == 200, ev.text
    e = ev.json()
    assert e["params"] == "current" and e["version"] == 5
    assert e["trials"] == d["split"]["test"]
    assert e["current"]["intended_rmse"] == pytest.approx(result["after"]["intended_rmse"])
    assert len(e["traces"]["cue"]) == 6 and len(e["traces"]["t_s"]) <= 200
    optimal = c.get(f"/api/decoders/{d['id']}/evaluation", params={"params": "optimal"}).json()
    assert optimal["current"]["thresholds"] == result["thresholds"]
    default = c.get(f"/api/decoders/{d['id']}/evaluation", params={"params": "default"}).json()
    assert default["current"]["intended_rmse"] == pytest.approx(default["mkf"]["intended_rmse"])

    # Frontier, apply a point.
    r = c.post(f"/api/decoders/{d['id']}/frontier", json={"weights": [1.0, 3.0]})
    job = wait_job(c, r.json()["id"])
    assert job["state"] == "done", job
    points = job["result"]["points"]
    assert [p["intended_weight"] for p in points] == [1.0, 3.0]
    assert points[1]["intended_rmse"] <= points[0]["intended_rmse"] + 1e-3
    r = c.post(f"{base}/apply", json={"job": job["id"], "point": 1})
    assert r.status_code == 200 and r.json()["version"] == 6

    audit = c.get("/api/audit", params={"decoder": d["id"]}).json()
    assert {row["source"] for row in audit} == {"page", "api", "optimiser"}
    assert audit[0]["path"] == "thumb_flex.threshold.pos" and audit[0]["reason"] == "drift"
    assert c.get("/api/audit", params={"since": audit[-1]["time"]}).json()[-1] == audit[-1]
    assert c.get("/api/audit/verify").json()["ok"] is True

    # Export and import round trip: same filter, same parameters.
    exported = c.get(f"/api/decoders/{d['id']}/export")
    assert exported.status_code == 200
    doc = exported.json()
    assert doc["params"]["version"] == 6 and doc["session"] == s["id"]
    r = c.post("/api/decoders/import", content=json.dumps(doc),
               headers={"Content-Type": "application/json"})
    assert r.status_code == 201, r.text
    imported = r.json()
    assert imported["origin"] == "imported" and imported["session"] == s["id"]
    assert imported["selected_channels"] == d["selected_channels"]
    assert c.get(f"/api/decoders/{imported['id']}/params").json()["dofs"] == doc["params"]["dofs"]

    assert c.delete(f"/api/decoders/{imported['id']}").status_code == 204
    assert c.get(f"/api/decoders/{imported['id']}").status_code == 404
    assert c.delete(f"/api/sessions/{s['id']}").status_code == 204
    assert c.get("/api/decoders").json() == [] and c.get("/api/sessions").json() == []
    data = running.app.state.settings.data_dir
    assert list((data / "session_files").iterdir()) == []
    assert list((data / "decoder_files").iterdir()) == []
    rows = c.get("/api/audit").json()  # the audit log stays; the import and deletes are events
    assert [r["id"] for r in rows if r["kind"] == "param"] == [r["id"] for r in audit]
    assert [r["path"] for r in rows if r["kind"] == "event"] == [
        "session.add", "decoder.import", "decoder.delete", "decoder.delete", "session.delete"]


def test_access_token_header_query_cookie(tmp_path):
    frontend = tmp_path / "frontend"
    frontend.mkdir()
    (frontend / "index.html").write_text("<!doctype html><title>handtune</title>")
    with serve_in_thread(_settings(tmp_path / "data", frontend_dir=frontend)) as running:
        token_file = tmp_path / "data" / "token"
        assert token_file.read_text().strip() == running.token
        assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
        with httpx.Client(base_url=running.url) as c:
            assert c.get("/api/health").json()["status"] == "ok"
            r = c.get("/api/sessions")
            assert r.status_code == 401 and r.json()["error"] == "unauthorized"
            assert "no token" in r.json()["detail"]
            r = c.get("/api/sessions", headers={"Authorization": "Bearer nope"})
            assert r.status_code == 401 and "wrong token" in r.json()["detail"]
            assert c.get("/").status_code == 200  # the page loads; its API calls need the cookie
            plotly = c.get("/vendor/plotly.min.js", params={"path": "/etc/passwd"})
            assert plotly.status_code == 200 and b"plotly.js" in plotly.content[:100]
            assert c.get("/openapi.json").status_code == 200
            r = c.get("/", params={"token": running.token})
            assert r.status_code == 303 and r.headers["location"] == "/"
            cookie = r.headers["set-cookie"]
            assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
            assert c.cookies.get("handtune_token") == running.token
            assert c.get("/api/sessions").status_code == 200  # now through the cookie
        with httpx.Client(base_url=running.url) as c:
            assert c.get("/api/sessions", params={"token": running.token}).status_code == 200
            assert c.cookies.get("handtune_token") == running.token
    # The same data directory keeps its token.
    with serve_in_thread(_settings(tmp_path / "data")) as again:
        assert again.token == running.token


def test_concurrent_patches_make_gapless_versions(server, session_bytes):
    running, c = server
    s = upload(c, session_bytes).json()
    d = train(c, s["id"], channels=8)
    base = f"{running.url}/api/decoders/{d['id']}/params"
    values = [round(0.002 * (i + 1), 3) for i in range(100)]
    errors: list[str] = []
    barrier = threading.Barrier(20)

    def client(chunk: list[float]) -> None:
        with httpx.Client(headers=running.headers, timeout=60) as mine:
            barrier.wait()
            for value in chunk:
                dof = ("thumb_flex", "index_flex")[values.index(value) % 2]
                r = mine.patch(f"{base}/{dof}", json={"threshold": {"neg": value}})
                if r.status_code != 200:
                    errors.append(r.text)

    threads = [threading.Thread(target=client, args=(values[i::20],)) for i in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    history = c.get(f"/api/decoders/{d['id']}/params/history").json()
    assert [h["version"] for h in history] == list(range(1, 102))  # v1 = defaults
    audit = c.get("/api/audit", params={"decoder": d["id"]}).json()
    assert len(audit) == 100 and [a["version"] for a in audit] == list(range(2, 102))
    for dof in ("thumb_flex", "index_flex"):
        rows = [a for a in audit if a["path"] == f"{dof}.threshold.neg"]
        assert rows[0]["old"] == 0.2
        assert all(a["new"] == b["old"] for a, b in itertools.pairwise(rows))  # no lost update
    final = {x["name"]: x["threshold"]["neg"] for x in c.get(base).json()["dofs"]}
    assert final["thumb_flex"] == [a for a in audit if a["path"].startswith("thumb")][-1]["new"]
    # the 100 leaves and the upload's session.add event
    assert c.get("/api/audit/verify").json() == {"ok": True, "rows": 101, "first_bad": None}


def test_restart_sees_everything(tmp_path, session_bytes):
    data = tmp_path / "data"
    with (
        serve_in_thread(_settings(data)) as first,
        httpx.Client(base_url=first.url, headers=first.headers, timeout=60) as c,
    ):
        s = upload(c, session_bytes).json()
        d = train(c, s["id"], channels=8)
        c.patch(f"/api/decoders/{d['id']}/params/wrist_pron", json={"enabled": False})
        before = {path: c.get(path).json() for path in (
            "/api/sessions", "/api/decoders", f"/api/decoders/{d['id']}/params",
            f"/api/decoders/{d['id']}/params/history", "/api/audit", "/api/jobs",
            f"/api/sessions/{s['id']}/traces")}
        exported = c.get(f"/api/decoders/{d['id']}/export").json()
    with serve_in_thread(_settings(data)) as second:
        assert second.token == first.token
        with httpx.Client(base_url=second.url, headers=second.headers, timeout=60) as c:
            after = {path: c.get(path).json() for path in before}
            assert after == before
            assert c.get(f"/api/decoders/{d['id']}/export").json() == exported


def test_job_events_stream_until_done(server, session_bytes):
    _, c = server
    s = upload(c, session_bytes).json()
    job = c.post(f"/api/sessions/{s['id']}/decoders", json={"channels": 8}).json()
    events = []
    with c.stream("GET", f"/api/jobs/{job['id']}/events") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("event: "):
                events.append(line[7:])
            elif line.startswith("data: "):
                last = json.loads(line[6:])
    assert events[-1] == "done" and set(events[:-1]) <= {"progress"}
    assert last["state"] == "done" and "decoder" in last["result"]


def test_training_failure_stores_nothing(server, session_bytes, monkeypatch):
    running, c = server
    s = upload(c, session_bytes).json()
    from handtune.api import work

    def explode(*args, **kwargs):
        raise RuntimeError("killed mid-way")

    monkeypatch.setattr(work.Decoder, "to_json", explode)  # dies after fitting, before returning
    r = c.post(f"/api/sessions/{s['id']}/decoders", json={"channels": 8})
    job = wait_job(c, r.json()["id"])
    assert job["state"] == "failed" and "killed mid-way" in job["message"]
    monkeypatch.undo()

    store = running.app.state.store
    monkeypatch.setattr(store.parameters, "insert_version", explode)  # dies after the file was written
    job = wait_job(c, c.post(f"/api/sessions/{s['id']}/decoders", json={"channels": 8})
                   .json()["id"])
    assert job["state"] == "failed" and "killed mid-way" in job["message"]
    assert c.get("/api/decoders").json() == []
    assert list((running.app.state.settings.data_dir / "decoder_files").iterdir()) == []


def test_killed_worker_process_fails_the_job_only(tmp_path, session_bytes):
    settings = _settings(tmp_path / "data", job_executor="process", job_workers=1)
    with (
        serve_in_thread(settings) as running,
        httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c,
    ):
        s = upload(c, session_bytes).json()
        job = c.post(f"/api/sessions/{s['id']}/decoders", json={"channels": 96}).json()
        deadline = time.monotonic() + 60
        while c.get(f"/api/jobs/{job['id']}").json()["state"] != "running":
            assert time.monotonic() < deadline, f"job {job['id']} never started running"
            time.sleep(0.01)
        for process in running.app.state.jobs.processes():
            os.kill(process.pid, 9)
        failed = wait_job(c, job["id"])
        assert failed["state"] == "failed" and "worker process died" in failed["message"]
        assert c.get("/api/decoders").json() == []
        data = running.app.state.settings.data_dir
        assert list((data / "decoder_files").iterdir()) == []
        # The pool comes back for the next job.
        assert train(c, s["id"], channels=8)["session"] == s["id"]


def test_demo_first_start(tmp_path, monkeypatch):
    from handtune.api import work

    monkeypatch.setitem(work.DEMO_SESSION, "trials", 2)  # the same participant, shorter
    monkeypatch.setitem(work.DEMO_SESSION, "hold_s", 1.0)
    with (
        serve_in_thread(_settings(tmp_path / "data", demo=True)) as running,
        httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c,
    ):
        jobs = c.get("/api/jobs", params={"kind": "demo"}).json()
        assert len(jobs) == 1
        job = wait_job(c, jobs[0]["id"])
        assert job["state"] == "done", job
        sessions = c.get("/api/sessions").json()
        assert [x["source"] for x in sessions] == ["demo"]
        assert sessions[0]["participant"] == "sim-amputee-emg-0"
        assert c.get(f"/api/decoders/{job['result']['decoder']}").json()["session"] \
            == sessions[0]["id"]
    with (
        serve_in_thread(_settings(tmp_path / "data", demo=True)) as running,
        httpx.Client(base_url=running.url, headers=running.headers) as c,
    ):
        assert len(c.get("/api/jobs", params={"kind": "demo"}).json()) == 1  # not again


def test_upload_through_the_importers(server):
    """A MATLAB file with format-1 keys and a raw session .npz are imported on upload."""
    import scipy.io

    from conftest import make_session

    _, c = server
    # 8 trials: 2 of each of the 4 movements (a movement with 1 trial cannot train: 422)
    session = make_session(n_trials=8, n_channels=4, meta={"participant": "P9"})
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {
        "features": session.features, "kinematics": session.kinematics,
        "rate_hz": session.rate_hz, "trial_bounds": session.trial_bounds.astype(float),
        "channel_kinds": np.asarray(session.channel_kinds, dtype=object),
        "dof_names": np.asarray(session.dof_names, dtype=object),
        "meta": json.dumps(session.meta),
    })
    r = upload(c, buffer.getvalue(), "recording.mat")
    assert r.status_code == 201, r.text
    assert r.json()["participant"] == "P9" and r.json()["n_trials"] == session.n_trials

    rng = np.random.default_rng(0)
    t = np.arange(300) / 100.0
    raw = {"emg": rng.standard_normal((3000, 3)), "emg_rate_hz": np.asarray(1000.0),
           "kinematics": np.column_stack([0.5 * np.sin(t), np.zeros_like(t)]),
           "kinematics_rate_hz": np.asarray(100.0),
           "trial_bounds_s": np.array([[0.2, 1.0], [1.5, 2.5]]),
           "dof_names": np.asarray(["index_flex", "wrist_flex"])}
    buffer = io.BytesIO()
    np.savez(buffer, **raw)
    r = upload(c, buffer.getvalue(), "raw.npz")
    assert r.status_code == 201, r.text
    assert r.json()["channels"] == {"neural": 0, "emg": 6} and r.json()["n_trials"] == 2

    r = upload(c, b"MATLAB 5.0 MAT-file, but then nothing", "broken.mat")
    assert r.status_code == 422 and "broken.mat" in r.json()["detail"]


def test_shutdown_and_restart_fail_unfinished_jobs(tmp_path, session_bytes, monkeypatch):
    from handtune.api import work

    release = threading.Event()
    real_train = work.train

    def slow_train(*args):
        release.wait(30)
        return real_train(*args)

    monkeypatch.setattr(work, "train", slow_train)
    data = tmp_path / "data"
    try:
        with serve_in_thread(_settings(data)) as first, \
                httpx.Client(base_url=first.url, headers=first.headers, timeout=60) as c:
            s = upload(c, session_bytes).json()
            job = c.post(f"/api/sessions/{s['id']}/decoders", json={"channels": 8}).json()
            deadline = time.monotonic() + 30
            while c.get(f"/api/jobs/{job['id']}").json()["state"] != "running":
                assert time.monotonic() < deadline, f"job {job['id']} never started running"
                time.sleep(0.01)
    finally:
        release.set()
    with serve_in_thread(_settings(data)) as second, \
            httpx.Client(base_url=second.url, headers=second.headers) as c:
        row = c.get(f"/api/jobs/{job['id']}").json()
        assert row["state"] == "failed" and "interrupted" in row["message"]
        assert c.get("/api/decoders").json() == []


def test_unexpected_error_is_a_json_500(server, monkeypatch):
    running, c = server

    def broken(*args, **kwargs):
        raise RuntimeError("the disk vanished")

    monkeypatch.setattr(running.app.state.store, "list_sessions", broken)
    r = c.get("/api/sessions")
    assert r.status_code == 500
    assert r.json() == {"error": "internal_error",
                        "detail": "GET /api/sessions: RuntimeError: the disk vanished"}


# -- review fixes: logs, cross-origin cookies, health, the event loop, the quick pool ----------
def test_token_is_redacted_from_uvicorns_websocket_log(caplog):
    import logging

    from handtune.api.server import redact_access_log

    redact_access_log()
    redact_access_log()  # idempotent
    log = logging.getLogger("uvicorn.error")
    assert sum(type(f).__name__ == "RedactTokens" for f in log.filters) == 1
    with caplog.at_level(logging.INFO, logger="uvicorn.error"):
        # What uvicorn's WebSocket protocol logs at info for every handshake.
        log.info('%s - "WebSocket %s" %s', "127.0.0.1:5000", "/api/live/ws?token=s3cret&x=1",
                 "[accepted]")
        log.info("connection to /api/live/ws?token=s3cret open")
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "s3cret" not in text and text.count("token=<redacted>") == 2 and "&x=1" in text


def test_cookie_alone_needs_the_own_origin_for_unsafe_methods(tmp_path):
    with serve_in_thread(_settings(tmp_path / "data")) as running:
        own = running.url  # http://127.0.0.1:<port>
        other = own.rsplit(":", 1)[0] + ":1"  # same host, another port: "same-site"
        with httpx.Client(base_url=running.url,
                          cookies={"handtune_token": running.token}) as c:
            assert c.get("/api/sessions").status_code == 200  # a GET needs no Origin
            for headers in ({}, {"Origin": other}, {"Origin": "null"}):
                r = c.delete("/api/sessions/nope", headers=headers)
                assert r.status_code == 403, (headers, r.text)
                assert r.json()["error"] == "forbidden"
                assert r.json()["detail"].startswith("cross-origin request refused: Origin ")
                assert f"does not match {own}" in r.json()["detail"]
            r = c.post("/api/sessions/simulate", headers={"Origin": other},
                       json={"preset": "amputee-emg"})
            assert r.status_code == 403
            # The dashboard's own origin (what fetch sends): through to the route.
            assert c.delete("/api/sessions/nope", headers={"Origin": own}).status_code == 404
            assert c.delete("/api/sessions/nope",
                            headers={"Origin": own.upper().replace("HTTP", "http")}
                            ).status_code == 404
            # What the browser itself vouches for (page scripts cannot set Sec-Fetch-Site).
            assert c.delete("/api/sessions/nope",
                            headers={"Sec-Fetch-Site": "same-origin"}).status_code == 404
            assert c.delete("/api/sessions/nope", headers={
                "Sec-Fetch-Site": "same-site", "Origin": other}).status_code == 403
            # Behind a reverse proxy that ends TLS: the page is https, the server sees http,
            # and the proxy passes the public host (or names it in X-Forwarded-Host).
            assert c.delete("/api/sessions/nope", headers={
                "Origin": "https://clinic.example.org", "Host": "clinic.example.org"}
                ).status_code == 404
            assert c.delete("/api/sessions/nope", headers={
                "Origin": "https://clinic.example.org",
                "X-Forwarded-Host": "clinic.example.org"}).status_code == 404
            assert c.delete("/api/sessions/nope", headers={
                "Origin": "https://evil.example.org",
                "X-Forwarded-Host": "clinic.example.org"}).status_code == 403
        with httpx.Client(base_url=running.url) as c:  # scripts: bearer or ?token=, no Origin
            assert c.delete("/api/sessions/nope", headers=running.headers).status_code == 404
            assert c.delete("/api/sessions/nope", headers={**running.headers, "Origin": other}
                            ).status_code == 404
            assert c.delete("/api/sessions/nope",
                            params={"token": running.token}).status_code == 404


def test_health_counts_only_with_the_token(tmp_path):
    with (
        serve_in_thread(_settings(tmp_path / "data")) as running,
        httpx.Client(base_url=running.url) as c,
    ):
        public = c.get("/api/health").json()
        assert set(public) == {"status", "version"} and public["status"] == "ok"
        wrong = c.get("/api/health", headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 200 and set(wrong.json()) == {"status", "version"}
        full = c.get("/api/health", headers=running.headers).json()
        assert full == {**public, "sessions": 0, "decoders": 0, "jobs_running": 0}
        c.cookies.set("handtune_token", running.token)
        assert c.get("/api/health").json()["sessions"] == 0


def _on_event_loop() -> bool:
    import asyncio

    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return False
    return True


def test_store_calls_and_big_json_stay_off_the_event_loop(server, session_bytes, monkeypatch):
    from handtune.api.routes import decoders as decoder_routes

    running, c = server
    store = running.app.state.store
    s = upload(c, session_bytes).json()
    d = train(c, s["id"], channels=8)
    calls: list[tuple[str, bool]] = []

    def spy(owner, name):
        original = getattr(owner, name)

        def wrapped(*args, **kwargs):
            if name != "loads" or len(args[0]) > 10_000:  # the document, not small bodies
                calls.append((name, _on_event_loop()))
            return original(*args, **kwargs)

        monkeypatch.setattr(owner, name, wrapped)

    for name in ("decoder_model", "list_jobs", "update_params"):
        spy(store, name)
    spy(decoder_routes.json, "loads")
    assert c.get(f"/api/decoders/{d['id']}/evaluation",
                 params={"params": "default", "max_points": 50}).status_code == 200
    assert c.get(f"/api/decoders/{d['id']}/evaluation",
                 params={"params": "optimal"}).status_code == 409
    r = c.patch(f"/api/decoders/{d['id']}/params/thumb_flex", json={"threshold": {"pos": 0.3}})
    assert r.status_code == 200, r.text
    current = c.get(f"/api/decoders/{d['id']}/params").json()
    r = c.put(f"/api/decoders/{d['id']}/params", json={"dofs": current["dofs"]},
              headers={"If-Match": str(current["version"])})
    assert r.status_code == 200, r.text
    exported = c.get(f"/api/decoders/{d['id']}/export").content
    r = c.post("/api/decoders/import", content=exported,
               headers={"Content-Type": "application/json"})
    assert r.status_code == 201, r.text
    names = {name for name, _ in calls}
    assert {"decoder_model", "list_jobs", "update_params", "loads"} <= names
    assert [name for name, on_loop in calls if on_loop] == []


def test_quick_calls_do_not_wait_behind_a_long_job(tmp_path, session_bytes, monkeypatch):
    from handtune.api import work

    release = threading.Event()
    started = threading.Event()

    def slow_train(progress, *args):
        started.set()
        release.wait(60)
        raise ValueError("stopped by the test")

    monkeypatch.setattr(work, "train", slow_train)
    with serve_in_thread(_settings(tmp_path / "data", job_workers=1)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        try:
            s = upload(c, session_bytes).json()
            job = c.post(f"/api/sessions/{s['id']}/decoders", json={"channels": 8}).json()
            assert started.wait(30)
            # The only job worker is busy: a quick call must still be served, now.
            r = c.post("/api/sessions/simulate",
                       json={"preset": "amputee-emg", "seed": 1, "trials": 1, "hold_s": 1.0},
                       timeout=30)
            assert r.status_code == 201, r.text
            assert c.get(f"/api/jobs/{job['id']}").json()["state"] == "running"
        finally:
            release.set()
        assert wait_job(c, job["id"])["state"] == "failed"
        assert running.app.state.jobs._last_write == {}  # the ended job's entry is gone


def test_nested_optimisation_is_the_librarys_and_keeps_the_test_half_untouched(
        server, tmp_path):
    from handtune.decoder import Decoder
    from handtune.evaluate import tune_parameters
    from handtune.session import load_session

    _, c = server
    path = tmp_path / "s.npz"  # 4 trials per movement: 2 to train on, split again 1 + 1
    simulate_session("amputee-emg", seed=4, trials=4, hold_s=1.0).save(path)
    s = upload(c, path.read_bytes()).json()
    d = train(c, s["id"], channels=8, seed=3)
    r = c.post(f"/api/decoders/{d['id']}/optimize",
               json={"mode": "per_dof", "protocol": "nested"})  # the decoder's seed
    assert r.status_code == 202, r.text
    job = wait_job(c, r.json()["id"])
    assert job["state"] == "done", job["message"]
    result = job["result"]
    inner = result["inner_split"]
    # The inner split divides the decoder's training trials, never touching its test half.
    assert sorted(inner["train"] + inner["test"]) == sorted(d["split"]["train"])
    assert not set(inner["train"] + inner["test"]) & set(d["split"]["test"])
    # The same numbers as the library call on the same decoder and session.
    decoder = Decoder.from_json(c.get(f"/api/decoders/{d['id']}/export").text)
    tuned = tune_parameters(decoder, load_session(path), "nested", seed=3, mode="per_dof")
    np.testing.assert_allclose(result["thresholds"], tuned.thresholds)
    np.testing.assert_allclose(result["gains"], tuned.gains)
    assert inner == tuned.inner_split


def test_a_session_or_decoder_a_job_works_on_cannot_be_deleted(tmp_path, session_bytes,
                                                                  monkeypatch):
    from handtune.api import work

    release, started = threading.Event(), threading.Event()
    original = work.optimize

    def slow_optimize(progress, *args):
        started.set()
        release.wait(60)
        return original(progress, *args)

    monkeypatch.setattr(work, "optimize", slow_optimize)
    with serve_in_thread(_settings(tmp_path / "data")) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        s = upload(c, session_bytes).json()
        d = train(c, s["id"], channels=8)
        job = c.post(f"/api/decoders/{d['id']}/optimize", json={"mode": "uniform"}).json()
        try:
            assert started.wait(30)
            for path in (f"/api/sessions/{s['id']}", f"/api/decoders/{d['id']}"):
                r = c.delete(path)
                assert r.status_code == 409, r.text
                assert f"optimize job {job['id']} is still working on it" in r.json()["detail"]
            assert len(c.get("/api/decoders").json()) == 1  # nothing deleted
        finally:
            release.set()
        done = wait_job(c, job["id"])
        assert done["state"] == "done", done["message"]
        # An optimisation job has no points: asking for one is an error, not ignored.
        r = c.post(f"/api/decoders/{d['id']}/params/apply", json={"job": job["id"], "point": 0})
        assert r.status_code == 422 and r.json()["detail"].startswith("point: job ")
        assert c.get(f"/api/decoders/{d['id']}/params").json()["version"] == 1
        assert c.delete(f"/api/sessions/{s['id']}").status_code == 204
        assert c.get("/api/decoders").json() == []


def test_limits_are_the_bounds_the_server_enforces(server):
    _, c = server
    r = c.get("/api/limits")
    assert r.status_code == 200
    limits = r.json()
    assert {"params", "simulate", "train", "optimize", "frontier", "live", "task"} <= set(limits)
    threshold, gain = limits["params"]["threshold"], limits["params"]["gain"]
    assert (threshold["min"], threshold["max"], threshold["max_exclusive"]) == (0.0, 0.95, True)
    assert (gain["min"], gain["max"], gain["max_exclusive"]) == (0.0, 10.0, False)
    assert limits["params"]["modes"][:2] == ["position", "velocity"]
    assert limits["params"]["default_mode"] == "position"
    trials = limits["simulate"]["trials"]
    assert (trials["type"], trials["min"], trials["max"], trials["default"]) == (
        "integer", 1, 8, 4)
    channels = limits["train"]["channels"]
    assert (channels["type"], channels["min"], channels["min_exclusive"]) == ("integer", 1, False)
    task = limits["task"]
    assert {"trials", "duration_s", "rest_s", "target", "window"} <= set(task)  # the page's
    assert (task["trials"]["min"], task["trials"]["max"]) == (1, 20)
    assert (task["duration_s"]["min"], task["duration_s"]["min_exclusive"],
            task["duration_s"]["max"]) == (0, True, 60)
    assert (task["rest_s"]["min"], task["rest_s"]["min_exclusive"]) == (0, False)
    assert (task["target"]["max"], task["window"]["max"]) == (1, 0.5)
    assert task["window"]["default"] == 0.05
    # What is reported is what is refused, just past each bound.
    for path, body, field in [
        ("/api/sessions/simulate", {"trials": trials["max"] + 1}, "trials"),
        ("/api/sessions/simulate", {"trials": trials["min"] - 1}, "trials"),
        ("/api/sessions/ses-nope/decoders", {"channels": channels["min"] - 1}, "channels"),
        ("/api/live/task", {"trials": task["trials"]["max"] + 1}, "trials"),
        ("/api/live/task", {"duration_s": task["duration_s"]["min"]}, "duration_s"),
        ("/api/live/task", {"window": task["window"]["max"] * 1.01}, "window"),
    ]:
        r = c.post(path, json=body)
        assert r.status_code == 422 and r.json()["detail"].startswith(f"{field}:"), (
            path, body, r.text)
    assert c.get("/api/sessions").json() == []
