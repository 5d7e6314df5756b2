"""The live routes on a real uvicorn server: WebSocket ticks, a PATCH during replay, the
hand-matching task in virtual time, the viewer's address and its port rule."""

from __future__ import annotations

import socket
import threading
import time
import uuid

import httpx
import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.decoder import modify

KEYS = {"t", "seq", "raw", "output", "command", "target"}


def _settings(data_dir, **kwargs) -> Settings:
    base = {"data_dir": data_dir, "port": 0, "job_executor": "thread", "live": True,
            "viser_port": None, "frontend_dir": None}
    return Settings(**{**base, **kwargs})


def _train(client: httpx.Client) -> tuple[str, str]:
    r = client.post("/api/sessions/simulate",
                    json={"preset": "amputee-emg", "seed": 1, "trials": 2, "hold_s": 2.0})
    assert r.status_code == 201, r.text
    session = r.json()["id"]
    job = client.post(f"/api/sessions/{session}/decoders", json={}).json()["id"]
    deadline = time.monotonic() + 60
    while (state := client.get(f"/api/jobs/{job}").json())["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline, f"training job still {state['state']} after 60 s"
        time.sleep(0.05)
    assert state["state"] == "done", state
    return session, state["result"]["decoder"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = _settings(tmp_path_factory.mktemp("live") / "data")
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=60
    ) as client:
        session, decoder = _train(client)
        yield running, client, session, decoder
        client.post("/api/live/stop")


class Listener:
    """Collects the WebSocket's messages in a thread."""

    def __init__(self, running, query: str | None = None):
        url = running.url.replace("http://", "ws://") + "/api/live/ws"
        self.ws = connect(f"{url}?{query or 'token=' + running.token}")
        self.messages: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import json

        while not self._stop.is_set():
            try:
                self.messages.append(json.loads(self.ws.recv(timeout=0.2)))
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the connection closed: the listener is done
                return

    def wait(self, n: int, timeout: float = 10.0) -> list[dict]:
        deadline = time.monotonic() + timeout
        while len(self.messages) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(self.messages) >= n, f"only {len(self.messages)} messages"
        return list(self.messages)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.ws.close()


def test_websocket_sends_well_formed_ticks(server):
    running, client, _, decoder = server
    outlet = f"handtune-test-{uuid.uuid4().hex}"
    r = client.post("/api/live/start", json={"decoder": decoder, "source": {"kind": "simulator"},
                                             "lsl_outlet": outlet})
    assert r.status_code == 200, r.text
    assert r.json()["source"]["kind"] == "simulator" and r.json()["source"]["seed"] == 1
    assert r.json()["lsl_outlet"] == outlet
    listener = Listener(running)
    try:
        messages = listener.wait(20)
        assert client.get("/api/live").json()["clients"] == 1
    finally:
        listener.close()
    for m in messages:
        assert set(m) == KEYS
        for key in ("raw", "output", "command", "target"):
            assert len(m[key]) == 6 and all(np.isfinite(m[key]))
        assert all(-1 <= v <= 1 for v in m["command"] + m["output"])
    seqs = [m["seq"] for m in messages]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # every tick, in order
    steps = np.diff([m["t"] for m in messages]) * 30  # whole periods (a late slot is dropped)
    assert np.allclose(steps, np.round(steps), atol=1e-3) and np.all(np.round(steps) >= 1)
    status = client.get("/api/live").json()
    assert status["state"] == "running" and status["decoder"] == decoder
    assert status["ticks"]["count"] >= 20 and status["ticks"]["cost_mean_ms"] > 0
    assert status["faults"]["nonfinite_frames"] == 0 and status["last"]["seq"] >= seqs[-1]
    stopped = client.post("/api/live/stop", json={"wait": True}).json()
    assert stopped["state"] == "stopped" and stopped["last"]["command"] == [0.0] * 6


def test_websocket_needs_the_token(server):
    running, *_ = server
    with pytest.raises(InvalidStatus):
        Listener(running, query="token=wrong")


def test_patch_during_replay_changes_output_within_two_ticks_raw_unchanged(server):
    running, client, session_id, decoder_id = server
    store = running.app.state.store
    session, decoder = store.load_session(session_id), store.decoder_model(decoder_id)
    before = store.params(decoder_id)
    thresholds, gains, _, _ = before.arrays()
    listener = Listener(running)
    try:
        r = client.post("/api/live/start", json={"decoder": decoder_id})
        assert r.status_code == 200 and r.json()["source"]["kind"] == "replay"
        sent = listener.wait(len(listener.messages) + 30)[-1]["seq"]  # seen before the PATCH
        r = client.patch(f"/api/decoders/{decoder_id}/params/index_flex",
                         json={"threshold": {"pos": 0.0, "neg": 0.0}})
        assert r.status_code == 200, r.text
        at_return = client.get("/api/live").json()["last"]["seq"]  # >= the loop's seq then
        listener.wait(len(listener.messages) + 30)
    finally:
        listener.close()
        client.post("/api/live/stop")
    new_thresholds = thresholds.copy()
    new_thresholds[2] = 0.0
    # The replay restarted with a fresh filter, one session sample per slot (a slot dropped
    # under load skips its sample): the run without any change is the batch decode of the
    # samples of the slots that ran.
    ticks = [m for m in listener.messages if round(m["t"] * 30) < session.n_samples]
    seqs = np.array([m["seq"] for m in ticks])
    np.testing.assert_array_equal(seqs, np.arange(len(seqs)))  # all ticks, no gap in seq
    slots = np.round(np.array([m["t"] for m in ticks]) * 30).astype(int)
    reference = decoder.decode(session.features[slots], gains=gains)
    raw = np.array([m["raw"] for m in ticks])
    np.testing.assert_allclose(raw, reference, atol=2e-6)  # raw unchanged by the PATCH
    out = np.array([m["output"] for m in ticks])
    matches_old = np.all(np.abs(out - modify(reference, thresholds, gains)) < 2e-6, axis=1)
    matches_new = np.all(np.abs(out - modify(reference, new_thresholds, gains)) < 2e-6, axis=1)
    assert np.all(matches_old[seqs <= sent])  # before the PATCH: the old threshold
    assert np.all(matches_new[seqs >= at_return + 2])  # within two ticks of its return: new
    assert np.mean(matches_old[seqs >= at_return + 2]) < 0.5  # (and the change is visible)
    first = int(seqs[np.argmax(matches_new & ~matches_old)])
    assert np.all(matches_new[seqs >= first])  # one clean switch
    client.patch(f"/api/decoders/{decoder_id}/params/index_flex",
                 json={"threshold": {"pos": float(thresholds[2, 0]),
                                     "neg": float(thresholds[2, 1])}})


def test_hand_matching_task_in_virtual_time(server):
    _, client, _, decoder_id = server
    body = {"decoder": decoder_id, "trials": 1, "duration_s": 3, "rest_s": 1, "clock": "virtual",
            "conditions": ["kf", "current"], "seed": 4}
    r = client.post("/api/live/task", json=body)
    assert r.status_code == 202, r.text
    task = r.json()
    assert task["state"] == "running" and task["result"] is None and task["n_trials"] == 32
    assert client.post("/api/live/task", json=body).status_code == 409  # one at a time
    deadline = time.monotonic() + 60
    while task["state"] == "running":
        assert time.monotonic() < deadline, f"task {task['id']} still running after 60 s"
        assert task["config"]["conditions"] == ["current", "kf"]  # blinded: not the order
        time.sleep(0.1)
        task = client.get(f"/api/live/task/{task['id']}").json()
    assert task["state"] == "done", task
    result = task["result"]
    assert set(result["conditions"]) == {"kf", "current"}
    for scores in result["conditions"].values():
        assert scores["n_trials"] == 16
        assert scores["intended_rmse"] > 0 and scores["hold_s"] >= 0
    assert len(result["trials"]) == 32 and 0 <= result["lag_s"] <= 1
    assert result["block_order"][0] != result["block_order"][1]
    assert client.get("/api/live/task/nope").status_code == 404


def test_start_errors_name_the_problem(server):
    _, client, _, decoder_id = server
    assert client.post("/api/live/start", json={"decoder": "dec-missing"}).status_code == 404
    r = client.post("/api/live/start", json={
        "decoder": decoder_id, "source": {"kind": "lsl", "name": "no-such-stream",
                                          "timeout_s": 0.2}})
    assert r.status_code == 422
    assert r.json()["detail"].startswith("source lsl: no LSL stream with name 'no-such-stream'")
    r = client.post("/api/live/start", json={"decoder": decoder_id,
                                             "source": {"kind": "simulator", "preset": "x",
                                                        "seed": 0}})
    assert r.status_code == 422 and "preset" in r.json()["detail"]
    r = client.post("/api/live/task", json={"decoder": decoder_id, "conditions": ["okf"]})
    assert r.status_code == 422 and "okf" in r.json()["detail"]
    for condition in ("v0", "v999", "v99999999999999999999999"):
        r = client.post("/api/live/task", json={"decoder": decoder_id, "clock": "virtual",
                                                "conditions": [condition]})
        assert r.status_code == 422, (condition, r.text)
        assert r.json()["detail"].startswith("conditions: "), r.text
    r = client.post("/api/live/task", json={"decoder": decoder_id, "clock": "virtual",
                                            "movements": ["thumb_flex+ thumb_flex-"]})
    assert r.status_code == 422
    assert r.json()["detail"] == ("movements[0]: movement 'thumb_flex+ thumb_flex-': names "
                                  "thumb_flex twice")
    assert client.get("/api/viewer").json() == {"url": None}


def test_viewer_runs_on_its_port_and_refuses_a_taken_one(tmp_path):
    import asyncio

    from handtune.api import create_app

    async def lifespan(app) -> None:
        async with app.router.lifespan_context(app):
            pass

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match="cannot bind"):  # the server does not come up
            asyncio.run(lifespan(create_app(_settings(tmp_path / "a", viser_port=port))))
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        free = probe.getsockname()[1]
    with serve_in_thread(_settings(tmp_path / "b", viser_port=free)) as running, httpx.Client(
        base_url=running.url, headers=running.headers
    ) as client:
        # Served through the app's own origin behind the sign-in; viser on loopback (issue 15).
        assert client.get("/api/viewer").json() == {"url": f"{running.url}/viewer/"}
        assert client.get("/viewer/").status_code == 200
        assert httpx.get(f"{running.url}/viewer/", timeout=10).status_code == 401
        assert httpx.get(f"http://127.0.0.1:{free}/", timeout=10).status_code == 200


def test_websocket_with_the_cookie_alone_needs_the_own_origin(server):
    running = server[0]
    url = running.url.replace("http://", "ws://") + "/api/live/ws"
    cookie = {"Cookie": f"handtune_token={running.token}"}
    other = running.url.rsplit(":", 1)[0] + ":1"  # another port of the same host
    with pytest.raises(InvalidStatus):
        connect(url, additional_headers=cookie, origin=other, open_timeout=5)
    connect(url, additional_headers=cookie, origin=running.url, open_timeout=5).close()


class Pusher:
    """A real LSL outlet on loopback sending feature frames at 30 Hz from a script:
    ``frame(k)`` -> (C,) or None (send nothing that tick)."""

    def __init__(self, n_channels: int, frame):
        import pylsl

        self.name = f"handtune-frames-{uuid.uuid4().hex}"
        info = pylsl.StreamInfo(self.name, "Features", n_channels, 30.0, "float32", self.name)
        self.outlet = pylsl.StreamOutlet(info)
        self.frame = frame
        self.k = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        start = time.perf_counter()
        while not self._stop.is_set():
            frame = self.frame(self.k)
            if frame is not None:
                self.outlet.push_sample(np.asarray(frame, dtype=np.float32).tolist())
            self.k += 1
            self._stop.wait(max(0.0, start + self.k / 30 - time.perf_counter()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


def _wait_for(client, predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while True:
        status = client.get("/api/live").json()
        if predicate(status):
            return status
        assert time.monotonic() < deadline, f"timed out; last status {status}"
        time.sleep(0.05)


def test_lsl_frames_alternating_nan_latch_a_fault_and_the_hand_rests(server):
    running, client, session_id, decoder_id = server
    features = running.app.state.store.load_session(session_id).features
    mode = {"bad": False}
    nan = np.full(features.shape[1], np.nan)

    def frame(k):
        return nan if mode["bad"] and k % 2 else features[k % len(features)]

    pusher = Pusher(features.shape[1], frame)
    listener = None
    try:
        r = client.post("/api/live/start", json={
            "decoder": decoder_id, "source": {"kind": "lsl", "name": pusher.name,
                                              "timeout_s": 5}})
        assert r.status_code == 200, r.text
        _wait_for(client, lambda s: s["ticks"]["count"] > 30)
        assert client.post("/api/live/resume").status_code == 409  # no fault to clear
        listener = Listener(running)
        mode["bad"] = True
        status = _wait_for(client, lambda s: s["state"] == "fault")
        assert "bad frame" in status["fault"] and status["faults"]["faults"] == 1
        status = _wait_for(client, lambda s: s["last"]["command"] == [0.0] * 6, timeout=2)
        assert status["state"] == "fault" and status["faults"]["nonfinite_frames"] >= 4
        time.sleep(1.0)  # bad frames keep coming: the hand stays at rest
        commands = np.array([m["command"] for m in listener.messages])
        assert np.all(commands[-20:] == 0.0)
        # One trip to rest: |command| never grows back once the NaN frames began.
        first_bad = len(commands) - int(30 * 1.0) - 20
        tail = np.abs(commands[max(first_bad, 0):]).sum(axis=1)
        assert np.count_nonzero(np.diff(tail) > 0.05) == 0
        mode["bad"] = False
        resumed = client.post("/api/live/resume")
        assert resumed.status_code == 200 and resumed.json()["state"] in ("running", "fault")
        _wait_for(client, lambda s: s["state"] == "running" and s["fault"] is None)
    finally:
        if listener is not None:
            listener.close()
        client.post("/api/live/stop")
        pusher.close()


def test_lsl_garbage_frames_are_implausible_and_a_stall_rests(server):
    running, client, session_id, decoder_id = server
    features = running.app.state.store.load_session(session_id).features
    mode = {"garbage": False, "silent": False}
    garbage = np.full(features.shape[1], 3e38)

    def frame(k):
        if mode["silent"]:
            return None
        return garbage if mode["garbage"] else features[k % len(features)]

    pusher = Pusher(features.shape[1], frame)
    try:
        r = client.post("/api/live/start", json={
            "decoder": decoder_id, "source": {"kind": "lsl", "name": pusher.name,
                                              "timeout_s": 5}})
        assert r.status_code == 200, r.text
        _wait_for(client, lambda s: s["ticks"]["count"] > 30)
        mode["garbage"] = True
        status = _wait_for(client, lambda s: s["state"] == "fault", timeout=3)
        assert status["faults"]["implausible_frames"] >= 6
        assert status["faults"]["nonfinite_frames"] == 0
        _wait_for(client, lambda s: s["last"]["command"] == [0.0] * 6, timeout=2)
        mode.update(garbage=False, silent=True)
        assert client.post("/api/live/resume").status_code == 200
        status = _wait_for(client, lambda s: s["faults"]["stalls"] >= 1, timeout=3)
        assert status["last"]["command"] == [0.0] * 6
    finally:
        client.post("/api/live/stop")
        pusher.close()


def test_what_drives_the_hand_cannot_be_deleted_and_a_failed_start_changes_nothing(server):
    _running, client, session_id, decoder_id = server
    r = client.post("/api/live/start", json={"decoder": decoder_id,
                                             "source": {"kind": "replay"}})
    assert r.status_code == 200, r.text
    started = r.json()["started"]
    try:
        r = client.delete(f"/api/decoders/{decoder_id}")
        assert r.status_code == 409 and "drives the hand" in r.json()["detail"]
        r = client.delete(f"/api/sessions/{session_id}")
        assert r.status_code == 409, r.text
        assert decoder_id in r.json()["detail"] or session_id in r.json()["detail"]
        r = client.post("/api/live/start", json={
            "decoder": decoder_id, "source": {"kind": "lsl", "name": "absent-stream",
                                              "timeout_s": 0.2}})
        assert r.status_code == 422
        status = client.get("/api/live").json()
        assert status["state"] == "running" and status["started"] == started
        assert status["decoder"] == decoder_id and status["source"]["kind"] == "replay"
    finally:
        client.post("/api/live/stop")
    assert client.get(f"/api/decoders/{decoder_id}").status_code == 200
