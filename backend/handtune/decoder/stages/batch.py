"""The batch chain of the output stages (docs/design.md, "Output stages"): the thresholds
stages, ``modify``, the output stages and the command stages over (T, D) arrays, as offline
scoring and the optimiser run them, and the check that every stage on has the decoder's
inputs it reads (:attr:`~.registry.Stage.inputs`). Numpy only: the home runtime imports this.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping

import numpy as np

from ..modify import modify
from .registry import Stage, get, stages


def staged_thresholds(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray,
                      arrays: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """The thresholds after the ``"thresholds"`` stages on in ``arrays``, (..., D, 2); None
    when none is on (the thresholds stay (D, 2))."""
    out = None
    for stage in stages("thresholds"):
        values = arrays.get(stage.name)
        if values is None or not stage.is_on(values).any():
            continue
        out = stage.batch(x, thresholds if out is None else out, gains, values)  # type: ignore[misc]
    return out


def modify_varying(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``modify`` with thresholds that vary by sample: ``x`` (..., D), ``thresholds``
    (..., D, 2), ``gains`` (D, 2). Same formula, same operations."""
    x = np.asarray(x, dtype=np.float64)
    gains = np.asarray(gains, dtype=np.float64)
    t_pos, t_neg = thresholds[..., 0], thresholds[..., 1]
    positive = (x * gains[:, 0] - t_pos) / (1.0 - t_pos)
    negative = (x * gains[:, 1] + t_neg) / (1.0 - t_neg)
    y = np.where(x >= 0.0, np.maximum(positive, 0.0), np.minimum(negative, 0.0))
    return np.clip(y, -1.0, 1.0)


def stage_inputs(stage: Stage, inputs: Mapping[str, np.ndarray] | None,
                 length: int | None = None) -> dict[str, np.ndarray]:
    """The keywords a stage that is on reads from the decoder's ``inputs`` (the first
    ``length`` samples of each); a ValueError naming what is missing when the decoder has
    none (say, a decoder file older than its movement gate)."""
    out = {}
    for name in stage.inputs:
        value = (inputs or {}).get(name)
        if value is None:
            raise ValueError(f"{stage.name}: {no_input(stage, name)}")
        out[name] = value if length is None else value[:length]
    return out


def missing_input(arrays: Mapping[str, np.ndarray] | None,
                  provided: Collection[str]) -> tuple[Stage, int, str] | None:
    """(stage, first DOF it is on at, input) of a stage on in ``arrays`` that reads an input
    the decoder does not provide (``provided``: the names it gives, its stepper's
    ``inputs``); None when every stage on has what it reads."""
    for stage in stages():
        values = (arrays or {}).get(stage.name)
        if not stage.inputs or values is None:
            continue
        on = np.flatnonzero(stage.is_on(values))
        for name in stage.inputs:
            if len(on) and name not in provided:
                return stage, int(on[0]), name
    return None


def check_inputs(arrays: Mapping[str, np.ndarray] | None, provided: Collection[str]) -> None:
    """ValueError when a stage on in ``arrays`` reads an input the decoder does not provide
    (before a loop runs it, rather than at a tick)."""
    missing = missing_input(arrays, provided)
    if missing is not None:
        stage, _, name = missing
        raise ValueError(f"{stage.name}: {no_input(stage, name)}")


def lacking_input(names: Iterable[str], provided: Collection[str]) -> tuple[Stage, str] | None:
    """(stage, input) of the first of the stages ``names`` (to be tuned, say) that reads an
    input the decoder does not provide; None when it provides all they read."""
    for stage in map(get, names):
        for name in stage.inputs:
            if name not in provided:
                return stage, name
    return None


def no_input(stage: Stage, name: str) -> str:
    """Why a decoder cannot run ``stage``: it lacks input ``name``."""
    return f"this decoder has no {name} to act on (retrain it to use the {stage.label})"


def staged_output(state: np.ndarray, thresholds: np.ndarray, gains: np.ndarray,
                  arrays: Mapping[str, np.ndarray] | None,
                  inputs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
    """The (T, D) modified output with the stages of ``arrays`` (name -> (D,); a name
    absent: off): the thresholds stages, ``modify``, then the output stages; ``inputs`` the
    decoder's per-sample inputs a stage reads (:attr:`Stage.inputs`; (T' >= T, ...) each)."""
    arrays = arrays or {}
    varying = staged_thresholds(state, thresholds, gains, arrays)
    y = modify(state, thresholds, gains) if varying is None else modify_varying(
        state, varying, gains)
    for stage in stages("output"):
        values = arrays.get(stage.name)
        if values is not None and stage.is_on(values).any():
            y = stage.batch(y, values, **stage_inputs(stage, inputs, len(y)))  # type: ignore[misc]
    return y


def staged_command(command: np.ndarray, arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """The command (..., D) after the ``"command"`` stages."""
    out = np.array(command, dtype=np.float64)
    for stage in stages("command"):
        values = arrays.get(stage.name)
        if values is not None and stage.is_on(values).any():
            out = stage.batch(out, values)  # type: ignore[misc]
    return out


def active_dofs(gains: np.ndarray) -> np.ndarray:
    """(D,) bool: DOFs with a non-zero gain in some direction (a disabled DOF is inactive)."""
    return np.any(np.asarray(gains, dtype=np.float64) > 0.0, axis=-1)
