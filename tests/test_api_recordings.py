"""Signals and recordings over HTTP on a real uvicorn server with its live process
(docs/api.md, "Signals" and "Recordings"): the monitor and its WebSocket, a recording stored
as a session with its metadata, training that skips excluded channels, recalibration and the
comparison of old and new decoders, appending, redo / pause / resume / cancel, the
participant's page, and a participant following the cue of the recordings' WebSocket over a
real LSL raw outlet, whose recording then drives the live loop through ``lsl-raw``."""

from __future__ import annotations

import json
import threading
import time

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.api.vendor import REPO_FRONTEND
from handtune.features import raw_to_session
from handtune.session import load_session
from recording_support import CueViewer, LockStepParticipant, wait_for

SIMULATOR = {"kind": "simulator", "preset": "amputee-emg", "seed": 3}
SMALL = {"movements": ["thumb_flex+", "wrist_pron-"], "trials": 2, "hold_s": 0.5,
         "rest_s": 0.5, "ramp_s": 0.3}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("rec") / "data", port=0,
                        job_executor="thread", live=True, viser_port=None,
                        frontend_dir=REPO_FRONTEND)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=60) as client:
        yield running, client


def _until_done(client, ident, timeout=120.0) -> dict:
    deadline = time.monotonic() + timeout
    while (state := client.get(f"/api/recordings/{ident}").json())["state"] == "running":
        assert time.monotonic() < deadline, state
        time.sleep(0.05)
    return state


def _train(client, session, **body) -> str:
    job = client.post(f"/api/sessions/{session}/decoders", json=body)
    assert job.status_code == 202, job.text
    deadline = time.monotonic() + 120
    while (state := client.get(f"/api/jobs/{job.json()['id']}").json())["state"] not in (
            "done", "failed"):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert state["state"] == "done", state
    return state["result"]["decoder"]


def _ws(running, path):
    return connect(running.url.replace("http://", "ws://") + f"{path}?token={running.token}")


def test_signal_monitor_over_http(server):
    running, client = server
    r = client.post("/api/signals/start", json={"source": SIMULATOR})
    assert r.status_code == 200, r.text
    status = r.json()
    assert status["state"] == "running" and status["source"]["preset"] == "amputee-emg"
    assert len(status["channels"]) == status["n_features"] == 720
    assert status["thresholds"]["mains_share"] == 0.5
    with _ws(running, "/api/signals/ws") as ws:
        messages = [json.loads(ws.recv(timeout=10)) for _ in range(5)]
    seqs = [m["seq"] for m in messages]
    assert seqs == sorted(set(seqs)) and all(len(m["levels"]) == 720 for m in messages)
    assert wait_for(lambda: client.get("/api/signals").json()["settled"], 20)
    status = client.post("/api/signals/exclude", json={"channels": ["emg3", "emg4"]}).json()
    assert [c["name"] for c in status["channels"] if c["excluded"]] == ["emg3", "emg4"]
    bad = client.post("/api/signals/exclude", json={"channels": ["emg999"]})
    assert bad.status_code == 422 and "emg999" in bad.json()["detail"]
    traces = client.get("/api/signals/traces", params={"channels": "200,201",
                                                        "seconds": 1, "max_points": 30})
    assert traces.status_code == 200, traces.text
    assert [t["name"] for t in traces.json()["traces"]] == ["emg8", "emg9"]
    assert client.get("/api/signals/traces", params={"channels": "x"}).status_code == 422
    assert client.post("/api/signals/stop").json()["state"] == "idle"


def test_recording_becomes_a_session_and_trains_recalibrates_and_appends(server):
    _, client = server
    n_sessions = len(client.get("/api/sessions").json())
    r = client.post("/api/recordings", json={
        "source": SIMULATOR, **SMALL, "clock": "virtual", "participant": "P7",
        "notes": "first fitting", "exclude_channels": ["emg3", "neural10"]})
    assert r.status_code == 202, r.text
    assert r.json()["n_trials"] == 4 and r.json()["state"] == "running"
    state = _until_done(client, r.json()["id"])
    assert state["state"] == "done" and state["trials_done"] == 4, state
    session = client.get(f"/api/sessions/{state['session']}").json()
    assert session["source"] == "recorded" and session["participant"] == "P7"
    assert session["notes"] == "first fitting" and session["n_trials"] == 4
    meta = session["meta"]
    assert meta["clinician"] == "admin"  # the signed-in account (the printed token's)
    assert meta["source"] == {"kind": "simulator", "preset": "amputee-emg", "seed": 3,
                              "stream_seed": 0, "reaction_ticks": None, "correction": 0.3,
                              "integral": 0.0}
    assert meta["excluded_channels"] == ["emg3", "neural10"]
    assert meta["settings"]["clock"] == "virtual" and meta["settings"]["trials"] == 2
    assert len(client.get("/api/sessions").json()) == n_sessions + 1
    assert client.get(f"/api/sessions/{state['session']}/raw").status_code == 404
    assert client.post(f"/api/recordings/{state['id']}/pause").status_code == 409

    # training skips the excluded channels
    old = _train(client, state["session"])
    decoder = client.get(f"/api/decoders/{old}").json()
    assert sorted(decoder["excluded_channels"]) == meta["excluded_columns"]
    assert not set(decoder["selected_channels"]) & set(meta["excluded_columns"])
    tuned = client.patch(f"/api/decoders/{old}/params/wrist_pron",
                         json={"threshold": {"neg": 0.31}, "gain": {"neg": 1.7}})
    assert tuned.status_code == 200, tuned.text

    # a second recording appended to the first: a new session, the first unchanged
    r = client.post("/api/recordings", json={
        "source": {**SIMULATOR, "stream_seed": 2}, **SMALL, "clock": "virtual",
        "participant": "P7", "append_to": state["session"]})
    second = _until_done(client, r.json()["id"])
    joined = client.get(f"/api/sessions/{second['session']}").json()
    assert joined["n_trials"] == 8 and joined["n_samples"] == 2 * session["n_samples"]
    assert client.get(f"/api/sessions/{state['session']}").json()["fingerprint"] == \
        session["fingerprint"]
    assert second["append_to"] == state["session"]

    # recalibration: the new decoder starts from the old one's parameters
    new = _train(client, second["session"], parameters_from=old)
    assert client.get(f"/api/decoders/{new}").json()["parameters_from"] == old
    dof = {d["name"]: d for d in client.get(f"/api/decoders/{new}/params").json()["dofs"]}
    assert dof["wrist_pron"]["threshold"]["neg"] == 0.31
    assert dof["wrist_pron"]["gain"]["neg"] == 1.7
    cmp = client.get(f"/api/sessions/{second['session']}/comparison",
                     params={"decoders": f"{old},{new}"})
    assert cmp.status_code == 200, cmp.text
    body = cmp.json()
    assert [d["id"] for d in body["decoders"]] == [old, new]
    assert [d["trained_here"] for d in body["decoders"]] == [False, True]
    test_trials = client.get(f"/api/decoders/{new}").json()["split"]["test"]
    assert body["trials"] == test_trials
    for d in body["decoders"]:
        assert 0 < d["kf"]["intended_rmse"] < 1 and 0 < d["current"]["unintended_rmse"] < 1

    # append two stored sessions directly
    r = client.post(f"/api/sessions/{state['session']}/append",
                    json={"session": state["session"]})
    assert r.status_code == 201 and r.json()["n_trials"] == 8
    assert client.get("/patient").status_code == 200
    assert client.get("/api/recordings/current").json()["id"] == second["id"]


def test_pause_redo_resume_and_cancel_over_http(server):
    _, client = server
    r = client.post("/api/recordings", json={"source": SIMULATOR, **SMALL})
    ident = r.json()["id"]
    assert wait_for(lambda: client.get(f"/api/recordings/{ident}").json()["source_frames"] > 20,
                    30)
    paused = client.post(f"/api/recordings/{ident}/pause").json()
    assert paused["phase"] == "paused"
    assert client.post(f"/api/recordings/{ident}/pause").status_code == 409
    resumed = client.post(f"/api/recordings/{ident}/resume").json()
    assert resumed["phase"] != "paused"
    assert wait_for(lambda: client.get(f"/api/recordings/{ident}").json()["trials_done"] >= 1,
                    30)
    assert client.post(f"/api/recordings/{ident}/redo").json()["redos"] == 1
    # the live loop cannot take the hand while the cue plays on it
    state = _until_done(client, ident)
    assert state["state"] == "done" and state["trials_done"] == 4
    assert state["redos"] == 1 and state["pauses"] == 1
    meta = client.get(f"/api/sessions/{state['session']}").json()["meta"]["recording"]
    assert [e["event"] for e in meta["events"]] == ["pause", "resume", "redo"]

    n_sessions = len(client.get("/api/sessions").json())
    r = client.post("/api/recordings", json={"source": SIMULATOR, **SMALL})
    ident = r.json()["id"]
    cancelled = client.post(f"/api/recordings/{ident}/cancel").json()
    assert cancelled["state"] == "cancelled" and cancelled["session"] is None
    assert len(client.get("/api/sessions").json()) == n_sessions
    assert client.post(f"/api/recordings/{ident}/resume").status_code == 409
    assert client.get("/api/recordings/nope").status_code == 404


def test_lsl_raw_participant_follows_the_patient_feed_and_drives_the_loop(server):
    """Closed loop through the API: the participant reads the cue from
    /api/recordings/ws (what /patient shows) and answers each frame over LSL."""
    pytest.importorskip("pylsl")
    running, client = server
    viewer = CueViewer()  # unused: this participant follows the WebSocket
    participant = LockStepParticipant(viewer, seed=8, neural_electrodes=2)
    done = threading.Event()

    def follow() -> None:
        with _ws(running, "/api/recordings/ws") as ws:
            while not done.is_set():
                try:
                    msg = json.loads(ws.recv(timeout=0.5))
                except TimeoutError:
                    continue
                if msg["state"] != "running":
                    if msg["state"] in ("done", "failed", "cancelled"):
                        return
                    continue
                while participant.frames <= msg["cue_frame"]:  # answer the frame it cues
                    participant.send(np.array(msg["cue"]))

    r = client.post("/api/recordings", json={
        "source": {"kind": "lsl-raw", "type": participant.stream_type, "timeout_s": 5},
        "movements": ["index_flex+"], "trials": 2, "hold_s": 0.3, "rest_s": 0.5,
        "ramp_s": 0.2, "participant": "LSL-1"})
    assert r.status_code == 202, r.text
    thread = threading.Thread(target=follow, daemon=True)
    thread.start()
    try:
        state = _until_done(client, r.json()["id"], timeout=300)
    finally:
        done.set()
        thread.join(5)
    assert state["state"] == "done", state
    info = client.get(f"/api/sessions/{state['session']}").json()
    assert info["meta"]["raw"]["kept"] and info["n_trials"] == 2
    raw = client.get(f"/api/sessions/{state['session']}/raw")
    assert raw.status_code == 200
    data_dir = running.app.state.settings.data_dir
    path = data_dir / "check-raw.npz"
    path.write_bytes(raw.content)
    again = raw_to_session(path)
    session = load_session(data_dir / "session_files" / f"{state['session']}.npz")
    segments = info["meta"]["recording"]["segments"]
    src = np.concatenate([np.arange(s, s + n) for _, s, n in segments])
    assert np.array_equal(again.features[src], session.features)  # the raw file's features
    assert np.array_equal(again.kinematics[src], session.kinematics)

    # the recorded session's decoder runs live on the same raw stream
    decoder = _train(client, state["session"], channels=16)
    r = client.post("/api/live/start", json={
        "decoder": decoder, "source": {"kind": "lsl-raw", "type": participant.stream_type,
                                       "timeout_s": 5}})
    assert r.status_code == 200, r.text
    try:
        assert r.json()["source"]["kind"] == "lsl-raw"
        for _ in range(30):
            participant.send(np.zeros(6))
            time.sleep(1 / 30)
        assert wait_for(lambda: client.get("/api/live").json()["ticks"]["count"] > 30, 30)
        live = client.get("/api/live").json()
        assert live["state"] in ("running", "fault")
        assert live["faults"]["wrong_length_frames"] == 0
    finally:
        client.post("/api/live/stop")
        participant.stop()


def test_source_checks_over_http(server):
    """A 2 kHz stream given as 30 Hz frames is refused naming it; source_timeout_s is checked;
    a replay that runs out pauses the recording with the reason, the monitor says no data,
    resume is refused while no sample comes, cancel keeps nothing."""
    pytest.importorskip("pylsl")
    import pylsl

    _, client = server
    name = "raw-as-frames"
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, name, 4, 2000.0, pylsl.cf_float32, name))
    r = client.post("/api/recordings", json={"source": {"kind": "lsl", "name": name,
                                                        "timeout_s": 5}, **SMALL})
    del outlet
    assert r.status_code == 422 and f"'{name}': nominal rate 2000 Hz" in r.json()["detail"]
    r = client.post("/api/recordings", json={"source": SIMULATOR, **SMALL,
                                             "source_timeout_s": 1})
    assert r.status_code == 422 and "source_timeout_s" in r.text

    # a short stored session (24 frames), replayed once in real time under a longer plan
    r = client.post("/api/recordings", json={
        "source": SIMULATOR, "movements": ["thumb_flex+"], "trials": 1, "hold_s": 0,
        "rest_s": 0.3, "ramp_s": 0.1, "clock": "virtual"})
    short = _until_done(client, r.json()["id"])["session"]
    r = client.post("/api/recordings", json={
        "source": {"kind": "replay", "session": short, "loop": False}, **SMALL,
        "source_timeout_s": 30})
    assert r.status_code == 202, r.text
    ident = r.json()["id"]
    assert wait_for(lambda: client.get(f"/api/recordings/{ident}").json()["reason"]
                    is not None, 30)
    state = client.get(f"/api/recordings/{ident}").json()
    assert state["state"] == "running" and state["phase"] == "paused"
    assert state["reason"]["check"] == "stall" and state["interruptions"] == 1
    assert state["source_frames"] == 24 and state["trials_done"] == 0
    assert state["resume_blocked"].startswith("no samples from the source")
    signals = client.get("/api/signals").json()
    assert signals["no_data"] and signals["problem"]["check"] == "stall"
    assert {tuple(c["flags"]) for c in signals["channels"]} == {("no_data",)}
    refused = client.post(f"/api/recordings/{ident}/resume")
    assert refused.status_code == 409 and "cannot resume: no samples" in refused.text
    cancelled = client.post(f"/api/recordings/{ident}/cancel").json()
    assert cancelled["state"] == "cancelled" and cancelled["session"] is None
    client.post("/api/signals/stop")
