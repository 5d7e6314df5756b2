"""Training sessions: the data model, file format 1 and its validation.

A session is what the participant produced while mimicking cued hand movements: feature
samples (firing rates, EMG MAV) at ``rate_hz`` beside the cued kinematics, cut into trials.
See ``docs/design.md``, "Training session file (format 1)", and ``docs/formats.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .files import write_atomic
from .movements import DOF_NAMES, movement_label

__all__ = ["CHANNEL_KINDS", "DOF_NAMES", "Session", "SessionError", "load_session"]

CHANNEL_KINDS: tuple[str, ...] = ("neural", "emg")
FORMAT_VERSION = 1
DEFAULT_MAX_BYTES = 2 * 1024**3  # decompressed arrays; a standard session is ~75 MB
REQUIRED_KEYS = ("features", "kinematics", "rate_hz", "trial_bounds", "channel_kinds", "dof_names")
OPTIONAL_KEYS = ("channel_names", "trial_movements", "meta", "format")


class SessionError(ValueError):
    """A session (file or arrays) is malformed; the message names the key and the problem."""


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
        set_("features", _float_matrix("features", self.features))
        set_("kinematics", _float_matrix("kinematics", self.kinematics))
        set_("rate_hz", _rate("rate_hz", self.rate_hz))
        set_("trial_bounds", _int_matrix("trial_bounds", self.trial_bounds))
        set_("channel_kinds", _strings("channel_kinds", self.channel_kinds))
        set_("dof_names", _strings("dof_names", self.dof_names))
        if self.channel_names is not None:
            set_("channel_names", _strings("channel_names", self.channel_names))
        if self.trial_movements is not None:
            set_("trial_movements", _strings("trial_movements", self.trial_movements))
        if not isinstance(self.meta, dict):
            raise SessionError(f"meta: expected a JSON object, got {type(self.meta).__name__}")
        try:  # it travels as JSON (file, API): strict JSON, no NaN or Infinity
            json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise SessionError(f"meta: not storable as JSON ({exc})") from None
        _validate(self)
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
        for array in (self.trial_bounds, self.kinematics, self.features[::16]):
            digest.update(np.ascontiguousarray(array).data)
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
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write format 1 (``.npz``, no pickles) atomically: temporary name, then rename."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.asarray(FORMAT_VERSION, dtype=np.int64),
            "features": self.features,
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
        write_atomic(path, lambda f: np.savez(f, **arrays))


def load_session(path: str | os.PathLike[str], *, max_bytes: int = DEFAULT_MAX_BYTES) -> Session:
    """Read and validate a format-1 session file.

    Every array's declared size is checked against ``max_bytes`` (in total) from the zip
    directory and the ``.npy`` headers before any array is read, so a zip bomb or a huge
    declared shape is refused without touching memory. Raises :class:`SessionError`.
    """
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise SessionError(f"{path.name}: no such file") from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise SessionError(f"{path.name}: not a .npz (zip) file: {exc}") from None
    with archive:
        return Session(**_read_arrays(archive, max_bytes))


def _read_arrays(archive: zipfile.ZipFile, max_bytes: int) -> dict[str, Any]:
    members = {}
    for info in archive.infolist():
        if not info.filename.endswith(".npy"):
            raise SessionError(f"{info.filename}: unexpected member (only .npy arrays allowed)")
        key = info.filename[:-4]
        if key not in REQUIRED_KEYS + OPTIONAL_KEYS:
            raise SessionError(f"{key}: unknown key")
        members[key] = info
    for key in REQUIRED_KEYS:
        if key not in members:
            raise SessionError(f"{key}: missing key")
    declared = sum(info.file_size for info in members.values())
    if declared > max_bytes:
        raise SessionError(
            f"file: decompressed arrays declare {declared} bytes, more than the {max_bytes} allowed"
        )
    headers = {}
    for key, info in members.items():
        try:
            with archive.open(info) as f:
                version = np.lib.format.read_magic(f)
                read_header = (
                    np.lib.format.read_array_header_1_0
                    if version == (1, 0)
                    else np.lib.format.read_array_header_2_0
                )
                shape, _, dtype = read_header(f)
        except Exception as exc:  # a corrupt header is the file's fault
            raise SessionError(f"{key}: unreadable array header: {exc}") from None
        if dtype.hasobject:
            raise SessionError(f"{key}: pickled object arrays are not allowed")
        headers[key] = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if sum(headers.values()) > max_bytes:
        raise SessionError(
            f"file: arrays declare {sum(headers.values())} bytes, more than the {max_bytes} allowed"
        )
    values: dict[str, Any] = {}
    for key, info in members.items():
        try:
            with archive.open(info) as f:
                array = np.lib.format.read_array(f, allow_pickle=False)
            array.flags.writeable = False  # freshly read: the Session may own it without a copy
            values[key] = array
        except Exception as exc:
            raise SessionError(f"{key}: unreadable array: {exc}") from None
    version = values.pop("format", np.asarray(FORMAT_VERSION))
    if version.shape != () or int(version) != FORMAT_VERSION:
        raise SessionError(f"format: version {version!r} is not {FORMAT_VERSION}")
    meta = values.pop("meta", None)
    if meta is not None:
        if meta.shape != () or meta.dtype.kind != "U":
            raise SessionError("meta: expected a scalar JSON string")
        try:
            values["meta"] = json.loads(str(meta))
        except json.JSONDecodeError as exc:
            raise SessionError(f"meta: not valid JSON: {exc}") from None
    return values


# -- validation ---------------------------------------------------------------------------
def _float_matrix(key: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2:
        raise SessionError(f"{key}: expected a 2-D array, got {array.ndim}-D shape {array.shape}")
    if array.dtype.kind not in "fiu" or array.dtype.kind == "b":
        raise SessionError(f"{key}: expected a float array, got dtype {array.dtype}")
    if not (array.dtype == np.float64 and array.flags.c_contiguous and not array.flags.writeable):
        array = np.array(array, dtype=np.float64, copy=True, order="C")  # own a private copy
    bad = ~np.isfinite(array)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise SessionError(
            f"{key}: {int(bad.sum())} non-finite values (NaN or inf), the first at index {first}"
        )
    return array


def _int_matrix(key: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2 or array.shape[1] != 2:
        raise SessionError(f"{key}: expected shape (N, 2), got {array.shape}")
    if array.dtype.kind not in "iu":
        raise SessionError(f"{key}: expected an integer array, got dtype {array.dtype}")
    return np.array(array, dtype=np.int64, copy=True)


def _rate(key: str, value: Any) -> float:
    array = np.asarray(value)
    if array.shape != ():
        raise SessionError(f"{key}: expected a scalar, got shape {array.shape}")
    if array.dtype.kind not in "fiu":
        raise SessionError(f"{key}: expected a number, got dtype {array.dtype}")
    rate = float(array)
    if not np.isfinite(rate) or rate <= 0:
        raise SessionError(f"{key}: expected a positive finite rate, got {rate}")
    return rate


def _strings(key: str, value: Any) -> tuple[str, ...]:
    array = np.asarray(value)
    if array.ndim != 1:
        raise SessionError(f"{key}: expected a 1-D array of strings, got shape {array.shape}")
    if array.size and array.dtype.kind not in "U":
        raise SessionError(f"{key}: expected strings, got dtype {array.dtype}")
    return tuple(str(s) for s in array)


def _validate(s: Session) -> None:
    t, c = s.features.shape
    if t == 0 or c == 0:
        raise SessionError(f"features: empty array of shape {s.features.shape}")
    if s.kinematics.shape[0] != t:
        raise SessionError(
            f"kinematics: {s.kinematics.shape[0]} samples but features has {t} (length mismatch)"
        )
    outside = np.abs(s.kinematics) > 1.0
    if outside.any():
        first = tuple(int(i) for i in np.argwhere(outside)[0])
        raise SessionError(
            f"kinematics: {int(outside.sum())} values outside [-1, 1], the first at index {first}"
        )
    if len(s.channel_kinds) != c:
        raise SessionError(f"channel_kinds: {len(s.channel_kinds)} entries for {c} feature columns")
    unknown = sorted(set(s.channel_kinds) - set(CHANNEL_KINDS))
    if unknown:
        raise SessionError(f"channel_kinds: unknown kind {unknown[0]!r} (expected neural or emg)")
    d = s.kinematics.shape[1]
    if len(s.dof_names) != d:
        raise SessionError(f"dof_names: {len(s.dof_names)} names for {d} kinematics columns")
    for name in s.dof_names:
        if name not in DOF_NAMES:
            raise SessionError(f"dof_names: unknown DOF {name!r} (expected one of {DOF_NAMES})")
    if len(set(s.dof_names)) != d:
        repeated = next(n for n in s.dof_names if s.dof_names.count(n) > 1)
        raise SessionError(f"dof_names: DOF {repeated!r} is repeated")
    if s.channel_names is not None and len(s.channel_names) != c:
        raise SessionError(f"channel_names: {len(s.channel_names)} names for {c} feature columns")
    bounds = s.trial_bounds
    if len(bounds) == 0:
        raise SessionError("trial_bounds: no trials")
    empty = np.flatnonzero(bounds[:, 1] <= bounds[:, 0])
    if empty.size:
        i = int(empty[0])
        raise SessionError(f"trial_bounds: trial {i} is empty ([{bounds[i, 0]}, {bounds[i, 1]}))")
    outside = np.flatnonzero((bounds[:, 0] < 0) | (bounds[:, 1] > t))
    if outside.size:
        i = int(outside[0])
        raise SessionError(
            f"trial_bounds: trial {i} [{bounds[i, 0]}, {bounds[i, 1]}) is out of range [0, {t}]"
        )
    unsorted = np.flatnonzero(np.diff(bounds[:, 0]) < 0)
    if unsorted.size:
        raise SessionError(f"trial_bounds: not sorted (trial {int(unsorted[0]) + 1} starts earlier)")
    overlap = np.flatnonzero(bounds[1:, 0] < bounds[:-1, 1])
    if overlap.size:
        i = int(overlap[0])
        raise SessionError(f"trial_bounds: trials {i} and {i + 1} overlap")
    if s.trial_movements is not None and len(s.trial_movements) != len(bounds):
        raise SessionError(
            f"trial_movements: {len(s.trial_movements)} labels for {len(bounds)} trials"
        )
