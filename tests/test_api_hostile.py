"""Hostile files, stalled and cut-off bodies, full disks, too much at once (issue 14): each
case gets its answer, a ``detail`` naming the key and the size or what happened, and the store
is exactly as before; the server answers afterwards as if nothing had happened.

The server runs with small limits (a 4 MiB upload, a 24 MiB import budget), so every case is
small: what a file declares is refused from its headers, never allocated.
"""

from __future__ import annotations

import errno
import io
import json
import socket
import threading
import time
import zipfile
from pathlib import Path

import h5py
import httpx
import numpy as np
import pytest
import scipy.io

from conftest import make_session
from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.session import Session, load_session
from handtune.store.arrays import map_member

UPLOAD_MAX = 4 * 1024**2
MEMORY = 24 * 1024**2
STREAM = 32 * 1024**2
IDLE_S = 1.0


def npz(arrays: dict, compressed: bool = False) -> bytes:
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return buffer.getvalue()


def session_arrays(session: Session, **changes) -> dict:
    arrays = {
        "features": session.features, "kinematics": session.kinematics,
        "rate_hz": np.asarray(session.rate_hz), "trial_bounds": session.trial_bounds,
        "channel_kinds": np.asarray(session.channel_kinds),
        "dof_names": np.asarray(session.dof_names),
    }
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def raw_base(**changes) -> dict:
    arrays = {"kinematics": np.zeros((300, 1)), "kinematics_rate_hz": np.asarray(100.0),
              "trial_bounds_s": np.array([[0.5, 1.0], [1.5, 2.0]]),
              "dof_names": np.asarray(["thumb_flex"])}
    arrays.update(changes)
    return arrays


def h5_char(f, name: str, text: str) -> None:
    data = np.array([[ord(ch)] for ch in text], dtype=np.uint16)
    f.create_dataset(name, data=data).attrs["MATLAB_class"] = np.bytes_("char")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    data = tmp_path_factory.mktemp("hostile") / "data"
    settings = Settings(data_dir=data, port=0, job_executor="thread", live=False,
                        frontend_dir=None, upload_max_bytes=UPLOAD_MAX,
                        import_memory_bytes=MEMORY, raw_stream_bytes=STREAM,
                        upload_idle_s=IDLE_S, max_uploads=2, max_queued_jobs=1,
                        max_quick_calls=4)
    good = make_session(n_trials=8, n_channels=6)
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        sid = c.post("/api/sessions", files={"file": ("s.npz", npz(session_arrays(good)))})
        assert sid.status_code == 201, sid.text
        yield {"client": c, "running": running, "data": data, "good": good,
               "good_bytes": npz(session_arrays(good)), "sid": sid.json()["id"]}


def snapshot(env) -> dict:
    c, data = env["client"], Path(env["data"])
    files = sorted(str(p.relative_to(data)) for p in data.rglob("*")
                   if p.is_file() and not p.name.startswith("handtune.db")
                   and p.parent.name != "instances")
    return {"sessions": c.get("/api/sessions").json(), "audit": c.get("/api/audit").json(),
            "jobs": c.get("/api/jobs").json(), "files": files}


def upload(env, data: bytes, name: str = "s.npz") -> httpx.Response:
    return env["client"].post("/api/sessions", files={"file": (name, data)})


# -- files that ask for more than they are ----------------------------------------------------
def _uint8_features() -> bytes:
    """134 KB-class: a compressed zip of uint8 zeros whose float64 copy needs 32 MB."""
    t = 100_000
    kin = np.zeros((t, 1), dtype=np.int8)
    return npz({"features": np.zeros((t, 40), dtype=np.uint8), "kinematics": kin,
                "rate_hz": np.asarray(30.0), "trial_bounds": np.array([[0, 10], [20, 30]]),
                "channel_kinds": np.asarray(["emg"] * 40),
                "dof_names": np.asarray(["thumb_flex"])}, compressed=True)


def _many_electrodes() -> bytes:
    """2 KB declaring 20 million spiking electrodes."""
    return npz(raw_base(spike_times=np.array([0.1]), spike_electrodes=np.array([0]),
                        neural_electrodes=np.asarray(20_000_000)), compressed=True)


def _many_emg_channels() -> bytes:
    """3,000 EMG channels: C(C-1)/2 = 4.5 million pair features per frame."""
    return npz(raw_base(emg=np.zeros((1000, 3000)), emg_rate_hz=np.asarray(1000.0)),
               compressed=True)


def _never_written_v73(tmp_path) -> bytes:
    """A small v7.3 file whose `emg` declares 2.4 GB that were never written."""
    path = tmp_path / "never.mat"
    with h5py.File(path, "w") as f:
        f.create_dataset("emg", shape=(32, 10_000_000), dtype="f8", chunks=(32, 10_000))
        f["emg_rate_hz"] = np.array([[1000.0]])
        f["kinematics"] = np.zeros((1, 300))
        f["kinematics_rate_hz"] = np.array([[100.0]])
        f["trial_bounds_s"] = np.array([[0.5, 1.5], [1.0, 2.0]])
        h5_char(f, "dof_names", "thumb_flex")
    return path.read_bytes()


def _cell_hiding_a_matrix(size: int) -> bytes:
    """A v5 file whose `channel_names` cell holds a matrix of ``size`` doubles."""
    session = make_session(n_trials=8, n_channels=3)
    cell = np.empty((1, 1), dtype=object)
    cell[0, 0] = np.zeros((size // 1000, 1000))
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"features": session.features, "kinematics": session.kinematics,
                              "rate_hz": 30.0, "trial_bounds": session.trial_bounds.astype(float),
                              "channel_kinds": np.asarray(["emg"] * 3, dtype=object),
                              "dof_names": np.asarray(session.dof_names, dtype=object),
                              "channel_names": cell}, do_compression=True)
    return buffer.getvalue()


def _v73_cell_hiding_a_matrix(tmp_path) -> bytes:
    path = tmp_path / "cell73.mat"
    session = make_session(n_trials=8, n_channels=3)
    with h5py.File(path, "w") as f:
        target = f.create_dataset("#refs#/a", shape=(10_000, 10_000), dtype="f8",
                                  chunks=(1000, 1000), compression="gzip")
        target.attrs["MATLAB_class"] = np.bytes_("double")
        names = f.create_dataset("channel_names", data=np.array([[target.ref]] * 3,
                                                                dtype=h5py.ref_dtype))
        names.attrs["MATLAB_class"] = np.bytes_("cell")
        f["features"] = session.features.T
        f["kinematics"] = session.kinematics.T
    return path.read_bytes()


def _deep_meta(env) -> bytes:
    return npz(session_arrays(env["good"], meta=np.asarray("[" * 200_000 + "]" * 200_000)))


def _many_members() -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for i in range(100):
            archive.writestr(f"m{i}.npy", b"")
    return buffer.getvalue()


def _zero_dofs(env) -> bytes:
    s = env["good"]
    return npz(session_arrays(s, kinematics=np.zeros((s.n_samples, 0)),
                              dof_names=np.asarray([], dtype="<U1")))


def _single_trials() -> bytes:
    return npz(session_arrays(make_session(n_trials=4, n_channels=3)))


def _no_channels(env) -> bytes:
    s = env["good"]
    return npz(session_arrays(s, features=np.zeros((s.n_samples, 0)),
                              channel_kinds=np.asarray([], dtype="<U3")))


def _no_trials(env) -> bytes:
    return npz(session_arrays(env["good"], trial_bounds=np.zeros((0, 2), dtype=np.int64)))


def _trials_outside(env) -> bytes:
    return npz(raw_base(emg=np.random.default_rng(0).standard_normal((3000, 2)),
                        emg_rate_hz=np.asarray(1000.0),
                        trial_bounds_s=np.array([[50.0, 51.0], [60.0, 61.0]])))


CASES = [
    # (name, body, file name, status, words in the detail)
    ("uint8 features whose float64 copy exceeds the budget", lambda e, t: _uint8_features(),
     "u8.npz", 413, ["features", "float64 copy", "(100000, 40)", "30.5 MiB", "24.0 MiB memory budget"]),
    ("20 million electrodes declared in 2 KB", lambda e, t: _many_electrodes(), "spikes.npz",
     413, ["neural_electrodes", "20000000 electrodes", "memory budget"]),
    ("3000 EMG channels: 4.5 million pair features", lambda e, t: _many_emg_channels(),
     "emg.npz", 413, ["emg", "4501500 features", "memory budget"]),
    ("v7.3 emg declared but never written", lambda e, t: _never_written_v73(t), "never.mat",
     422, ["emg", "never written", "2560000000 bytes"]),
    ("v5 cell array hiding a matrix", lambda e, t: _cell_hiding_a_matrix(1_000_000), "c.mat",
     422, ["channel_names", "cell entry", "double array of (1000, 1000)", "expected a string"]),
    ("v7.3 cell array hiding an 800 MB matrix", lambda e, t: _v73_cell_hiding_a_matrix(t),
     "c73.mat", 422, ["channel_names", "cell entry 0 is a double", "expected a string"]),
    ("meta nested 200000 deep", lambda e, t: _deep_meta(e), "meta.npz", 422,
     ["meta", "nested too deeply"]),
    ("a zip of 100 members", lambda e, t: _many_members(), "m.npz", 422,
     ["100 members", "64"]),
    ("zero DOFs", lambda e, t: _zero_dofs(e), "d.npz", 422, ["dof_names", "no DOFs"]),
    ("a movement with a single trial", lambda e, t: _single_trials(), "t.npz", 422,
     ["single trial", "'thumb_flex+' (trial 0)", "at least 2 trials"]),
    ("zero channels", lambda e, t: _no_channels(e), "c.npz", 422, ["features", "empty"]),
    ("no trials", lambda e, t: _no_trials(e), "n.npz", 422, ["trial_bounds", "no trials"]),
    ("every trial outside the recording", lambda e, t: _trials_outside(e), "raw.npz", 422,
     ["trial_bounds_s", "all 2 trials fall outside"]),
    ("empty file", lambda e, t: b"", "empty.npz", 422, ["empty file", "0 bytes"]),
    ("a zip cut in half", lambda e, t: e["good_bytes"][: len(e["good_bytes"]) // 2], "h.npz",
     422, ["not a .npz", "incomplete file", "without the zip directory"]),
    ("not a MATLAB file", lambda e, t: b"x" * 300, "x.mat", 422,
     ["x.mat", "not a MATLAB file"]),
    ("a short file named .mat", lambda e, t: b"MATLAB 5.0 MAT-file, but then nothing",
     "b.mat", 422, ["b.mat", "not a MATLAB file", "128-byte"]),
    ("a zip without features", lambda e, t: npz({"kinematics": np.zeros((3, 1))}), "k.npz",
     422, ["features", "missing key"]),
    ("an empty zip", lambda e, t: npz({}), "z.npz", 422, ["features", "missing key"]),
]


@pytest.mark.parametrize("name, body, filename, status, words", CASES,
                         ids=[c[0] for c in CASES])
def test_hostile_file(env, tmp_path, name, body, filename, status, words):
    before = snapshot(env)
    r = upload(env, body(env, tmp_path), filename)
    assert r.status_code == status, r.text
    assert set(r.json()) == {"error", "detail"}
    for word in words:
        assert word in r.json()["detail"], r.json()["detail"]
    assert snapshot(env) == before


def test_v5_cell_bomb_is_refused_before_it_expands(env):
    """A cell array hiding 40 MB of zeros (compressed to a few KB) in a string key: refused
    from the entry's header, without decompressing it."""
    r = upload(env, _cell_hiding_a_matrix(5_000_000), "bomb.mat")
    assert r.status_code == 422 and "(5000, 1000)" in r.json()["detail"], r.text


def test_integer_features_are_stored_as_they_came(env):
    """Integer features neither grow eightfold on the way to the store nor change: the stored
    file keeps uint8, and loads as the same float64 session (the same fingerprint)."""
    base = make_session(n_trials=8, n_channels=8)
    features = np.round(base.features * 20).astype(np.uint8)
    exact = Session(**{**{f: getattr(base, f) for f in ("kinematics", "rate_hz", "trial_bounds",
                                                        "channel_kinds", "dof_names")},
                       "features": features})
    for compressed in (False, True):
        data = npz(session_arrays(exact, features=features), compressed=compressed)
        r = upload(env, data, "u8.npz")
        assert r.status_code == 201, r.text
        row = r.json()
        stored = Path(env["data"]) / "session_files" / f"{row['id']}.npz"
        assert map_member(stored, "features").dtype == np.uint8
        assert row["size_bytes"] < features.nbytes + 64 * 1024  # not 8 x
        assert load_session(stored).fingerprint() == exact.fingerprint() == row["fingerprint"]
        assert env["client"].delete(f"/api/sessions/{row['id']}").status_code == 204


def test_integer_mat_features_are_stored_compactly(env):
    """A .mat with int16 features: the imported session's file keeps them as int16."""
    base = make_session(n_trials=8, n_channels=5)
    features = np.round(base.features * 1000).astype(np.int16)
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"features": features, "kinematics": base.kinematics,
                              "rate_hz": 30.0, "trial_bounds": base.trial_bounds.astype(float),
                              "channel_kinds": np.asarray(["emg"] * 5, dtype=object),
                              "dof_names": np.asarray(base.dof_names, dtype=object)})
    r = upload(env, buffer.getvalue(), "i16.mat")
    assert r.status_code == 201, r.text
    stored = Path(env["data"]) / "session_files" / f"{r.json()['id']}.npz"
    mapped = map_member(stored, "features")
    assert mapped.dtype == np.uint16 or mapped.dtype == np.int16
    np.testing.assert_array_equal(np.asarray(mapped, dtype=np.float64), features)
    assert env["client"].delete(f"/api/sessions/{r.json()['id']}").status_code == 204


# -- bodies that stall, stop or never end -------------------------------------------------------
BOUNDARY = "hostileboundary"


def _head(env, length: int) -> socket.socket:
    url = httpx.URL(env["running"].url)
    sock = socket.create_connection((url.host, url.port), timeout=30)
    sock.sendall((f"POST /api/sessions HTTP/1.1\r\nHost: {url.host}:{url.port}\r\n"
                  f"Authorization: Bearer {env['running'].token}\r\n"
                  f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\n"
                  f"Content-Length: {length}\r\n\r\n").encode())
    sock.sendall((f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; '
                  'filename="slow.npz"\r\nContent-Type: application/octet-stream\r\n\r\n'
                  ).encode() + b"PK\x03\x04" + b"\0" * 1000)
    return sock


def _answer(sock: socket.socket) -> tuple[int, dict]:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                      if line.lower().startswith(b"content-length")))
    while len(body) < length:
        body += sock.recv(65536)
    return int(head.split()[1]), json.loads(body)


def _uploads_in_tmp(env) -> list[Path]:
    return [p for p in (Path(env["data"]) / "tmp").iterdir() if p.suffix == ".upload"]


def _wait(predicate, what: str, limit_s: float = 30.0) -> None:
    deadline = time.monotonic() + limit_s
    while not predicate():
        assert time.monotonic() < deadline, f"{what} did not happen"
        time.sleep(0.02)


def test_a_stalled_upload_is_dropped_and_its_file_removed(env):
    before = snapshot(env)
    sock = _head(env, 10**6)
    try:
        status, body = _answer(sock)  # the server answers once the body has been idle
    finally:
        sock.close()
    assert status == 408, body
    assert "nothing received for 1 s after" in body["detail"]
    assert "of 1000000 bytes" in body["detail"] and "upload_idle_s" in body["detail"]
    _wait(lambda: not _uploads_in_tmp(env), "removing the stalled upload's file")
    assert snapshot(env) == before


def test_an_upload_cut_off_by_the_client_leaves_nothing(env):
    before = snapshot(env)
    sock = _head(env, 10**6)
    _wait(lambda: _uploads_in_tmp(env), "the upload reaching the server")
    sock.close()  # the client goes away mid-body
    _wait(lambda: not _uploads_in_tmp(env), "removing the cut-off upload's file")
    assert snapshot(env) == before


def test_a_body_without_its_closing_boundary_is_an_incomplete_upload(env):
    before = snapshot(env)
    body = (f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; filename="a.npz"'
            f"\r\n\r\n").encode() + env["good_bytes"][:5000]
    r = env["client"].post("/api/sessions", content=body,
                           headers={"Content-Type": f"multipart/form-data; boundary={BOUNDARY}"})
    assert r.status_code == 422, r.text
    assert f"incomplete upload ({len(body)} of {len(body)} bytes)" in r.json()["detail"]
    assert "closing boundary" in r.json()["detail"]
    assert snapshot(env) == before


def test_too_many_uploads_at_once_are_refused(env):
    """Two uploads in progress (settings.max_uploads = 2): a third is 429 with Retry-After."""
    stop = threading.Event()
    socks = [_head(env, 10**6) for _ in range(2)]

    def trickle() -> None:  # keep both alive (each sends a byte well within upload_idle_s)
        while not stop.wait(0.2):
            for s in socks:
                s.sendall(b"\0")

    keeper = threading.Thread(target=trickle, daemon=True)
    keeper.start()
    try:
        _wait(lambda: len(_uploads_in_tmp(env)) == 2, "two uploads reaching the server")
        r = upload(env, env["good_bytes"])
        assert r.status_code == 429, r.text
        assert "2 uploads are in progress" in r.json()["detail"]
        assert r.headers["retry-after"] == "5"
    finally:
        stop.set()
        keeper.join()
        for s in socks:
            s.close()
    _wait(lambda: not _uploads_in_tmp(env), "the two uploads ending")
    r = upload(env, env["good_bytes"])
    assert r.status_code == 201, r.text
    assert env["client"].delete(f"/api/sessions/{r.json()['id']}").status_code == 204


# -- a full disk ------------------------------------------------------------------------------------
class _FullDisk:
    """A file whose writes fail with ENOSPC after ``room`` bytes."""

    def __init__(self, f, room: int):
        self._f, self._room = f, room

    def write(self, data: bytes) -> int:
        if len(data) > self._room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self._room -= len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)


def test_a_full_disk_is_507_leaves_nothing_and_service_resumes(env, monkeypatch):
    from handtune.api import upload as upload_module

    before = snapshot(env)
    real_open = open
    monkeypatch.setattr(upload_module, "open",
                        lambda path, mode="r", *a, **k: _FullDisk(real_open(path, mode, *a, **k),
                                                                   20_000), raising=False)
    r = upload(env, env["good_bytes"])
    assert r.status_code == 507, r.text
    assert r.json()["error"] == "insufficient_storage"
    assert "out of disk space" in r.json()["detail"] and "No space left" in r.json()["detail"]
    assert snapshot(env) == before
    monkeypatch.undo()  # space returns
    r = upload(env, env["good_bytes"])
    assert r.status_code == 201, r.text
    assert env["client"].delete(f"/api/sessions/{r.json()['id']}").status_code == 204


def test_a_full_disk_while_importing_is_507(env, monkeypatch):
    from handtune.session import model as session_module

    before = snapshot(env)

    def no_room(path, write):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(session_module, "write_atomic", no_room)
    raw = npz(raw_base(emg=np.random.default_rng(1).standard_normal((3000, 2)),
                       emg_rate_hz=np.asarray(1000.0),
                       trial_bounds_s=np.array([[0.2, 0.8], [1.5, 2.5]])))
    r = upload(env, raw, "raw.npz")
    assert r.status_code == 507, r.text
    assert "out of disk space" in r.json()["detail"]
    assert snapshot(env) == before


def test_a_full_database_is_507_and_leaves_no_file(env):
    """SQLite's "database or disk is full" (max_page_count at its current size): 507, the
    renamed session file is removed again; then the database grows again."""
    store = env["running"].app.state.store
    before = snapshot(env)
    with store.db.read() as c:
        pages = c.execute("PRAGMA page_count").fetchone()[0]
        c.execute(f"PRAGMA max_page_count = {pages}")
    try:
        blob = npz(session_arrays(env["good"], meta=np.asarray(json.dumps({"x": "y" * 200_000}))))
        r = upload(env, blob)
        assert r.status_code == 507, r.text
        assert "database or disk is full" in r.json()["detail"]
        assert snapshot(env) == before
    finally:
        with store.db.read() as c:
            c.execute("PRAGMA max_page_count = 1073741823")
    r = upload(env, env["good_bytes"])
    assert r.status_code == 201, r.text
    assert env["client"].delete(f"/api/sessions/{r.json()['id']}").status_code == 204


# -- too much work queued ---------------------------------------------------------------------------
def test_jobs_beyond_the_queue_cap_are_429(env, monkeypatch):
    """settings.max_queued_jobs = 1: while one training job waits, a second is refused and no
    job row is made for it."""
    from handtune.api import work

    release = threading.Event()
    real_train = work.train

    def slow_train(*args):
        release.wait(60)
        return real_train(*args)

    monkeypatch.setattr(work, "train", slow_train)
    c = env["client"]
    first = c.post(f"/api/sessions/{env['sid']}/decoders", json={"channels": 4})
    assert first.status_code == 202, first.text
    try:
        # the rows by id: the first job may go from queued to running between two reads
        jobs_before = [j["id"] for j in c.get("/api/jobs").json()]
        r = c.post(f"/api/sessions/{env['sid']}/decoders", json={"channels": 4})
        assert r.status_code == 429, r.text
        assert "1 jobs are queued or running" in r.json()["detail"]
        assert [j["id"] for j in c.get("/api/jobs").json()] == jobs_before
    finally:
        release.set()
    _wait(lambda: c.get(f"/api/jobs/{first.json()['id']}").json()["state"] == "done",
          "the training job finishing")
    decoder = c.get(f"/api/jobs/{first.json()['id']}").json()["result"]["decoder"]
    assert c.delete(f"/api/decoders/{decoder}").status_code == 204


def test_quick_calls_beyond_the_cap_are_429(env):
    runner = env["running"].app.state.jobs
    runner._quick_calls = runner.max_quick_calls  # as if 4 imports were queued
    try:
        r = upload(env, env["good_bytes"])
        assert r.status_code == 429, r.text
        assert "worker pool" in r.json()["detail"] and "max_quick_calls" in r.json()["detail"]
    finally:
        runner._quick_calls = 0


# -- small ones ---------------------------------------------------------------------------------------
def test_percent_encoded_token_keys_are_redacted_in_the_log():
    import logging

    from handtune.api.server import RedactTokens

    record = logging.LogRecord("uvicorn.access", logging.INFO, "", 0,
                               '%s - "%s %s HTTP/%s" %d', ("127.0.0.1:5", "GET",
                               "/api/x?%74oken=SECRET1&a=1&TOKEN=SECRET2&%2574oken=SECRET3",
                               "1.1", 200), None)
    RedactTokens().filter(record)
    text = record.getMessage()
    assert "SECRET" not in text and text.count("<redacted>") == 3 and "a=1" in text


def test_docs_work_offline(env):
    c = env["client"]
    for page in ("/docs", "/redoc"):
        r = c.get(page)
        assert r.status_code == 200 and "text/html" in r.headers["content-type"]
        assert "cdn" not in r.text.lower() and "fonts.googleapis" not in r.text
        import re

        assets = re.findall(r'(?:src|href)="([^"]+)"', r.text)
        assert assets and all(a.startswith("/vendor/docs/") for a in assets), assets
        for asset in assets:
            got = httpx.get(env["running"].url + asset)  # open without a token
            assert got.status_code == 200 and len(got.content) > 1000, asset
    assert c.get("/openapi.json").json()["openapi"].startswith("3.1")


def _raw_request(env, text: bytes) -> tuple[int, bytes]:
    url = httpx.URL(env["running"].url)
    with socket.create_connection((url.host, url.port), timeout=30) as sock:
        sock.sendall(text)
        data = b""
        while True:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


MALFORMED = [
    ("upload with a non-numeric Content-Length-like field", lambda e: e["client"].post(
        "/api/sessions", content=b"--x\r\n", headers={
            "Content-Type": "multipart/form-data; boundary=x", "Content-Length": "5"}), 422),
    ("multipart without a boundary", lambda e: e["client"].post(
        "/api/sessions", content=b"abc", headers={"Content-Type": "multipart/form-data"}), 415),
    ("a path with an invalid percent-escape", lambda e: e["client"].get("/api/sessions/%ff%fe"),
     404),
    ("an unknown API path", lambda e: e["client"].get("/api/nothing"), 404),
    ("a wrong method", lambda e: e["client"].put("/api/health"), 405),
    ("JSON that is not JSON", lambda e: e["client"].post(
        "/api/sessions/simulate", content=b"{", headers={"Content-Type": "application/json"}),
     422),
    ("a query of the wrong type", lambda e: e["client"].get(
        f"/api/sessions/{e['sid']}/traces", params={"max_points": "many"}), 422),
    ("an upload format nobody knows", lambda e: e["client"].post(
        "/api/sessions?format=csv", files={"file": ("a.csv", b"1,2")}), 422),
]


@pytest.mark.parametrize("name, request_, status", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_requests_get_the_json_error_shape(env, name, request_, status):
    r = request_(env)
    assert r.status_code == status, r.text
    assert set(r.json()) == {"error", "detail"} and r.json()["detail"]


def test_health_says_nothing_of_a_trail_that_verifies(env):
    assert "audit" not in env["client"].get("/api/health").json()
    assert "audit" not in httpx.get(env["running"].url + "/api/health").json()


def test_a_tampered_trail_locks_parameters_until_an_admin_acknowledges(tmp_path):
    """Verified at start: the log, /api/health and /api/audit/status say so, a parameter
    change is 423 until POST /api/audit/acknowledge, then it goes through."""
    import sqlite3

    data = tmp_path / "data"
    settings = Settings(data_dir=data, port=0, job_executor="thread", live=False,
                        frontend_dir=None)
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        sid = c.post("/api/sessions", files={"file": (
            "s.npz", npz(session_arrays(make_session(n_trials=8, n_channels=6))))}).json()["id"]
        job = c.post(f"/api/sessions/{sid}/decoders", json={"channels": 4}).json()
        _wait(lambda: c.get(f"/api/jobs/{job['id']}").json()["state"] == "done", "training")
        did = c.get(f"/api/jobs/{job['id']}").json()["result"]["decoder"]
        assert c.patch(f"/api/decoders/{did}/params/thumb_flex",
                       json={"threshold": {"pos": 0.3}}).status_code == 200
        assert c.get("/api/audit/status").json()["ok"] is True
    with sqlite3.connect(data / "handtune.db") as raw:
        raw.execute("UPDATE param_versions SET dofs = replace(dofs, '0.3', '0.05') "
                    "WHERE decoder_id = ? AND version = 2", (did,))
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        assert httpx.get(running.url + "/api/health").json()["audit"] == "locked"
        status = c.get("/api/audit/status").json()
        assert status["state"] == "locked"
        assert [p["key"] for p in status["problems"]] == [f"version:{did}/2:edited"]
        # rows: the upload's session.add event and the threshold's leaf
        assert c.get("/api/audit/verify").json() == {"ok": False, "rows": 2, "first_bad": None}
        r = c.patch(f"/api/decoders/{did}/params/thumb_flex", json={"threshold": {"pos": 0.4}})
        assert r.status_code == 423, r.text
        assert r.json()["error"] == "locked" and "/api/audit/acknowledge" in r.json()["detail"]
        assert c.get(f"/api/decoders/{did}/params").json()["version"] == 2
        r = c.post("/api/audit/acknowledge", json={"reason": ""})
        assert r.status_code == 422  # a reason is needed
        r = c.post("/api/audit/acknowledge", json={"reason": "edited by the test",
                                                   "problems": ["something else"]})
        assert r.status_code == 409 and "changed" in r.json()["detail"]
        r = c.post("/api/audit/acknowledge", json={
            "reason": "edited by the test", "problems": [f"version:{did}/2:edited"]})
        assert r.status_code == 200 and r.json()["ok"] is True, r.text
        assert "audit" not in httpx.get(running.url + "/api/health").json()
        r = c.patch(f"/api/decoders/{did}/params/thumb_flex", json={"threshold": {"pos": 0.4}})
        assert r.status_code == 200 and r.json()["version"] == 3
        head = c.get("/api/audit/head").json()
        assert head["seq"] == c.get("/api/audit/status").json()["head"]["seq"]


def _big_session(t: int = 20_000, c: int = 50) -> bytes:
    """A valid session of ``t`` x ``c`` float64 features (8 MB for the defaults)."""
    kin = np.zeros((t, 2))
    bounds = []
    for k in range(8):
        start = 100 + k * (t // 8)
        kin[start:start + 200, k % 2] = 1.0 if (k // 2) % 2 == 0 else -1.0
        bounds.append((start, start + 200))
    rng = np.random.default_rng(0)
    return npz({"features": np.abs(rng.standard_normal((t, c))), "kinematics": kin,
                "rate_hz": np.asarray(30.0), "trial_bounds": np.asarray(bounds),
                "channel_kinds": np.asarray(["emg"] * c),
                "dof_names": np.asarray(["thumb_flex", "thumb_abd"])})


def test_a_really_full_disk_is_507_and_space_coming_back_is_enough(tmp_path):
    """The data directory on a 12 MiB tmpfs (when this process may mount one): the second
    8 MB upload finds the disk full (507, no half-written file), and once the first session is
    deleted the same upload is stored."""
    import subprocess

    mount = tmp_path / "tiny"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12m", "tmpfs", str(mount)],
                          capture_output=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        settings = Settings(data_dir=mount / "data", port=0, job_executor="thread", live=False,
                            frontend_dir=None)
        body = _big_session()
        with serve_in_thread(settings) as running, \
                httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
            first = c.post("/api/sessions", files={"file": ("a.npz", body)})
            assert first.status_code == 201, first.text
            r = c.post("/api/sessions", files={"file": ("b.npz", body)})
            assert r.status_code == 507, r.text
            assert r.json()["error"] == "insufficient_storage"
            assert "out of disk space" in r.json()["detail"]
            assert [p.name for p in (mount / "data" / "tmp").iterdir()] == []
            assert len(c.get("/api/sessions").json()) == 1
            assert c.delete(f"/api/sessions/{first.json()['id']}").status_code == 204
            again = c.post("/api/sessions", files={"file": ("b.npz", body)})
            assert again.status_code == 201, again.text
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, check=False)


def test_the_static_page_answers_errors_in_the_json_shape(tmp_path):
    """A Range the page's static files cannot serve (their own plain-text answers) and a
    body that is not UTF-8: JSON errors too."""
    from handtune.api.vendor import REPO_FRONTEND

    settings = Settings(data_dir=tmp_path / "data", port=0, job_executor="thread", live=False,
                        frontend_dir=REPO_FRONTEND)
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        for rng, status in (("bytes=99999999-", 416), ("bytes=abc", 400)):
            r = c.get("/index.html", headers={"Range": rng})
            assert r.status_code == status
            assert set(r.json()) == {"error", "detail"} and "/index.html" in r.json()["detail"]
        assert c.get("/index.html", headers={"Range": "bytes=0-9"}).status_code == 206
        r = c.post("/api/sessions/simulate", content=b'{"preset": "\xff"}',
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 400 and "UTF-8" in r.json()["detail"]
