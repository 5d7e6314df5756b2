"""The live services of one server: the current loop and its sinks, the WebSocket fan-out,
the viser hand and hand-matching tasks. Framework-free: the API's routes resolve decoders,
sessions and parameters from the store and hand this module plain objects."""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Mapping
from typing import Any

from ..decoder import Decoder
from ..errors import LiveError
from ..evaluate.metrics import HOLD_WINDOW
from ..signals.signal_calls import SignalCalls
from .control import LiveParams
from .loop import LiveLoop
from .safety import SafetyConfig
from .sinks import Broadcaster, LslCommandOutlet, ViewerSink
from .specs import load_decoder, make_source
from .task_calls import TaskCalls, _Task, utc_now_ms
from .tick import Source

log = logging.getLogger(__name__)

REST_WAIT_S = 5.0  # longer than LiveLoop.join's worst case (the ramp, then the abort)


PREVIEW = "preview of "  # the loop's label of an unstored change on top of a version


def preview_label(version: int) -> str:
    """The label a preview of a change on top of stored ``version`` runs under."""
    return f"{PREVIEW}{version}"


def _order(version: object) -> tuple[int, int] | None:
    """Stored version N -> (N, 0), its preview -> (N, 1); other labels (``"kf"``) -> None."""
    if isinstance(version, int) and not isinstance(version, bool):
        return version, 0
    if isinstance(version, str) and version.startswith(PREVIEW):
        number = version[len(PREVIEW):]
        return (int(number), 1) if number.isascii() and number.isdigit() else None
    return None


def _stale(new: object, current: object) -> bool:
    """Whether ``new`` arrived after what the loop runs (``current``) had overtaken it: a stored
    version not newer than the loop's, or a preview of an older version than the loop's (calls
    answer concurrently, so a preview sent before a PATCH may land after it). Successive
    previews of one version all apply, in the order they come; labels that are not versions
    are never stale."""
    a, b = _order(new), _order(current)
    if a is None or b is None:
        return False
    return a < b or (a == b and a[1] == 0)


@dataclasses.dataclass
class _Running:
    decoder_id: str
    loop: LiveLoop
    source_info: dict[str, Any]
    started: str
    outlet: LslCommandOutlet | None
    viewer_sink: ViewerSink | None
    resting: bool = False  # its ramp to rest is being waited for (by one thread)
    rested: threading.Event = dataclasses.field(default_factory=threading.Event)


class LiveService(SignalCalls, TaskCalls):
    """Owns at most one running loop (a new start replaces it) and the tasks.

    Args:
        viewer: the viser hand (a :class:`handtune.viewer.Viewer`) every loop shows, or None.
        safety: the safety rules of every loop.
        window: feedback window of the viser spheres.
    """

    def __init__(self, viewer: Any = None, *, safety: SafetyConfig | None = None,
                 window: float = HOLD_WINDOW):
        self.safety = safety or SafetyConfig()
        self.window = window
        self.broadcaster = Broadcaster()
        self.viewer = viewer
        self._running: _Running | None = None
        self._last_stopped: _Running | None = None
        self._tasks: dict[str, _Task] = {}
        self._lock = threading.RLock()  # start / stop / task bookkeeping, never per tick
        # and never across a wait: a source's lookup or a ramp runs outside it
        self._opening: str | None = None  # the kind of source a start is opening
        self._stops = 0  # stops so far: a start that sees this change was cancelled
        self._rest_lock = threading.Lock()  # who waits for a detached loop's ramp
        self._params_lock = threading.Lock()  # parameter swaps of the running loop

    @property
    def viewer_url(self) -> str | None:
        return None if self.viewer is None else self.viewer.url

    # -- the loop -------------------------------------------------------------------------------
    def start(
        self,
        decoder_id: str,
        decoder: Decoder,
        params: LiveParams,
        source: Source,
        *,
        source_info: Mapping[str, Any] | None = None,
        lsl_outlet: str | None = None,
    ) -> dict[str, Any]:
        """Start live decoding (stopping a running loop first: its hand ramps to rest).

        The source opens (an LSL lookup may take its whole timeout) and the old loop ramps
        down without holding the service's lock, so a stop meanwhile is answered at once;
        it also cancels this start (409). A start that fails leaves the hand as it was."""
        with self._lock:
            recording = self.recording_busy()
            if recording is not None:  # its cue plays on the hand (signals/signal_calls.py)
                raise LiveError(409, f"recording {recording} shows its cue on the hand; let "
                                     "it finish or cancel it before starting the live loop")
            if self._opening is not None:
                raise LiveError(409, f"start: another start is opening its source "
                                     f"({self._opening}); wait for its answer or stop")
            self._opening, stops = source.kind, self._stops
        try:
            loop, outlet, viewer_sink = self._open(decoder, params, source, lsl_outlet)
            try:
                with self._lock:
                    self._check_not_stopped(stops)
                    # the old hand ramps to rest before the new loop drives it: the running
                    # loop, or one a stop left ramping
                    old = self._detach_locked() or self._still_ramping()
                self._come_to_rest(old)
                with self._lock:
                    self._check_not_stopped(stops)
                    recording = self.recording_busy()  # one may have begun while we opened
                    if recording is not None:
                        raise LiveError(409, f"recording {recording} began while this start "
                                             "opened its source; it shows its cue on the hand")
                    loop.start()
                    self._running = _Running(decoder_id, loop,
                                             dict(source_info or {"kind": source.kind}),
                                             utc_now_ms(), outlet, viewer_sink)
            except BaseException:  # never started: what it opened closes again
                source.close()
                if outlet is not None:
                    outlet.close()
                raise
        finally:
            self._opening = None
        return self.status()

    def _open(self, decoder: Decoder, params: LiveParams, source: Source,
              lsl_outlet: str | None) -> tuple[LiveLoop, LslCommandOutlet | None,
                                               ViewerSink | None]:
        """A new loop on ``source`` with its sinks, its source open (422 when it cannot)."""
        sinks: list[Any] = [self.broadcaster]
        viewer_sink = None
        if self.viewer is not None:
            viewer_sink = ViewerSink(self.viewer, decoder.dof_names_, self.window)
            sinks.append(viewer_sink)
        loop = LiveLoop(decoder, source, params, sinks=sinks, safety=self.safety)
        try:
            loop.open()
        except Exception as exc:  # noqa: BLE001 - reported to the client
            raise LiveError(422, f"source {source.kind}: {exc}") from None
        outlet = None
        if lsl_outlet:
            try:
                outlet = LslCommandOutlet(decoder.dof_names_, decoder.rate_hz_, name=lsl_outlet)
                outlet.open()
            except Exception as exc:  # noqa: BLE001 - reported to the client
                source.close()
                raise LiveError(422, f"lsl_outlet: {exc}") from None
            loop.add_sink(outlet)
        return loop, outlet, viewer_sink

    def _check_not_stopped(self, stops: int) -> None:
        if self._stops != stops:
            raise LiveError(409, "start: cancelled, the hand was stopped (POST /api/live/stop) "
                                 "while this start opened its source")

    def resume(self) -> dict[str, Any]:
        """Clear the running loop's fault: its commands ramp back from rest."""
        with self._lock:
            running = self._running
            if running is None or not running.loop.running:
                raise LiveError(409, "resume: no live loop is running")
            if not running.loop.resume():
                raise LiveError(409, "resume: the live loop holds no fault")
            return self.status()

    def _driving(self) -> _Running | None:
        """The loop driving the hand: the running one, or a stopped one still ramping."""
        for running in (self._running, self._last_stopped):
            if running is not None and running.loop.running:
                return running
        return None

    def in_use(self) -> tuple[str | None, str | None]:
        """(the decoder driving the hand, the session it replays), or Nones."""
        running = self._driving()
        if running is None:
            return None, None
        info = running.source_info
        return running.decoder_id, info.get("session") if info.get("kind") == "replay" else None

    def start_spec(self, decoder_id: str, decoder_file: str, params: LiveParams,
                   source: Mapping[str, Any], *, source_info: Mapping[str, Any] | None = None,
                   lsl_outlet: str | None = None) -> dict[str, Any]:
        """:meth:`start` from files and a source spec (:mod:`.specs`): what the live process
        is asked to do."""
        decoder = load_decoder(decoder_file)
        try:
            built = make_source(source, decoder)
        except (OSError, ValueError) as exc:
            raise LiveError(422, f"source {source.get('kind')}: {exc}") from None
        return self.start(decoder_id, decoder, params, built, source_info=source_info,
                          lsl_outlet=lsl_outlet)

    @property
    def top_speed(self) -> float | None:
        """The running loop's top speed (its parameters' scale for velocity DOFs), or None
        when no loop runs."""
        running = self._running
        return None if running is None else running.loop.params.top_speed

    def stop(self, wait: bool = False) -> dict[str, Any]:
        """Ramp the hand to rest and stop; cancels a real-time task and a start still
        opening its source. Returns as soon as the ramp is under way (state ``stopping``;
        ``stopped`` once at rest), or with ``wait`` once the hand is at rest."""
        with self._lock:
            self._stops += 1
            running = self._detach_locked()
        if wait:
            self._come_to_rest(running)
        elif running is not None:
            threading.Thread(target=self._come_to_rest, args=(running,), daemon=True,
                             name="handtune-live-ramp").start()
        return self.status()

    def _detach_locked(self) -> _Running | None:
        """Take the running loop off the service and ask it to ramp to rest (at once)."""
        running, self._running = self._running, None
        if running is None:
            return None
        for task in self._tasks.values():
            if task.state == "running" and task.clock == "real":
                task.cancel()
        running.loop.request_stop()
        self._last_stopped = running
        return running

    def _still_ramping(self) -> _Running | None:
        """The loop a stop detached, while its ramp to rest has not ended."""
        last = self._last_stopped
        return last if last is not None and not last.rested.is_set() else None

    def _come_to_rest(self, running: _Running | None) -> None:
        """Wait for a detached loop's ramp to rest, then close what it drove. Once per loop:
        a second caller (a start after a stop) waits for the first to finish, so a new loop
        never drives the hand beside a ramping one, and the old one's rest never lands on
        the new one's hand."""
        if running is None:
            return
        with self._rest_lock:
            first, running.resting = not running.resting, True
        if not first:
            running.rested.wait(REST_WAIT_S)
            return
        try:
            running.loop.join()
            if running.outlet is not None:
                running.outlet.close()
            if running.viewer_sink is not None:
                try:
                    running.viewer_sink.rest()
                except Exception:
                    log.debug("viewer rest failed", exc_info=True)
        finally:
            running.rested.set()

    def params_changed(self, decoder_id: str, params: LiveParams) -> bool:
        """The store's listener: a committed parameter change of the running decoder swaps
        the loop's parameters (taking effect on its next tick). Returns whether it applied.

        Listeners run after the commit, outside the store's lock, in the threads of the
        requests that made the changes, so version 7's call can arrive after version 8's: a
        snapshot whose (integer) version is not newer than the loop's is ignored."""
        with self._params_lock:  # the check and the swap as one step
            running = self._running
            if running is None or running.decoder_id != decoder_id:
                return False
            old = running.loop.params
            if _stale(params.version, old.version):
                return False
            running.loop.set_params(params.with_(top_speed=old.top_speed))
            return True

    @property
    def running_decoder(self) -> str | None:
        running = self._driving()
        return None if running is None else running.decoder_id

    def running_loop(self) -> LiveLoop | None:
        running = self._running
        return None if running is None else running.loop

    def status(self) -> dict[str, Any]:
        running = self._running or self._last_stopped
        active = [t.id for t in self._tasks.values() if t.state == "running"]
        base: dict[str, Any] = {
            "clients": self.broadcaster.n_clients,
            "viewer": self.viewer_url,
            "task": active[0] if active else None,
            "opening": self._opening,
        }
        if running is None:
            return {"state": "idle", "decoder": None, "source": None, "ticks": None,
                    "faults": None, "last": None, **base}
        loop = running.loop
        st = loop.status()
        last = loop.last()
        faults = dataclasses.asdict(st.faults)
        faults["sink_errors"] = st.sink_errors
        faults["lsl_dropped_frames"] = getattr(loop.source, "dropped_frames", 0)
        return {
            "state": st.state,
            "decoder": running.decoder_id,
            "source": running.source_info,
            "started": running.started,
            "rate_hz": st.rate_hz,
            "priority": st.priority,
            "params_version": st.params_version,
            "lsl_outlet": None if running.outlet is None else running.outlet.name,
            "dof_names": list(loop.dof_names),
            "ticks": {"count": st.stats.ticks, **{
                k: v for k, v in dataclasses.asdict(st.stats).items() if k != "ticks"}},
            "faults": faults,
            "last": None if last is None else last.to_dict(),
            "error": st.error,
            "fault": st.fault,
            **base,
        }

    # -- shutdown ---------------------------------------------------------------------------------
    def shutdown(self) -> None:
        """Stop the loop (hand to rest), every task, the signal monitor and the recordings;
        the viewer is its owner's to stop."""
        with self._lock:
            self._stops += 1
            running = self._detach_locked() or self._still_ramping()
            for task in self._tasks.values():
                task.cancel()
        self._come_to_rest(running)
        self.shutdown_signals()
