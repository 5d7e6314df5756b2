"""`handtune demo` stores its session and decoder where the dashboard finds them, and
`handtune serve` reports a taken port in one line, before any sign-in address (issue 19 §4, §7)."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys

import httpx

from handtune.api import Settings
from handtune.api.server import port_problem, serve_in_thread
from handtune.cli import main


def test_demo_goes_into_the_store_the_server_opens(tmp_path, capsys):
    data = tmp_path / "sessions"
    assert main(["demo", "--data-dir", str(data), "--trials", "2", "--hold", "1",
                 "--participant", "demo P1"]) == 0
    out = capsys.readouterr().out
    assert "stored session ses-" in out and "decoder dec-" in out and "plain KF" in out
    settings = Settings(data_dir=data, port=0, job_executor="thread", live=False,
                        frontend_dir=None)
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=30
    ) as client:
        sessions = client.get("/api/sessions").json()
        decoders = client.get("/api/decoders").json()
    assert [s["source"] for s in sessions] == ["demo"]
    assert sessions[0]["participant"] == "demo P1"
    assert [d["session"] for d in decoders] == [sessions[0]["id"]]
    assert decoders[0]["params_version"] == 1


def test_a_taken_port_is_one_line_before_the_address(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert port_problem("127.0.0.1", port) is not None
        # outside make (``make test`` sets MAKELEVEL; the hint then names make's variable)
        env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS")}
        run = subprocess.run(
            [sys.executable, "-m", "handtune.cli", "serve", "--port", str(port),
             "--viser-port", "0", "--data-dir", str(tmp_path / "d")],
            check=False, capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 2
    assert run.stdout == ""  # no sign-in address was printed
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert f"port {port} on 127.0.0.1 is already in use" in lines[0]
    suggested = re.search(r"--port (\d+)", lines[0])  # a free port after it (test_cli_port_hint)
    assert suggested is not None and int(suggested.group(1)) > port, lines[0]
    assert not (tmp_path / "d" / "token").exists()  # nothing written either


def test_a_free_port_has_no_problem():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert port_problem("127.0.0.1", port) is None
