"""Acquisition in the live process: one source's samples to the signal monitor and, while a
cued recording runs, to the recorder and the hand (docs/design.md, "Signals and recording").

An :class:`~.acquisition_thread.Acquisition` is a thread that pulls a source
(:mod:`.adapters`): raw LSL streams (``lsl-raw``, as the samples arrive), 30 Hz feature frames
from LSL (``lsl``, as they arrive), or a simulator or a stored session (``simulator``,
``replay``: one frame per 30 Hz slot of a real clock, or as fast as the CPU allows on a
virtual one). Each block goes to the :class:`~.signals.SignalMonitor`, to a ring of the last
seconds for the raw traces, and to the running :class:`~.recording_job.RecordingJob`, which
turns raw samples into features (:class:`~.raw_sources.RawFrames`, fresh extractors starting
at a frame boundary), writes the raw samples (:class:`~.recording.RawWriter`), feeds the frames
to its :class:`~.recording.RecordingRun`, applies the clinician's commands between frames and
shows the next frame's cue on the viser hand. The source is checked all the while
(:mod:`.source_checks`): a gap, a stall, non-finite samples, a changed rate or channel count
pause the recording with the reason; a source that does not return fails it. A finished
recording is saved (the session file, and the raw file when the source was raw) by a thread
of its own; the server stores it.

:class:`SignalService` (this module) is what :class:`~.service.LiveService` offers for this:
the real-time acquisition (at most one: the Signals view's monitor, which a real-clock
recording uses or replaces) and the recordings (a virtual-clock one on a private
acquisition). The names of the modules it was split into are importable from here.
"""

from __future__ import annotations

import dataclasses
import logging
import secrets
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from ..evaluate.metrics import HOLD_WINDOW
from ..session import Session
from .acquisition_thread import TRACE_S, WAIT_S, Acquisition, _Ring  # noqa: F401
from .adapters import FrameAdapter, LslFrameAdapter, RawAdapter, make_adapter  # noqa: F401
from .recording import DEFAULT_RAW_MAX_BYTES, RecordingConfig, utc_now
from .recording_job import COMMAND_TIMEOUT_S, RAW_WARMUP_S, RecordingJob, Refusal  # noqa: F401
from .source_checks import FRAME_RATE_HZ  # noqa: F401

log = logging.getLogger(__name__)


# -- the service -------------------------------------------------------------------------------
@dataclasses.dataclass
class _Entry:
    job: RecordingJob
    acquisition: Acquisition


class SignalService:
    """The signal monitor and the recordings of one live process.

    Args:
        viewer: the viser hand (real-clock recordings show their cue on it), or None.
        window: the viewer's feedback window.
    """

    def __init__(self, viewer: Any = None, *, window: float = HOLD_WINDOW):
        self.viewer = viewer
        self.window = window
        self.acquisition: Acquisition | None = None  # the real-time one
        self.excluded: set[str] = set()
        self._recordings: dict[str, _Entry] = {}
        self._lock = threading.RLock()
        self.opening: dict[str, Any] | None = None  # a start looking for its source

    # -- the monitor -------------------------------------------------------------------------
    def start(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """Monitor ``spec`` (replacing what runs, unless a recording runs on it). The source
        opens outside the lock (an LSL lookup may take its whole timeout); one start at a
        time: another meanwhile is refused at once rather than queued."""
        self._refuse_if_opening()
        with self._lock:
            self._refuse_if_recording("start the signal monitor on another source")
            self._refuse_if_opening()
            self.opening = {"spec": dict(spec), "since": utc_now()}  # shown while it looks
        try:
            acquisition = Acquisition(spec, viewer=self.viewer, window=self.window)
            acquisition.open()
            with self._lock:
                try:
                    self._refuse_if_recording("start the signal monitor on another source")
                except Refusal:
                    acquisition.adapter.close()
                    raise
                self._stop_locked()
                self.acquisition = acquisition
                acquisition.start()
        finally:
            self.opening = None
        return self.status()

    def stop(self) -> dict[str, Any]:
        with self._lock:
            self._refuse_if_recording("stop the signal monitor")
            self._stop_locked()
            return self.status()

    def _refuse_if_opening(self) -> None:
        """409 at once while a start or a recording looks for its source: a caller never
        waits behind the lookup (it would hold a thread of the server's for its timeout)."""
        opening = self.opening
        if opening is not None:
            raise Refusal(409, "signals: a start is still looking for its source "
                               f"({opening['spec'].get('kind')}, since {opening['since']}); "
                               "wait for its answer")

    def _stop_locked(self) -> None:
        old, self.acquisition = self.acquisition, None
        if old is not None:
            old.stop()

    def _refuse_if_recording(self, what: str) -> None:
        a = self.acquisition
        if a is not None and a.running and a.recording is not None and a.recording.active:
            raise Refusal(409, f"signals: recording {a.recording.id} runs on this source; "
                               f"cancel it or let it finish before you {what}")

    def status(self) -> dict[str, Any]:
        a = self.acquisition
        if a is None:
            return {"state": "idle", "source": None, "rate_hz": None, "raw": False,
                    "streams": [], "n_features": 0, "settled": False, "seq": 0,
                    "started": None, "error": None, "recording": None, "channels": [],
                    "clock": "real", "no_data": False, "last_sample_s": None,
                    "problem": None, "opening": self.opening}
        return {**a.status(self.excluded), "opening": self.opening}

    def levels(self) -> dict[str, Any]:
        a = self.acquisition
        return {"seq": 0, "levels": [], "flags": [], "state": "idle", "no_data": False} \
            if a is None \
            else a.levels()

    def traces(self, channels: Sequence[int], seconds: float = TRACE_S,
               max_points: int = 1000) -> dict[str, Any]:
        a = self.acquisition
        if a is None or not a.running:
            raise Refusal(409, "signals: no signal monitor runs; POST /api/signals/start")
        return a.traces(channels, min(float(seconds), a.trace_s), max(int(max_points), 2))

    def exclude(self, names: Sequence[str], excluded: bool = True) -> dict[str, Any]:
        a = self.acquisition
        if a is not None and getattr(a.adapter, "channels", None):
            known = {c.name for c in a.adapter.channels}
            unknown = [n for n in names if n not in known]
            if unknown:
                raise Refusal(422, f"channels: no channel {unknown[0]!r} in the monitored "
                                   "source")
        if excluded:
            self.excluded |= set(names)
        else:
            self.excluded -= set(names)
        return self.status()

    # -- recordings --------------------------------------------------------------------------
    def record(self, spec: Mapping[str, Any], config: RecordingConfig, *, clock: str,
               out: Mapping[str, str], meta: Mapping[str, Any],
               exclude: Sequence[str] | None, raw_max_bytes: int = DEFAULT_RAW_MAX_BYTES,
               tmp_dir: str, append_to: str | None = None,
               base_channels: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Start a cued recording on ``spec``; ``out``: where to save (``session``, ``raw``)."""
        if clock == "real":
            self._refuse_if_opening()
        with self._lock:
            ident = "rec_" + secrets.token_hex(6)
            if clock == "virtual":
                if spec.get("kind") not in ("simulator", "replay"):
                    raise Refusal(422, "clock: 'virtual' runs a simulator or a replayed "
                                       f"session only, not {spec.get('kind')!r} (real time)")
                acquisition = Acquisition(spec, clock="virtual", viewer=None)
                acquisition.open()
                job = self._job(ident, acquisition, config, clock, out, meta, exclude,
                                raw_max_bytes, tmp_dir, append_to, base_channels)
                acquisition.attach(job)
                acquisition.start()
            elif clock == "real":
                self._refuse_if_recording("start another recording")
                current = self.acquisition
                if current is not None and current.running and current.spec == dict(spec):
                    acquisition = current
                else:
                    acquisition = Acquisition(spec, viewer=self.viewer, window=self.window)
                    self.opening = {"spec": dict(spec), "since": utc_now()}
                    try:  # shown while it looks; other starts are refused meanwhile
                        acquisition.open()
                    finally:
                        self.opening = None
                if exclude is None and acquisition is current:
                    exclude = sorted(self.excluded & {c.name for c in acquisition.adapter.channels})
                try:
                    job = self._job(ident, acquisition, config, clock, out, meta, exclude,
                                    raw_max_bytes, tmp_dir, append_to, base_channels)
                except Refusal:
                    if acquisition is not current:
                        acquisition.adapter.close()
                    raise
                if acquisition is not current:
                    self._stop_locked()
                    self.acquisition = acquisition
                    acquisition.attach(job)
                    acquisition.start()
                else:
                    acquisition.attach(job)
            else:
                raise Refusal(422, f"clock: expected 'real' or 'virtual', got {clock!r}")
            self._recordings[ident] = _Entry(job, acquisition)
            return job.describe()

    def _job(self, ident: str, acquisition: Acquisition, config: RecordingConfig, clock: str,
             out: Mapping[str, str], meta: Mapping[str, Any], exclude: Sequence[str] | None,
             raw_max_bytes: int, tmp_dir: str, append_to: str | None,
             base_channels: Mapping[str, Any] | None) -> RecordingJob:
        a = acquisition.adapter
        if base_channels is not None:
            names, kinds = list(base_channels["names"]), list(base_channels["kinds"])
            if names != list(a.feature_names) or kinds != list(a.feature_kinds):
                raise Refusal(422, f"append_to: the session has {len(names)} channels "
                                   f"({', '.join(names[:3])}, ...), the source gives "
                                   f"{len(a.feature_names)} ({', '.join(a.feature_names[:3])}"
                                   ", ...): the channels must be the same")
        try:
            return RecordingJob(ident, a, config, clock=clock, out=out, meta=meta,
                                exclude=exclude or [], raw_max_bytes=raw_max_bytes,
                                tmp_dir=tmp_dir, append_to=append_to)
        except ValueError as exc:
            raise Refusal(422, str(exc)) from None

    def _entry(self, ident: str) -> _Entry:
        entry = self._recordings.get(ident)
        if entry is None:
            raise Refusal(404, f"recording {ident!r}: no such recording")
        return entry

    def recording(self, ident: str) -> dict[str, Any]:
        return self._entry(ident).job.describe()

    def recordings(self) -> list[dict[str, Any]]:
        return [e.job.describe() for e in self._recordings.values()]

    def recording_result(self, ident: str) -> dict[str, Any]:
        job = self._entry(ident).job
        if job.state != "saved":
            raise Refusal(409, f"recording {ident}: {job.state}, not saved")
        return job.result()

    def command(self, ident: str, name: str) -> dict[str, Any]:
        if name not in ("pause", "resume", "redo", "cancel"):
            raise Refusal(422, f"recording command: unknown {name!r}")
        entry = self._entry(ident)
        job = entry.job
        if job.state not in ("running", "saving") or (name != "cancel" and not job.active):
            raise Refusal(409, f"recording {ident}: {job.state}; nothing to {name}")
        if name == "pause" and job.run.state == "paused":
            raise Refusal(409, f"recording {ident}: already paused")
        if name == "resume" and job.run.state != "paused":
            raise Refusal(409, f"recording {ident}: not paused")
        if name == "resume" and job.blocked is not None:
            raise Refusal(409, f"recording {ident}: cannot resume: {job.blocked}; redo, wait "
                               "for the source, or cancel")
        alive = entry.acquisition.running and job.active
        done = job.command(name, direct=not alive)
        if not done and name != "cancel":
            raise Refusal(409, f"recording {ident}: cannot {name} now ({job.run.state})")
        if name == "cancel" and not alive:
            job.cancel()
        return job.describe()

    def live_view(self) -> dict[str, Any] | None:
        """The running (else the latest) recording, for the participant's page."""
        entries = list(self._recordings.values())
        if not entries:
            return None
        running = [e for e in entries if e.job.state in ("running", "saving")]
        return (running[-1] if running else entries[-1]).job.describe()

    def busy(self) -> str | None:
        """The real-clock recording that owns the hand, if one runs."""
        for e in list(self._recordings.values()):  # calls answer concurrently
            if e.job.clock == "real" and e.job.active:
                return e.job.id
        return None

    def shutdown(self) -> None:
        with self._lock:
            for e in self._recordings.values():
                if e.job.state in ("running", "saving"):
                    e.job.cancel()
                if e.acquisition is not self.acquisition:
                    e.acquisition.stop()
            self._stop_locked()


def wait_for(predicate: Any, timeout: float, interval: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout`` (tests and the bench)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


__all__ = [
    "Acquisition",
    "RecordingJob",
    "Refusal",
    "Session",
    "SignalService",
    "make_adapter",
    "wait_for",
]

