"""Training sessions: :class:`Session` (its derived views and :meth:`Session.save`) and
:func:`load_session` (docs/design.md, "Training session file (format 1)")."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..files import write_atomic
from ..movements import movement_label
from .budget import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MEMORY_BYTES,
)
from .checks import (
    CHANNEL_KINDS,
    CHUNK_ELEMENTS,
    SessionError,
    as_float_matrix,
    as_int_matrix,
    as_rate,
    as_strings,
    check_meta,
    check_session,
)
from .file import (
    FORMAT_VERSION,
    check_zip_members,
    compact_dtype,
    not_a_zip,
    read_arrays,
)

RATE_HZ = 30.0  # the feature rate of sessions and of the live loop (docs/design.md)


@dataclasses.dataclass(frozen=True, eq=False)
class Session:
    """One training session.

    Attributes:
        features: (T, C) float64 feature samples.
        kinematics: (T, D) float64 cue in [-1, 1].
        rate_hz: sample rate of both, normally 30.
        trial_bounds: (N, 2) int64 ``[start, stop)`` of each trial's cue window.
        channel_kinds: (C,) ``"neural"`` or ``"emg"``.
        dof_names: (D,) names from :data:`DOF_NAMES`.
        channel_names: (C,) names, or None.
        trial_movements: (N,) labels, or None (then derived from the cue's signs).
        meta: JSON-able dict (participant, date, notes, generator settings).
    """

    features: np.ndarray
    kinematics: np.ndarray
    rate_hz: float
    trial_bounds: np.ndarray
    channel_kinds: tuple[str, ...]
    dof_names: tuple[str, ...]
    channel_names: tuple[str, ...] | None = None
    trial_movements: tuple[str, ...] | None = None
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("features", as_float_matrix("features", self.features))
        set_("kinematics", as_float_matrix("kinematics", self.kinematics))
        set_("rate_hz", as_rate("rate_hz", self.rate_hz))
        set_("trial_bounds", as_int_matrix("trial_bounds", self.trial_bounds))
        set_("channel_kinds", as_strings("channel_kinds", self.channel_kinds))
        set_("dof_names", as_strings("dof_names", self.dof_names))
        if self.channel_names is not None:
            set_("channel_names", as_strings("channel_names", self.channel_names))
        if self.trial_movements is not None:
            set_("trial_movements", as_strings("trial_movements", self.trial_movements))
        check_meta(self.meta)  # checks.py: each value, then the values together
        check_session(self)
        self.features.flags.writeable = False
        self.kinematics.flags.writeable = False
        self.trial_bounds.flags.writeable = False

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return self.features.shape[0]

    @property
    def n_channels(self) -> int:
        return self.features.shape[1]

    @property
    def n_dofs(self) -> int:
        return self.kinematics.shape[1]

    @property
    def n_trials(self) -> int:
        return self.trial_bounds.shape[0]

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.rate_hz

    def fingerprint(self) -> str:
        """A short digest that tells this recording from another (its shape, rate, trial
        bounds, cue and every 16th feature row): a decoder remembers the session it trained
        on, so that scoring its "test trials" on another session is caught. Milliseconds."""
        digest = hashlib.blake2b(digest_size=12)
        digest.update(json.dumps([self.features.shape, self.rate_hz]).encode())
        for array in (self.trial_bounds, self.kinematics):
            digest.update(np.ascontiguousarray(array).data)
        strided = self.features[::16]  # hashed in row blocks: the same bytes, no big copy
        step = max(1, CHUNK_ELEMENTS // max(1, self.n_channels))
        for start in range(0, len(strided), step):
            digest.update(np.ascontiguousarray(strided[start : start + step]).data)
        return digest.hexdigest()

    def channel_counts(self) -> dict[str, int]:
        """Number of channels of each kind, e.g. ``{"neural": 192, "emg": 528}``."""
        kinds = np.asarray(self.channel_kinds)
        return {kind: int(np.sum(kinds == kind)) for kind in CHANNEL_KINDS}

    # -- derived views ----------------------------------------------------------------------
    def segments(self) -> np.ndarray:
        """(N, 2) sample ranges that partition the session, one per trial.

        Trial i owns its cue window and half the rest on each side (docs/design.md, "Trial
        segments"): from the midpoint between the previous stop and its start to the midpoint
        between its stop and the next start; the first from 0, the last to the end.
        """
        bounds = self.trial_bounds
        n = len(bounds)
        segments = np.empty((n, 2), dtype=np.int64)
        if n == 0:
            return segments
        mids = (bounds[:-1, 1] + bounds[1:, 0]) // 2
        segments[0, 0] = 0
        segments[1:, 0] = mids
        segments[:-1, 1] = mids
        segments[-1, 1] = self.n_samples
        return segments

    def intended(self) -> np.ndarray:
        """(N, D) bool: DOF d is intended in trial i when the cue moves it in the window."""
        out = np.zeros((self.n_trials, self.n_dofs), dtype=bool)
        for i, (start, stop) in enumerate(self.trial_bounds):
            out[i] = np.any(self.kinematics[start:stop] != 0.0, axis=0)
        return out

    def movements(self) -> tuple[str, ...]:
        """Movement label per trial: ``trial_movements`` or one derived from the cue's signs."""
        if self.trial_movements is not None:
            return self.trial_movements
        labels = []
        for start, stop in self.trial_bounds:
            window = self.kinematics[start:stop]
            peak = window[np.argmax(np.abs(window), axis=0), np.arange(self.n_dofs)]
            labels.append(movement_label(peak, self.dof_names))
        return tuple(labels)

    def aligned(self, lag: int) -> Session:
        """The lag-aligned session: kinematics delayed by ``lag`` samples (the first at rest),
        trial bounds moved by +lag and clipped to T. Features are shared, not copied."""
        lag = int(lag)
        if lag < 0 or lag >= self.n_samples:
            raise SessionError(f"lag: {lag} samples is outside [0, {self.n_samples})")
        if lag == 0:
            return self
        kinematics = np.zeros_like(self.kinematics)
        kinematics[lag:] = self.kinematics[: self.n_samples - lag]
        bounds = np.minimum(self.trial_bounds + lag, self.n_samples)
        keep = bounds[:, 1] > bounds[:, 0]
        movements = self.movements()
        return dataclasses.replace(
            self,
            kinematics=kinematics,
            trial_bounds=bounds[keep],
            trial_movements=tuple(m for m, k in zip(movements, keep) if k),
            meta={**self.meta, "lag_samples": lag},
        )

    # -- file format 1 ----------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], *, compact: bool = False) -> None:
        """Write format 1 (``.npz``, no pickles) atomically: temporary name, then rename.

        ``compact``: store ``features`` in the smallest dtype that holds every value exactly
        (whole numbers as int8 ... int32, else float32 when every value is a float32, else
        float64), written in row blocks: an import of integer features does not grow eightfold
        on the way to the store, and loading gives the same float64 session (and the same
        fingerprint). Uncompressed either way, so the store can map the arrays."""
        path = Path(path)
        if compact:
            self._save_compact(path)
            return
        small = self._small_arrays()
        arrays = {"format": small.pop("format"), "features": self.features, **small}
        write_atomic(path, lambda f: np.savez(f, **arrays))

    def _small_arrays(self) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {
            "format": np.asarray(FORMAT_VERSION, dtype=np.int64),
            "kinematics": self.kinematics,
            "rate_hz": np.asarray(self.rate_hz, dtype=np.float64),
            "trial_bounds": self.trial_bounds,
            "channel_kinds": np.asarray(self.channel_kinds, dtype=str),
            "dof_names": np.asarray(self.dof_names, dtype=str),
            "meta": np.asarray(json.dumps(self.meta)),
        }
        if self.channel_names is not None:
            arrays["channel_names"] = np.asarray(self.channel_names, dtype=str)
        if self.trial_movements is not None:
            arrays["trial_movements"] = np.asarray(self.trial_movements, dtype=str)
        return arrays

    def _save_compact(self, path: Path) -> None:
        dtype = compact_dtype(self.features)
        features = self.features
        step = max(1, CHUNK_ELEMENTS // max(1, self.n_channels))

        def write(f: Any) -> None:
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
                with archive.open("features.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array_header_1_0(member, {
                        "descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                        "shape": features.shape})
                    for start in range(0, len(features), step):
                        member.write(features[start : start + step].astype(dtype).tobytes())
                for key, value in self._small_arrays().items():
                    with archive.open(f"{key}.npy", "w", force_zip64=True) as member:
                        np.lib.format.write_array(member, np.asanyarray(value),
                                                  allow_pickle=False)

        write_atomic(path, write)


def load_session(path: str | os.PathLike[str], *, max_bytes: int = DEFAULT_MAX_BYTES,
                 memory_bytes: int | None = DEFAULT_MEMORY_BYTES) -> Session:
    """Read and validate a format-1 session file.

    Every array's declared size is checked against ``max_bytes`` (in total) from the zip
    directory and the ``.npy`` headers before any array is read, so a zip bomb or a huge
    declared shape is refused without touching memory; then what loading will allocate (the
    arrays, float64 copies of other dtypes, Python strings) against ``memory_bytes``
    (:class:`TooLarge`; None: no budget). Raises :class:`SessionError`.
    """
    path = Path(path)
    if path.is_file():
        check_zip_members(path)
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise SessionError(f"{path.name}: no such file") from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise SessionError(f"{path.name}: {not_a_zip(path, exc)}") from None
    with archive:
        return Session(**read_arrays(archive, max_bytes, memory_bytes))
