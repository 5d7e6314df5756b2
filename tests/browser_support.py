"""Fixtures and helpers for the browser tests (``test_browser_*``): a real server in a
subprocess, Debian's headless chromium (``chromium``), a signed-in page, and the REST calls a
view's test uses to set up the state it needs (a session, a decoder, the live loop).

The server runs ``handtune.api.create_app`` under uvicorn on a free port with a temporary data
directory and the viser viewer on another free port, exactly as ``handtune serve`` would; the
browser is ``/usr/bin/chromium`` driven by Playwright (never ``playwright install``), one per
module (each test opens a fresh context and page). Import the fixtures into a test module
by name (``from browser_support import browser, ...``).

**One server or its own.** Starting a server (four processes importing the numeric libraries:
the API, two job workers, the live process) takes 10-30 s, so a module marked
``pytest.mark.shared_server`` shares one server and store with the other such modules of its
test process (an xdist worker runs whole modules, ``--dist loadfile``, one after the other);
a module without the mark has its own, with a fresh store (it needs an empty store, or it
breaks the store on purpose). A shared module must not depend on what others left: it creates
what it needs (:func:`ensure_decoder` gives the worker's trained decoder, the newest one, as
the page opens it), looks only at its own rows (never counts a whole list) and finds the store
as a fresh one would be: at its start and end the live loop, the signal monitor and a running
recording are stopped, and at its end the decoders it added are deleted and the parameters it
changed put back (:func:`_tidy`). Its accounts have names no other module uses.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from chromium import CHROMIUM, CHROMIUM_ARGS, launch_chromium
from handtune.decoder import effective_gains

REPO = Path(__file__).resolve().parents[1]
OUTPUT = Path(os.environ.get("HANDTUNE_TEST_OUTPUT", REPO / "test-output"))
SCREENSHOTS = OUTPUT / "screenshots"
TOKEN = "browser-test-token"
VIEWPORT = {"width": 1280, "height": 800}

# The demo participant every view's test works with: 13 movements x 2 trials, 3 s holds (what
# the Sessions test simulates through the page), trained with the Train view's defaults.
SIMULATE = {"preset": "amputee-emg", "seed": 0, "trials": 2, "hold_s": 3.0}
TRAIN = {"channels": 48, "seed": 0}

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


@contextmanager
def serve(data_dir: Path, log: Path) -> Iterator[LiveServer]:
    """``handtune``'s app under uvicorn in a subprocess, on free ports, storing in ``data_dir``
    and logging to ``log``, until the block ends (also used by bench/page.py)."""
    port, viser_port = free_port(), free_port()
    log.parent.mkdir(parents=True, exist_ok=True)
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


@pytest.fixture(scope="session")
def shared_live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """The server the ``shared_server`` modules of this test process share (see the module's
    docstring); started by the first of them."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    log = OUTPUT / f"browser-server-shared-{worker}.log"
    with serve(tmp_path_factory.mktemp("shared-store"), log) as server:
        yield server


@pytest.fixture(scope="module")
def live_server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    """The server (:func:`serve`) for one test module: with the mark ``shared_server`` the
    test process's shared one (tidied at the module's start and end, :func:`_tidy`), else its
    own with a fresh store."""
    if request.node.get_closest_marker("shared_server") is None:
        log = OUTPUT / f"browser-server-{request.module.__name__}.log"
        with serve(tmp_path_factory.mktemp("store"), log) as server:
            yield server
        return
    server = request.getfixturevalue("shared_live_server")
    with server.client() as client:
        found = _tidy(client, None)
    try:
        yield server
    finally:
        with server.client() as client:
            _tidy(client, found)


def _tidy(api: httpx.Client, found: dict[str, int] | None) -> dict[str, int]:
    """Nothing running: the live loop, a hand-matching task, a recording and the signal
    monitor stopped (waited for, with a deadline). With ``found`` (decoder id -> parameter
    version, as :func:`_tidy` returned it at the module's start) also the store as found: the
    decoders added since deleted, the parameters changed since put back (a new version equal
    to the one found). Returns the decoders and versions now."""
    stop_live(api)

    def recording() -> dict:
        r = api.get("/api/recordings/current")
        return (r.json() or {}) if r.status_code == 200 else {}

    row = recording()
    if row.get("id") and row.get("state") in ("running", "paused"):
        api.post(f"/api/recordings/{row['id']}/cancel", json={})
    wait_for(lambda: recording().get("state") not in ("running", "paused", "saving"), 60,
             "the recording finished")
    r = api.post("/api/signals/stop")
    assert r.status_code == 200, r.text
    wait_for(lambda: api.get("/api/live").json().get("state") not in ("running", "fault",
                                                                         "stopping"),
             30, "the live loop stopped")
    wait_for(lambda: api.get("/api/signals").json().get("state") != "running", 30,
             "the signal monitor stopped")
    decoders = {d["id"] for d in api.get("/api/decoders").json()}
    if found is not None:
        for did in decoders - set(found):
            r = api.delete(f"/api/decoders/{did}")
            assert r.status_code in (204, 404), r.text
        for did, version in found.items():
            if did not in decoders:
                continue
            params = api.get(f"/api/decoders/{did}/params").json()
            if params["version"] != version:
                r = api.post(f"/api/decoders/{did}/params/revert",
                             json={"version": version, "reason": "the test module's end"})
                assert r.status_code == 200, r.text
    return {d["id"]: api.get(f"/api/decoders/{d['id']}/params").json()["version"]
            for d in api.get("/api/decoders").json()}


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """Headless Debian chromium through Playwright, one for the module (each test opens its
    own context, :func:`open_dashboard`); skips when either is missing. Module-scoped, not one
    for the test process: while Playwright's sync API is started the thread's asyncio loop is
    marked running, and a later module's ``asyncio.run`` would refuse to start."""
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


@pytest.fixture()
def api(live_server: LiveServer) -> Iterator[httpx.Client]:
    with live_server.client() as client:
        yield client


# -- the page ------------------------------------------------------------------------------------
@dataclass
class Dashboard:
    """A signed-in page and the uncaught errors it raised."""

    page: Any
    errors: list[str] = field(default_factory=list)

    def check_no_errors(self) -> None:
        assert self.errors == [], f"uncaught errors in the page: {self.errors}"


@contextmanager
def open_dashboard(browser, server: LiveServer, viewport: dict | None = None,
                   path: str = "/") -> Iterator[Dashboard]:
    """A fresh browser context opened with the token (the server sets the cookie and the page
    drops the token from the address bar), ready (``body[data-ready='1']``)."""
    context = browser.new_context(viewport=viewport or VIEWPORT)
    try:
        page = context.new_page()
        page.set_default_timeout(30_000)
        dashboard = Dashboard(page)
        page.on("pageerror", lambda err: dashboard.errors.append(str(err)))
        separator = "&" if "?" in path else "?"
        page.goto(f"{server.url}{path}{separator}token={server.token}")
        page.wait_for_selector("body[data-ready='1']")
        yield dashboard
    finally:
        context.close()


@pytest.fixture()
def dashboard(browser, live_server: LiveServer) -> Iterator[Dashboard]:
    """The dashboard at 1280 x 800, signed in; the test calls ``check_no_errors()`` last."""
    with open_dashboard(browser, live_server) as d:
        yield d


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


def frame_image(page):
    """The viser viewer's iframe as an RGB image."""
    from PIL import Image

    return Image.open(io.BytesIO(page.locator("#viewer-frame").screenshot())).convert("RGB")


UNLABELLED = """() => Array.from(document.querySelectorAll("input, select, textarea, button"))
  .filter((el) => el.type !== "hidden")
  .filter((el) => !(el.labels && el.labels.length) && !el.getAttribute("aria-label")
    && !el.getAttribute("aria-labelledby") && !(el.tagName === "BUTTON" && el.textContent.trim()))
  .map((el) => el.outerHTML.slice(0, 120))"""


# -- waiting -------------------------------------------------------------------------------------
def wait_for(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.1):
    """``predicate()``'s first truthy value; fails naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_job(api: httpx.Client, job_id: str, timeout: float = 120.0) -> dict:
    """The job once it is done; fails with its row when it failed or did not finish."""
    def finished():
        job = api.get(f"/api/jobs/{job_id}").json()
        return job if job["state"] in ("done", "failed") else None

    job = wait_for(finished, timeout, f"job {job_id} to finish", interval=0.2)
    assert job["state"] == "done", job
    return job


# -- state through the API -----------------------------------------------------------------------
def simulate_session(api: httpx.Client, **changes) -> dict:
    """A simulated session (:data:`SIMULATE`) stored through ``POST /api/sessions/simulate``."""
    r = api.post("/api/sessions/simulate", json={**SIMULATE, **changes})
    assert r.status_code == 201, r.text
    return r.json()


def _simulated(session: dict) -> bool:
    """Whether a stored session was simulated (its simulator is then the participant of a
    live loop or task on its decoders)."""
    return bool((session.get("meta") or {}).get("generator"))


def ensure_session(api: httpx.Client) -> dict:
    """The store's first simulated session, simulated when there is none (a worker's store
    also holds what other test files uploaded or recorded there before)."""
    sessions = [s for s in api.get("/api/sessions").json() if _simulated(s)]
    return sessions[0] if sessions else simulate_session(api)


def train_decoder(api: httpx.Client, session_id: str, **changes) -> dict:
    """A decoder trained on the session through the API (:data:`TRAIN`), its row."""
    r = api.post(f"/api/sessions/{session_id}/decoders", json={**TRAIN, **changes})
    assert r.status_code == 202, r.text
    job = wait_job(api, r.json()["id"])
    return api.get(f"/api/decoders/{job['result']['decoder']}").json()


def ensure_decoder(api: httpx.Client) -> dict:
    """The newest decoder (the one the page opens on), trained when there is none."""
    decoders = api.get("/api/decoders").json()
    return decoders[-1] if decoders else train_decoder(api, ensure_session(api)["id"])


def ensure_simulated_decoder(api: httpx.Client) -> dict:
    """The newest decoder (the one the page opens on) when it was trained on a simulated
    session (a virtual task's participant is that session's simulator), else a new one
    trained on a new simulated session, then the newest: which decoders a worker's store
    holds depends on which test files ran there before."""
    decoders = api.get("/api/decoders").json()
    if decoders and decoders[-1]["session"] is not None and _simulated(
            api.get(f"/api/sessions/{decoders[-1]['session']}").json()):
        return decoders[-1]
    return train_decoder(api, ensure_session(api)["id"])


def start_live(api: httpx.Client, decoder_id: str) -> dict:
    """The closed-loop simulated participant on this decoder (as the dock starts it)."""
    r = api.post("/api/live/start", json={"decoder": decoder_id, "source": {"kind": "simulator"}})
    assert r.status_code == 200, r.text
    return r.json()


def stop_live(api: httpx.Client) -> None:
    """Stop the live loop when it runs (the hand ramps to rest first)."""
    if api.get("/api/live").json().get("state") in ("running", "fault"):
        r = api.post("/api/live/stop")
        assert r.status_code == 200, r.text


def ticks(server: LiveServer, seconds: float, limit: int = 400) -> list[dict]:
    """The live stream's ticks for ``seconds`` (a fresh WebSocket, as the page connects)."""
    from websockets.sync.client import connect

    url = server.url.replace("http://", "ws://") + f"/api/live/ws?token={server.token}"
    out: list[dict] = []
    deadline = time.monotonic() + seconds
    with connect(url, open_timeout=10) as ws:
        while time.monotonic() < deadline and len(out) < limit:
            try:
                message = json.loads(ws.recv(timeout=max(0.05, deadline - time.monotonic())))
            except TimeoutError:
                break
            if isinstance(message, dict) and isinstance(message.get("output"), list):
                out.append(message)
    return out


def arrays(params: dict) -> tuple[np.ndarray, np.ndarray]:
    """(thresholds, effective gains), each (D, 2), of an API parameter set."""
    dofs = params["dofs"]
    thresholds = np.array([[d["threshold"]["pos"], d["threshold"]["neg"]] for d in dofs])
    gains = np.array([[d["gain"]["pos"], d["gain"]["neg"]] for d in dofs])
    enabled = np.array([d["enabled"] for d in dofs])
    return thresholds, effective_gains(gains, enabled)


def give_reason(page, reason: str | None = None) -> str:
    """Answer the page's "reason for the change" dialog (recorded in the audit log): keep its
    prefilled reason or type ``reason``, then Go ahead. Returns the reason given."""
    from playwright.sync_api import expect

    dialog = page.locator("#reason-dialog")
    expect(dialog).to_be_visible()
    field = page.locator("#reason-input")
    if reason is not None:
        field.fill(reason)
    given = field.input_value().strip()
    assert given, "the reason dialog has no reason"
    page.click("#reason-ok")
    expect(dialog).to_be_hidden()
    return given


__all__ = [
    "CHROMIUM",
    "CHROMIUM_ARGS",
    "SIMULATE",
    "TRAIN",
    "UNLABELLED",
    "VIEWPORT",
    "Dashboard",
    "LiveServer",
    "api",
    "arrays",
    "browser",
    "dashboard",
    "ensure_decoder",
    "ensure_session",
    "ensure_simulated_decoder",
    "frame_image",
    "free_port",
    "give_reason",
    "launch_chromium",
    "live_server",
    "open_dashboard",
    "screenshot",
    "serve",
    "shared_live_server",
    "simulate_session",
    "start_live",
    "stop_live",
    "ticks",
    "train_decoder",
    "wait_for",
    "wait_job",
]
