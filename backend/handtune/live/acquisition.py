"""Acquisition in the live process: one source's samples to the signal monitor and, while a
cued recording runs, to the recorder and the hand (docs/design.md, "Signals and recording").

An :class:`Acquisition` is a thread that pulls a source: raw LSL streams (``lsl-raw``, as the
samples arrive), 30 Hz feature frames from LSL (``lsl``, as they arrive), or a simulator or a
stored session (``simulator``, ``replay``: one frame per 30 Hz slot of a real clock, or as fast
as the CPU allows on a virtual one). Each block goes to the :class:`~.signals.SignalMonitor`,
to a ring of the last seconds for the raw traces, and to the running :class:`RecordingJob`,
which turns raw samples into features (:class:`~.raw_sources.RawFrames`, fresh extractors
starting at a frame boundary), writes the raw samples (:class:`~.recording.RawWriter`), feeds
the frames to its :class:`~.recording.RecordingRun`, applies the clinician's commands between
frames and shows the next frame's cue on the viser hand. A finished recording is saved (the
session file, and the raw file when the source was raw) by a thread of its own; the server
stores it.

:class:`SignalService` is what :class:`~.service.LiveService` offers for this: the real-time
acquisition (at most one: the Signals view's monitor, which a real-clock recording uses or
replaces) and the recordings (a virtual-clock one on a private acquisition).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import queue
import secrets
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import Refused
from ..evaluate.metrics import HOLD_WINDOW
from ..features.framing import FrameSchedule
from ..movements import DOF_NAMES, MOVEMENTS_13
from ..session import Session, load_session
from .clock import RealClock, VirtualClock
from .raw_sources import LslFrames, LslRawStreams, RawFrames, RawStream
from .recording import (
    DEFAULT_RAW_MAX_BYTES,
    CuePlan,
    RawWriter,
    RecordingConfig,
    RecordingRun,
    utc_now,
)
from .signals import Channel, SignalMonitor
from .sources import ReplaySource, SimulatorSource, SourceError, movement_programme
from .tick import Feedback

log = logging.getLogger(__name__)

WAIT_S = 0.05  # how long a pull waits for data (the longest a command waits too)
TRACE_S = 2.0  # raw traces kept for the page
RAW_WARMUP_S = 1.0  # a recording of raw signals starts its cue this long after its extractors
FRAME_RATE_HZ = 30.0
COMMAND_TIMEOUT_S = 2.0


class Refusal(Refused):
    """A request the service cannot serve now (``status`` is the HTTP status)."""


# -- adapters: a source as blocks of samples --------------------------------------------------
class _Adapter:
    kind = ""
    raw = False
    paced = False
    keys: tuple[str, ...] = ()  # stream keys in monitor order
    rates: tuple[float, ...] = ()
    channels: list[Channel]
    feature_names: list[str]
    feature_kinds: list[str]
    raw_streams: Sequence[RawStream] = ()
    dtypes: Mapping[str, Any] = {}  # each adapter sets its own

    def open(self) -> None: ...

    def pull(self, wait_s: float, target: np.ndarray | None) -> dict[str, np.ndarray]: ...

    def close(self) -> None: ...

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind}

    def columns(self, names: Sequence[str]) -> list[int]:
        """The feature columns made from these channels (unknown names: ValueError)."""
        known = {c.name for c in self.channels}
        for name in names:
            if name not in known:
                raise ValueError(f"exclude_channels: no channel {name!r} in this source")
        return [i for i, members in enumerate(self._members()) if members & set(names)]

    def _members(self) -> list[set[str]]:
        return [{n} for n in self.feature_names]


class RawAdapter(_Adapter):
    """Raw LSL streams (``lsl-raw``)."""

    kind = "lsl-raw"
    raw = True

    def __init__(self, spec: Mapping[str, Any]):
        self.spec = dict(spec)
        self.streams = LslRawStreams(name=spec.get("name"), stream_type=spec.get("type"),
                                     timeout_s=spec.get("timeout_s", 1.0))

    def open(self) -> None:
        streams = self.streams.open()
        self.raw_streams = streams
        self.dtypes = self.streams.dtypes
        self.keys = tuple(s.kind for s in streams)
        self.rates = tuple(s.rate_hz for s in streams)
        self.channels = [Channel(0, name, s.kind, k, s.rate_hz)
                         for k, s in enumerate(streams) for name in s.channel_names]
        self.channels = [dataclasses.replace(c, index=i) for i, c in enumerate(self.channels)]
        probe = RawFrames(streams)
        self.feature_names, self.feature_kinds = probe.names, probe.kinds

    def pull(self, wait_s: float, target: np.ndarray | None) -> dict[str, np.ndarray]:
        return self.streams.pull(wait_s)

    def close(self) -> None:
        self.streams.close()

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.spec.get("name"), "type": self.spec.get("type"),
                "streams": [s.to_dict() for s in self.raw_streams]}

    def _members(self) -> list[set[str]]:
        out: list[set[str]] = []
        by = {s.kind: s for s in self.raw_streams}
        if "neural" in by:
            out += [{n} for n in by["neural"].channel_names]
        if "emg" in by:
            names = by["emg"].channel_names
            out += [{n} for n in names]
            out += [{names[i], names[j]} for i in range(len(names))
                    for j in range(i + 1, len(names))]
        return out


class FrameAdapter(_Adapter):
    """A simulator or a replayed session: one frame per slot (``paced``)."""

    paced = True
    keys = ("frames",)
    rates = (FRAME_RATE_HZ,)

    def __init__(self, spec: Mapping[str, Any]):
        self.spec = dict(spec)
        self.kind = spec["kind"]
        self._slot = 0
        if self.kind == "replay":
            session = load_session(spec["session_path"])
            self.source: Any = ReplaySource.from_session(session, loop=spec.get("loop", True))
            names = list(session.channel_names or [f"channel{i}"
                                                   for i in range(session.n_channels)])
            kinds = list(session.channel_kinds)
            self._programme = None
        else:
            from ..simulate import Participant  # the simulator only when asked for

            participant = Participant.from_preset(spec["preset"], spec["seed"])
            self.source = SimulatorSource(
                participant, DOF_NAMES, seed=spec.get("stream_seed", 0),
                reaction=spec.get("reaction_ticks"), correction=spec.get("correction", 0.3),
                integral=spec.get("integral", 0.0))
            names, kinds = list(participant.channel_names), list(participant.channel_kinds)
            self._programme = movement_programme(MOVEMENTS_13, rate_hz=FRAME_RATE_HZ)
        self.feature_names, self.feature_kinds = names, kinds
        self.channels = [Channel(i, n, k, 0, FRAME_RATE_HZ)
                         for i, (n, k) in enumerate(zip(names, kinds))]

    def open(self) -> None:
        self.source.open()

    def pull(self, wait_s: float, target: np.ndarray | None) -> dict[str, np.ndarray]:
        slot = self._slot
        self._slot += 1
        if target is None:  # nothing cued: a simulated participant goes through the movements
            target = (np.zeros(len(DOF_NAMES)) if self._programme is None
                      else self._programme[slot % len(self._programme)])
        # The hand shows the cue, so the participant sees no error to correct.
        feedback = Feedback(seq=slot, slot=slot, t=slot / FRAME_RATE_HZ, target=target,
                            command=target)
        frame = self.source.read(feedback)
        n = len(self.feature_names)
        if frame is None:
            return {"frames": np.zeros((0, n))}
        return {"frames": np.asarray(frame, dtype=np.float64).reshape(1, n)}

    def close(self) -> None:
        self.source.close()

    def describe(self) -> dict[str, Any]:
        keep = ("kind", "session", "loop", "preset", "seed", "stream_seed", "reaction_ticks",
                "correction", "integral")
        return {k: self.spec[k] for k in keep if k in self.spec}


class LslFrameAdapter(_Adapter):
    """LSL feature frames (``lsl``), every one kept."""

    kind = "lsl"
    keys = ("frames",)
    rates = (FRAME_RATE_HZ,)

    def __init__(self, spec: Mapping[str, Any]):
        self.spec = dict(spec)
        self.inlet = LslFrames(name=spec.get("name"), stream_type=spec.get("type"),
                               timeout_s=spec.get("timeout_s", 1.0))

    def open(self) -> None:
        self.inlet.open()
        self.feature_names = list(self.inlet.channel_names)
        self.feature_kinds = list(self.inlet.channel_kinds)
        self.channels = [Channel(i, n, k, 0, FRAME_RATE_HZ)
                         for i, (n, k) in enumerate(zip(self.feature_names, self.feature_kinds))]

    def pull(self, wait_s: float, target: np.ndarray | None) -> dict[str, np.ndarray]:
        return {"frames": self.inlet.pull(wait_s)}

    def close(self) -> None:
        self.inlet.close()

    def describe(self) -> dict[str, Any]:
        return {"kind": "lsl", "name": self.spec.get("name"), "type": self.spec.get("type"),
                "stream": self.inlet.stream_name}


def make_adapter(spec: Mapping[str, Any]) -> _Adapter:
    kind = spec.get("kind")
    if kind == "lsl-raw":
        return RawAdapter(spec)
    if kind == "lsl":
        return LslFrameAdapter(spec)
    if kind in ("simulator", "replay"):
        return FrameAdapter(spec)
    raise ValueError(f"source.kind: unknown {kind!r}")


# -- the raw traces ------------------------------------------------------------------------------
class _Ring:
    """The last ``seconds`` of one stream's samples."""

    def __init__(self, rate_hz: float, n_channels: int, seconds: float):
        self.rate_hz = rate_hz
        self.data = np.zeros((max(int(rate_hz * seconds), 1), n_channels), np.float32)
        self.filled = 0
        self.at = 0

    def push(self, x: np.ndarray) -> None:
        n = len(self.data)
        if len(x) >= n:
            self.data[:] = x[-n:]
            self.at, self.filled = 0, n
            return
        first = min(n - self.at, len(x))
        self.data[self.at : self.at + first] = x[:first]
        self.data[: len(x) - first] = x[first:]
        self.at = (self.at + len(x)) % n
        self.filled = min(self.filled + len(x), n)

    def last(self, samples: int) -> np.ndarray:
        samples = min(samples, self.filled)
        index = (self.at - samples + np.arange(samples)) % len(self.data)
        return self.data[index]


# -- a recording ---------------------------------------------------------------------------------
class RecordingJob:
    """One cued recording on an acquisition (its methods run in the acquisition's thread,
    except :meth:`command`, :meth:`describe` and :meth:`result`)."""

    def __init__(self, ident: str, adapter: _Adapter, config: RecordingConfig, *,
                 clock: str, out: Mapping[str, str], meta: Mapping[str, Any],
                 exclude: Sequence[str], raw_max_bytes: int, tmp_dir: str,
                 append_to: str | None = None):
        self.id = ident
        self.adapter = adapter
        self.config = config
        self.clock = clock
        self.out = dict(out)
        self.meta = dict(meta)
        self.exclude = list(exclude)
        self.excluded_columns = adapter.columns(self.exclude)
        self.append_to = append_to
        self.append_to_id = self.meta.pop("append_to", None)
        self.created = utc_now()
        self.finished: str | None = None
        self.state = "running"  # + saving, saved, failed, cancelled
        self.error: str | None = None
        self.plan = CuePlan(config)
        warmup = round(RAW_WARMUP_S * FRAME_RATE_HZ) if adapter.raw else 0
        self.run = RecordingRun(self.plan, len(adapter.feature_names), warmup=warmup)
        self.frames = RawFrames(adapter.raw_streams) if adapter.raw else None
        parts = Path(self.out.get("raw") or Path(tmp_dir) / f"{ident}.raw.npz")
        self.writer = (RawWriter(f"{parts}.parts", {s.kind: (s.rate_hz, s.channel_names,
                                                    adapter.dtypes.get(s.kind, np.float32))
                                           for s in adapter.raw_streams}, raw_max_bytes)
                       if adapter.raw else None)
        self._skip: dict[str, int] | None = None  # raw samples to drop to a frame boundary
        self._commands: queue.SimpleQueue[tuple[str, threading.Event, list]] = \
            queue.SimpleQueue()
        self.delays = collections.Counter()  # frames recorded while the cue of an earlier
        self.cue = np.zeros(len(DOF_NAMES))  # one was shown -> how much earlier
        self.cue_frame = 0
        self.shown = 0
        self._saver: threading.Thread | None = None

    @property
    def active(self) -> bool:
        return self.state == "running"

    # -- in the acquisition's thread ---------------------------------------------------------
    def begin(self, counts: Mapping[str, int]) -> None:
        """Start at the next frame boundary after ``counts`` raw samples of each stream."""
        if not self.adapter.raw:
            return
        boundary = 0
        for s in self.adapter.raw_streams:
            sched = FrameSchedule(s.rate_hz)
            k = sched.frames_within(counts.get(s.kind, 0))
            if int(sched.end(k - 1)) < counts.get(s.kind, 0):
                k += 1
            boundary = max(boundary, k)
        self._skip = {s.kind: int(FrameSchedule(s.rate_hz).end(boundary - 1))
                      - counts.get(s.kind, 0) for s in self.adapter.raw_streams}
        self.meta.setdefault("recording", {})["start_frame_of_stream"] = boundary

    def consume(self, block: Mapping[str, np.ndarray]) -> bool:
        """One block of the source; True when the cue to show changed frame (or a command
        moved it)."""
        before = self.run.source_frames
        if self.frames is not None:
            block = self._gated(block)
            if self.writer is not None:
                self.writer.write(block)
            frames = self.frames.push(block)
        else:
            frames = block["frames"]
        for i in range(len(frames)):
            self.delays[min(i, 3)] += 1
        self.run.push(frames)
        moved = self._apply_commands()
        if self.run.state == "complete" and self.state == "running":
            self.state = "saving"
            self._saver = threading.Thread(target=self._save, daemon=True,
                                           name=f"handtune-record-save-{self.id}")
            self._saver.start()
        return self.run.source_frames > before or moved

    def _gated(self, block: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for kind, x in block.items():
            skip = self._skip.get(kind, 0) if self._skip else 0
            if skip:
                cut = min(skip, len(x))
                self._skip[kind] -= cut  # type: ignore[index]
                x = x[cut:]
            out[kind] = x
        return out

    def _apply_commands(self) -> bool:
        moved = False
        while True:
            try:
                name, done, answer = self._commands.get_nowait()
            except queue.Empty:
                return moved
            answer.append(self._do(name))
            moved = True
            done.set()

    def _do(self, name: str) -> bool:
        if name == "cancel":
            self.cancel()
            return True
        if self.state != "running":
            return False
        return bool(getattr(self.run, name)())

    def fail(self, message: str) -> None:
        if self.state in ("running", "saving"):
            self.state, self.error = "failed", message
            self.finished = utc_now()
            if self.writer is not None:
                self.writer.discard()

    def cancel(self) -> None:
        if self.state in ("running", "saving"):
            self.state = "cancelled"
            self.run.cancel()
            self.finished = utc_now()
            if self.writer is not None:
                self.writer.discard()
            for path in self.out.values():
                Path(path).unlink(missing_ok=True)

    # -- from other threads ------------------------------------------------------------------
    def command(self, name: str, *, direct: bool = False) -> bool:
        """``pause``, ``resume``, ``redo`` or ``cancel``, applied by the acquisition between
        two frames (``direct``: now, when the acquisition has ended)."""
        if direct:
            return self._do(name)
        done, answer = threading.Event(), []
        self._commands.put((name, done, answer))
        if not done.wait(COMMAND_TIMEOUT_S):
            raise Refusal(503, f"recording {self.id}: the acquisition did not take the "
                               f"{name} command within {COMMAND_TIMEOUT_S:g} s")
        return bool(answer[0])

    def _save(self) -> None:
        try:
            run = self.run
            meta = dict(self.meta)
            rec = dict(meta.get("recording", {}))
            rec.update(run.bookkeeping())
            rec["cue_delay_frames"] = {str(k) if k < 3 else "3+": v
                                       for k, v in sorted(self.delays.items())}
            rec["finished"] = utc_now()
            if self.frames is not None:
                streams = getattr(self.adapter, "streams", None)
                rec["streams"] = streams.stats() if streams is not None else {}
                for kind, stats in self.frames.stats().items():
                    rec.setdefault("streams", {}).setdefault(kind, {}).update(
                        extracted_samples=stats["samples"],
                        nonfinite_samples=stats["nonfinite_samples"],
                        bad_frames=stats["bad_frames"])
            meta["recording"] = rec
            meta["excluded_channels"] = list(self.exclude)
            meta["excluded_columns"] = [int(c) for c in self.excluded_columns]
            if self.frames is not None:
                meta["features"] = _feature_meta(self.frames)
            raw_info: dict[str, Any] = {"kept": False}
            if self.writer is not None:
                src = run.source_index()
                trial_src = np.array([[src[a], src[a] + (b - a)] for a, b, _ in run.trials])
                written = self.writer.finish(
                    self.out["raw"], timeline=np.array(run.timeline).reshape(-1, len(DOF_NAMES)),
                    trial_frames=trial_src, trial_movements=[m for _, _, m in run.trials],
                    meta={k: v for k, v in meta.items() if k != "raw"})
                if written is None:
                    raw_info["reason"] = self.writer.dropped
                else:
                    raw_info = {"kept": True, **written,
                                "frames": len(run.timeline),
                                "note": "raw_to_session(raw file).features[segments] are the "
                                        "session's features"}
            else:
                raw_info["reason"] = "the source gives features, not raw signals"
            meta["raw"] = raw_info
            session = run.session(channel_kinds=self.adapter.feature_kinds,
                                  channel_names=self.adapter.feature_names, meta=meta)
            if self.append_to is not None:
                from ..services import append_sessions

                session = append_sessions(load_session(self.append_to), session)
            if self.state != "saving":  # cancelled meanwhile
                raise _Cancelled
            session.save(self.out["session"])
            if self.state != "saving":
                raise _Cancelled
            self.state = "saved"
        except _Cancelled:
            for path in self.out.values():
                Path(path).unlink(missing_ok=True)
        except Exception as exc:
            log.exception("recording %s could not be saved", self.id)
            for path in self.out.values():
                Path(path).unlink(missing_ok=True)
            self.fail(f"saving: {type(exc).__name__}: {exc}")
        finally:
            if self.finished is None:
                self.finished = utc_now()

    def describe(self) -> dict[str, Any]:
        out = {"id": self.id, "state": self.state, "clock": self.clock,
               "source": self.adapter.describe(), "created": self.created,
               "finished": self.finished, "error": self.error,
               "excluded_channels": list(self.exclude),
               "settings": dataclasses.asdict(self.config),
               "cue": [round(float(v), 4) for v in self.cue],
               "cue_frame": self.cue_frame,
               "append_to": self.append_to_id,
               **self.run.describe()}
        if self.state in ("saving", "saved"):
            out["progress"] = 1.0
        return out

    def result(self) -> dict[str, Any]:
        """Where the saved files are (state ``saved``)."""
        raw = self.out.get("raw")
        return {"session": self.out["session"],
                "raw": raw if raw is not None and Path(raw).is_file() else None}


class _Cancelled(Exception):
    pass


def _feature_meta(frames: RawFrames) -> dict[str, Any]:
    out: dict[str, Any] = {"frame_rate_hz": FRAME_RATE_HZ, "window_s": 0.3}
    for kind, ex in frames.extractors.items():
        if kind == "neural":
            out["neural"] = {"input": "voltage", "threshold_rms": ex.threshold,  # type: ignore[union-attr]
                             "rms_tau_s": ex.rms_tau_s, "settle_s": ex.settle_s,  # type: ignore[union-attr]
                             "rate_hz": ex.rate_hz}
        else:
            out["emg"] = {"rate_hz": ex.rate_hz}
    return out


# -- the acquisition thread ----------------------------------------------------------------------
class Acquisition:
    """One source, pulled by one thread, into the monitor and an optional recording.

    Args:
        spec: the source (a checked, picklable spec).
        clock: ``real`` or ``virtual``.
        viewer: where the cue is shown (a :class:`handtune.viewer.Viewer`), or None.
    """

    def __init__(self, spec: Mapping[str, Any], *, clock: str = "real", viewer: Any = None,
                 window: float = HOLD_WINDOW, trace_s: float = TRACE_S):
        self.spec = dict(spec)
        self.clock_kind = clock
        self.viewer = viewer
        self.window = window
        self.trace_s = trace_s
        self.adapter = make_adapter(spec)
        self.state = "idle"
        self.error: str | None = None
        self.started: str | None = None
        self.recording: RecordingJob | None = None
        self.monitor: SignalMonitor | None = None
        self.counts: dict[str, int] = {}
        self.seq = 0
        self._rings: list[_Ring] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {"seq": 0, "levels": [], "flags": []}
        self._pending: tuple[RecordingJob, threading.Event] | None = None

    def open(self) -> None:
        """Open the source (in the caller: a failure is the caller's error)."""
        try:
            self.adapter.open()
        except (SourceError, OSError, ValueError, RuntimeError) as exc:
            raise Refusal(422, f"source {self.spec.get('kind')}: {exc}") from None
        a = self.adapter
        self.monitor = SignalMonitor(a.channels, [(r, a.raw) for r in a.rates])
        by_stream = collections.Counter(c.stream for c in a.channels)
        self._rings = [_Ring(r, by_stream[s], self.trace_s) for s, r in enumerate(a.rates)]
        self.counts = dict.fromkeys(a.keys, 0)
        n = len(a.channels)
        self._snapshot = {"seq": 0, "levels": [None] * n, "flags": [[] for _ in range(n)],
                          "settled": False}

    def start(self) -> None:
        self.state = "running"
        self.started = utc_now()
        self._thread = threading.Thread(target=self._main, daemon=True,
                                        name=f"handtune-acquire-{self.spec.get('kind')}")
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        if self.state == "running":
            self.state = "stopped"

    @property
    def running(self) -> bool:
        return self.state == "running"

    def attach(self, job: RecordingJob) -> None:
        """Record from the next block on: the acquisition's thread takes the job between two
        blocks (so that its first sample is a frame boundary of every stream)."""
        with self._lock:
            if self.recording is not None and self.recording.active:
                raise Refusal(409, f"recording {self.recording.id} is running on this source")
            thread = self._thread
            if thread is None or not thread.is_alive():
                self._take(job)
                return
            taken = threading.Event()
            self._pending = (job, taken)
        if not taken.wait(COMMAND_TIMEOUT_S):
            self._pending = None
            raise Refusal(503, "recording: the acquisition did not start the recording within "
                               f"{COMMAND_TIMEOUT_S:g} s")

    def _take(self, job: RecordingJob) -> None:
        job.begin(self.counts)
        self.recording = job
        self._show(job.run.next_cue(), job)

    def _main(self) -> None:
        clock = VirtualClock() if self.clock_kind == "virtual" else RealClock()
        period = 1.0 / FRAME_RATE_HZ
        a = self.adapter
        try:
            start, slot = clock.now(), 0
            while not self._stop.is_set():
                pending, self._pending = self._pending, None
                if pending is not None:  # between two blocks: the job starts at these counts
                    self._take(pending[0])
                    pending[1].set()
                job = self.recording
                if a.paced:
                    if clock.wait_until(start + slot * period, self._stop):
                        break
                    slot += 1
                    target = job.run.next_cue() if job is not None and job.active else None
                    block = a.pull(0.0, target)
                else:
                    block = a.pull(WAIT_S, None)
                self._consume(block)
                if self.clock_kind == "virtual" and job is not None and not job.active:
                    break  # a virtual acquisition lives for its recording
        except Exception as exc:
            log.exception("acquisition %s failed", self.spec.get("kind"))
            self.error = f"{type(exc).__name__}: {exc}"
            self.state = "failed"
            job = self.recording
            if job is not None:
                job.fail(f"the source failed: {self.error}")
        finally:
            try:
                a.close()
            except Exception:
                log.debug("adapter close failed", exc_info=True)
            job = self.recording
            if job is not None and job.active:
                job.fail(self.error or "the acquisition stopped")
            if self.state == "running":
                self.state = "stopped"

    def _consume(self, block: Mapping[str, np.ndarray]) -> None:
        monitor = self.monitor
        assert monitor is not None
        updated = False
        for s, key in enumerate(self.adapter.keys):
            x = block.get(key)
            if x is None or not len(x):
                continue
            self.counts[key] += len(x)
            self._rings[s].push(x)
            updated |= monitor.push(s, x, update=False)
        if updated:  # once every stream's samples of the block are in
            monitor.update()
            self.seq += 1
            self._snapshot = {"seq": self.seq, "levels": monitor.levels(),
                              "flags": monitor.flags(), "settled": monitor.settled}
        job = self.recording
        if job is not None:
            if job.active:
                if job.consume(block):
                    self._show(job.run.next_cue(), job)
            else:
                job._apply_commands()  # a cancel after the end still answers
                if job.state in ("cancelled", "failed", "saving", "saved") and job.shown >= 0:
                    self._rest(job)

    def _show(self, cue: np.ndarray, job: RecordingJob) -> None:
        job.cue = np.asarray(cue, dtype=np.float64)
        job.cue_frame = job.run.source_frames  # the source frame this cue is for
        job.shown += 1
        if self.viewer is not None:
            try:
                self.viewer.show(dict(zip(DOF_NAMES, job.cue.tolist())), None, self.window)
            except Exception:
                log.debug("viewer show failed", exc_info=True)

    def _rest(self, job: RecordingJob) -> None:
        job.shown = -1  # once
        job.cue = np.zeros(len(DOF_NAMES))
        if self.viewer is not None:
            try:
                self.viewer.show(dict.fromkeys(DOF_NAMES, 0.0), None, self.window)
            except Exception:
                log.debug("viewer rest failed", exc_info=True)

    # -- what the page reads ---------------------------------------------------------------------
    def levels(self) -> dict[str, Any]:
        return {**self._snapshot, "state": self.state}

    def status(self, excluded: set[str]) -> dict[str, Any]:
        a, monitor = self.adapter, self.monitor
        levels = monitor.levels() if monitor is not None else []
        flags = monitor.flags() if monitor is not None else []
        channels = [{"index": c.index, "name": c.name, "kind": c.kind,
                     "rate_hz": c.rate_hz,
                     "level": levels[c.index] if levels else None,
                     "flags": flags[c.index] if flags else [],
                     "excluded": c.name in excluded}
                    for c in getattr(a, "channels", [])]
        job = self.recording
        return {
            "state": self.state,
            "source": a.describe(),
            "clock": self.clock_kind,
            "rate_hz": a.rates[0] if a.rates else None,
            "raw": a.raw,
            "streams": [{"key": k, "rate_hz": r, "samples": self.counts.get(k, 0)}
                        for k, r in zip(a.keys, a.rates)],
            "n_features": len(getattr(a, "feature_names", [])),
            "settled": bool(monitor is not None and monitor.settled),
            "seq": self.seq,
            "started": self.started,
            "error": self.error,
            "recording": job.id if job is not None and job.active else None,
            "channels": channels,
        }

    def traces(self, channels: Sequence[int], seconds: float, max_points: int) -> dict[str, Any]:
        a = self.adapter
        if not getattr(a, "channels", None):
            raise Refusal(409, "signals: the source is not open")
        n = len(a.channels)
        out: dict[str, Any] = {"seconds": seconds, "traces": []}
        for c in channels:
            if not 0 <= c < n:
                raise Refusal(422, f"channels: {c} is outside [0, {n})")
            ch = a.channels[c]
            ring = self._rings[ch.stream]
            column = sum(1 for other in a.channels[: c] if other.stream == ch.stream)
            x = ring.last(int(seconds * ring.rate_hz))[:, column].astype(np.float64)
            step = max(1, int(np.ceil(len(x) / max_points)))
            usable = len(x) // step * step
            blocks = x[len(x) - usable :].reshape(-1, step) if usable else np.zeros((0, 1))
            t0 = -(usable / ring.rate_hz)
            out["traces"].append({
                "index": c, "name": ch.name, "kind": ch.kind, "rate_hz": ring.rate_hz,
                "step": step,
                "t_s": np.round(t0 + np.arange(len(blocks)) * step / ring.rate_hz, 5).tolist(),
                "lo": np.round(blocks.min(axis=1), 3).tolist(),
                "hi": np.round(blocks.max(axis=1), 3).tolist()})
        return out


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

    # -- the monitor -------------------------------------------------------------------------
    def start(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """Monitor ``spec`` (replacing what runs, unless a recording runs on it)."""
        with self._lock:
            self._refuse_if_recording("start the signal monitor on another source")
            acquisition = Acquisition(spec, viewer=self.viewer, window=self.window)
            acquisition.open()
            self._stop_locked()
            self.acquisition = acquisition
            acquisition.start()
            return self.status()

    def stop(self) -> dict[str, Any]:
        with self._lock:
            self._refuse_if_recording("stop the signal monitor")
            self._stop_locked()
            return self.status()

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
                    "clock": "real"}
        return a.status(self.excluded)

    def levels(self) -> dict[str, Any]:
        a = self.acquisition
        return {"seq": 0, "levels": [], "flags": [], "state": "idle"} if a is None \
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
                    acquisition.open()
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
        for e in self._recordings.values():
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
