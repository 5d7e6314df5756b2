"""Release checks: a fresh clone comes up with the README's `make serve` alone, the scripted
tuning example runs green against a live server, and the Docker image starts the same entry
point the tests start."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(url: str, process: subprocess.Popen, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"server exited with {process.returncode}")
        try:
            response = httpx.get(f"{url}/api/health", timeout=2)
            if response.status_code == 200:
                return response.json()
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"{url}/api/health did not answer within {timeout_s} s")


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def test_readme_names_exactly_the_two_commands_and_ci_runs_the_test_one():
    readme = (ROOT / "README.md").read_text()
    assert "make serve" in readme and "make test" in readme
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line and not line.startswith("#") and not line.startswith(("set ", "cd "))]
    assert ci == ["make test"]


def test_docker_image_runs_the_serve_entry_point_with_a_health_check():
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    entry = json.loads(re.search(r"^ENTRYPOINT (.+)$", dockerfile, re.MULTILINE).group(1))
    command = json.loads(re.search(r"^CMD (.+)$", dockerfile, re.MULTILINE).group(1))
    assert entry == ["handtune", "serve"]
    from handtune.cli import build_parser

    args = build_parser().parse_args(entry[1:] + command)
    assert (args.host, args.port, args.viser_port, args.data_dir, args.demo) == (
        "0.0.0.0", 8000, 8080, "/data", True
    )
    assert "/api/health" in dockerfile and re.search(r"^USER (?!root)\w+", dockerfile, re.MULTILINE)
    # One port: the 3D hand is proxied under /viewer/ behind the sign-in (issue 15).
    assert 'VOLUME ["/data"]' in dockerfile and re.search(r"^EXPOSE 8000$", dockerfile, re.MULTILINE)
    compose = (ROOT / "docker" / "compose.yaml").read_text()
    assert re.findall(r'^\s+- "([^"]+)"', compose, re.MULTILINE)[:1] == ["127.0.0.1:8000:8000"]
    assert "8080" not in re.search(r"ports:\n((?:\s+- .*\n)+)", compose).group(1)
    # A non-editable install finds the dashboard only through HANDTUNE_FRONTEND_DIR.
    frontend = re.search(r"HANDTUNE_FRONTEND_DIR=(\S+)", dockerfile).group(1)
    assert re.search(r"^COPY frontend \./frontend$", dockerfile, re.MULTILINE) and frontend == "/app/frontend"
    assert re.search(r"^WORKDIR /app$", dockerfile, re.MULTILINE)


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    """`handtune serve --demo` in a subprocess, as a user starts it."""
    data = tmp_path_factory.mktemp("serve-data")
    port, viser_port = free_port(), free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "handtune.cli", "serve", "--demo", "--port", str(port),
         "--viser-port", str(viser_port), "--data-dir", str(data)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, process, 60)
        yield url, (data / "token").read_text().strip()
    finally:
        stop(process)


def test_scripted_tuning_example_runs_green(live_server):
    url, token = live_server
    result = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "scripted_tuning.py"), "--url", url,
         "--token", token],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "chain intact: True" in result.stdout
    assert re.search(r"thumb_flex threshold \+ -> [0-9.]+ \(version \d+\)", result.stdout)


def test_fresh_clone_serves_with_the_readme_command_alone(tmp_path):
    """Clone this checkout, run `make serve` in the clone (it makes its own virtual environment
    and installs from the package index), and wait for the demo server to answer."""
    if shutil.which("git") is None or shutil.which("make") is None:
        pytest.skip("git and make are needed to check a fresh clone")
    if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"],
                      capture_output=True, check=False).returncode != 0:
        pytest.skip("not a git checkout: nothing to clone")
    clone = tmp_path / "handtune"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    port, viser_port = free_port(), free_port()
    process = subprocess.Popen(
        ["make", "serve", f"PORT={port}", f"VISER_PORT={viser_port}"],
        cwd=clone, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, env={k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"},
    )
    try:
        health = wait_healthy(f"http://127.0.0.1:{port}", process, 600)
        assert health["status"] == "ok"
        # The counts need the token, which the server made in the clone's data directory.
        token = (clone / "sessions" / "token").read_text().strip()
        auth = {"Authorization": f"Bearer {token}"}
        health = httpx.get(f"http://127.0.0.1:{port}/api/health", headers=auth).json()
        deadline = time.monotonic() + 120  # the demo decoder trains in the background
        while health["decoders"] < 1 and time.monotonic() < deadline:
            time.sleep(1)
            health = httpx.get(f"http://127.0.0.1:{port}/api/health", headers=auth).json()
        assert health["sessions"] >= 1 and health["decoders"] >= 1
        assert (clone / ".venv" / "bin" / "handtune").exists()
        assert (clone / "sessions" / "token").exists()
    finally:
        stop(process)
