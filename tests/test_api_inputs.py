"""Bad inputs to the API: each gets the right status and a ``detail`` naming the problem, and
the store is exactly as before (listings, parameters, audit and the files on disk)."""

from __future__ import annotations

import dataclasses
import http.client
import io
import json
import pickle
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.simulate import simulate_session

UPLOAD_MAX = 2 * 1024**2  # small, so that the oversized cases stay small (the session is ~1 MB)


def _arrays(session) -> dict[str, np.ndarray]:
    return {
        "features": session.features, "kinematics": session.kinematics,
        "rate_hz": np.asarray(session.rate_hz), "trial_bounds": session.trial_bounds,
        "channel_kinds": np.asarray(session.channel_kinds),
        "dof_names": np.asarray(session.dof_names),
    }


def npz_bytes(arrays: dict[str, np.ndarray], compressed: bool = False,
              allow_pickle: bool = False) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED) \
            as archive:
        for key, value in arrays.items():
            with archive.open(f"{key}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=allow_pickle)
    return buffer.getvalue()


def zip_bomb() -> bytes:
    """A tiny zip with every required key whose ``features`` member declares 4 GB in the zip
    directory (a decompression bomb as the directory describes it)."""
    small = {"features": np.zeros((4, 2)), "kinematics": np.zeros((4, 1)),
             "rate_hz": np.asarray(30.0), "trial_bounds": np.asarray([[0, 2]]),
             "channel_kinds": np.asarray(["emg", "emg"]), "dof_names": np.asarray(["thumb_flex"])}
    buffer = io.BytesIO()
    np.savez(buffer, **small)
    data = bytearray(buffer.getvalue())
    at = 0
    while (at := data.find(b"PK\x01\x02", at + 1)) != -1:
        name_len = int.from_bytes(data[at + 28:at + 30], "little")
        if bytes(data[at + 46:at + 46 + name_len]) == b"features.npy":
            data[at + 24:at + 28] = (0xFFFFFFFE).to_bytes(4, "little")  # uncompressed size
    return bytes(data)


def finished_job(client: httpx.Client, job_id: str, timeout: float = 120.0) -> dict:
    """The job once done; fails with its last row when it failed or is still running after
    ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while (job := client.get(f"/api/jobs/{job_id}").json())["state"] not in ("done", "failed"):
        if time.monotonic() > deadline:
            pytest.fail(f"job {job_id} still {job['state']} after {timeout} s: {job}")
        time.sleep(0.05)
    assert job["state"] == "done", job
    return job


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    data = tmp_path_factory.mktemp("inputs") / "data"
    full = simulate_session("amputee-emg", seed=4, trials=2, hold_s=1.0)
    emg = slice(192, 224)  # 32 single-ended EMG channels keep the files small
    session = dataclasses.replace(full, features=full.features[:, emg],
                                  channel_kinds=full.channel_kinds[emg],
                                  channel_names=full.channel_names[emg])
    settings = Settings(data_dir=data, port=0, job_executor="thread", live=False,
                        frontend_dir=None, upload_max_bytes=UPLOAD_MAX)
    good = npz_bytes(_arrays(session))
    with (
        serve_in_thread(settings) as running,
        httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c,
    ):
        sid = c.post("/api/sessions", files={"file": ("s.npz", good)}).json()["id"]
        job = c.post(f"/api/sessions/{sid}/decoders", json={"channels": 8}).json()
        did = finished_job(c, job["id"])["result"]["decoder"]
        c.patch(f"/api/decoders/{did}/params/thumb_flex", json={"gain": {"pos": 1.5}})
        yield {"client": c, "running": running, "session": session, "sid": sid,
               "did": did, "good": good, "data": data}


def snapshot(env) -> dict:
    c, did = env["client"], env["did"]
    files = sorted(str(p.relative_to(env["data"])) for p in Path(env["data"]).rglob("*")
                   if p.is_file() and not p.name.startswith("handtune.db"))
    return {
        "sessions": c.get("/api/sessions").json(),
        "decoders": c.get("/api/decoders").json(),
        "params": c.get(f"/api/decoders/{did}/params").json(),
        "history": c.get(f"/api/decoders/{did}/params/history").json(),
        "audit": c.get("/api/audit").json(),
        "jobs": c.get("/api/jobs").json(),
        "files": files,
    }


def with_(session, **changes) -> bytes:
    arrays = _arrays(session)
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    return npz_bytes(arrays)


def _upload(data: bytes, name: str = "s.npz") -> Callable:
    return lambda e: e["client"].post("/api/sessions", files={"file": (name, data)})


def _nan(session) -> bytes:
    features = session.features.copy()
    features[17, 3] = np.nan
    return with_(session, features=features)


def _declared_2gib(e) -> httpx.Response:
    """Headers declaring a 2 GiB body, then a few bytes: refused before the body is read."""
    url = httpx.URL(e["running"].url)
    conn = http.client.HTTPConnection(url.host, url.port, timeout=30)
    conn.putrequest("POST", "/api/sessions")
    conn.putheader("Authorization", f"Bearer {e['running'].token}")
    conn.putheader("Content-Type", "multipart/form-data; boundary=xyz")
    conn.putheader("Content-Length", str(2 * 1024**3))
    conn.endheaders()
    conn.send(b"--xyz\r\n")
    response = conn.getresponse()
    body = response.read()
    conn.close()
    return httpx.Response(response.status, content=body)


def _streamed_too_big(e) -> httpx.Response:
    """A chunked multipart body (no Content-Length) that grows past the cap."""
    def body():
        yield (b'--xyz\r\nContent-Disposition: form-data; name="file"; filename="big.npz"\r\n'
               b"Content-Type: application/octet-stream\r\n\r\n")
        chunk = b"\0" * (1024 * 1024)
        for _ in range(UPLOAD_MAX // len(chunk) + 2):
            yield chunk
        yield b"\r\n--xyz--\r\n"

    try:
        return e["client"].post("/api/sessions", content=body(),
                                headers={"Content-Type": "multipart/form-data; boundary=xyz"})
    except httpx.HTTPError:  # the server may close before the client finished sending
        pytest.fail("the server dropped the connection instead of answering 413")


def _truncated(e) -> bytes:
    return e["good"][: len(e["good"]) // 2]


def _pickled(session) -> bytes:
    arrays = _arrays(session)
    arrays["channel_kinds"] = np.asarray(list(session.channel_kinds), dtype=object)
    return npz_bytes(arrays, allow_pickle=True)


def _compressible(session) -> bytes:
    """A few kB of zip holding an array of zeros larger than the cap."""
    arrays = _arrays(session)
    arrays["features"] = np.zeros((UPLOAD_MAX // (32 * 8) + 100, 32))
    return npz_bytes(arrays, compressed=True)


def _put(e, dofs_edit, if_match="current"):
    c, did = e["client"], e["did"]
    current = c.get(f"/api/decoders/{did}/params").json()
    dofs = json.loads(json.dumps(current["dofs"]))
    dofs = dofs_edit(dofs)
    headers = {} if if_match is None else {
        "If-Match": str(current["version"]) if if_match == "current" else if_match}
    return c.put(f"/api/decoders/{did}/params", json={"dofs": dofs}, headers=headers)


def _set(dofs, i, field, value):
    dofs[i][field] = value
    return dofs


def _patch(e, dof, body, **kwargs):
    return e["client"].patch(f"/api/decoders/{e['did']}/params/{dof}", json=body, **kwargs)


def _import_with(e, **changes) -> httpx.Response:
    """Import the stored decoder's own export with some fields changed."""
    document = e["client"].get(f"/api/decoders/{e['did']}/export").json()
    document.update(changes)
    return e["client"].post("/api/decoders/import", content=json.dumps(document).encode(),
                            headers={"Content-Type": "application/json"})


def _meta_nan(session) -> bytes:
    return with_(session, meta=np.asarray('{"a": NaN}'))


def _two_files(e) -> httpx.Response:
    good = e["good"]
    return e["client"].post("/api/sessions", files=[("file", ("a.npz", good)),
                                                    ("file", ("b.npz", good))])


# (name, request, status, words the detail must contain)
CASES: list[tuple[str, Callable, int, list[str]]] = [
    ("truncated file", lambda e: _upload(_truncated(e))(e), 422, ["not a .npz"]),
    ("not a zip", _upload(b"hello, this is not a session" * 10), 422, ["not a .npz"]),
    ("pickled object array", lambda e: _upload(_pickled(e["session"]))(e), 422,
     ["channel_kinds", "pickled"]),
    ("missing key", lambda e: _upload(with_(e["session"], trial_bounds=None))(e), 422,
     ["trial_bounds", "missing"]),
    ("unknown key", lambda e: _upload(with_(e["session"], extra=np.zeros(3)))(e), 422,
     ["extra", "unknown key"]),
    ("NaN feature", lambda e: _upload(_nan(e["session"]))(e), 422,
     ["features", "non-finite", "(17, 3)"]),
    ("mismatched lengths", lambda e: _upload(with_(
        e["session"], kinematics=e["session"].kinematics[:-5]))(e), 422,
     ["kinematics", "mismatch"]),
    ("trial bounds out of range", lambda e: _upload(with_(
        e["session"], trial_bounds=e["session"].trial_bounds + 10**6))(e), 422,
     ["trial_bounds", "out of range"]),
    ("cue outside [-1, 1]", lambda e: _upload(with_(
        e["session"], kinematics=e["session"].kinematics * 3))(e), 422,
     ["kinematics", "outside [-1, 1]"]),
    ("unknown DOF name in file", lambda e: _upload(with_(
        e["session"], dof_names=np.asarray(["thumb_flex", "pinky", "index_flex",
                                            "middle_flex", "wrist_flex", "wrist_pron"])))(e),
     422, ["dof_names", "pinky"]),
    ("zip bomb", _upload(zip_bomb()), 422, ["declare", "allowed"]),
    ("compressible huge array", lambda e: _upload(_compressible(e["session"]))(e), 422,
     ["declare", "allowed"]),
    ("path traversal name, bad type", _upload(b"#!/bin/sh\nrm -rf /\n", "../../../etc/cron.sh"),
     415, ["cron.sh", "format"]),
    ("wrong content type", lambda e: e["client"].post(
        "/api/sessions", content=e["good"][:1000],
        headers={"Content-Type": "application/octet-stream"}), 415,
     ["content-type", "multipart/form-data"]),
    ("no file field", lambda e: e["client"].post(
        "/api/sessions", files={"upload": ("s.npz", e["good"][:100])}), 422,
     ["file", "missing form field"]),
    ("2 GiB declared", _declared_2gib, 413, ["content-length", "2147483648"]),
    ("streamed past the cap", _streamed_too_big, 413, ["larger than", str(UPLOAD_MAX)]),
    ("bad JSON", lambda e: e["client"].patch(
        f"/api/decoders/{e['did']}/params/thumb_flex", content=b'{"threshold": {"pos": 0.3',
        headers={"Content-Type": "application/json"}), 422, ["body", "JSON"]),
    ("unknown DOF", lambda e: _patch(e, "pinky_flex", {"threshold": {"pos": 0.3}}), 422,
     ["pinky_flex", "unknown DOF"]),
    ("threshold 1.0", lambda e: _patch(e, "thumb_flex", {"threshold": {"pos": 1.0}}), 422,
     ["threshold.pos", "0.95"]),
    ("gain -1", lambda e: _patch(e, "wrist_pron", {"gain": {"neg": -1}}), 422,
     ["gain.neg", "greater than or equal to 0"]),
    ("gain above 10", lambda e: _put(e, lambda d: _set(d, 2, "gain", {"pos": 10.5, "neg": 1})),
     422, ["dofs[2].gain.pos", "10"]),
    ("NaN threshold", lambda e: e["client"].patch(
        f"/api/decoders/{e['did']}/params/thumb_flex", content=b'{"threshold": {"pos": NaN}}',
        headers={"Content-Type": "application/json"}), 422, ["threshold.pos", "finite"]),
    ("unknown mode", lambda e: _patch(e, "thumb_flex", {"mode": "turbo"}), 422,
     ["mode", "position"]),
    ("unknown field", lambda e: _patch(e, "thumb_flex", {"treshold": {"pos": 0.1}}), 422,
     ["treshold", "Extra inputs"]),
    ("stale If-Match", lambda e: _put(e, lambda d: d, if_match="1"), 412,
     ["version 1 is stale", "current is"]),
    ("missing If-Match", lambda e: _put(e, lambda d: d, if_match=None), 428, ["If-Match"]),
    ("garbage If-Match", lambda e: _put(e, lambda d: d, if_match="abc"), 412, ["If-Match"]),
    ("PUT missing a DOF", lambda e: _put(e, lambda d: d[:-1]), 422,
     ["dofs", "missing DOF 'wrist_pron'"]),
    ("PUT repeats a DOF", lambda e: _put(e, lambda d: d[:-1] + d[:1]), 422,
     ["dofs[5].name", "twice"]),
    ("PUT threshold 1.0 in a DOF", lambda e: _put(
        e, lambda d: _set(d, 0, "threshold", {"pos": 1.0, "neg": 0.2})), 422,
     ["dofs[0].threshold.pos", "0.95"]),
    ("unknown session", lambda e: e["client"].get("/api/sessions/ses-000000000000"), 404,
     ["session", "ses-000000000000"]),
    ("unknown decoder params", lambda e: e["client"].get("/api/decoders/dec-x/params"), 404,
     ["decoder", "dec-x"]),
    ("unknown job", lambda e: e["client"].get("/api/jobs/job-nope"), 404, ["job-nope"]),
    ("train unknown session", lambda e: e["client"].post("/api/sessions/ses-nope/decoders",
                                                         json={}), 404, ["ses-nope"]),
    ("train with 0 channels", lambda e: e["client"].post(
        f"/api/sessions/{e['sid']}/decoders", json={"channels": 0}), 422, ["channels"]),
    ("revert to an unknown version", lambda e: e["client"].post(
        f"/api/decoders/{e['did']}/params/revert", json={"version": 999}), 404, ["v999"]),
    ("apply an unknown job", lambda e: e["client"].post(
        f"/api/decoders/{e['did']}/params/apply", json={"job": "job-nope"}), 404, ["job-nope"]),
    ("evaluation params=bogus", lambda e: e["client"].get(
        f"/api/decoders/{e['did']}/evaluation", params={"params": "bogus"}), 422,
     ["query params"]),
    ("optimal before any optimisation", lambda e: e["client"].get(
        f"/api/decoders/{e['did']}/evaluation", params={"params": "optimal"}), 409,
     ["no finished optimisation"]),
    ("traces start after stop", lambda e: e["client"].get(
        f"/api/sessions/{e['sid']}/traces", params={"start": 500, "stop": 400}), 422,
     ["start", "stop"]),
    ("traces unknown channel", lambda e: e["client"].get(
        f"/api/sessions/{e['sid']}/traces", params={"channels": "3,9999"}), 422,
     ["channels", "9999"]),
    ("traces channel in Arabic-Indic digits", lambda e: e["client"].get(
        f"/api/sessions/{e['sid']}/traces", params={"channels": "\u0663,1_0"}), 422,
     ["query channels", "comma-separated integers"]),
    ("audit since garbage", lambda e: e["client"].get("/api/audit", params={"since": "soon"}),
     422, ["query since", "datetime"]),
    ("simulate unknown preset", lambda e: e["client"].post(
        "/api/sessions/simulate", json={"preset": "cyborg"}), 422, ["preset", "cyborg"]),
    ("import a non-decoder", lambda e: e["client"].post(
        "/api/decoders/import", json={"format": "something-else"}), 422,
     ["not a handtune-decoder"]),
    ("import bad JSON", lambda e: e["client"].post(
        "/api/decoders/import", content=b"{not json",
        headers={"Content-Type": "application/json"}), 422, ["not valid JSON"]),
    ("no token", lambda e: httpx.get(f"{e['running'].url}/api/sessions"), 401, ["no token"]),
    ("wrong token", lambda e: httpx.get(f"{e['running'].url}/api/decoders",
                                        headers={"Authorization": "Bearer guess"}), 401,
     ["wrong token"]),
    ("bad actor header", lambda e: _patch(e, "thumb_flex", {"threshold": {"pos": 0.3}},
                                          headers={"X-Handtune-Actor": "<script>"}), 422,
     ["X-Handtune-Actor"]),
    ("bad source header", lambda e: _patch(e, "thumb_flex", {"threshold": {"pos": 0.3}},
                                           headers={"X-Handtune-Source": "optimiser"}), 422,
     ["X-Handtune-Source"]),
    ("revert to a version beyond SQLite", lambda e: e["client"].post(
        f"/api/decoders/{e['did']}/params/revert", json={"version": 2**63}), 422, ["version"]),
    ("If-Match with a superscript digit", lambda e: _put(e, lambda d: d, if_match=b"\xb2"),
     412, ["If-Match"]),
    ("import with infinite channels", lambda e: _import_with(e, channels=float("inf")), 422,
     ["channels", "integer"]),
    ("import with rate 0", lambda e: _import_with(e, rate_hz=0), 422, ["rate_hz", "outside"]),
    ("import with a huge trial index", lambda e: _import_with(e, train_trials=[2**63]), 422,
     ["train_trials", "values must be in"]),
    ("import with a huge channel index", lambda e: _import_with(
        e, selected_channels=[0, 1, 2, 2**70]), 422, ["selected_channels", "values must be in"]),
    ("import with repeated channels", lambda e: _import_with(
        e, selected_channels=[0, 0, 1, 2, 3, 4, 5, 6]), 422, ["selected_channels", "repeated"]),
    ("import with negative lag", lambda e: _import_with(e, lag_samples=-100), 422,
     ["lag_samples", "outside"]),
    ("import with NaN timings", lambda e: _import_with(e, timings_s={"a": float("nan")}), 422,
     ["timings_s", "seconds"]),
    ("import nested too deeply", lambda e: e["client"].post(
        "/api/decoders/import", content=b"[" * 100_000 + b"]" * 100_000,
        headers={"Content-Type": "application/json"}), 422, ["nested too deeply"]),
    ("session meta with NaN", lambda e: _upload(_meta_nan(e["session"]))(e), 422,
     ["meta", "JSON"]),
    ("two file fields", _two_files, 422, ["file", "given twice"]),
    ("JSON sent as text/plain", lambda e: e["client"].post(
        "/api/sessions/simulate", content=b'{"preset": "amputee-emg"}',
        headers={"Content-Type": "text/plain"}), 415, ["content-type", "application/json"]),
    ("frontier with repeated weights", lambda e: e["client"].post(
        f"/api/decoders/{e['did']}/frontier", json={"weights": [1, 1, 2]}), 422,
     ["weights", "repeated"]),
    ("NaN top speed", lambda e: e["client"].post(
        "/api/live/start", content=b'{"decoder": "x", "top_speed": NaN}',
        headers={"Content-Type": "application/json"}), 422, ["top_speed", "finite"]),
]


@pytest.mark.parametrize("name, request_, status, words", CASES, ids=[c[0] for c in CASES])
def test_bad_input(env, name, request_, status, words):
    before = snapshot(env)
    response = request_(env)
    body = response.json()
    assert response.status_code == status, body
    assert set(body) == {"error", "detail"}
    for word in words:
        assert word in body["detail"], body["detail"]
    assert snapshot(env) == before


# What each case's detail starts with: the field it is about ("<field>: <problem>"), or the
# resource that was not found ({did} and {sid}: the module's decoder and session).
NAMED = {
    "truncated file": "s.npz:", "not a zip": "s.npz:", "pickled object array": "channel_kinds:",
    "missing key": "trial_bounds:", "unknown key": "extra:", "NaN feature": "features:",
    "mismatched lengths": "kinematics:", "trial bounds out of range": "trial_bounds:",
    "cue outside [-1, 1]": "kinematics:", "unknown DOF name in file": "dof_names:",
    "zip bomb": "file:", "compressible huge array": "file:",
    "path traversal name, bad type": "file:", "wrong content type": "content-type:",
    "no file field": "file:", "2 GiB declared": "content-length:",
    "streamed past the cap": "file:", "bad JSON": "body:", "unknown DOF": "dof:",
    "threshold 1.0": "threshold.pos:", "gain -1": "gain.neg:",
    "gain above 10": "dofs[2].gain.pos:", "NaN threshold": "threshold.pos:",
    "unknown mode": "mode:", "unknown field": "treshold:",
    "stale If-Match": "params of decoder '{did}':", "missing If-Match": "header If-Match:",
    "garbage If-Match": "header If-Match:", "PUT missing a DOF": "dofs:",
    "PUT repeats a DOF": "dofs[5].name:", "PUT threshold 1.0 in a DOF": "dofs[0].threshold.pos:",
    "unknown session": "session 'ses-000000000000' not found",
    "unknown decoder params": "decoder 'dec-x' not found",
    "unknown job": "job 'job-nope' not found",
    "train unknown session": "session 'ses-nope' not found",
    "train with 0 channels": "channels:",
    "revert to an unknown version": "params version '{did} v999' not found",
    "apply an unknown job": "job 'job-nope' not found",
    "evaluation params=bogus": "query params:",
    "optimal before any optimisation": "decoder '{did}' has no finished optimisation",
    "traces start after stop": "query start:", "traces unknown channel": "query channels:",
    "traces channel in Arabic-Indic digits": "query channels:",
    "audit since garbage": "query since:", "simulate unknown preset": "preset:",
    "import a non-decoder": "decoder:", "import bad JSON": "body:",
    "no token": "/api/sessions:", "wrong token": "/api/decoders:",
    "bad actor header": "header X-Handtune-Actor:",
    "bad source header": "header X-Handtune-Source:",
    "revert to a version beyond SQLite": "version:",
    "If-Match with a superscript digit": "header If-Match:",
    "import with infinite channels": "decoder: channels:",
    "import with rate 0": "decoder: rate_hz:",
    "import with a huge trial index": "decoder: train_trials:",
    "import with a huge channel index": "decoder: selected_channels:",
    "import with repeated channels": "decoder: selected_channels:",
    "import with negative lag": "decoder: lag_samples:",
    "import with NaN timings": "decoder: timings_s:", "import nested too deeply": "body:",
    "session meta with NaN": "meta:", "two file fields": "file:",
    "JSON sent as text/plain": "content-type:", "frontier with repeated weights": "weights:",
    "NaN top speed": "top_speed:",
}
# The error code of each status (docs/api.md, "Errors").
CODES = {401: "unauthorized", 404: "not_found", 409: "conflict", 412: "precondition_failed",
         413: "payload_too_large", 415: "unsupported_media_type", 422: "invalid",
         428: "precondition_required"}


@pytest.mark.parametrize("name, request_, status, words", CASES, ids=[c[0] for c in CASES])
def test_each_answer_has_its_status_and_names_the_field_first(env, name, request_, status,
                                                              words):
    response = request_(env)
    body = response.json()
    assert (response.status_code, body["error"]) == (status, CODES[status]), body
    named = NAMED[name].format(did=env["did"], sid=env["sid"])
    assert body["detail"].startswith(named), f"expected {named!r} first: {body['detail']!r}"


def test_path_traversal_name_is_only_a_label(env):
    c, data = env["client"], Path(env["data"])
    r = c.post("/api/sessions", files={"file": ("../../../../tmp/evil.npz", env["good"])})
    assert r.status_code == 201
    row = r.json()
    assert row["file"] == "evil.npz"
    stored = data / "session_files" / f"{row['id']}.npz"
    assert stored.is_file() and not (data.parent / "evil.npz").exists()
    assert c.delete(f"/api/sessions/{row['id']}").status_code == 204


def test_pickle_payload_never_runs(env, tmp_path):
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (Path.touch, (marker,))

    arrays = _arrays(env["session"])
    arrays["meta"] = np.asarray([Evil()], dtype=object)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for key, value in arrays.items():
            with archive.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, value, allow_pickle=True)
    assert pickle.dumps  # the payload is a real pickle
    r = env["client"].post("/api/sessions", files={"file": ("s.npz", buffer.getvalue())})
    assert r.status_code == 422 and "pickled" in r.json()["detail"]
    assert not marker.exists()
