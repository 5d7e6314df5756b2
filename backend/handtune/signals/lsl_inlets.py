"""Lab Streaming Layer inlets of the monitor and the recorder (docs/design.md, "Signals and
recording"): the raw streams of one name or type (:class:`LslRawStreams`), classified by their
nominal rate (500 Hz - 4 kHz: EMG; 10 kHz and more: neural), aligned at their first common
instant, gaps in the sender's timestamps filled with NaN; and the helpers of a stream of 30 Hz
feature frames (:class:`~.lsl_frames.LslFrames`), every frame kept. Both watch their streams as :mod:`.source_checks`
defines (gaps, the effective rate, the announced rate and channel count) and hand what they
found to :meth:`take_problems`. :class:`LslFrames` is in :mod:`.lsl_frames`.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import numpy as np

from .source_checks import RECHECK_S, SourceProblem, StreamWatch
from .sources import SourceError

log = logging.getLogger(__name__)

EMG_RATES_HZ = (500.0, 4000.0)  # raw EMG: any rate in this range
NEURAL_MIN_RATE_HZ = 10000.0  # raw neural voltage (30 kHz normally)
MAX_EMG_CHANNELS = 32
MAX_NEURAL_ELECTRODES = 512
BUFFER_S = 30  # seconds each inlet buffers (liblsl drops the oldest beyond)
# Streams whose first stamps are closer than this start together. Each inlet's clock
# correction is estimated on its own, and on a busy machine two inlets of one sender differ
# by up to ~1 ms: aligning finer follows that noise and throws away real samples of one
# stream (and, in a lock-step sender, the first frame never completes). 2 ms is 6 % of a
# feature frame.
ALIGN_TOLERANCE_S = 0.002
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


MAX_FILL_S = 2.0  # at most this much of one gap is filled with NaN (memory stays bounded)


class _Inlet:
    """One raw inlet with its sample counter, alignment skip and gap filling; samples come
    out as ``dtype`` (float32 or float64: a gap's NaN needs a float). ``watch`` checks its
    timestamps; what it finds waits in ``problems``."""

    def __init__(self, inlet: Any, stream: RawStream, dtype: Any, source_id: str = ""):
        self.inlet, self.stream, self.dtype = inlet, stream, dtype
        self.source_id = source_id
        self.uid = ""
        self.watch = StreamWatch(stream.name, stream.rate_hz, stream.n_channels)
        self.problems: list[SourceProblem] = []
        self.max_samples = max(int(stream.rate_hz * 2), 64)
        self.first_ts: float | None = None
        self.last_ts: float | None = None
        self.skip = 0  # leading samples still to drop (alignment)
        self.skipped = 0
        self.samples = 0  # delivered, fills included
        self.lost = 0  # filled with NaN
        self.unfilled = 0  # lost beyond MAX_FILL_S of a gap: not filled, so not aligned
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
        gaps, problems = self.watch.timestamps(ts)
        self.problems += problems
        if gaps:
            data = self._fill(data, gaps)
        self.last_ts = float(ts[-1])
        return data

    def _fill(self, data: np.ndarray, gaps: list[tuple[int, int]]) -> np.ndarray:
        """NaN rows for the samples that never came (:mod:`.source_checks`, gap)."""
        parts, at = [], 0
        cap = int(MAX_FILL_S * self.stream.rate_hz)
        for j, missing in gaps:
            parts.append(data[at:j])
            # a longer gap pauses the recording all the same: its fill is bounded (a sender's
            # clock that jumps a day ahead must not allocate a day of samples)
            parts.append(np.full((min(missing, cap), data.shape[1]), np.nan, self.dtype))
            self.lost += missing
            self.unfilled += max(missing - cap, 0)
            at = j
        parts.append(data[at:])
        return np.concatenate(parts)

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
        self._resolvers: list[Any] = []
        self._checked = -float("inf")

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
                kinds[kind] = _Inlet(inlet, stream, dtype, info.source_id())
                kinds[kind].uid = info.uid()
        except BaseException:
            for inlet in kinds.values():
                inlet.close()
            raise
        self._inlets = [kinds[k] for k in KINDS if k in kinds]
        self.streams = [i.stream for i in self._inlets]
        # what each stream announces, watched in the background (liblsl re-connects a stream
        # with a source id to a restarted sender whatever its rate)
        self._resolvers = [_resolver(i.source_id, i.stream.name) for i in self._inlets]
        return self.streams

    def take_problems(self, now: float) -> list[SourceProblem]:
        """What the checks found since the last call; every :data:`RECHECK_S` (``now``: the
        receiver's clock) also the rate and channel count the streams announce now."""
        out: list[SourceProblem] = []
        if now - self._checked >= RECHECK_S:
            self._checked = now
            for inlet, resolver in zip(self._inlets, self._resolvers):
                info = _announced(resolver, inlet.stream.name, inlet.uid)
                if info is not None:
                    out += inlet.watch.announce(info.nominal_srate(), info.channel_count())
        for inlet in self._inlets:
            out, inlet.problems = inlet.problems + out, []
        return out

    def blocking(self) -> str | None:
        """Why these streams cannot be recorded from now (:meth:`StreamWatch.blocking`)."""
        for inlet in self._inlets:
            reason = inlet.watch.blocking()
            if reason is not None:
                return reason
            if inlet.unfilled and len(self._inlets) > 1:
                return (f"stream {inlet.stream.name!r} lost "
                        f"{inlet.unfilled / inlet.stream.rate_hz:.1f} s more than the "
                        f"{MAX_FILL_S:g} s a gap is filled with: the streams no longer line up")
        return None

    def recheck_soon(self) -> None:
        """Compare the announced rate and channel count at the next :meth:`take_problems`."""
        self._checked = -float("inf")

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
            early = start - float(inlet.first_ts)
            inlet.skip = round(early * inlet.stream.rate_hz) if early > ALIGN_TOLERANCE_S else 0

    def stats(self) -> dict[str, Any]:
        return {i.stream.kind: {"name": i.stream.name, "rate_hz": i.stream.rate_hz,
                                "samples": i.samples, "skipped_for_alignment": i.skipped,
                                "lost_samples": i.lost, "first_timestamp": i.first_ts,
                                **i.watch.to_dict()}
                for i in self._inlets}

    def close(self) -> None:
        inlets, self._inlets = self._inlets, []
        self._resolvers = []
        for inlet in inlets:
            inlet.close()


def _resolver(source_id: str, name: str) -> Any:
    """A background resolver of one stream: by its source id (what liblsl re-connects by),
    else its name."""
    import pylsl

    if source_id:
        return pylsl.ContinuousResolver(prop="source_id", value=source_id)
    return pylsl.ContinuousResolver(prop="name", value=name)


def _announced(resolver: Any, name: str, uid: str) -> Any:
    """The StreamInfo a stream announces now: a newer sender's (another uid) when the one
    opened is gone, else the one opened; None when none is seen."""
    try:
        infos = [i for i in resolver.results() if i.name() == name]
    except Exception:  # the resolver is advice, never fatal
        log.debug("lsl resolver failed", exc_info=True)
        return None
    if not infos:
        return None
    newer = [i for i in infos if i.uid() != uid]
    return newer[-1] if newer else infos[0]
