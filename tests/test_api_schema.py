"""schemathesis against /openapi.json of a running server: no 500s, answers as documented.

Real ids are filled in for the decoder and session path parameters so that the generated
bodies reach the handlers. Operations that start heavy work (simulate, train, optimise,
frontier) get invalid inputs only: their happy paths are in test_api.py."""

from __future__ import annotations

import time

import httpx
import pytest
import schemathesis

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.simulate import simulate_session

HEAVY = ["/api/sessions/simulate", "/api/sessions/{session_id}/decoders",
         "/api/decoders/{decoder_id}/optimize", "/api/decoders/{decoder_id}/frontier"]
# Every valid report request renders the whole PDF or HTML (~1.5 s): the coverage phase sends
# each format and download value, and fuzzing adds 2 examples, not 8.
REPORT = "GET /api/decoders/{decoder_id}/report"


def _openapi() -> dict:
    """The app's OpenAPI document (no server needed: a token is given, nothing is opened)."""
    from handtune.api import create_app

    return create_app(Settings(data_dir="unused", token="schema-only", live=False,
                               frontend_dir=None)).openapi()


CONFIG = schemathesis.Config.from_dict({
    # The token is sent by the test; unknown query parameters are ignored, as FastAPI does.
    "generation": {"max-examples": 8, "deterministic": True,
                   "with-security-parameters": False, "allow-extra-parameters": False},
    # Valid-looking requests that the API refuses on purpose: a stale or missing If-Match,
    # an unknown DOF or version, start >= stop, no optimisation yet.
    "checks": {"positive_data_acceptance": {
        "expected-statuses": ["2XX", 401, 404, 409, 412, 422, 428]}},
    "operations": [{"include-path": HEAVY, "include-method": "POST",
                    "generation": {"mode": "negative", "max-examples": 4}},
                   # include-name: method and path both (separate include-* keys match either)
                   {"include-name": REPORT, "generation": {"max-examples": 2}}],
})
# The live helper's routes (/api/live, /api/viewer, /api/signals, /api/recordings) need the
# live services; they are tested with those running, in tests/test_live_*.py and
# tests/test_api_recordings.py.
schema = schemathesis.openapi.from_dict(_openapi(), config=CONFIG).exclude(
    path_regex=r"^/api/(live|viewer|signals|recordings)")


@pytest.fixture(scope="module")
def live_api(tmp_path_factory):
    root = tmp_path_factory.mktemp("schema")
    simulate_session("amputee-emg", seed=5, trials=2, hold_s=1.0).save(root / "s.npz")
    settings = Settings(data_dir=root / "data", port=0, job_executor="thread", live=False,
                        frontend_dir=None)
    with serve_in_thread(settings) as running:
        with httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
            with open(root / "s.npz", "rb") as f:
                sid = c.post("/api/sessions", files={"file": ("s.npz", f)}).json()["id"]
            job = c.post(f"/api/sessions/{sid}/decoders", json={"channels": 8}).json()
            deadline = time.monotonic() + 120
            while (j := c.get(f"/api/jobs/{job['id']}").json())["state"] not in ("done",
                                                                                  "failed"):
                if time.monotonic() > deadline:
                    pytest.fail(f"training job still {j['state']} after 120 s: {j}")
                time.sleep(0.05)
            assert j["state"] == "done", j
        yield running, {"session_id": sid, "decoder_id": j["result"]["decoder"],
                        "dof": "thumb_flex"}


@schema.parametrize()
def test_api_conforms(case, live_api):
    running, ids = live_api
    if case.method != "DELETE" and case.path_parameters:
        for name, value in ids.items():
            if name in case.path_parameters:
                case.path_parameters[name] = value
    case.call_and_validate(base_url=running.url, headers=running.headers)
