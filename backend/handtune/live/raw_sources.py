"""Raw signal streams -> the decoder's 30 Hz features, live (docs/design.md, "Signals and
recording").

- :class:`RawFrames`: raw EMG (500 Hz - 4 kHz, up to 32 channels) and/or raw neural voltage
  (30 kHz) pushed in blocks of any size -> feature frames, by the streaming extractors of
  :mod:`handtune.features` (:class:`~handtune.features.EmgFeatures`,
  :class:`~handtune.features.NeuralFeatures`): the same numbers as a batch import of the same
  samples (:func:`~handtune.features.raw_to_session`), frame for frame. Columns: neural rates,
  then EMG single-ended, then pairs (:func:`~handtune.features.feature_names`). A frame is
  emitted once every stream has completed it.
- :class:`LslRawStreams`: the raw Lab Streaming Layer inlets found by a stream name or type,
  classified by their nominal rate (500 Hz - 4 kHz: EMG; 10 kHz and more: neural), aligned at
  their first common instant, with gaps in the sender's timestamps filled (see below).
- :class:`LslRawSource`: the live loop's source ``lsl-raw`` (``read`` never blocks).
- :class:`LslFrames`: an LSL stream of 30 Hz feature frames for the signal monitor and the
  recorder, which (unlike the loop's :class:`~handtune.live.sources.LslSource`) drops nothing.

**Sample bookkeeping.** Each stream's samples are counted from the first one handtune uses.
When two streams start at different instants, the earlier one's leading samples are skipped
(``round((t_late - t_early) * rate)``, from the first LSL timestamps) so that sample 0 of both
is the same instant; frame k of both then covers the same instants
(:class:`~handtune.features.FrameSchedule`). A jump of more than :data:`GAP_S` between two
consecutive timestamps means samples never came (the sender stopped, or the inlet's buffer
overflowed): the missing ``round(gap * rate) - 1`` samples are filled with NaN, which the
extractors hold at the last value and count (``bad_frames``), so the frame clock never slips.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..features import EmgFeatures, NeuralFeatures, feature_kinds, feature_names
from ..features.framing import FrameSchedule
from .sources import SourceError
from .tick import Feedback

log = logging.getLogger(__name__)

EMG_RATES_HZ = (500.0, 4000.0)  # raw EMG: any rate in this range
NEURAL_MIN_RATE_HZ = 10000.0  # raw neural voltage (30 kHz normally)
MAX_EMG_CHANNELS = 32
MAX_NEURAL_ELECTRODES = 512
GAP_S = 0.25  # a jump this long between two timestamps is samples that never came
BUFFER_S = 30  # seconds each inlet buffers (liblsl drops the oldest beyond)
KINDS = ("neural", "emg")  # column order of the features


@dataclasses.dataclass(frozen=True)
class RawStream:
    """One raw stream: ``kind`` (``emg`` or ``neural``), its LSL ``name``, ``rate_hz`` and
    raw channel names."""

    kind: str
    name: str
    rate_hz: float
    channel_names: tuple[str, ...]

    @property
    def n_channels(self) -> int:
        return len(self.channel_names)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "rate_hz": self.rate_hz,
                "channels": self.n_channels}


def raw_kind(rate_hz: float, n_channels: int, name: str = "") -> str:
    """``emg`` or ``neural`` for a raw stream's nominal rate, or a :class:`SourceError`."""
    where = f"LSL stream {name!r}: " if name else ""
    if EMG_RATES_HZ[0] <= rate_hz <= EMG_RATES_HZ[1]:
        if n_channels > MAX_EMG_CHANNELS:
            raise SourceError(f"{where}{n_channels} EMG channels, at most {MAX_EMG_CHANNELS}")
        return "emg"
    if rate_hz >= NEURAL_MIN_RATE_HZ:
        if n_channels > MAX_NEURAL_ELECTRODES:
            raise SourceError(f"{where}{n_channels} neural electrodes, at most "
                              f"{MAX_NEURAL_ELECTRODES}")
        return "neural"
    raise SourceError(f"{where}nominal rate {rate_hz:g} Hz is neither raw EMG "
                      f"({EMG_RATES_HZ[0]:g} Hz - {EMG_RATES_HZ[1]:g} Hz) nor raw neural "
                      f"(>= {NEURAL_MIN_RATE_HZ:g} Hz); 30 Hz feature frames are the 'lsl' "
                      "source")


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
        self._counts = dict.fromkeys(self.extractors, 0)
        self.frames_ = 0

    @property
    def kinds_order(self) -> list[str]:
        return [k for k in KINDS if k in self.extractors]

    def push(self, block: Mapping[str, np.ndarray]) -> np.ndarray:
        """Raw samples (kind -> (n, C) array, any n; a kind may be missing) -> the (m, F)
        frames now complete in every stream."""
        for kind, samples in block.items():
            if samples is None or not len(samples):
                continue
            frames = self.extractors[kind].process(samples)
            if len(frames):
                self._pending[kind].append(frames)
                self._counts[kind] += len(frames)
        ready = min(self._counts.values())
        if ready == 0:
            return np.zeros((0, self.n_features))
        parts = [self._take(kind, ready) for kind in self.kinds_order]
        self.frames_ += ready
        return np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]

    def _take(self, kind: str, n: int) -> np.ndarray:
        queue, out, need = self._pending[kind], [], n
        while need:
            head = queue[0]
            if len(head) <= need:
                out.append(queue.popleft())
                need -= len(head)
            else:
                out.append(head[:need])
                queue[0] = head[need:]
                need = 0
        self._counts[kind] -= n
        return np.concatenate(out) if len(out) > 1 else out[0]

    def stats(self) -> dict[str, Any]:
        """Per stream: raw samples consumed, non-finite samples held, frames they touched."""
        return {kind: {"samples": int(ex.samples_seen_),
                       "nonfinite_samples": int(ex.nonfinite_samples_),
                       "bad_frames": int(ex.bad_frames_)}
                for kind, ex in self.extractors.items()}


# -- Lab Streaming Layer -----------------------------------------------------------------------
def _resolve(name: str | None, stream_type: str | None, timeout_s: float) -> list[Any]:
    import pylsl  # the live package works without liblsl

    if (name is None) == (stream_type is None):
        raise ValueError("lsl source: give exactly one of name or type")
    prop, value = ("name", name) if name is not None else ("type", stream_type)
    found = {s.uid(): s for s in pylsl.resolve_byprop(prop, value, 1, timeout_s)}
    if found:  # a second stream (EMG beside neural) answers within a few milliseconds
        for s in pylsl.resolve_byprop(prop, value, len(found) + 1, min(0.3, timeout_s)):
            found.setdefault(s.uid(), s)
    if not found:
        raise SourceError(f"no LSL stream with {prop} {value!r} found within {timeout_s:g} s")
    return sorted(found.values(), key=lambda s: (s.name(), s.uid()))


def _labels(info: Any, n: int, prefix: str) -> tuple[str, ...]:
    """Channel labels from a full StreamInfo's ``desc/channels`` (else ``<prefix><i>``)."""
    labels = []
    try:
        ch = info.desc().child("channels").child("channel")
        while not ch.empty() and len(labels) < n:
            labels.append(ch.child_value("label"))
            ch = ch.next_sibling()
    except Exception:  # noqa: BLE001 - a stream without a description
        labels = []
    if len(labels) != n or len(set(labels)) != n or not all(labels):
        return tuple(f"{prefix}{i}" for i in range(n))
    return tuple(str(label)[:64] for label in labels)


def _channel_types(info: Any, n: int) -> list[str]:
    types = []
    try:
        ch = info.desc().child("channels").child("channel")
        while not ch.empty() and len(types) < n:
            types.append(ch.child_value("type").lower())
            ch = ch.next_sibling()
    except Exception:  # noqa: BLE001
        return []
    return types if len(types) == n else []


class _Inlet:
    """One raw inlet with its sample counter, alignment skip and gap filling; samples come
    out as ``dtype`` (float32 or float64: a gap's NaN needs a float)."""

    def __init__(self, inlet: Any, stream: RawStream, dtype: Any):
        self.inlet, self.stream, self.dtype = inlet, stream, dtype
        self.max_samples = max(int(stream.rate_hz * 2), 64)
        self.first_ts: float | None = None
        self.last_ts: float | None = None
        self.skip = 0  # leading samples still to drop (alignment)
        self.skipped = 0
        self.samples = 0  # delivered, fills included
        self.lost = 0  # filled with NaN
        self.waiting: list[tuple[float, np.ndarray]] = []  # before every stream has started
        self.chunk_ts = 0.0  # the timestamp of the last chunk's first sample

    def pull(self, timeout: float) -> np.ndarray:
        kwargs: dict[str, Any] = {"timeout": timeout, "max_samples": self.max_samples,
                                  "as_numpy": True}
        if timeout > 0:
            kwargs["min_samples"] = 1
        data, ts = self.inlet.pull_chunk(**kwargs)
        if data is None or not len(ts):
            return np.zeros((0, self.stream.n_channels), self.dtype)
        data = np.asarray(data, dtype=self.dtype)
        ts = np.asarray(ts, dtype=np.float64)
        self.chunk_ts = float(ts[0])
        if self.first_ts is None:
            self.first_ts = float(ts[0])
        else:
            data, ts = self._fill(data, ts, float(self.last_ts))
        self.last_ts = float(ts[-1])
        return data

    def _fill(self, data: np.ndarray, ts: np.ndarray, last: float) -> tuple[np.ndarray, Any]:
        """NaN rows where the timestamps jump by more than GAP_S."""
        steps = np.diff(np.concatenate([[last], ts]))
        jumps = np.flatnonzero(steps > GAP_S)
        if not len(jumps):
            return data, ts
        rate = self.stream.rate_hz
        parts, at = [], 0
        for j in jumps:
            missing = max(round(steps[j] * rate) - 1, 0)
            parts.append(data[at:j])
            parts.append(np.full((missing, data.shape[1]), np.nan))
            self.lost += missing
            at = j
        parts.append(data[at:])
        return np.concatenate(parts), ts

    def close(self) -> None:
        try:
            self.inlet.close_stream()
        except Exception:  # the sender may already be gone
            log.debug("lsl close_stream failed", exc_info=True)


class LslRawStreams:
    """The raw LSL streams of one name or type: at most one EMG and one neural stream.

    Args:
        name, stream_type: exactly one: the streams' LSL name or type.
        timeout_s: how long :meth:`open` looks for them.
        buffer_s: what each inlet buffers (seconds).
    """

    def __init__(self, *, name: str | None = None, stream_type: str | None = None,
                 timeout_s: float = 1.0, buffer_s: int = BUFFER_S):
        if (name is None) == (stream_type is None):
            raise ValueError("lsl-raw source: give exactly one of name or type")
        self.name, self.stream_type = name, stream_type
        self.timeout_s = float(timeout_s)
        self.buffer_s = int(buffer_s)
        self.streams: list[RawStream] = []
        self._inlets: list[_Inlet] = []
        self._started = False

    def open(self) -> list[RawStream]:
        import pylsl

        infos = _resolve(self.name, self.stream_type, self.timeout_s)
        kinds: dict[str, _Inlet] = {}
        try:
            for info in infos:
                n, rate = info.channel_count(), info.nominal_srate()
                kind = raw_kind(rate, n, info.name())
                if kind in kinds:
                    raise SourceError(
                        f"two raw {kind} streams match ({kinds[kind].stream.name!r} and "
                        f"{info.name()!r}); name one of them")
                if info.channel_format() in (pylsl.cf_string, pylsl.cf_undefined):
                    raise SourceError(f"LSL stream {info.name()!r}: not numeric")
                inlet = pylsl.StreamInlet(info, max_buflen=self.buffer_s, recover=True,
                                          processing_flags=pylsl.proc_clocksync)
                inlet.open_stream(self.timeout_s)
                full = inlet.info(self.timeout_s)
                stream = RawStream(kind, info.name(), float(rate), _labels(full, n, kind))
                # float32 holds 8- and 16-bit samples exactly; wider ones need float64
                dtype = (np.float32 if info.channel_format() in (
                    pylsl.cf_float32, pylsl.cf_int8, pylsl.cf_int16) else np.float64)
                kinds[kind] = _Inlet(inlet, stream, dtype)
        except BaseException:
            for inlet in kinds.values():
                inlet.close()
            raise
        self._inlets = [kinds[k] for k in KINDS if k in kinds]
        self.streams = [i.stream for i in self._inlets]
        return self.streams

    def pull(self, wait_s: float = 0.0) -> dict[str, np.ndarray]:
        """New aligned samples of each stream (kind -> (n, C)); waits up to ``wait_s`` for the
        first stream's first sample."""
        if not self._inlets:
            raise SourceError("lsl-raw: pull before open")
        out = {}
        for i, inlet in enumerate(self._inlets):
            out[inlet.stream.kind] = inlet.pull(wait_s if i == 0 else 0.0)
        if not self._started:
            for inlet in self._inlets:
                if len(out[inlet.stream.kind]):
                    inlet.waiting.append((inlet.chunk_ts, out[inlet.stream.kind]))
                    # a stream that never starts must not grow the other's wait for ever
                    keep = int(BUFFER_S * inlet.stream.rate_hz)
                    while sum(len(w) for _, w in inlet.waiting[1:]) > keep:
                        inlet.skipped += len(inlet.waiting.pop(0)[1])
                        inlet.first_ts = inlet.waiting[0][0]
            if any(i.first_ts is None for i in self._inlets):
                return {i.stream.kind: np.zeros((0, i.stream.n_channels), i.dtype)
                        for i in self._inlets}
            self._align()
            out = {i.stream.kind: np.concatenate([w for _, w in i.waiting])
                   for i in self._inlets}
            for inlet in self._inlets:
                inlet.waiting = []
            self._started = True
        for inlet in self._inlets:
            data = out[inlet.stream.kind]
            if inlet.skip:
                cut = min(inlet.skip, len(data))
                data = data[cut:]
                inlet.skip -= cut
                inlet.skipped += cut
            inlet.samples += len(data)
            out[inlet.stream.kind] = data
        return out

    @property
    def dtypes(self) -> dict[str, Any]:
        """kind -> the float dtype its samples come out as."""
        return {i.stream.kind: np.dtype(i.dtype) for i in self._inlets}

    def _align(self) -> None:
        start = max(float(i.first_ts) for i in self._inlets)
        for inlet in self._inlets:
            inlet.skip = max(round((start - float(inlet.first_ts)) * inlet.stream.rate_hz), 0)

    def stats(self) -> dict[str, Any]:
        return {i.stream.kind: {"name": i.stream.name, "rate_hz": i.stream.rate_hz,
                                "samples": i.samples, "skipped_for_alignment": i.skipped,
                                "lost_samples": i.lost, "first_timestamp": i.first_ts}
                for i in self._inlets}

    def close(self) -> None:
        inlets, self._inlets = self._inlets, []
        for inlet in inlets:
            inlet.close()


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


class LslFrames:
    """An LSL stream of 30 Hz feature frames, every frame kept (the monitor and recorder's
    ``lsl`` source). Channel kinds come from the stream's ``desc/channels/channel/type``
    (``neural`` or ``emg``), else every channel counts as ``emg``; names from the labels."""

    def __init__(self, *, name: str | None = None, stream_type: str | None = None,
                 timeout_s: float = 1.0):
        self.name, self.stream_type, self.timeout_s = name, stream_type, float(timeout_s)
        self._inlet: Any = None
        self.channel_names: tuple[str, ...] = ()
        self.channel_kinds: tuple[str, ...] = ()
        self.stream_name = ""
        self.rate_hz = 30.0

    def open(self) -> None:
        import pylsl

        infos = _resolve(self.name, self.stream_type, self.timeout_s)
        if len(infos) > 1:
            raise SourceError(f"{len(infos)} LSL streams match; name one of them")
        info = infos[0]
        inlet = pylsl.StreamInlet(info, max_buflen=BUFFER_S, recover=True)
        inlet.open_stream(self.timeout_s)
        full = inlet.info(self.timeout_s)
        n = info.channel_count()
        self.channel_names = _labels(full, n, "channel")
        types = _channel_types(full, n)
        self.channel_kinds = tuple(t if t in KINDS else "emg" for t in types) or ("emg",) * n
        self.stream_name = info.name()
        self.rate_hz = float(info.nominal_srate() or 30.0)
        self._inlet = inlet

    @property
    def n_channels(self) -> int:
        return len(self.channel_names)

    def pull(self, wait_s: float) -> np.ndarray:
        kwargs: dict[str, Any] = {"timeout": wait_s, "max_samples": 4096, "as_numpy": True}
        if wait_s > 0:
            kwargs["min_samples"] = 1
        data, ts = self._inlet.pull_chunk(**kwargs)
        if data is None or not len(ts):
            return np.zeros((0, self.n_channels))
        return np.asarray(data, dtype=np.float64)

    def close(self) -> None:
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception:
                log.debug("lsl close_stream failed", exc_info=True)


def frame_bounds(streams: Sequence[RawStream], frame: int) -> dict[str, int]:
    """The raw sample at which ``frame`` starts in each stream."""
    return {s.kind: int(FrameSchedule(s.rate_hz).end(frame - 1)) for s in streams}
