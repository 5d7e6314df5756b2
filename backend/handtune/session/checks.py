"""What a session's arrays must be: :class:`SessionError` and the checks behind it.

Each value a :class:`~handtune.session.Session` is made of is coerced and checked on its own
(:func:`as_float_matrix`, :func:`as_int_matrix`, :func:`as_rate`, :func:`as_strings`,
:func:`check_meta`), then against the others (:func:`check_session`: lengths, channel kinds,
DOF names, sorted disjoint trials); :func:`check_trainable` adds what training needs. Every
refusal names the key and the problem. See ``docs/design.md``, "Training session file
(format 1)", and ``docs/formats.md``, "What the loader checks".
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np

from ..movements import DOF_NAMES

if TYPE_CHECKING:
    from .model import Session

__all__ = [
    "CHANNEL_KINDS", "CHUNK_ELEMENTS", "MAX_META_CHARS", "MAX_NAME_CHARS", "SessionError",
    "as_float_matrix", "as_int_matrix", "as_rate", "as_strings", "check_meta", "check_session",
    "check_trainable", "count_where",
]

CHANNEL_KINDS: tuple[str, ...] = ("neural", "emg")
MAX_NAME_CHARS = 1024  # one channel name, DOF name, movement label or channel kind
MAX_META_CHARS = 1024**2  # the meta JSON text
CHUNK_ELEMENTS = 2 * 1024**2  # elements checked at once (16 MiB of float64)


class SessionError(ValueError):
    """A session (file or arrays) is malformed; the message names the key and the problem."""


# -- one value ----------------------------------------------------------------------------
def as_float_matrix(key: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2:
        raise SessionError(f"{key}: expected a 2-D array, got {array.ndim}-D shape {array.shape}")
    if array.dtype.kind not in "fiu" or array.dtype.kind == "b":
        raise SessionError(f"{key}: expected a float array, got dtype {array.dtype}")
    if not (array.dtype == np.float64 and array.flags.c_contiguous and not array.flags.writeable):
        array = np.array(array, dtype=np.float64, copy=True, order="C")  # own a private copy
    count, first = count_where(array, lambda block: ~np.isfinite(block))
    if count:
        raise SessionError(
            f"{key}: {count} non-finite values (NaN or inf), the first at index {first}"
        )
    return array


def count_where(array: np.ndarray, test: Any) -> tuple[int, tuple[int, ...] | None]:
    """How many elements of the 2-D ``array`` pass ``test`` (a boolean mask of a row block)
    and the index of the first, in row blocks: no mask of the whole array."""
    step = max(1, CHUNK_ELEMENTS // max(1, array.shape[1]))
    count, first = 0, None
    for start in range(0, len(array), step):
        mask = test(array[start : start + step])
        n = int(np.count_nonzero(mask))
        if n:
            if first is None:
                row, col = np.argwhere(mask)[0]
                first = (int(row) + start, int(col))
            count += n
    return count, first


def as_int_matrix(key: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2 or array.shape[1] != 2:
        raise SessionError(f"{key}: expected shape (N, 2), got {array.shape}")
    if array.dtype.kind not in "iu":
        raise SessionError(f"{key}: expected an integer array, got dtype {array.dtype}")
    return np.array(array, dtype=np.int64, copy=True)


def as_rate(key: str, value: Any) -> float:
    array = np.asarray(value)
    if array.shape != ():
        raise SessionError(f"{key}: expected a scalar, got shape {array.shape}")
    if array.dtype.kind not in "fiu":
        raise SessionError(f"{key}: expected a number, got dtype {array.dtype}")
    rate = float(array)
    if not np.isfinite(rate) or rate <= 0:
        raise SessionError(f"{key}: expected a positive finite rate, got {rate}")
    return rate


def as_strings(key: str, value: Any) -> tuple[str, ...]:
    array = np.asarray(value)
    if array.ndim != 1:
        raise SessionError(f"{key}: expected a 1-D array of strings, got shape {array.shape}")
    if array.size and array.dtype.kind not in "U":
        raise SessionError(f"{key}: expected strings, got dtype {array.dtype}")
    if array.size and array.dtype.itemsize // 4 > MAX_NAME_CHARS:
        longest = max(range(array.size), key=lambda i: len(array[i]))
        if len(array[longest]) > MAX_NAME_CHARS:
            raise SessionError(f"{key}: entry {longest} has {len(array[longest])} characters, "
                               f"more than the {MAX_NAME_CHARS} allowed")
    return tuple(str(s) for s in array)


def check_meta(meta: Any) -> None:
    """``meta`` is a dict storable as strict JSON (it travels as JSON: file, API), at most
    :data:`MAX_META_CHARS` characters of it."""
    if not isinstance(meta, dict):
        raise SessionError(f"meta: expected a JSON object, got {type(meta).__name__}")
    try:  # it travels as JSON (file, API): strict JSON, no NaN or Infinity
        text = json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError, RecursionError) as exc:
        raise SessionError(f"meta: not storable as JSON ({exc})") from None
    if len(text) > MAX_META_CHARS:
        raise SessionError(f"meta: {len(text)} characters of JSON, more than the "
                           f"{MAX_META_CHARS} allowed")


# -- the values together ------------------------------------------------------------------
def check_session(s: Session) -> None:
    """The coerced values of ``s`` against each other (shapes, kinds, names, trials)."""
    t, c = s.features.shape
    if t == 0 or c == 0:
        raise SessionError(f"features: empty array of shape {s.features.shape}")
    if s.kinematics.shape[0] != t:
        raise SessionError(
            f"kinematics: {s.kinematics.shape[0]} samples but features has {t} (length mismatch)"
        )
    count, first = count_where(s.kinematics, lambda block: np.abs(block) > 1.0)
    if count:
        raise SessionError(
            f"kinematics: {count} values outside [-1, 1], the first at index {first}"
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


def check_trainable(session: Session) -> None:
    """Refuse a session that cannot train a decoder (docs/formats.md, "What the loader
    checks"): no DOFs, no channels, no trials, or a movement with a single trial (the split
    puts one half of every movement's trials into training and needs two). Uploads are
    checked so; the library's :class:`Session` accepts these for other uses.

    Raises:
        SessionError: naming the key and the reason.
    """
    if session.n_dofs == 0:
        raise SessionError("dof_names: the session has no DOFs (kinematics has 0 columns), so "
                           "there is nothing to decode")
    if session.n_channels == 0:
        raise SessionError("features: the session has no channels (0 columns)")
    if session.n_trials == 0:
        raise SessionError("trial_bounds: the session has no trials")
    labels = session.movements()
    trials: dict[str, list[int]] = {}
    for i, label in enumerate(labels):
        trials.setdefault(label, []).append(i)
    single = [(label, idx[0]) for label, idx in trials.items() if len(idx) == 1]
    if single:
        key = "trial_movements" if session.trial_movements is not None else (
            "trial_movements (derived from the cue's signs)")
        shown = ", ".join(f"{label!r} (trial {i})" for label, i in single[:5])
        more = f" and {len(single) - 5} more" if len(single) > 5 else ""
        raise SessionError(
            f"{key}: {len(single)} of {len(trials)} movements have a single trial: "
            f"{shown}{more}; training needs at least 2 trials of every movement (half of "
            "each movement's trials train the decoder, the rest test it)"
        )
