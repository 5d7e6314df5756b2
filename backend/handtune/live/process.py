"""The live loop and the viser hand in a process of their own.

In the server's process the loop thread shares one interpreter lock with every request: parsing
a large body, serialising a long answer or unpickling a job's result holds it for tens of
milliseconds, and the 30 Hz loop misses its slots (measured: 245 dropped ticks in 13 s under
``bench/hammer.py``). Here the loop runs in a child process with its own interpreter, at
real-time priority where allowed; the server talks to it through a pipe.

:class:`LiveProcess` offers the calls of :class:`~handtune.live.LiveService` that
:class:`~handtune.live.LiveBridge` makes (``start_spec``, ``stop``, ``resume``, ``status``,
``params_changed``, ``in_use``, ``start_task_spec``, ``task``, ``top_speed``,
``running_decoder``, ``shutdown``, and the signal monitor's and recordings' calls of
:mod:`handtune.signals.signal_calls`) and a local :class:`~handtune.live.sinks.Broadcaster` fed
by the child's ticks, so the WebSocket code does not know where the loop runs. Arguments are
plain picklable values: file paths, source specs (:mod:`.specs`), :class:`LiveParams`. Calls
never queue behind one another (:mod:`handtune.calls`): the stop answers while a start waits for its
stream.

If the server dies, the child sees its pipe close, ramps the hand to rest and exits.
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
from typing import Any

from ..calls import CallClient, serve
from ..signals.signal_calls import SIGNAL_CALLS, SignalProcessCalls
from .control import LiveParams
from .safety import SafetyConfig
from .service import LiveError, LiveService
from .sinks import Broadcaster
from .tick import Tick

log = logging.getLogger(__name__)

START_TIMEOUT_S = 60.0  # importing numpy, viser and starting its server
CALLS = frozenset({"start_spec", "stop", "resume", "status", "params_changed", "in_use",
                   "start_task_spec", "task", "top_speed", "running_decoder", "shutdown",
                   *SIGNAL_CALLS})  # the signal monitor and recordings (signals/signal_calls.py)


class _TickPipe:
    """The child's broadcaster: each tick's JSON goes to the parent through a pipe."""

    def __init__(self, conn: Any):
        self.conn = conn
        self.n_clients = 0  # the parent counts its own WebSocket clients

    def emit(self, tick: Tick) -> None:
        try:
            self.conn.send_bytes(tick.to_json().encode())
        except (BrokenPipeError, OSError):  # the parent is gone; the command pipe says so
            pass


def _child(commands: Any, ticks: Any, viewer_host: str | None, viewer_port: int | None,
           safety: SafetyConfig | None) -> None:
    """The live process: the viewer, a LiveService, and the server's calls, each answered in a
    thread of its own (:mod:`handtune.calls`) so that the stop never waits behind a long call."""
    logging.basicConfig(level=logging.WARNING)
    viewer = None
    try:
        if viewer_port is not None:
            from ..viewer import Viewer

            viewer = Viewer.start(viewer_host or "127.0.0.1", viewer_port)
    except Exception as exc:  # noqa: BLE001 - reported to the server, which fails to start
        commands.send(("oserror" if isinstance(exc, OSError) else "error", f"viewer: {exc}"))
        return
    service = LiveService(viewer, safety=safety)
    service.broadcaster = _TickPipe(ticks)  # type: ignore[assignment]

    def handle(name: str, *args: Any, **kwargs: Any) -> Any:
        if name not in CALLS:
            raise LiveError(500, f"live process: no call {name!r}")
        value = getattr(service, name)
        return value(*args, **kwargs) if callable(value) else value

    commands.send(("ready", None if viewer is None else viewer.url))
    try:
        serve(commands, handle, name="live process")
    finally:
        service.shutdown()
        if viewer is not None:
            viewer.stop()


class LiveProcess(SignalProcessCalls):
    """The server's handle on the live process.

    Args:
        viewer_host, viewer_port: where the child starts the viser hand (None: no hand).
        safety: the loop's safety rules.
    """

    def __init__(self, *, viewer_host: str | None = None, viewer_port: int | None = None,
                 safety: SafetyConfig | None = None):
        self.viewer_host, self.viewer_port = viewer_host, viewer_port
        self.safety = safety
        self.broadcaster = Broadcaster()
        self.viewer_url: str | None = None
        self._lock = threading.Lock()  # start and shutdown; calls never take it
        self._process: Any = None
        self._commands: CallClient | None = None
        self._reader: threading.Thread | None = None

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        """Start the child and wait until its viewer and service are up (a viewer that cannot
        bind its port fails the start)."""
        context = multiprocessing.get_context("spawn")  # never fork a threaded server
        commands, child_commands = context.Pipe()
        ticks, child_ticks = context.Pipe(duplex=False)
        process = context.Process(
            target=_child, name="handtune-live", daemon=True,
            args=(child_commands, child_ticks, self.viewer_host, self.viewer_port, self.safety))
        process.start()
        child_commands.close()
        child_ticks.close()
        if not commands.poll(START_TIMEOUT_S):
            process.kill()
            raise RuntimeError(f"live process: not ready within {START_TIMEOUT_S:g} s")
        kind, detail = commands.recv()
        if kind != "ready":
            process.join(5)
            raise (OSError if kind == "oserror" else RuntimeError)(f"live process: {detail}")
        self.viewer_url = detail
        self._process = process
        self._commands = CallClient(commands, name="live process", refusal=LiveError,
                                    gone="it ended unexpectedly; restart the server")
        self._reader = threading.Thread(target=self._read_ticks, args=(ticks,), daemon=True,
                                        name="handtune-live-ticks")
        self._reader.start()

    def _read_ticks(self, ticks: Any) -> None:
        while True:
            try:
                data = ticks.recv_bytes()
            except (EOFError, OSError):
                return
            if self.broadcaster.n_clients:
                self.broadcaster.send_text(data.decode())

    def shutdown(self) -> None:
        """Stop the loop (the hand ramps to rest) and end the child."""
        with self._lock:
            commands, process, self._commands = self._commands, self._process, None
            if commands is None:
                return
            try:
                commands.call("shutdown")
            except Exception:  # the child is ending or gone either way
                log.debug("live process shutdown call failed", exc_info=True)
            commands.end()
        process.join(10)
        if process.is_alive():
            process.kill()
            process.join(5)

    # -- calls ------------------------------------------------------------------------------
    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        commands = self._commands
        if commands is None:
            raise LiveError(503, "live process: not running")
        return commands.call(name, *args, **kwargs)

    def start_spec(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        return self._status(self._call("start_spec", *args, **kwargs))

    def start_task_spec(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        return self._call("start_task_spec", *args, **kwargs)

    def stop(self, wait: bool = False) -> dict[str, Any]:
        return self._status(self._call("stop", wait))

    def resume(self) -> dict[str, Any]:
        return self._status(self._call("resume"))

    def status(self) -> dict[str, Any]:
        return self._status(self._call("status"))

    def params_changed(self, decoder_id: str, params: LiveParams) -> bool:
        return self._call("params_changed", decoder_id, params)

    def in_use(self) -> tuple[str | None, str | None]:
        if self._commands is None or self._commands.closed:
            return None, None
        return self._call("in_use")

    def task(self, task_id: str) -> dict[str, Any]:
        return self._call("task", task_id)

    @property
    def top_speed(self) -> float | None:
        return self._call("top_speed") if self._commands is not None else None

    @property
    def running_decoder(self) -> str | None:
        return self._call("running_decoder") if self._commands is not None else None

    def _status(self, status: dict[str, Any]) -> dict[str, Any]:
        """The child's status with this process's WebSocket clients and viewer."""
        return {**status, "clients": self.broadcaster.n_clients, "viewer": self.viewer_url}
