"""An LSL stream of 30 Hz feature frames for the signal monitor and the recorder (the ``lsl``
source), every frame kept, its timestamps watched (docs/design.md, "Source checks")."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from .lsl_inlets import BUFFER_S, KINDS, _announced, _channel_types, _labels, _resolve, _resolver
from .source_checks import RECHECK_S, SourceProblem, StreamWatch, check_frame_rate
from .sources import SourceError

log = logging.getLogger(__name__)


class LslFrames:
    """An LSL stream of 30 Hz feature frames, every frame kept (the monitor and recorder's
    ``lsl`` source). Channel kinds come from the stream's ``desc/channels/channel/type``
    (``neural`` or ``emg``), else every channel counts as ``emg``; names from the labels. A
    stream whose nominal rate is not ~30 Hz is refused (a raw stream is ``lsl-raw``); the
    timestamps are watched (:class:`StreamWatch`) and the frame right after a gap is marked
    in ``last_bad_``."""

    def __init__(self, *, name: str | None = None, stream_type: str | None = None,
                 timeout_s: float = 1.0):
        self.name, self.stream_type, self.timeout_s = name, stream_type, float(timeout_s)
        self._inlet: Any = None
        self.channel_names: tuple[str, ...] = ()
        self.channel_kinds: tuple[str, ...] = ()
        self.stream_name = ""
        self.rate_hz = 30.0
        self.watch: StreamWatch | None = None
        self.problems: list[SourceProblem] = []
        self.last_bad_ = np.zeros(0, dtype=bool)
        self._resolver: Any = None
        self._uid = ""
        self._checked = -float("inf")

    def open(self) -> None:
        import pylsl

        infos = _resolve(self.name, self.stream_type, self.timeout_s)
        if len(infos) > 1:
            raise SourceError(f"{len(infos)} LSL streams match; name one of them")
        info = infos[0]
        try:
            check_frame_rate(info.name(), info.nominal_srate())
        except ValueError as exc:
            raise SourceError(str(exc)) from None
        inlet = pylsl.StreamInlet(info, max_buflen=BUFFER_S, recover=True,
                                  processing_flags=pylsl.proc_clocksync)
        inlet.open_stream(self.timeout_s)
        full = inlet.info(self.timeout_s)
        n = info.channel_count()
        self.channel_names = _labels(full, n, "channel")
        types = _channel_types(full, n)
        self.channel_kinds = tuple(t if t in KINDS else "emg" for t in types) or ("emg",) * n
        self.stream_name = info.name()
        self.rate_hz = float(info.nominal_srate())
        self.watch = StreamWatch(self.stream_name, self.rate_hz, n)
        self._resolver = _resolver(info.source_id(), self.stream_name)
        self._uid = info.uid()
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
            self.last_bad_ = np.zeros(0, dtype=bool)
            return np.zeros((0, self.n_channels))
        data = np.asarray(data, dtype=np.float64)
        assert self.watch is not None
        gaps, problems = self.watch.timestamps(np.asarray(ts))
        self.problems += problems
        bad = ~np.isfinite(data).all(axis=1)
        for j, _ in gaps:  # frames never came before it: no frame is filled in
            bad[j] = True
        self.last_bad_ = bad
        return data

    def take_problems(self, now: float) -> list[SourceProblem]:
        """As :meth:`LslRawStreams.take_problems`."""
        out, self.problems = self.problems, []
        if now - self._checked >= RECHECK_S and self.watch is not None:
            self._checked = now
            info = _announced(self._resolver, self.stream_name, self._uid)
            if info is not None:
                out += self.watch.announce(info.nominal_srate(), info.channel_count())
        return out

    def blocking(self) -> str | None:
        return None if self.watch is None else self.watch.blocking()

    def recheck_soon(self) -> None:
        self._checked = -float("inf")

    def close(self) -> None:
        self._resolver = None
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception:
                log.debug("lsl close_stream failed", exc_info=True)
