"""Crashes (issue 14): a server killed with ``kill -9`` takes its worker processes with it, and
the next start at once removes the dead server's temporary files (a lock tells a live store
from a dead one), while a live store's stay."""

from __future__ import annotations

import http.client
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from handtune.api.server import free_port
from handtune.store import Store

LAUNCH = """
import sys, uvicorn
from handtune.api import Settings, create_app
settings = Settings(data_dir=sys.argv[1], port=int(sys.argv[2]), live=False, frontend_dir=None,
                    job_workers=1, quick_workers=1)
uvicorn.run(create_app(settings), host="127.0.0.1", port=settings.port, log_level="warning")
"""


def _start(data: Path) -> tuple[subprocess.Popen, int]:
    port = free_port()
    process = subprocess.Popen([sys.executable, "-c", LAUNCH, str(data), str(port)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
            conn.request("GET", "/api/health")
            if conn.getresponse().status == 200:
                return process, port
        except OSError:
            time.sleep(0.1)
    process.kill()
    raise AssertionError(f"server did not start: {process.stderr.read().decode()[-2000:]}")


def _wait(predicate, what: str, limit_s: float = 30.0) -> None:
    deadline = time.monotonic() + limit_s
    while not predicate():
        assert time.monotonic() < deadline, f"{what} did not happen within {limit_s} s"
        time.sleep(0.05)


def _kill9(process: subprocess.Popen) -> None:
    os.kill(process.pid, signal.SIGKILL)
    process.wait(30)
    if process.stderr is not None:
        process.stderr.close()


@pytest.mark.skipif(sys.platform != "linux", reason="process ancestry as on the clinic server")
def test_worker_processes_die_with_a_killed_server(tmp_path):
    process, _ = _start(tmp_path / "data")
    try:
        server = psutil.Process(process.pid)
        _wait(lambda: len(server.children(recursive=True)) >= 2, "the worker pools starting")
        children = server.children(recursive=True)
        workers = [c for c in children if "multiprocessing" in " ".join(c.cmdline())]
        assert len(workers) >= 2, [c.cmdline() for c in children]
    finally:
        _kill9(process)  # no shutdown: the server cannot stop them itself
    _wait(lambda: not any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE
                          for c in children), "every worker process ending")
    assert [c.pid for c in children if psutil.pid_exists(c.pid)
            and psutil.Process(c.pid).status() != psutil.STATUS_ZOMBIE] == []


def test_a_restart_at_once_removes_a_dead_servers_temporary_files(tmp_path):
    data = tmp_path / "data"
    process, port = _start(data)
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    try:
        token = (data / "token").read_text().strip()
        sock.sendall((f"POST /api/sessions HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                      f"Authorization: Bearer {token}\r\n"
                      "Content-Type: multipart/form-data; boundary=b\r\n"
                      "Content-Length: 1000000\r\n\r\n--b\r\nContent-Disposition: form-data; "
                      'name="file"; filename="half.npz"\r\n\r\n').encode() + b"\0" * 5000)
        tmp = data / "tmp"
        _wait(lambda: any(p.suffix == ".upload" for p in tmp.iterdir()), "the upload arriving")
        partial = [p for p in tmp.iterdir() if p.suffix == ".upload"]
        locks = list((data / "instances").glob("*.lock"))
        assert len(locks) == 1 and partial[0].name.startswith(locks[0].stem + "-")
    finally:
        _kill9(process)
        sock.close()
    assert all(p.exists() for p in partial) and locks[0].exists()  # what the crash left
    assert time.time() - partial[0].stat().st_mtime < 60  # younger than the old age rule
    store = Store(data)  # the restart
    try:
        assert not any(p.exists() for p in partial) and not locks[0].exists()
        assert [p.name for p in tmp.iterdir()] == []
    finally:
        store.close()


def test_a_live_stores_temporary_files_stay(tmp_path):
    data = tmp_path / "data"
    first = Store(data)
    try:
        mine = first.tmp_path(".upload")
        mine.write_bytes(b"being received")
        second = Store(data)  # another store on the same directory, while the first lives
        try:
            assert mine.exists()
            assert second.db.instance_alive(first.db.instance)
            assert not second.db.instance_alive("00000000")
        finally:
            second.close()
    finally:
        first.close()
    assert not (data / "instances" / f"{first.db.instance}.lock").exists()  # a clean close
