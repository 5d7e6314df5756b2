"""Request bodies (handtune.api.bodies): who may send one and how large it may be, decided
from the headers before a byte of it is read (issue 30, item 2).

The server has a 64 KiB body limit and a 1 MiB upload limit. "Never buffered" is shown by
the answer arriving while the client has sent none (or only a little) of the body it
announced: a server that read the body first would still be waiting for it."""

from __future__ import annotations

import http.client
import json
import select
import socket
import time

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread

JSON_MAX = 64 * 1024
UPLOAD_MAX = 1024**2
GiB = 1024**3
FORM = "multipart/form-data; boundary=b"
PART = (b'--b\r\nContent-Disposition: form-data; name="file"; filename="x.npz"\r\n'
        b"Content-Type: application/octet-stream\r\n\r\n")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("bodies") / "data", port=0,
                        job_executor="thread", live=False, viser_port=None, frontend_dir=None,
                        json_max_bytes=JSON_MAX, upload_max_bytes=UPLOAD_MAX)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=30) as client:
        r = client.post("/api/users", json={"username": "view", "role": "viewer",
                                            "password": "viewer pass 123"})
        assert r.status_code == 201, r.text
        with httpx.Client(base_url=running.url, timeout=30) as page:
            r = page.post("/api/auth/login", json={"username": "view",
                                                   "password": "viewer pass 123"})
            assert r.status_code == 200, r.text
            viewer = {"Cookie": f"handtune_session={page.cookies['handtune_session']}",
                      "Origin": running.url}
        yield running, client, viewer


def _port(running) -> int:
    return int(running.url.rsplit(":", 1)[1])


def _answer(sock: socket.socket) -> tuple[int, dict, bytes]:
    """Status, JSON body and raw head of the answer on ``sock`` (10 s at most)."""
    sock.settimeout(10)
    data = b""
    while True:
        head, sep, rest = data.partition(b"\r\n\r\n")
        if sep:
            lengths = [h for h in head.split(b"\r\n") if h.lower().startswith(b"content-length")]
            if lengths and len(rest) >= int(lengths[0].split(b":")[1]):
                return int(head.split()[1]), json.loads(rest), head.lower()
        piece = sock.recv(65536)
        if not piece:
            raise AssertionError(f"connection closed before a whole answer: {data!r}")
        data += piece


def _announce(running, method: str, path: str, headers: dict[str, str],
              length: int | None) -> socket.socket:
    """A request's head announcing ``length`` body bytes (None: chunked), and no body."""
    sock = socket.create_connection(("127.0.0.1", _port(running)), timeout=10)
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{_port(running)}",
             *(f"{k}: {v}" for k, v in headers.items()),
             "Transfer-Encoding: chunked" if length is None else f"Content-Length: {length}"]
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
    return sock


def _closed(sock: socket.socket, within_s: float = 10.0) -> bool:
    """Whether the server closes ``sock`` (EOF or reset) within ``within_s``."""
    deadline = time.monotonic() + within_s
    sock.settimeout(0.5)
    while time.monotonic() < deadline:
        try:
            if sock.recv(65536) == b"":
                return True
        except TimeoutError:
            continue
        except ConnectionResetError:
            return True
    return False


def _stream_until_answered(sock: socket.socket, first: bytes, cap: int) -> int:
    """Send a chunked body (``first``, then zeros) until the server answers or ``cap`` bytes
    went out; returns the bytes sent."""
    chunk, sent = b"\0" * 65536, 0
    try:
        sock.sendall(f"{len(first):x}\r\n".encode() + first + b"\r\n")
        sent = len(first)
        while sent < cap and not select.select([sock], [], [], 0)[0]:
            sock.sendall(b"10000\r\n" + chunk + b"\r\n")
            sent += len(chunk)
        if sent >= cap:
            sock.sendall(b"0\r\n\r\n")
    except OSError:  # the server answered and closed: it wants no more
        pass
    return sent


# -- declared bodies ------------------------------------------------------------------------------
@pytest.mark.parametrize("method, path, content_type", [
    ("POST", "/api/auth/login", FORM),  # the open sign-in: a multipart body was read whole
    ("PUT", "/api/decoders/dec-x/params", FORM),  # an admin's multipart to a JSON route
    ("PUT", "/api/decoders/dec-x/params", "application/json"),
])
def test_a_declared_oversized_body_is_refused_before_it_is_read(server, method, path,
                                                                content_type):
    running, _, _ = server
    headers = {"Content-Type": content_type,
               **(running.headers if path != "/api/auth/login" else {})}
    sock = _announce(running, method, path, headers, 2 * GiB)
    status, body, head = _answer(sock)  # not one byte of the 2 GiB sent
    assert status == 413 and body["error"] == "payload_too_large"
    assert body["detail"] == (f"content-length: {2 * GiB} bytes declared, more than the "
                              f"{JSON_MAX} bytes allowed for a request body "
                              "(settings.json_max_bytes)")
    assert b"connection: close" in head and _closed(sock)
    sock.close()


def test_who_may_call_is_decided_before_the_body_is_read(server):
    """A viewer's PATCH (multipart, 2 GiB announced) gets the route's own 403 at once, and
    the connection is closed rather than the body received."""
    running, _, viewer = server
    sock = _announce(running, "PATCH", "/api/decoders/dec-x/params/thumb_flex",
                     {"Content-Type": FORM, **viewer}, 2 * GiB)
    status, body, head = _answer(sock)
    assert status == 403
    assert body["detail"] == ("PATCH /api/decoders/dec-x/params/thumb_flex: needs the role "
                              "'clinician' or higher; account 'view' is a viewer")
    assert b"connection: close" in head and _closed(sock)
    sock.close()
    # Chunked, to the upload route: the same, before a byte.
    sock = _announce(running, "POST", "/api/sessions", {"Content-Type": FORM, **viewer}, None)
    status, body, _ = _answer(sock)
    assert status == 403 and body["detail"].startswith("POST /api/sessions: needs the role "
                                                       "'clinician'")
    assert _closed(sock)
    sock.close()
    # A small refused body is read and dropped: the connection serves the next request.
    with httpx.Client(base_url=running.url, headers=viewer, timeout=10) as page:
        r = page.patch("/api/decoders/dec-x/params/thumb_flex", json={"gain": {"pos": 1}})
        assert r.status_code == 403 and "connection" not in r.headers
        assert page.get("/api/auth/me").json()["username"] == "view"


def test_a_stranger_with_a_large_body_is_refused_and_disconnected(server):
    running, _, _ = server
    sock = _announce(running, "POST", "/api/sessions", {"Content-Type": FORM}, 2 * GiB)
    status, body, head = _answer(sock)
    assert status == 401 and body["detail"].startswith("/api/sessions: no token")
    assert b"connection: close" in head and _closed(sock)
    sock.close()


# -- streamed bodies -------------------------------------------------------------------------------
@pytest.mark.parametrize("path, first", [
    ("/api/auth/login", PART),
    ("/api/decoders/dec-x/params", PART),
])
def test_a_chunked_multipart_body_is_cut_off_at_the_limit(server, path, first):
    running, _, _ = server
    headers = {"Content-Type": FORM,
               **(running.headers if path != "/api/auth/login" else {})}
    sock = _announce(running, "POST" if "login" in path else "PUT", path, headers, None)
    sent = _stream_until_answered(sock, first, cap=256 * 1024**2)
    status, body, _ = _answer(sock)
    # Answered long before the client was done: what the server held is the limit.
    assert status == 413 and sent < 64 * 1024**2
    assert body["detail"].startswith(f"body: more than the {JSON_MAX} bytes allowed for a "
                                     "request body (settings.json_max_bytes); cut off after ")
    assert JSON_MAX < int(body["detail"].split("cut off after ")[1].split()[0]) <= sent
    sock.close()


def test_a_streamed_oversized_json_body_is_cut_off(server):
    _, client, _ = server

    def chunks():
        yield b'{"dofs": ['
        for _ in range(100):
            yield b"0," * 1000
        yield b"0]}"

    r = client.put("/api/decoders/dec-x/params", content=chunks(),
                   headers={"Content-Type": "application/json", "If-Match": "1"})
    assert r.status_code == 413 and f"{JSON_MAX} bytes allowed" in r.json()["detail"]


# -- what still passes -------------------------------------------------------------------------------
def test_bodies_under_the_limit_and_uploads_pass(server):
    running, client, _ = server
    r = client.put("/api/decoders/dec-x/params", json={"dofs": []},
                   headers={"If-Match": "1"})
    assert r.status_code == 404  # parsed and routed: no such decoder
    # An upload is not held to the JSON limit (it streams to disk under its own limit).
    r = client.post("/api/sessions", files={"file": ("s.npz", b"x" * 100_000)})
    assert r.status_code == 422 and "not a .npz" in r.json()["detail"]
    # Over the upload limit: the upload's own streaming limit answers.
    r = client.post("/api/sessions", files={"file": ("s.npz", b"x" * (UPLOAD_MAX + 1))})
    assert r.status_code == 413
    assert r.json()["detail"] == (f"file: the upload is larger than the {UPLOAD_MAX} bytes "
                                  "allowed (settings.upload_max_bytes)")
    # Declared far over it: refused before the body, naming the upload limit.
    conn = http.client.HTTPConnection("127.0.0.1", _port(running), timeout=10)
    conn.putrequest("POST", "/api/sessions")
    for key, value in {**running.headers, "Content-Type": FORM,
                       "Content-Length": str(2 * GiB)}.items():
        conn.putheader(key, value)
    conn.endheaders()
    response = conn.getresponse()
    detail = json.loads(response.read())["detail"]
    assert response.status == 413 and detail.startswith(f"content-length: {2 * GiB} bytes "
                                                        "declared, more than the ")
    assert f"{UPLOAD_MAX} bytes allowed for an upload (settings.upload_max_bytes)" in detail
    conn.close()
