"""Issue 27 on a real server: ``GET /api/auth/me`` says what the role may not do (``refused``,
from the routes' own role table), and ``POST …/params/{dof}/preview`` drives the running loop
with a change without storing it (no version, no audit row), until a PATCH stores it."""

from __future__ import annotations

import time
from contextlib import closing

import httpx
import pytest

from handtune.api import Settings
from handtune.api.roles import route_roles
from handtune.api.server import serve_in_thread

PASSWORD = "preview pass 27"


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("preview") / "data", port=0,
                        job_executor="thread", live=True, viser_port=None, frontend_dir=None)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=60) as admin:
        for name, role in (("vic", "viewer"), ("cam", "clinician")):
            r = admin.post("/api/users", json={"username": name, "role": role,
                                               "password": PASSWORD})
            assert r.status_code == 201, r.text
        sid = admin.post("/api/sessions/simulate", json={"preset": "amputee-emg", "seed": 2,
                                                         "trials": 2, "hold_s": 1.0}).json()["id"]
        job = admin.post(f"/api/sessions/{sid}/decoders", json={"channels": 8}).json()["id"]
        did = _wait(lambda: (j := admin.get(f"/api/jobs/{job}").json())["state"] == "done"
                    and j["result"]["decoder"], 60, "training")
        yield running, admin, did


def _client(running, name: str) -> httpx.Client:
    client = httpx.Client(base_url=running.url, headers={"Origin": running.url}, timeout=60)
    r = client.post("/api/auth/login", json={"username": name, "password": PASSWORD})
    assert r.status_code == 200, r.text
    return client


def test_me_says_what_the_role_may_not_do(env):
    running, admin, _ = env
    assert admin.get("/api/auth/me").json()["refused"] == {}
    table = {(r["method"], r["path"]): r["role"] for r in route_roles(running.app)}
    with closing(_client(running, "vic")) as viewer, closing(_client(running, "cam")) as clinician:
        seen = viewer.get("/api/auth/me").json()["refused"]
        assert seen["DELETE /api/sessions/{}"] == "clinician"
        assert seen["POST /api/live/stop"] == "clinician"
        assert seen["PATCH /api/decoders/{}/params/{}"] == "clinician"
        assert seen["POST /api/audit/acknowledge"] == "admin"
        assert not any(key.startswith("GET /api/sessions") for key in seen)
        # Exactly the routes the role table keeps from a viewer, each with its role.
        kept = {f"{m} {p}" for (m, p), role in table.items()
                if role in ("clinician", "admin") and m not in ("HEAD", "OPTIONS")}
        assert len(seen) == len(kept) >= 30
        assert clinician.get("/api/auth/me").json()["refused"] == {
            key: "admin" for key, role in seen.items() if role == "admin"}
        # And the server refuses what it says: the viewer's delete is a 403.
        sid = admin.get("/api/sessions").json()[0]["id"]
        assert viewer.delete(f"/api/sessions/{sid}").status_code == 403


def test_a_preview_drives_the_loop_and_stores_nothing(env):
    running, admin, did = env
    before = admin.get(f"/api/decoders/{did}/params").json()
    name = before["dofs"][0]["name"]
    path = f"/api/decoders/{did}/params/{name}/preview"
    # No loop: nothing to drive, nothing stored.
    r = admin.post(path, json={"threshold": {"pos": 0.31}})
    assert r.status_code == 200 and r.json() == {
        "decoder": did, "dof": name, "based_on": before["version"], "applied": False,
        "version": f"preview of {before['version']}"}
    assert admin.post("/api/live/start", json={"decoder": did,
                                               "source": {"kind": "simulator"}}).status_code == 200
    try:
        audit_rows = len(admin.get("/api/audit", params={"decoder": did}).json())
        assert admin.post(path, json={"threshold": {"pos": 0.95}}).status_code == 422
        r = admin.post(path, json={"threshold": {"pos": 0.31}})
        assert r.status_code == 200 and r.json()["applied"] is True
        _wait(lambda: admin.get("/api/live").json().get("params_version")
              == f"preview of {before['version']}", 10, "the loop on the preview")
        assert admin.get(f"/api/decoders/{did}/params").json() == before
        assert len(admin.get("/api/audit", params={"decoder": did}).json()) == audit_rows
        with closing(_client(running, "vic")) as viewer:
            assert viewer.post(path, json={"threshold": {"pos": 0.3}}).status_code == 403
        # The PATCH that ends the gesture is the one version, and the loop runs it.
        r = admin.patch(f"/api/decoders/{did}/params/{name}",
                        json={"threshold": {"pos": 0.31}, "reason": "one gesture"})
        assert r.status_code == 200 and r.json()["version"] == before["version"] + 1
        _wait(lambda: admin.get("/api/live").json().get("params_version")
              == before["version"] + 1, 10, "the loop on the stored version")
    finally:
        admin.post("/api/live/stop", json={"wait": True})
