"""Fixtures for the browser tests: a real server in a subprocess and Debian's headless chromium.

The server runs ``handtune.api.create_app`` under uvicorn on a free port with a temporary data
directory and the viser viewer on another free port, exactly as ``handtune serve`` would; the
browser is ``/usr/bin/chromium`` driven by Playwright (never ``playwright install``).
Import the fixtures into a test module with ``from browser_support import *``.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from handtune.browser import CHROMIUM, launch_chromium

REPO = Path(__file__).resolve().parents[1]
OUTPUT = Path(os.environ.get("HANDTUNE_TEST_OUTPUT", REPO / "test-output"))
SCREENSHOTS = OUTPUT / "screenshots"
TOKEN = "browser-test-token"

_SERVER = textwrap.dedent(
    """
    import sys
    import uvicorn
    from handtune.api import Settings, create_app

    data_dir, port, viser_port, token = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    settings = Settings(data_dir=data_dir, host="127.0.0.1", port=port, viser_port=viser_port,
                        token=token, job_workers=1)
    uvicorn.run(create_app(settings), host="127.0.0.1", port=port, log_level="warning")
    """
)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class LiveServer:
    url: str
    token: str
    viser_port: int
    data_dir: Path
    log: Path

    def client(self) -> httpx.Client:
        """An API client with the bearer token (what a script would use)."""
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {self.token}"}, timeout=30
        )


def _wait_healthy(url: str, proc: subprocess.Popen, log: Path, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}:\n{log.read_text()[-4000:]}")
        try:
            if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"server not healthy after {timeout} s:\n{log.read_text()[-4000:]}")


@pytest.fixture(scope="module")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """``handtune``'s app under uvicorn in a subprocess, on free ports, with a fresh store."""
    data_dir = tmp_path_factory.mktemp("store")
    port, viser_port = free_port(), free_port()
    OUTPUT.mkdir(parents=True, exist_ok=True)
    log = OUTPUT / "browser-server.log"
    env = {**os.environ, "PYTHONWARNINGS": "ignore::DeprecationWarning"}
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-c", _SERVER, str(data_dir), str(port), str(viser_port), TOKEN],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=REPO,
        )
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_healthy(url, proc, log)
        yield LiveServer(url, TOKEN, viser_port, data_dir, log)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """Headless Debian chromium through Playwright; skips when either is missing."""
    if not CHROMIUM.exists():
        pytest.skip(
            f"{CHROMIUM} not found: install Debian's chromium (scripts/install-chromium.sh, "
            "run by .ci/run) to run the browser tests"
        )
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as p:
        b = launch_chromium(p)
        try:
            yield b
        finally:
            b.close()


def screenshot(page, name: str, *, docs: bool = False, **kwargs) -> Path:
    """Save a screenshot under the test output; with ``docs`` and ``HANDTUNE_DOCS_SCREENSHOTS=1``
    also into docs/screenshots (so a normal run leaves the work tree alone)."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    started = time.monotonic()
    page.screenshot(path=str(path), **kwargs)
    print(f"screenshot {name}: {time.monotonic() - started:.1f} s")
    if docs and os.environ.get("HANDTUNE_DOCS_SCREENSHOTS") == "1":
        target = REPO / "docs" / "screenshots"
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, target / path.name)
    return path


__all__ = ["CHROMIUM", "LiveServer", "browser", "free_port", "live_server", "screenshot"]
