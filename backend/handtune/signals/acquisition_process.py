"""The signal monitor and the recordings in a process of their own, beside the live process.

Monitoring and recording 32 EMG channels at 2 kHz and 96 neural electrodes at 30 kHz keeps a
Python thread busy about a seventh of the time, mostly between numpy calls, holding the
interpreter lock: in the live process the 30 Hz loop then waited for it (measured with
bench/recording.py: 12 to 68 late and up to 26 dropped ticks in 600, against none alone; none
with the acquisition in its own process). So the live
process runs :class:`~.acquisition.SignalService` in a child process (:class:`AcquisitionProcess`)
and keeps only what must stay with it: the viser hand, which shows each cue the child sends
back. Calls and answers are plain picklable values over a local socket
(:mod:`multiprocessing.connection`, authenticated), each answered in a thread of its own
(:mod:`handtune.calls`: a status call never waits behind a stream lookup); a refusal comes back as a
:class:`~.acquisition.Refusal` with its status.

The child is a plain subprocess (a daemonic process may not start multiprocessing children):
it ends when the live process closes the connection or disappears, cancelling what it
records (a recording is stored only when it completes).
"""

from __future__ import annotations

import logging
import secrets
import subprocess
import sys
import tempfile
import threading
from collections.abc import Mapping
from multiprocessing.connection import Client, Listener
from pathlib import Path
from typing import Any

from ..calls import CallClient, serve
from ..errors import Refused
from ..evaluate.metrics import HOLD_WINDOW

log = logging.getLogger(__name__)

START_TIMEOUT_S = 60.0
CALLS = frozenset({"start", "stop", "status", "levels", "traces", "exclude", "record",
                   "recording", "recordings", "recording_result", "command", "live_view",
                   "busy"})


class _CuePipe:
    """The child's viewer: each cue goes back to the live process's hand."""

    def __init__(self, conn: Any):
        self.conn = conn
        self._lock = threading.Lock()

    def show(self, values: Mapping[str, float], target: Any, window: float) -> None:
        with self._lock:
            try:
                self.conn.send(dict(values))
            except (BrokenPipeError, OSError, EOFError):
                pass


def child_main() -> None:
    """The acquisition process: connect back, serve calls until the connection closes."""
    address, key = sys.stdin.readline().split()
    commands = Client(address, family="AF_UNIX", authkey=bytes.fromhex(key))
    cues = Client(address, family="AF_UNIX", authkey=bytes.fromhex(key))
    logging.basicConfig(level=logging.WARNING)
    from .acquisition import SignalService

    service = SignalService(_CuePipe(cues), window=float(commands.recv()))

    def handle(name: str, *args: Any, **kwargs: Any) -> Any:
        if name not in CALLS:
            raise Refused(500, f"acquisition: no call {name!r}")
        return getattr(service, name)(*args, **kwargs)

    commands.send(("ready", None))
    try:
        serve(commands, handle, name="acquisition")  # each call in a thread of its own
    finally:
        service.shutdown()


class AcquisitionProcess:
    """The live process's handle on the acquisition process (started on first use): the
    :class:`~.acquisition.SignalService` calls, forwarded.

    Args:
        viewer: the viser hand the cue is shown on (None: nowhere).
        window: its feedback window.
    """

    def __init__(self, viewer: Any = None, *, window: float = HOLD_WINDOW):
        self.viewer = viewer
        self.window = window
        self._lock = threading.Lock()  # the start and the shutdown; calls never take it
        self._conn: CallClient | None = None
        self._proc: subprocess.Popen | None = None
        self._dir: tempfile.TemporaryDirectory | None = None
        self._reader: threading.Thread | None = None

    def _start(self) -> None:
        from .acquisition import Refusal

        self._dir = tempfile.TemporaryDirectory(prefix="handtune-acq-")
        address = str(Path(self._dir.name) / "socket")
        key = secrets.token_bytes(32)
        listener = Listener(address, family="AF_UNIX", authkey=key)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c",
                 "from handtune.signals.acquisition_process import child_main; child_main()"],
                stdin=subprocess.PIPE, text=True)
            assert proc.stdin is not None
            proc.stdin.write(f"{address} {key.hex()}\n")  # never on the command line
            proc.stdin.flush()
            accepted: list[Any] = []

            def accept() -> None:
                try:
                    accepted.extend((listener.accept(), listener.accept()))
                except OSError:  # closed below: the child never came
                    pass

            waiter = threading.Thread(target=accept, daemon=True)
            waiter.start()
            waiter.join(START_TIMEOUT_S)
            if len(accepted) != 2:
                proc.kill()
                raise Refusal(503, "acquisition process: it did not start within "
                                   f"{START_TIMEOUT_S:g} s")
            commands, cues = accepted
        finally:
            listener.close()
        commands.send(self.window)
        if not commands.poll(START_TIMEOUT_S) or commands.recv()[0] != "ready":
            proc.kill()
            raise Refusal(503, "acquisition process: not ready")
        self._conn = CallClient(commands, name="acquisition process", refusal=Refusal)
        self._proc = proc
        self._reader = threading.Thread(target=self._show_cues, args=(cues,), daemon=True,
                                        name="handtune-acquire-cues")
        self._reader.start()

    def _show_cues(self, cues: Any) -> None:
        while True:
            try:
                values = cues.recv()
            except (EOFError, OSError):
                return
            if self.viewer is not None:
                try:
                    self.viewer.show(values, None, self.window)
                except Exception:
                    log.debug("viewer show failed", exc_info=True)

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        conn = self._conn
        if conn is None or conn.closed:
            with self._lock:  # started on first use (a second caller waits for that start)
                if self._conn is None or self._conn.closed:
                    self._start()
                conn = self._conn
        return conn.call(name, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        if name in CALLS:
            return lambda *args, **kwargs: self._call(name, *args, **kwargs)
        raise AttributeError(name)

    @property
    def started(self) -> bool:
        return self._conn is not None

    def busy(self) -> str | None:
        conn = self._conn
        return conn.call("busy") if conn is not None and not conn.closed else None

    def shutdown(self) -> None:
        with self._lock:
            conn, proc, self._conn = self._conn, self._proc, None
            if conn is not None:
                conn.end()
        if proc is not None:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None
