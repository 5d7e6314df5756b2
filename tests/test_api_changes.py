"""Issue 30, item 6: changes that vanish or go unnamed. An applied optimisation never
overwrites a change made after it started (409 naming the versions; the job's result shows
the conflict), a stale ``If-Match`` on apply is 412, and every delete and every stored session
(an upload, an appended recording, a recording the bridge stores) is an audit event naming
the account."""

from __future__ import annotations

import threading

import httpx
import pytest

from handtune.api import work
from handtune.api.server import serve_in_thread
from test_api import _settings, session_bytes, train, upload, wait_job  # noqa: F401 - fixture


class Gate:
    """Holds each optimisation until the test released it, so a clinician's change lands
    while the job runs (no sleeps: the test waits on ``started``)."""

    def __init__(self) -> None:
        self.started, self.release = threading.Event(), threading.Event()

    def reset(self) -> None:
        self.started.clear()
        self.release.clear()


@pytest.fixture()
def gated(tmp_path, session_bytes, monkeypatch):  # noqa: F811 - the fixture's name
    gate = Gate()
    original = work.optimize

    def held_optimize(progress, *args):
        gate.started.set()
        assert gate.release.wait(60), "the test never released the optimisation"
        return original(progress, *args)

    monkeypatch.setattr(work, "optimize", held_optimize)
    with serve_in_thread(_settings(tmp_path / "data")) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        s = upload(c, session_bytes).json()
        d = train(c, s["id"], channels=8)
        try:
            yield c, gate, s, d["id"]
        finally:
            gate.release.set()


def _optimise_while(c, gate, did, change, **body):
    """Start an optimisation, make ``change()`` while it runs, then let it finish."""
    gate.reset()
    r = c.post(f"/api/decoders/{did}/optimize", json={"mode": "uniform", **body})
    assert r.status_code == 202, r.text
    assert gate.started.wait(30)
    try:
        change()
    finally:
        gate.release.set()
    job = wait_job(c, r.json()["id"])
    assert job["state"] == "done", job["message"]
    return job


def test_an_applied_optimisation_never_overwrites_a_change_made_while_it_ran(gated):
    c, gate, _, did = gated
    base = f"/api/decoders/{did}/params"

    def clinician_moves_a_threshold():
        r = c.patch(f"{base}/thumb_flex", json={"threshold": {"pos": 0.37}})
        assert r.status_code == 200 and r.json()["version"] == 2

    job = _optimise_while(c, gate, did, clinician_moves_a_threshold, apply=True)
    assert job["request"]["params_version"] == 1  # the version it started from
    result = job["result"]
    assert result["params_version"] == 1 and result["applied_version"] is None
    conflict = result["conflict"]
    assert (conflict["status"], conflict["based_on_version"], conflict["current_version"]) == (
        409, 1, 2)
    assert "thumb_flex.threshold.pos" in conflict["paths"]
    assert "started from parameter version 1; version 2 changed" in conflict["detail"]
    now = c.get(base).json()
    assert now["version"] == 2 and now["dofs"][0]["threshold"]["pos"] == 0.37  # kept

    # Applying the same result by hand: 409 naming the versions, nothing written ...
    r = c.post(f"{base}/apply", json={"job": job["id"]})
    assert r.status_code == 409, r.text
    assert "version 1" in r.json()["detail"] and "If-Match: 2" in r.json()["detail"]
    assert c.get(base).json()["version"] == 2
    # ... a stale If-Match is 412 ...
    r = c.post(f"{base}/apply", json={"job": job["id"]}, headers={"If-Match": '"1"'})
    assert r.status_code == 412, r.text
    assert c.get(base).json()["version"] == 2
    # ... and the current one applies it on top of what the caller has seen.
    r = c.post(f"{base}/apply", json={"job": job["id"]}, headers={"If-Match": '"2"'})
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 3 and r.headers["etag"] == '"3"'
    assert [d["threshold"]["pos"] for d in r.json()["dofs"]] == [
        t[0] for t in result["thresholds"]]


def test_a_change_to_what_the_optimiser_does_not_set_is_kept_and_it_applies(gated):
    c, gate, _, did = gated
    base = f"/api/decoders/{did}/params"

    def clinician_switches_a_mode():
        assert c.patch(f"{base}/wrist_flex", json={"mode": "velocity"}).status_code == 200

    job = _optimise_while(c, gate, did, clinician_switches_a_mode, apply=True)
    result = job["result"]
    assert "conflict" not in result and result["applied_version"] == 3
    now = c.get(base).json()
    assert now["version"] == 3
    wrist = next(d for d in now["dofs"] if d["name"] == "wrist_flex")
    assert wrist["mode"] == "velocity"  # the clinician's mode stays
    assert [d["gain"]["pos"] for d in now["dofs"]] == [g[0] for g in result["gains"]]


def test_apply_with_a_stale_if_match_is_412(gated):
    c, gate, _, did = gated
    base = f"/api/decoders/{did}/params"
    job = _optimise_while(c, gate, did, lambda: None)  # not applied
    r = c.patch(f"{base}/wrist_flex", json={"mode": "velocity"})  # version 2, after the job
    assert r.status_code == 200
    r = c.post(f"{base}/apply", json={"job": job["id"]}, headers={"If-Match": "1"})
    assert r.status_code == 412, r.text
    assert "version 1 is stale, current is 2" in r.json()["detail"]
    assert c.get(base).json()["version"] == 2
    r = c.post(f"{base}/apply", json={"job": job["id"]})  # a mode: nothing overwritten
    assert r.status_code == 200 and r.json()["version"] == 3


def test_every_delete_and_stored_session_names_the_account(gated, session_bytes):  # noqa: F811
    c, _, s, did = gated
    second = upload(c, session_bytes).json()
    r = c.post(f"/api/sessions/{s['id']}/append", json={"session": second["id"]})
    assert r.status_code == 201, r.text
    joined = r.json()
    other = train(c, second["id"], channels=8)
    assert c.delete(f"/api/decoders/{did}").status_code == 204
    assert c.delete(f"/api/sessions/{second['id']}").status_code == 204

    events = [e for e in c.get("/api/audit", params={"kind": "event"}).json()
              if e["path"].startswith(("session.", "decoder.delete"))]
    assert [(e["path"], e["user"], e["source"]) for e in events] == [
        ("session.add", "admin", "api"), ("session.add", "admin", "api"),
        ("session.add", "admin", "api"), ("decoder.delete", "admin", "api"),
        ("decoder.delete", "admin", "api"), ("session.delete", "admin", "api")]
    added = [e["new"] for e in events[:3]]
    assert [(a["session"], a["source"]) for a in added] == [
        (s["id"], "upload"), (second["id"], "upload"), (joined["id"], "recorded")]
    assert (events[3]["decoder"], events[3]["old"]["session"]) == (did, s["id"])
    assert (events[4]["decoder"], events[4]["reason"]) == (
        other["id"], f"deleted with session {second['id']}")
    assert events[5]["old"] == {"session": second["id"], "participant": second["participant"],
                                "decoders": [other["id"]]}
    assert c.get("/api/audit/verify").json()["ok"] is True


class _SavedRecording:
    """Stands in for the live process: a recording that is saved at once, its session file
    written where the bridge asked."""

    def __init__(self, session):
        self.session = session
        self.out: dict[str, str] = {}

    def record_start(self, spec, settings, *, out, meta, **kw):
        self.out = out
        self.session.save(out["session"])
        return {"id": "rec-1", "state": "running"}

    def recording(self, ident):
        return {"id": ident, "state": "saved"}

    def recording_result(self, ident):
        return {"session": self.out["session"], "raw": None}


def test_a_recording_becomes_a_session_in_the_clinicians_name(tmp_path):
    from conftest import make_session
    from handtune.signals.record_bridge import RecordBridge
    from handtune.store import Store, session_summary

    store = Store(tmp_path / "data")
    try:
        bridge = RecordBridge(_SavedRecording(make_session()), store, session_summary)
        by = {"actor": "ana", "user": "ana", "source": "page", "note": None}
        state = bridge.start_recording({"source": {"kind": "simulator"}}, clinician="ana",
                                       by=by)
        bridge.store_now(state["id"])
        stored = bridge.recording(state["id"])
        assert stored["state"] == "done", stored
        [event] = store.audit(kind="event")
        assert (event["path"], event["user"], event["actor"], event["source"]) == (
            "session.add", "ana", "ana", "page")
        assert event["new"]["session"] == stored["session"]
        assert event["new"]["source"] == "recorded"
    finally:
        bridge.stop()
        store.close()
