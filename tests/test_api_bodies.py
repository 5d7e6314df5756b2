"""Request body limits (handtune.api.bodies): 413 before a body is parsed."""

from __future__ import annotations

import http.client
import json

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("bodies") / "data", port=0,
                        job_executor="thread", live=False, viser_port=None, frontend_dir=None,
                        json_max_bytes=64 * 1024)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=30) as client:
        yield running, client


def test_a_declared_oversized_body_is_refused_before_it_is_read(server):
    running, _ = server
    host, port = running.url.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    # Declares 50 MiB but sends nothing: the answer comes at once, without the body.
    conn.putrequest("PUT", "/api/decoders/dec-x/params")
    for key, value in {**running.headers, "Content-Type": "application/json",
                       "Content-Length": str(50 * 1024**2)}.items():
        conn.putheader(key, value)
    conn.endheaders()
    response = conn.getresponse()
    body = json.loads(response.read())
    assert response.status == 413 and body["error"] == "payload_too_large"
    assert "52428800 bytes declared" in body["detail"] and "65536" in body["detail"]
    conn.close()


def test_a_streamed_oversized_body_is_cut_off(server):
    _, client = server

    def chunks():
        yield b'{"dofs": ['
        for _ in range(100):
            yield b"0," * 1000
        yield b"0]}"

    r = client.put("/api/decoders/dec-x/params", content=chunks(),
                   headers={"Content-Type": "application/json", "If-Match": "1"})
    assert r.status_code == 413 and "65536 bytes allowed" in r.json()["detail"]


def test_bodies_under_the_limit_and_uploads_pass(server):
    _, client = server
    r = client.put("/api/decoders/dec-x/params", json={"dofs": []},
                   headers={"If-Match": "1"})
    assert r.status_code == 404  # parsed and routed: no such decoder
    # An upload is not held to the JSON limit (it streams to disk under its own limit).
    r = client.post("/api/sessions", files={"file": ("s.npz", b"x" * 100_000)})
    assert r.status_code == 422 and "413" not in r.text
