"""The raw samples of a recording, kept on disk as they come and written at the end as a raw
session file (docs/design.md, "Cued recording"; docs/formats.md, "Raw session")."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..movements import DOF_NAMES

RATE_HZ = 30.0


class RawWriter:
    """The raw samples a recording's extractors consumed, appended to files as they come, up
    to ``max_bytes`` (beyond that the raw signals are dropped and the reason kept); at the end
    a raw session file (:mod:`handtune.features.raw`) of them and the full cue timeline, from
    which :func:`~handtune.features.raw_to_session` computes the recording's features again,
    frame for frame.

    Args:
        directory: a new directory for the partial files (made here, removed at the end).
        streams: kind -> (rate_hz, channel names, dtype).
        max_bytes: the bound (0: keep nothing).
    """

    def __init__(self, directory: str | os.PathLike[str],
                 streams: Mapping[str, tuple[float, Sequence[str], Any]], max_bytes: int):
        self.streams = {k: (float(r), list(names), np.dtype(dt))
                        for k, (r, names, dt) in streams.items()}
        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self.rows = dict.fromkeys(self.streams, 0)
        self.dropped: str | None = None if self.max_bytes > 0 else "not asked for"
        self._dir = Path(directory)
        self._dir.mkdir(parents=True, exist_ok=False)
        self._files = {k: open(self._dir / f"{k}.bin", "wb")  # noqa: SIM115
                       for k in self.streams} if self.dropped is None else {}

    def write(self, block: Mapping[str, np.ndarray]) -> None:
        if self.dropped is not None:
            return
        for kind, samples in block.items():
            if samples is None or not len(samples):
                continue
            data = np.ascontiguousarray(samples, dtype=self.streams[kind][2])
            if self.bytes + data.nbytes > self.max_bytes:
                self.dropped = (f"the raw signals exceeded {self.max_bytes} bytes "
                                "(raw_max_bytes); the features are kept")
                self.discard()
                return
            self._files[kind].write(data.tobytes())
            self.bytes += data.nbytes
            self.rows[kind] += len(data)

    def finish(self, path: str | os.PathLike[str], *, timeline: np.ndarray,
               trial_frames: np.ndarray, trial_movements: Sequence[str],
               meta: Mapping[str, Any]) -> dict[str, Any] | None:
        """Write the raw session file; None when the raw signals were dropped."""
        if self.dropped is not None:
            return None
        for f in self._files.values():
            f.close()
        arrays: dict[str, Any] = {}
        names: list[str] = []
        for kind in ("neural", "emg"):
            if kind not in self.streams:
                continue
            rate, channel_names, dtype = self.streams[kind]
            rows = self.rows[kind]
            arrays[kind] = (np.memmap(self._dir / f"{kind}.bin", dtype=dtype, mode="r",
                                      shape=(rows, len(channel_names)))
                            if rows else np.zeros((0, len(channel_names)), dtype))
            arrays[f"{kind}_rate_hz"] = np.asarray(rate)
            names += channel_names
        # Frame k stands for the instant (k + 1)/30 s: kinematics sample n (time n/30 s) is
        # the cue of frame n - 1 (rest before the first), so the import reads frame k's cue.
        cue = np.concatenate([np.zeros((1, len(DOF_NAMES))), np.asarray(timeline)])
        arrays.update(
            kinematics=cue, kinematics_rate_hz=np.asarray(RATE_HZ),
            trial_bounds_s=(np.asarray(trial_frames, dtype=np.float64) + 1.0) / RATE_HZ,
            dof_names=np.asarray(DOF_NAMES), channel_names=np.asarray(names),
            trial_movements=np.asarray(list(trial_movements)),
            meta=np.asarray(json.dumps(dict(meta))))
        with open(path, "wb") as f:
            np.savez(f, **arrays)
        size = Path(path).stat().st_size
        arrays.clear()  # the memory maps close with their last reference
        self.discard()
        return {"bytes": size, "samples": dict(self.rows)}

    def discard(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}
        shutil.rmtree(self._dir, ignore_errors=True)
