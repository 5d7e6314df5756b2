"""The taken-port hint of ``handtune serve`` (issue 27 item 7): the port it suggests is free and
not the other option's port (``--port 8765 --viser-port 8766`` with 8765 taken suggested 8766),
and under make it names the Makefile's variable (``make serve PORT=…``), not the option."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from contextlib import ExitStack

from handtune.api.server import port_problem


def _listening_pair(stack: ExitStack) -> int:
    """A port P that is taken (listening) with P + 1 free."""
    for _ in range(200):
        busy = stack.enter_context(socket.socket())
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        if port < 65534 and port_problem("127.0.0.1", port + 1) is None:
            busy.listen()
            return port
    raise AssertionError("no port with a free neighbour")


def _serve(port: int, viser_port: int, data_dir, make: bool) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS")}
    if make:
        env["MAKELEVEL"] = "1"
    run = subprocess.run(
        [sys.executable, "-m", "handtune.cli", "serve", "--port", str(port),
         "--viser-port", str(viser_port), "--data-dir", str(data_dir)],
        check=False, capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 2 and run.stdout == "", (run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert not (data_dir / "token").exists()
    return lines[0]


def test_the_suggested_port_is_free_and_not_the_viewers(tmp_path):
    with ExitStack() as stack:
        port = _listening_pair(stack)
        line = _serve(port, port + 1, tmp_path / "d", make=False)
        assert f"port {port} on 127.0.0.1 is already in use" in line
        suggested = int(re.search(r"e\.g\. --port (\d+)", line).group(1))
        assert suggested not in (port, port + 1) and suggested > port
        assert port_problem("127.0.0.1", suggested) is None


def test_under_make_the_hint_names_the_makefile_variable(tmp_path):
    with ExitStack() as stack:
        port = _listening_pair(stack)
        line = _serve(port, port + 1, tmp_path / "d", make=True)
        assert f"port {port} on 127.0.0.1 is already in use" in line
        suggested = int(re.search(r"e\.g\. make serve PORT=(\d+)$", line).group(1))
        assert suggested not in (port, port + 1)
        assert "--port" not in line
        # the viewer's port taken: its own variable
        with socket.socket() as free:
            free.bind(("127.0.0.1", 0))
            web = free.getsockname()[1]
        line = _serve(web, port, tmp_path / "d", make=True)
        assert f"port {port} on 127.0.0.1 is already in use" in line
        viewer = int(re.search(r"e\.g\. make serve VISER_PORT=(\d+)$", line).group(1))
        assert viewer not in (port, web) and "--viser-port" not in line
