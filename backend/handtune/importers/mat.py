"""The ``mat`` format: a MATLAB ``.mat`` holding the keys of format 1 or of the raw format
-> a session (:func:`import_mat`).

Format-1 keys (``features``, ``kinematics``, ``rate_hz``, ``trial_bounds``,
``channel_kinds``, ``dof_names`` and the optional ones; ``trial_bounds`` 0-based ``[start,
stop)`` sample indices, as in the ``.npz``) become a :class:`~handtune.session.Session`
directly; raw keys (``emg``, ``neural``, ``spike_times``, ...) go through
:func:`~handtune.features.raw_to_session`, large raw signals read in row chunks. Reading the
file is :mod:`handtune.importers.matlab`. See ``docs/design.md``, "Architecture"
(``importers``), and ``docs/formats.md``, "Other importers" and "Memory budget".
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from handtune.features import raw_to_session
from handtune.features.raw import RAW_KEYS, RawFormatError
from handtune.importers.errors import ImportFormatError
from handtune.importers.matlab import eventual, mat_variables, normalise
from handtune.session import (
    DEFAULT_MEMORY_BYTES,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    Session,
    plan_format1,
)

__all__ = ["FORMAT1_KEYS", "Progress", "import_mat"]

Progress = Callable[[float], Any]

FORMAT1_KEYS = frozenset(REQUIRED_KEYS + OPTIONAL_KEYS)


def _mat_keys(path: Path, names: list[str]) -> set[str]:
    """The variables :func:`import_mat` reads: refuses unknown names before reading any."""
    keys = set(names)
    if "features" in keys:
        unknown = sorted(keys - FORMAT1_KEYS)
        if unknown:
            raise ImportFormatError(f"{path.name}: {unknown[0]}: unknown key for format 1")
    elif keys & set(RAW_KEYS):
        unknown = sorted(keys - set(RAW_KEYS))
        if unknown:
            raise RawFormatError(
                f"{unknown[0]}: unknown key (expected some of {', '.join(RAW_KEYS)})")
    else:
        raise ImportFormatError(
            f"{path.name}: neither format-1 keys (features, ...) nor raw keys (emg, neural, ...)"
        )
    return keys


def import_mat(path: str | os.PathLike[str], progress: Progress | None = None, *,
               memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
               stream_bytes: int | None = None) -> Session:
    """A MATLAB ``.mat`` (v5 or v7.3) with format-1 or raw-format keys -> Session.

    What the file declares is checked against ``memory_bytes`` before anything is read
    (docs/formats.md, "Memory budget"); raw signals against ``stream_bytes``."""
    path = Path(path)
    with mat_variables(path, lambda names: _mat_keys(path, names), memory_bytes) as (
            variables, plan):
        if "features" in variables:
            shapes = {key: eventual(value) for key, value in variables.items()}
            for key, n, what in plan_format1(shapes, None, read=False, c_order=True).items:
                plan.add(key, n, what)
            plan.check()
        values = {key: normalise(path, key, value) for key, value in variables.items()}
        if "features" in values:
            values.pop("format", None)
            if "meta" in values:
                values["meta"] = _json_object(path, values["meta"])
            if "trial_bounds" in values:
                values["trial_bounds"] = _integral(path, "trial_bounds", values["trial_bounds"])
            missing = [k for k in REQUIRED_KEYS if k not in values]
            if missing:
                raise ImportFormatError(f"{path.name}: {missing[0]}: missing key")
            session = Session(**values)
            if progress is not None:
                progress(1.0)
            return session
        left = None if memory_bytes is None else max(memory_bytes - plan.total, 0)
        return raw_to_session(values, progress, memory_bytes=left, stream_bytes=stream_bytes)


def _integral(path: Path, key: str, value: Any) -> np.ndarray:
    value = np.asarray(value)
    if value.dtype.kind == "f":
        if not np.all(np.isfinite(value)) or np.any(value != np.round(value)):
            raise ImportFormatError(f"{path.name}: {key}: expected whole numbers")
        value = value.astype(np.int64)
    return value


def _json_object(path: Path, value: Any) -> dict[str, Any]:
    import json

    try:
        meta = json.loads(str(value))
    except json.JSONDecodeError as exc:
        raise ImportFormatError(f"{path.name}: meta: not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise ImportFormatError(f"{path.name}: meta: expected a JSON object")
    return meta
