"""The hand's stop is answered while the live process waits for something else (issue 30,
item 1): a start or the signal monitor looking for an LSL stream that never comes.

Each test shows the long call is still under way when the stop has been answered and the
hand has come to rest; before the live process answered its calls concurrently the stop (and
``GET /api/live``) queued behind the lookup until its timeout."""

from __future__ import annotations

import sqlite3
import threading
import time
import uuid

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread

LOOKUP_S = 10.0  # how long the doomed lookups look (the stop must not wait for them)
POOL = 40  # the server's shared threads (anyio's default limiter)


def _wait(get, done, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while True:
        value = get()
        if done(value):
            return value
        assert time.monotonic() < deadline, f"{what}: still {value!r} after {timeout:g} s"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("stop") / "data", port=0,
                        job_executor="thread", live=True, viser_port=None, frontend_dir=None)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=60) as client:
        r = client.post("/api/sessions/simulate",
                        json={"preset": "amputee-emg", "seed": 2, "trials": 2, "hold_s": 1.0})
        assert r.status_code == 201, r.text
        job = client.post(f"/api/sessions/{r.json()['id']}/decoders", json={}).json()["id"]
        state = _wait(lambda: client.get(f"/api/jobs/{job}").json(),
                      lambda s: s["state"] in ("done", "failed"), 90, "training")
        assert state["state"] == "done", state
        yield running, client, state["result"]["decoder"]
        client.post("/api/live/stop", json={"wait": True})


def _in_thread(call) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def run() -> None:
        out["response"] = call()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out


def _drive(client: httpx.Client, decoder: str) -> None:
    r = client.post("/api/live/start", json={"decoder": decoder, "source": {"kind": "simulator"}})
    assert r.status_code == 200, r.text
    _wait(lambda: client.get("/api/live").json(), lambda s: (s["ticks"] or {}).get("count", 0) > 5,
          30, "the loop's first ticks")


def _stopped_at_rest(client: httpx.Client) -> dict:
    status = _wait(lambda: client.get("/api/live").json(), lambda s: s["state"] == "stopped",
                   10, "the ramp to rest")
    assert status["last"]["command"] == [0.0] * 6
    return status


def test_stop_during_a_live_start_that_looks_for_a_stream(server):
    running, client, decoder = server
    _drive(client, decoder)
    with httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as other:
        lookup, out = _in_thread(lambda: other.post("/api/live/start", json={
            "decoder": decoder, "source": {"kind": "lsl", "name": f"nowhere-{uuid.uuid4().hex}",
                                           "timeout_s": LOOKUP_S}}))
        # the status answers during the lookup and says what it waits for
        status = _wait(lambda: client.get("/api/live").json(),
                       lambda s: s.get("opening") == "lsl", LOOKUP_S - 3, "the start's lookup")
        assert status["state"] == "running"  # the old loop drives the hand until the new opens
        stop = client.post("/api/live/stop", json={"reason": "stop during a lookup"})
        assert stop.status_code == 200, stop.text
        assert stop.json()["state"] in ("stopping", "stopped")
        _stopped_at_rest(client)
        assert lookup.is_alive(), "the stop waited for the lookup"
        lookup.join(LOOKUP_S + 30)
    # the start that was looking is cancelled by the stop, whatever its lookup found
    assert out["response"].status_code in (409, 422), out["response"].text
    after = client.get("/api/live").json()
    assert after["state"] == "stopped" and after["opening"] is None


def test_stop_during_a_signal_monitor_lookup(server):
    running, client, decoder = server
    _drive(client, decoder)
    assert client.get("/api/signals").status_code == 200  # the acquisition process is up
    ticks_before = client.get("/api/live").json()["ticks"]["count"]
    with httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as other:
        lookup, out = _in_thread(lambda: other.post("/api/signals/start", json={
            "source": {"kind": "lsl-raw", "name": f"nowhere-{uuid.uuid4().hex}",
                       "timeout_s": LOOKUP_S}}))
        signals = _wait(lambda: client.get("/api/signals").json(),
                        lambda s: s.get("opening") is not None, LOOKUP_S - 3,
                        "the monitor's lookup")
        assert signals["opening"]["spec"]["kind"] == "lsl-raw"
        stop = client.post("/api/live/stop", json={})
        assert stop.status_code == 200, stop.text
        stopped = _stopped_at_rest(client)
        assert stopped["ticks"]["count"] > ticks_before
        assert lookup.is_alive(), "the stop waited for the monitor's lookup"
        recordings = client.get("/api/recordings/current")  # the page's status calls answer too
        assert recordings.status_code in (200, 204, 404), recordings.text
        assert lookup.is_alive()
        lookup.join(LOOKUP_S + 30)
    assert out["response"].status_code == 422, out["response"].text
    assert "nowhere-" in out["response"].json()["detail"] or "nowhere-" in out["response"].text


def test_a_second_start_while_one_looks_is_refused_at_once(server):
    running, client, decoder = server
    with httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as other:
        lookup, out = _in_thread(lambda: other.post("/api/live/start", json={
            "decoder": decoder, "source": {"kind": "lsl", "name": f"nowhere-{uuid.uuid4().hex}",
                                           "timeout_s": LOOKUP_S}}))
        _wait(lambda: client.get("/api/live").json(), lambda s: s.get("opening") == "lsl",
              LOOKUP_S - 3, "the start's lookup")
        second = client.post("/api/live/start",
                             json={"decoder": decoder, "source": {"kind": "simulator"}})
        assert second.status_code == 409 and "opening its source" in second.text, second.text
        assert lookup.is_alive()
        lookup.join(LOOKUP_S + 30)
    assert out["response"].status_code == 422 and "nowhere-" in out["response"].text


def test_while_a_recording_looks_for_its_stream_other_starts_are_refused_at_once(server):
    """A real-clock recording looking for an lsl-raw stream holds the acquisition's lock; a
    second recording or monitor start used to queue behind it, each holding a server thread
    for the lookup's timeout. Now they are refused at once and the lookup shows."""
    running, client, _ = server
    client.post("/api/live/stop", json={"wait": True})  # a real-clock recording needs the hand
    assert client.get("/api/signals").status_code == 200  # the acquisition process is up
    source = {"kind": "lsl-raw", "name": f"nowhere-{uuid.uuid4().hex}", "timeout_s": LOOKUP_S}
    with httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as other:
        lookup, out = _in_thread(lambda: other.post("/api/recordings", json={
            "source": source, "movements": ["thumb_flex+"], "trials": 1}))
        _wait(lambda: client.get("/api/signals").json(),
              lambda s: (s.get("opening") or {}).get("spec", {}).get("name") == source["name"],
              LOOKUP_S - 3, "the recording's lookup")
        again = client.post("/api/recordings", json={
            "source": {**source, "name": "elsewhere"}, "movements": ["thumb_flex+"],
            "trials": 1})
        monitor = client.post("/api/signals/start", json={"source": {**source, "name": "x"}})
        assert again.status_code == 409 and "looking for its source" in again.text, again.text
        assert monitor.status_code == 409 and "looking for its source" in monitor.text
        assert lookup.is_alive(), "the refusals waited for the lookup"
        lookup.join(LOOKUP_S + 30)
    assert out["response"].status_code == 422 and "nowhere-" in out["response"].text


def test_stop_while_every_server_thread_waits_for_the_store(server):
    """The store is held up (another process holds the database's write lock, so each PATCH
    waits for it with the store's own lock taken) and more PATCHes than the server has threads
    are waiting. The stop used to need one of those threads; now it has its own, answers while
    they all still wait, and its audit row follows once the store is free."""
    running, client, decoder = server
    _drive(client, decoder)
    session = client.get("/api/sessions").json()[0]["id"]
    store_lock = running.app.state.store.db._lock

    def store_held() -> bool:
        if store_lock.acquire(blocking=False):
            store_lock.release()
            return False
        return True

    blocker = sqlite3.connect(running.app.state.store.data_dir / "handtune.db", timeout=1)
    blocker.execute("BEGIN IMMEDIATE")
    try:
        with httpx.Client(base_url=running.url, headers=running.headers, timeout=600,
                          limits=httpx.Limits(max_connections=POOL + 8)) as crowd:
            waiting = [_in_thread(lambda i=i: crowd.patch(f"/api/sessions/{session}", json={
                "notes": f"held up {i}", "reason": "test"})) for i in range(POOL + 4)]
            _wait(store_held, bool, 30, "a PATCH waiting for the database with the store's lock")
            _wait(lambda: sum(t.name.startswith("AnyIO worker") for t in threading.enumerate()),
                  lambda n: n >= POOL, 60, "the server's threads taken by waiting PATCHes")
            answered, out = _in_thread(lambda: client.post("/api/live/stop",
                                                           json={"reason": "held-up store"}))
            answered.join(20)
            assert not answered.is_alive(), "the stop waited for the server's thread pool"
            assert out["response"].status_code == 200, out["response"].text
            assert out["response"].json()["state"] in ("stopping", "stopped")
            status = _wait(running.app.state.live.service.status,
                           lambda s: s["state"] == "stopped", 10, "the ramp to rest")
            assert status["last"]["command"] == [0.0] * 6
            # each waits up to the store's busy timeout in turn: nearly all are still waiting
            assert sum(t.is_alive() for t, _ in waiting) >= POOL, "the store was not held up"
            blocker.rollback()
            for thread, _ in waiting:
                thread.join(120)
    finally:
        blocker.close()
    codes = [r["response"].status_code for _, r in waiting]
    assert set(codes) <= {200, 503} and codes.count(200) >= POOL, codes
    rows = _wait(lambda: client.get("/api/audit").json(),
                 lambda rows: any(r.get("reason") == "held-up store" for r in rows), 20,
                 "the stop's audit row")
    assert [r["path"] for r in rows if r.get("reason") == "held-up store"] == ["live.stop"]
