"""Raw signal streams -> the decoder's 30 Hz features, live (docs/design.md, "Signals and
recording").

- :class:`RawFrames`: raw EMG (500 Hz - 4 kHz, up to 32 channels) and/or raw neural voltage
  (30 kHz) pushed in blocks of any size -> feature frames, by the streaming extractors of
  :mod:`handtune.features` (:class:`~handtune.features.EmgFeatures`,
  :class:`~handtune.features.NeuralFeatures`): the same numbers as a batch import of the same
  samples (:func:`~handtune.features.raw_to_session`), frame for frame. Columns: neural rates,
  then EMG single-ended, then pairs (:func:`~handtune.features.feature_names`). A frame is
  emitted once every stream has completed it.
- :class:`LslRawStreams` (:mod:`.lsl_inlets`): the raw Lab Streaming Layer inlets found by a
  stream name or type, classified by their nominal rate (500 Hz - 4 kHz: EMG; 10 kHz and
  more: neural), aligned at their first common instant, with gaps in the sender's timestamps
  filled (see below).
- :class:`LslRawSource`: the live loop's source ``lsl-raw`` (``read`` never blocks).
- :class:`LslFrames` (:mod:`.lsl_frames`): an LSL stream of 30 Hz feature frames for the
  signal monitor and the recorder, which (unlike the loop's
  :class:`~handtune.signals.sources.LslSource`) drops nothing.

**Sample bookkeeping.** Each stream's samples are counted from the first one handtune uses.
When two streams start at different instants, the earlier one's leading samples are skipped
(``round((t_late - t_early) * rate)``, from the first LSL timestamps) so that sample 0 of both
is the same instant; frame k of both then covers the same instants
(:class:`~handtune.features.FrameSchedule`). A jump of more than :data:`GAP_S` between two
consecutive timestamps means samples never came (the sender stopped, or the inlet's buffer
overflowed): the missing ``round(gap * rate) - 1`` samples are filled with NaN, which the
extractors hold at the last value and count (``bad_frames``), so the frame clock never slips;
:attr:`RawFrames.last_bad_` says which frames such a sample touched (:mod:`.source_checks`).
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..features import EmgFeatures, NeuralFeatures, feature_kinds, feature_names
from ..features.framing import FrameSchedule
from .lsl_frames import LslFrames  # noqa: F401 - importable from here as before
from .lsl_inlets import (  # noqa: F401
    BUFFER_S,
    EMG_RATES_HZ,
    KINDS,
    MAX_EMG_CHANNELS,
    MAX_NEURAL_ELECTRODES,
    NEURAL_MIN_RATE_HZ,
    LslRawStreams,
    RawStream,
    raw_kind,
)
from .source import Feedback
from .source_checks import GAP_S  # noqa: F401
from .sources import SourceError

log = logging.getLogger(__name__)


class RawFrames:
    """Raw blocks -> 30 Hz feature frames, through fresh streaming extractors.

    Args:
        streams: the raw streams (at most one of each kind).
        neural_options: ``threshold``, ``rms_tau_s``, ``settle_s`` of NeuralFeatures.
    """

    def __init__(self, streams: Sequence[RawStream],
                 neural_options: Mapping[str, Any] | None = None):
        by_kind = {s.kind: s for s in streams}
        if len(by_kind) != len(streams) or not by_kind or set(by_kind) - set(KINDS):
            raise ValueError(f"streams: expected one EMG and/or one neural stream, got "
                             f"{[s.kind for s in streams]}")
        self.streams = by_kind
        self.extractors: dict[str, EmgFeatures | NeuralFeatures] = {}
        if "neural" in by_kind:
            s = by_kind["neural"]
            self.extractors["neural"] = NeuralFeatures(s.rate_hz, s.n_channels,
                                                       **dict(neural_options or {}))
        if "emg" in by_kind:
            s = by_kind["emg"]
            self.extractors["emg"] = EmgFeatures(s.rate_hz, s.n_channels)
        n_emg = by_kind["emg"].n_channels if "emg" in by_kind else 0
        n_neural = by_kind["neural"].n_channels if "neural" in by_kind else 0
        self.names = feature_names(
            n_emg, n_neural,
            emg_names=by_kind["emg"].channel_names if n_emg else None,
            neural_names=by_kind["neural"].channel_names if n_neural else None)
        self.kinds = feature_kinds(n_emg, n_neural)
        self.n_features = len(self.names)
        self._pending: dict[str, collections.deque[np.ndarray]] = {
            k: collections.deque() for k in self.extractors}
        self._pending_bad: dict[str, collections.deque[np.ndarray]] = {
            k: collections.deque() for k in self.extractors}
        self._counts = dict.fromkeys(self.extractors, 0)
        self.frames_ = 0
        self.last_bad_ = np.zeros(0, dtype=bool)  # frames of the last push a bad sample touched

    @property
    def kinds_order(self) -> list[str]:
        return [k for k in KINDS if k in self.extractors]

    def push(self, block: Mapping[str, np.ndarray]) -> np.ndarray:
        """Raw samples (kind -> (n, C) array, any n; a kind may be missing) -> the (m, F)
        frames now complete in every stream."""
        for kind, samples in block.items():
            if samples is None or not len(samples):
                continue
            extractor = self.extractors[kind]
            frames = extractor.process(samples)
            if len(frames):
                self._pending[kind].append(frames)
                self._pending_bad[kind].append(extractor.last_bad_)
                self._counts[kind] += len(frames)
        ready = min(self._counts.values())
        if ready == 0:
            self.last_bad_ = np.zeros(0, dtype=bool)
            return np.zeros((0, self.n_features))
        parts = [self._take(self._pending[kind], ready) for kind in self.kinds_order]
        bad = [self._take(self._pending_bad[kind], ready) for kind in self.kinds_order]
        for kind in self.kinds_order:
            self._counts[kind] -= ready
        self.last_bad_ = np.logical_or.reduce(bad) if len(bad) > 1 else bad[0]
        self.frames_ += ready
        return np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]

    @staticmethod
    def _take(queue: collections.deque[np.ndarray], n: int) -> np.ndarray:
        out, need = [], n
        while need:
            head = queue[0]
            if len(head) <= need:
                out.append(queue.popleft())
                need -= len(head)
            else:
                out.append(head[:need])
                queue[0] = head[need:]
                need = 0
        return np.concatenate(out) if len(out) > 1 else out[0]

    def stats(self) -> dict[str, Any]:
        """Per stream: raw samples consumed, non-finite samples held, frames they touched."""
        return {kind: {"samples": int(ex.samples_seen_),
                       "nonfinite_samples": int(ex.nonfinite_samples_),
                       "bad_frames": int(ex.bad_frames_)}
                for kind, ex in self.extractors.items()}



class LslRawSource:
    """The live loop's ``lsl-raw`` source: raw LSL streams -> feature frames, one per tick.

    Frames queue (each steps the filter once); a backlog beyond ``max_backlog`` frames is
    dropped, oldest first, and counted (``dropped_frames``), as for ``lsl``.

    Args:
        n_channels: the decoder's C; streams giving another number of features are refused.
        name, stream_type: exactly one.
        timeout_s: how long :meth:`open` looks for the streams.
    """

    kind = "lsl-raw"

    def __init__(self, n_channels: int, *, name: str | None = None,
                 stream_type: str | None = None, timeout_s: float = 1.0, max_backlog: int = 3,
                 neural_options: Mapping[str, Any] | None = None):
        self.n_channels = int(n_channels)
        self.streams = LslRawStreams(name=name, stream_type=stream_type, timeout_s=timeout_s)
        self.max_backlog = int(max_backlog)
        self.neural_options = dict(neural_options or {})
        self.dropped_frames = 0
        self.frames: RawFrames | None = None
        self._pending: collections.deque[np.ndarray] = collections.deque()

    def open(self) -> None:
        streams = self.streams.open()
        frames = RawFrames(streams, self.neural_options)
        if frames.n_features != self.n_channels:
            self.streams.close()
            desc = ", ".join(f"{s.kind} {s.n_channels} ch at {s.rate_hz:g} Hz" for s in streams)
            raise SourceError(f"lsl-raw: the streams ({desc}) give {frames.n_features} "
                              f"features, the decoder expects {self.n_channels}")
        self.frames = frames

    def read(self, feedback: Feedback) -> np.ndarray | None:
        if self.frames is None:
            raise SourceError("lsl-raw: read before open")
        block = self.streams.pull(0.0)
        for frame in self.frames.push(block):
            self._pending.append(frame)
        while len(self._pending) > self.max_backlog:
            self._pending.popleft()
            self.dropped_frames += 1
        return self._pending.popleft() if self._pending else None

    def close(self) -> None:
        self.streams.close()
        self.frames = None



def frame_bounds(streams: Sequence[RawStream], frame: int) -> dict[str, int]:
    """The raw sample at which ``frame`` starts in each stream."""
    return {s.kind: int(FrameSchedule(s.rate_hz).end(frame - 1)) for s in streams}
