"""Sources as blocks of samples for the signal monitor and the recorder (docs/design.md,
"Signals and recording"): raw LSL streams (``lsl-raw``), 30 Hz feature frames from LSL
(``lsl``), a simulator or a stored session (``simulator``, ``replay``: one frame per slot).
Each adapter opens its source, pulls what came and hands over what the source checks found
(:meth:`_Adapter.take_problems`, :mod:`.source_checks`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..movements import DOF_NAMES, MOVEMENTS_13
from ..session import load_session
from .lsl_frames import LslFrames
from .lsl_inlets import LslRawStreams, RawStream
from .monitor import Channel
from .raw_sources import RawFrames
from .source import Feedback
from .source_checks import FRAME_RATE_HZ, SourceProblem
from .sources import ReplaySource, SimulatorSource, movement_programme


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

    def frame_bad(self, frames: np.ndarray) -> np.ndarray:
        """(n,) bool: the frames of the last pull that are not good data (non-finite)."""
        return ~np.isfinite(frames).all(axis=1)

    def take_problems(self, now: float) -> list[SourceProblem]:
        """What the source checks found since the last call (``now``: the receiver's
        clock)."""
        return []

    def blocking(self) -> str | None:
        """Why the source cannot be recorded from now (a changed rate or channel count)."""
        return None

    def stream_checks(self) -> dict[str, Any]:
        """Per stream key: the timestamp checks' numbers (gaps, rates)."""
        return {}

    def recheck_soon(self) -> None:
        """Compare the announced rate and channel count at the next :meth:`take_problems`
        (samples came back)."""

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

    def take_problems(self, now: float) -> list[SourceProblem]:
        return self.streams.take_problems(now)

    def blocking(self) -> str | None:
        return self.streams.blocking()

    def recheck_soon(self) -> None:
        self.streams.recheck_soon()

    def stream_checks(self) -> dict[str, Any]:
        return {kind: {k: v for k, v in stats.items()
                       if k in ("gaps", "missing_samples", "effective_rate_hz",
                                "announced_rate_hz", "announced_channels")}
                for kind, stats in self.streams.stats().items()}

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
            # The hand shows the cue: the participant mimics it as in a training session
            # (stream seed s records session s of simulate_session).
            self.source = SimulatorSource(
                participant, DOF_NAMES, seed=spec.get("stream_seed", 0),
                reaction=spec.get("reaction_ticks"), correction=spec.get("correction", 0.3),
                integral=spec.get("integral", 0.0), mimic=True)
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

    def frame_bad(self, frames: np.ndarray) -> np.ndarray:
        return self.inlet.last_bad_  # non-finite, or right after a gap

    def take_problems(self, now: float) -> list[SourceProblem]:
        return self.inlet.take_problems(now)

    def blocking(self) -> str | None:
        return self.inlet.blocking()

    def recheck_soon(self) -> None:
        self.inlet.recheck_soon()

    def stream_checks(self) -> dict[str, Any]:
        return {} if self.inlet.watch is None else {"frames": self.inlet.watch.to_dict()}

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
