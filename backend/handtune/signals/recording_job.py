"""One cued recording on an acquisition: raw samples to features, the frames to its
:class:`~.recording.RecordingRun`, the clinician's commands between frames, the source checks'
findings (:mod:`.source_checks`) as pauses with their reason, and the finished recording saved
by a thread of its own (docs/design.md, "Cued recording")."""

from __future__ import annotations

import collections
import dataclasses
import logging
import queue
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import Refused
from ..features.framing import FrameSchedule
from ..movements import DOF_NAMES
from ..session import load_session
from .adapters import _Adapter
from .raw_sources import RawFrames
from .recording import CuePlan, RawWriter, RecordingConfig, RecordingRun, utc_now
from .source_checks import FRAME_RATE_HZ, SourceProblem

log = logging.getLogger(__name__)

RAW_WARMUP_S = 1.0  # a recording of raw signals starts its cue this long after its extractors
COMMAND_TIMEOUT_S = 2.0


class Refusal(Refused):
    """A request the service cannot serve now (``status`` is the HTTP status)."""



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
        self.blocked: str | None = None  # why resume is refused now (the acquisition sets it)
        self._cause: SourceProblem | None = None  # what made the bad frames that follow
        self._nonfinite: dict[str, int] = {}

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

    def consume(self, block: Mapping[str, np.ndarray],
                problems: Sequence[SourceProblem] = ()) -> bool:
        """One block of the source and what the source checks found with it; True when the
        cue to show changed frame (or a command or a check moved it).

        A stall or a changed rate or channel count pauses before the block's frames; a gap or
        non-finite samples at the first frame they touch (the frames before it are good)."""
        before = self.run.source_frames
        moved = False
        for problem in problems:
            if problem.check in ("gap", "nonfinite"):
                self._cause = problem
            else:
                moved |= self._interrupt(problem)
        if self.frames is not None:
            block = self._gated(block)
            if self.writer is not None:
                self.writer.write(block)
            frames = self.frames.push(block)
            bad = self.frames.last_bad_
            self._count_nonfinite(problems)
        else:
            frames = block["frames"]
            bad = self.adapter.frame_bad(frames)
        for i in range(len(frames)):
            self.delays[min(i, 3)] += 1
        first = np.flatnonzero(bad)
        if len(first) and self.active and self.run.state == "running":
            j = int(first[0])
            self.run.push(frames[:j])
            moved |= self._interrupt(self._cause or SourceProblem(
                "nonfinite", self.adapter.kind, "non-finite: frames with NaN or inf values"))
            self.run.push(frames[j:])
        else:
            self.run.push(frames)
        moved |= self._apply_commands()
        if self.run.state == "complete" and self.state == "running":
            self.state = "saving"
            self._saver = threading.Thread(target=self._save, daemon=True,
                                           name=f"handtune-record-save-{self.id}")
            self._saver.start()
        return self.run.source_frames > before or moved

    def _count_nonfinite(self, problems: Sequence[SourceProblem]) -> None:
        """Non-finite raw samples the extractors held, beyond a gap's fill: the cause of the
        bad frames they make."""
        assert self.frames is not None
        for kind, stats in self.frames.stats().items():
            n = stats["nonfinite_samples"]
            new, self._nonfinite[kind] = n - self._nonfinite.get(kind, 0), n
            if new and not any(p.check == "gap" for p in problems):
                name = self.frames.streams[kind].name
                self._cause = SourceProblem(
                    "nonfinite", name, f"non-finite: {new} samples of stream {name!r} held "
                    "NaN or inf")

    def _interrupt(self, problem: SourceProblem) -> bool:
        """Throw the trial in progress away and pause, the reason kept (a virtual-clock
        recording, which no one watches, fails instead)."""
        if self.clock == "virtual":
            self.fail(problem.message)
            return True
        return self.run.interrupt(problem.to_dict())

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
        if self.state != "running" or (name == "resume" and self.blocked is not None):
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
               "resume_blocked": self.blocked if self.active else None,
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
