"""Hostile requests that are not files (issue 30, items 2 and 4), for ``bench/hostile.py``.

- **Bodies**: 2 GiB streamed from a generator (never allocated here) to several routes, with
  and without credentials, declared (``Content-Length``) or chunked: the answer, how much the
  client had sent when it came, and how much the server's peak resident memory grew.
- **Sign-in race**: 200 wrong passwords in parallel (threads, released at once by a barrier)
  for one account, then its right password; and 200 for 200 unknown names from one address.
  Every 401 is one Argon2id verification (the only answers that ran one); the server's CPU
  time says the same.

    .venv/bin/python bench/hostile.py --only-requests
"""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

MiB = 1024**2
GiB = 1024**3
CHUNK = b"\0" * MiB  # every chunk of a 2 GiB body is this one object


# -- the client ----------------------------------------------------------------------------------
def multipart(total: int) -> Iterator[bytes]:
    """A multipart body of ``total`` bytes: one part ``file`` of zeros (no closing boundary:
    nothing should ever read that far)."""
    head = (b'--b\r\nContent-Disposition: form-data; name="file"; filename="x.npz"\r\n'
            b"Content-Type: application/octet-stream\r\n\r\n")
    yield head
    yield from zeros(total - len(head))


def zeros(total: int) -> Iterator[bytes]:
    sent = 0
    while sent < total:
        n = min(len(CHUNK), total - sent)
        yield CHUNK if n == len(CHUNK) else CHUNK[:n]
        sent += n


def hostile_body(port: int, method: str, path: str, headers: dict[str, str],
                 body: Iterator[bytes], *, chunked: bool, length: int) -> dict[str, Any]:
    """Send ``body`` in one thread, read the answer in another: ``{"status", "detail",
    "sent", "seconds"}``, ``sent`` the bytes the client had sent when the answer (or the
    server's close) came."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=600)
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{port}",
             *(f"{k}: {v}" for k, v in headers.items())]
    lines.append("Transfer-Encoding: chunked" if chunked else f"Content-Length: {length}")
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
    state = {"sent": 0, "stop": False}
    started = time.perf_counter()

    def send() -> None:
        try:
            for chunk in body:
                if state["stop"]:
                    return
                if chunked:
                    sock.sendall(f"{len(chunk):x}\r\n".encode())
                sock.sendall(chunk)
                if chunked:
                    sock.sendall(b"\r\n")
                state["sent"] += len(chunk)
            if chunked:
                sock.sendall(b"0\r\n\r\n")
        except OSError:  # the server answered and closed: the rest is not wanted
            pass

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    data = b""
    try:
        while True:
            piece = sock.recv(65536)
            if not piece:
                break
            data += piece
            head, sep, rest = data.partition(b"\r\n\r\n")
            if sep:
                length_line = [h for h in head.split(b"\r\n") if h.lower().startswith(
                    b"content-length:")]
                if length_line and len(rest) >= int(length_line[0].split(b":")[1]):
                    break
    except OSError:
        pass
    sent, seconds = state["sent"], time.perf_counter() - started
    state["stop"] = True
    sock.close()
    sender.join(60)
    head, _, rest = data.partition(b"\r\n\r\n")
    if not head:
        return {"status": "-", "detail": "connection closed without an answer", "sent": sent,
                "seconds": seconds}
    try:
        detail = json.loads(rest).get("detail", "")
    except ValueError:
        detail = rest[:80].decode("latin-1")
    return {"status": int(head.split()[1]), "detail": detail, "sent": sent, "seconds": seconds}


def call(port: int, method: str, path: str, body: Any = None,
         headers: dict[str, str] | None = None) -> tuple[int, dict, http.client.HTTPResponse]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    data = None if body is None else json.dumps(body).encode()
    conn.request(method, path, body=data, headers={
        **({"Content-Type": "application/json"} if data is not None else {}),
        **(headers or {})})
    response = conn.getresponse()
    answer = json.loads(response.read() or b"{}")
    conn.close()
    return response.status, answer, response


# -- the cases -----------------------------------------------------------------------------------
def _viewer(server: Any) -> dict[str, str]:
    """A viewer account signed in: its session cookie and the page's Origin."""
    port, admin = server.port, {"Authorization": f"Bearer {server.token}"}
    status, _, _ = call(port, "POST", "/api/users", {
        "username": "bench-viewer", "role": "viewer", "password": "bench viewer pass"}, admin)
    assert status in (201, 409), status
    status, _, response = call(port, "POST", "/api/auth/login", {
        "username": "bench-viewer", "password": "bench viewer pass"})
    assert status == 200, status
    cookie = response.headers["set-cookie"].split(";", 1)[0]
    return {"Cookie": cookie, "Origin": f"http://127.0.0.1:{port}"}


def body_cases(start: Callable[[], Any], size: int = 2 * GiB) -> list[dict[str, Any]]:
    """Each case's answer and how much the server's memory grew over its idle resident size
    (``start``: a fresh :class:`hostile.Server`; a new one whenever a case left memory
    behind, so that each case is measured from idle)."""
    admin = {"Authorization": "Bearer {token}"}
    viewer = {"Cookie": "{cookie}", "Origin": "{origin}"}
    form = {"Content-Type": "multipart/form-data; boundary=b"}
    as_json = {"Content-Type": "application/json"}
    params = "/api/decoders/dec-x/params"
    cases: list[tuple[str, str, str, dict[str, str], Callable[[], Iterator[bytes]], bool]] = [
        ("sign-in, multipart, declared", "POST", "/api/auth/login", form,
         lambda: multipart(size), False),
        ("sign-in, multipart, chunked", "POST", "/api/auth/login", form,
         lambda: multipart(size), True),
        ("sign-in, JSON, chunked", "POST", "/api/auth/login", as_json, lambda: zeros(size),
         True),
        ("health, chunked", "POST", "/api/health", as_json, lambda: zeros(size), True),
        ("the page (/), multipart, chunked", "POST", "/", form, lambda: multipart(size), True),
        ("PATCH params, no credentials, multipart", "PATCH", f"{params}/thumb_flex", form,
         lambda: multipart(size), True),
        ("PATCH params, viewer, multipart, declared", "PATCH", f"{params}/thumb_flex",
         {**form, **viewer}, lambda: multipart(size), False),
        ("PATCH params, viewer, multipart, chunked", "PATCH", f"{params}/thumb_flex",
         {**form, **viewer}, lambda: multipart(size), True),
        ("upload, no credentials, declared", "POST", "/api/sessions", form,
         lambda: multipart(size), False),
        ("upload, viewer, chunked", "POST", "/api/sessions", {**form, **viewer},
         lambda: multipart(size), True),
        ("PUT params, admin, multipart, chunked", "PUT", params,
         {**form, **admin, "If-Match": "1"}, lambda: multipart(size), True),
        ("decoder import, admin, chunked", "POST", "/api/decoders/import", {**as_json, **admin},
         lambda: zeros(size), True),
        ("upload, admin, chunked (streams to disk)", "POST", "/api/sessions",
         {**form, **admin}, lambda: multipart(size), True),
    ]
    rows = []
    server, idle, names = None, 0.0, {}
    try:
        for name, method, path, headers, body, chunked in cases:
            if server is None or server.ps.memory_info().rss / MiB > idle + 64:
                if server is not None:
                    server.stop()
                server = start()
                names = {"token": server.token, **dict(zip(
                    ("cookie", "origin"), _viewer(server).values(), strict=True))}
                idle = server.ps.memory_info().rss / MiB
            server.reset_peaks()
            answer = hostile_body(server.port, method, path,
                                  {k: v.format(**names) for k, v in headers.items()}, body(),
                                  chunked=chunked, length=size)
            peak, _ = server.peaks()
            rows.append({"case": f"{size / GiB:g} GiB body: {name}", **answer,
                         "grew": max(0.0, peak - idle), "peak": peak})
            print(table(rows[-1:])[-1], flush=True)
    finally:
        if server is not None:
            server.stop()
    return rows


def _burst(port: int, bodies: list[dict[str, str]], address: str, last_after_s: float
           ) -> list[int]:
    """Sign-ins with ``bodies`` at once (threads behind a barrier; the last one
    ``last_after_s`` later) from ``address``: their statuses, in order."""
    barrier = threading.Barrier(len(bodies))
    statuses = [0] * len(bodies)

    def attempt(i: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=600)
        conn.connect()
        barrier.wait()
        if i == len(bodies) - 1 and last_after_s:
            time.sleep(last_after_s)  # last: after the others have gone out
        conn.request("POST", "/api/auth/login", body=json.dumps(bodies[i]), headers={
            "Content-Type": "application/json", "X-Forwarded-For": address})
        statuses[i] = conn.getresponse().status
        conn.close()

    threads = [threading.Thread(target=attempt, args=(i,)) for i in range(len(bodies))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return statuses


def sign_in_race(server: Any, attempts: int = 200) -> list[dict[str, Any]]:
    """199 wrong passwords at once for one account and its right one 20 ms after them (the
    issue's case), then the right one again once every answer is in; then 200 unknown names
    at once from one address. Every 401, and a 200 among them, ran one Argon2id check."""
    port, admin = server.port, {"Authorization": f"Bearer {server.token}"}
    right = {"username": "bench-racer", "password": "the right one 1"}
    status, _, _ = call(port, "POST", "/api/users", {**right, "role": "viewer"}, admin)
    assert status in (201, 409), status
    wrong = [{"username": "bench-racer", "password": f"wrong guess {i}"}
             for i in range(attempts - 1)]
    unknown = [{"username": f"nobody{i}", "password": "wrong guess"} for i in range(attempts)]
    rows = []
    for name, bodies, address in (
            (f"{attempts - 1} wrong passwords at once for one account, the right one last",
             [*wrong, right], "10.30.0.1"),
            (f"{attempts} unknown names at once from one address", unknown, "10.30.0.2")):
        before = server.ps.memory_info().rss / MiB
        cpu = sum(server.ps.cpu_times()[:2])
        server.reset_peaks()
        started = time.perf_counter()
        statuses = _burst(port, bodies, address, 0.02 if bodies[-1] is right else 0.0)
        seconds = time.perf_counter() - started
        peak, _ = server.peaks()
        runs = statuses.count(401) + statuses.count(200)
        counts = Counter(statuses[:-1] if bodies[-1] is right else statuses)
        detail = ", ".join(f"{n} x {s}" for s, n in sorted(counts.items()))
        if bodies[-1] is right:
            again, _, _ = call(port, "POST", "/api/auth/login", right,
                               {"X-Forwarded-For": "10.30.0.9"})
            detail += (f"; the right one last: {statuses[-1]}; the right one after them "
                       f"(another address): {again}")
        rows.append({"case": name, "status": "", "detail": f"{detail}; Argon2id runs: {runs}",
                     "sent": 0, "seconds": seconds, "grew": max(0.0, peak - before),
                     "peak": peak, "cpu": sum(server.ps.cpu_times()[:2]) - cpu})
    return rows


def table(rows: list[dict[str, Any]]) -> list[str]:
    lines = [("| case | answer | client had sent (MiB) | time (s) | server peak RSS (MiB) | "
              "grew by (MiB) |"), "|---|---|---|---|---|---|"]
    for r in rows:
        detail = str(r["detail"]).replace("|", "/")
        if len(detail) > 110 and "cpu" not in r:
            detail = detail[:107] + "..."
        cpu = f"; server CPU {r['cpu']:.1f} s" if "cpu" in r else ""
        lines.append(f"| {r['case']} | {r['status']} {detail}{cpu} | {r['sent'] / MiB:.0f} | "
                     f"{r['seconds']:.2f} | {r['peak']:.0f} | {r['grew']:.0f} |")
    return lines
