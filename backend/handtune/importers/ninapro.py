"""The ``ninapro`` format: a NinaPro DB1/DB2 exercise file -> a 30 Hz session with all six
DOFs (:func:`import_ninapro`), the cue mapped from the ``restimulus`` codes
(:data:`NINAPRO_DB1_E1` by default). Reading the file is :mod:`handtune.importers.matlab`.
See ``docs/design.md``, "Architecture" (``importers``), and ``docs/formats.md``, "Other
importers" and "Memory budget".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from handtune.features import emg_feature_names, emg_features
from handtune.features.framing import FRAME_RATE_HZ, FrameSchedule
from handtune.importers.errors import ImportFormatError
from handtune.importers.matlab import mat_variables
from handtune.session import (
    DEFAULT_MEMORY_BYTES,
    DOF_NAMES,
    PY_STR_BYTES,
    MemoryPlan,
    Session,
)

__all__ = ["NINAPRO_CITATION", "NINAPRO_DB1_E1", "import_ninapro"]

NINAPRO_CITATION = (
    "Atzori M. et al., Electromyography data for non-invasive naturally-controlled robotic "
    "hand prostheses, Scientific Data 1:140053 (2014)"
)
# NinaPro DB1 exercise 1 restimulus code -> (label, {DOF: cue}); ../shared/data/ninapro-db1/
# README.md. Codes 5-8 (ring, little) move no DOF of this hand: their trials keep an all-zero
# cue, i.e. every DOF is unintended there -- still useful for scoring unintended movement.
NINAPRO_DB1_E1: dict[int, tuple[str, dict[str, float]]] = {
    1: ("index_flex+", {"index_flex": 1.0}),
    2: ("index_flex-", {"index_flex": -1.0}),
    3: ("middle_flex+", {"middle_flex": 1.0}),
    4: ("middle_flex-", {"middle_flex": -1.0}),
    5: ("ring_flex+", {}),
    6: ("ring_flex-", {}),
    7: ("little_flex+", {}),
    8: ("little_flex-", {}),
    9: ("thumb_abd-", {"thumb_abd": -1.0}),
    10: ("thumb_abd+", {"thumb_abd": 1.0}),
    11: ("thumb_flex+", {"thumb_flex": 1.0}),
    12: ("thumb_flex-", {"thumb_flex": -1.0}),
}


def import_ninapro(
    path: str | os.PathLike[str],
    *,
    emg_rate_hz: float | None = None,
    mapping: Mapping[int, tuple[str, Mapping[str, float]]] | None = None,
    memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
) -> Session:
    """A NinaPro DB1/DB2 exercise file -> Session at 30 Hz with all six DOFs.

    Reads ``emg``, ``restimulus`` and ``rerepetition`` (and ``subject``, ``exercise``,
    ``frequency`` when present).

    - **Rate.** ``emg_rate_hz``, else the file's ``frequency``, else 100 Hz for 10 electrodes
      (DB1) and 2 kHz for 12 (DB2).
    - **Features.** At 100 Hz the EMG is DB1's rectified RMS envelope already: it is kept and
      resampled to 30 Hz by ``resample_poly(x, 3, 10)`` (output sample j is the instant
      j/30 s). At any other rate the EMG is raw and becomes MAV features
      (:func:`~handtune.features.emg_features`: C single-ended + C(C-1)/2 pairs).
    - **Trials** are the runs of one nonzero ``restimulus`` code in the label taken at the 30 Hz
      frames (nearest raw sample, never a resampled label).
    - **Cue.** Over each trial the code's DOFs get a step to their cue value (+1 flexion,
      abduction, pronation; -1 the opposite), 0 elsewhere; ``mapping`` gives code ->
      (label, {DOF: value}). The default is DB1 exercise 1 (:data:`NINAPRO_DB1_E1`), where codes
      5-8 (ring, little) stay trials with an all-zero cue. Other exercises need a ``mapping``.

    ``memory_bytes`` bounds what the import allocates (docs/formats.md, "Memory budget").

    Raises:
        ImportFormatError: a key is missing or malformed, or there is no mapping for the exercise.
        TooLarge: the import would need more than ``memory_bytes``.
    """
    path = Path(path)
    with mat_variables(path, lambda names: set(names) & _NINAPRO_KEYS, memory_bytes) as (
            variables, plan):
        _plan_ninapro(path, variables, plan, emg_rate_hz)
        data = {k: np.asarray(v) for k, v in variables.items() if k in _NINAPRO_KEYS}
    for key in ("emg", "restimulus"):
        if key not in data:
            raise ImportFormatError(f"{path.name}: {key}: missing key (not a NinaPro file?)")
    emg = data["emg"].astype(np.float64)
    if emg.ndim != 2:
        raise ImportFormatError(f"{path.name}: emg: expected (N, electrodes), got {emg.shape}")
    label = data["restimulus"].ravel()
    if len(label) != len(emg):
        raise ImportFormatError(
            f"{path.name}: restimulus: {len(label)} samples but emg has {len(emg)}"
        )
    exercise = _int_or_none(data.get("exercise"))
    database = "DB1" if emg.shape[1] == 10 else "DB2" if emg.shape[1] == 12 else "NinaPro"
    rate = _ninapro_rate(path, emg, data, emg_rate_hz)
    if mapping is None:
        if (database, exercise) != ("DB1", 1):
            raise ImportFormatError(
                f"{path.name}: no DOF mapping for {database} exercise {exercise}; pass "
                "mapping={code: (label, {dof: cue})}"
            )
        mapping = NINAPRO_DB1_E1
    for code, (_, cue) in mapping.items():
        for dof in cue:
            if dof not in DOF_NAMES:
                raise ImportFormatError(f"mapping: code {code}: unknown DOF {dof!r}")

    if rate == 100.0:
        features = scipy.signal.resample_poly(emg, 3, 10, axis=0)
        # output sample j is the instant j/30 s = input sample j * 10/3
        index = np.round(np.arange(len(features)) * 10.0 / 3.0).astype(np.int64)
        names = [f"emg{i}" for i in range(emg.shape[1])]
        how = "RMS envelope kept, resampled 100 -> 30 Hz by resample_poly(x, 3, 10)"
    else:
        features = emg_features(emg, rate)
        index = FrameSchedule(rate).end(np.arange(len(features))) - 1  # each frame's last sample
        names = emg_feature_names(emg.shape[1])
        how = f"raw EMG at {rate:g} Hz -> MAV features (handtune.features.emg_features)"
    frame_label = label[np.minimum(index, len(label) - 1)].astype(np.int64)

    change = np.flatnonzero(np.diff(frame_label) != 0) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(frame_label)]])
    runs = [(a, b) for a, b in zip(starts, stops, strict=True) if frame_label[a] != 0]
    unknown = sorted({int(frame_label[a]) for a, _ in runs} - set(mapping))
    if unknown:
        raise ImportFormatError(f"{path.name}: restimulus: code {unknown[0]} is not in the mapping")
    kinematics = np.zeros((len(features), len(DOF_NAMES)))
    movements = []
    for a, b in runs:
        name, cue = mapping[int(frame_label[a])]
        for dof, value in cue.items():
            kinematics[a:b, DOF_NAMES.index(dof)] = np.clip(value, -1.0, 1.0)
        movements.append(name)
    repetition = data.get("rerepetition")
    meta = {
        "source": f"NinaPro {database}",
        "file": path.name,
        "subject": _int_or_none(data.get("subject")),
        "exercise": exercise,
        "citation": NINAPRO_CITATION,
        "emg_rate_hz": rate,
        "features": how,
        "cue": "step to the mapped DOF value over each restimulus run",
    }
    if repetition is not None and len(repetition.ravel()) == len(label):
        meta["trial_repetitions"] = [
            int(repetition.ravel()[min(index[a], len(label) - 1)]) for a, _ in runs
        ]
    if not runs:
        raise ImportFormatError(f"{path.name}: restimulus: no movement (all codes are 0)")
    features = np.ascontiguousarray(features, dtype=np.float64)
    features.flags.writeable = False  # the Session owns it as it is, without a private copy
    return Session(
        features=features,
        kinematics=kinematics,
        rate_hz=float(FRAME_RATE_HZ),
        trial_bounds=np.asarray(runs, dtype=np.int64),
        channel_kinds=("emg",) * features.shape[1],
        dof_names=DOF_NAMES,
        channel_names=tuple(names),
        trial_movements=tuple(movements),
        meta=meta,
    )


_NINAPRO_KEYS = {"emg", "restimulus", "rerepetition", "subject", "exercise", "frequency"}


def _plan_ninapro(path: Path, variables: dict[str, Any], plan: MemoryPlan,
                  given: float | None) -> None:
    """What :func:`import_ninapro` allocates beyond reading the file: the float64 EMG, the
    30 Hz features (RMS envelope kept, or MAV features with pairs), the labels, the cue."""
    emg = variables.get("emg")
    if emg is None or len(np.shape(emg)) != 2:
        return  # the import names the problem
    n, c = (int(x) for x in np.shape(emg))
    plan.add("emg", 8 * n * c, f"the float64 EMG ({n} x {c})")
    rate = float(given) if given else 100.0 if c == 10 else 2000.0
    frequency = variables.get("frequency")
    if not given and frequency is not None and np.size(frequency) == 1:
        try:
            rate = float(np.asarray(frequency).ravel()[0])
        except (TypeError, ValueError):
            pass
    if not np.isfinite(rate) or rate <= 0:
        return
    t = int(n * FRAME_RATE_HZ / rate) + 2
    f = c if rate == 100.0 else c + c * (c - 1) // 2
    plan.add("emg", 2 * 8 * t * f + 8 * n * 3,
             f"the 30 Hz features ({t} frames x {f} columns) and the labels")
    plan.add("restimulus", 8 * t * len(DOF_NAMES) + f * (PY_STR_BYTES + 32),
             "the cue and the channel names")
    plan.check()


def _ninapro_rate(path: Path, emg: np.ndarray, data: dict, given: float | None) -> float:
    if given is not None:
        rate = float(given)
    elif "frequency" in data and data["frequency"].size == 1:
        rate = float(data["frequency"].ravel()[0])
    elif emg.shape[1] == 10:
        rate = 100.0
    elif emg.shape[1] == 12:
        rate = 2000.0
    else:
        raise ImportFormatError(
            f"{path.name}: emg: {emg.shape[1]} electrodes is neither DB1 (10) nor DB2 (12); "
            "pass emg_rate_hz"
        )
    if not np.isfinite(rate) or rate <= 0:
        raise ImportFormatError(f"{path.name}: emg rate {rate} Hz is not a positive number")
    return rate


def _int_or_none(value: Any) -> int | None:
    if value is None or np.size(value) != 1:
        return None
    return int(np.asarray(value).ravel()[0])
