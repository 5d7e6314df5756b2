"""Sources and decoders from plain, picklable specs, so that whichever process runs the loop
(the server's or the live process, :mod:`.process`) builds them itself from files.

A source spec is a dict that :meth:`handtune.live.LiveBridge.resolve_source` has checked:
``{"kind": "replay", "session_path", "loop"}``, ``{"kind": "simulator", "preset", "seed",
"stream_seed", "reaction_ticks", "correction", "integral", "programme"}`` or ``{"kind":
"lsl", "name", "type", "timeout_s", "max_backlog"}`` or ``{"kind": "lsl-raw", "name", "type",
"timeout_s", "max_backlog"}`` (raw EMG and/or neural streams, :mod:`handtune.signals.raw_sources`).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..decoder import Decoder
from ..movements import DOF_NAMES, MOVEMENTS_16
from ..session import load_session
from ..signals.sources import LslSource, ReplaySource, SimulatorSource, movement_programme
from .tick import Source

_DECODERS: dict[tuple[str, int], Decoder] = {}
_LOCK = threading.Lock()


def load_decoder(path: str | os.PathLike[str]) -> Decoder:
    """A decoder file, kept while it is unchanged (its name and modification time)."""
    key = (str(path), os.stat(path).st_mtime_ns)
    with _LOCK:
        if key not in _DECODERS:
            if len(_DECODERS) >= 4:
                _DECODERS.pop(next(iter(_DECODERS)))
            _DECODERS[key] = Decoder.from_json(Path(path).read_text())
        return _DECODERS[key]


def movements_for(decoder: Decoder) -> list[tuple[str, Any]]:
    """The paper's 16 task movements that this decoder's DOFs can show."""
    return [(label, d) for label, d in MOVEMENTS_16
            if all(DOF_NAMES[j] in decoder.dof_names_ for j in d.nonzero()[0])]


def make_source(spec: Mapping[str, Any], decoder: Decoder) -> Source:
    """The source a checked spec describes, for this decoder."""
    kind = spec["kind"]
    if kind == "replay":
        return ReplaySource.from_session(load_session(spec["session_path"]), loop=spec["loop"])
    if kind == "simulator":
        from ..simulate import Participant  # the simulator only when asked for

        shown = movements_for(decoder)
        programme = (movement_programme(shown, rate_hz=decoder.rate_hz_)
                     if spec["programme"] and shown else None)
        return SimulatorSource(
            Participant.from_preset(spec["preset"], spec["seed"]), decoder.dof_names_,
            seed=spec["stream_seed"], reaction=spec["reaction_ticks"],
            correction=spec["correction"], integral=spec["integral"], programme=programme)
    if kind == "lsl":
        return LslSource(len(decoder.baseline_), name=spec["name"], stream_type=spec["type"],
                         timeout_s=spec["timeout_s"], max_backlog=spec["max_backlog"])
    if kind == "lsl-raw":
        from ..signals.raw_sources import LslRawSource

        return LslRawSource(len(decoder.baseline_), name=spec["name"],
                            stream_type=spec["type"], timeout_s=spec["timeout_s"],
                            max_backlog=spec["max_backlog"])
    raise ValueError(f"source.kind: unknown {kind!r}")
