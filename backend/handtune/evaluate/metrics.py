"""Offline metrics (docs/design.md, "Metrics"; George et al., secs. 2.7 and 2.10).

Per (trial, DOF): RMSE over the trial's cue window between output and the lag-aligned cue.
Intended RMSE is the mean over the (trial, DOF) pairs where the cue moves the DOF in the
trial, unintended RMSE the mean over the others. A mean over an empty set (say, a session
whose scored trials never move a DOF at all) is ``None``, never NaN, so every result is
JSON-safe.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..session import RATE_HZ

HOLD_WINDOW = 0.05  # the ±5 % feedback window of the hand-matching task


def trial_rmse(output: np.ndarray, kinematics: np.ndarray, trial_bounds: np.ndarray) -> np.ndarray:
    """(N, D) RMSE per trial and DOF between ``output`` and ``kinematics`` (both (T, D)) over
    each ``[start, stop)`` window of ``trial_bounds`` (N, 2)."""
    output = np.asarray(output, dtype=np.float64)
    kinematics = np.asarray(kinematics, dtype=np.float64)
    if output.ndim != 2 or output.shape != kinematics.shape:
        raise ValueError(
            f"output and kinematics: expected equal (T, D) shapes, got {output.shape} and "
            f"{kinematics.shape}"
        )
    bounds = np.asarray(trial_bounds, dtype=np.int64).reshape(-1, 2)
    if np.any(bounds[:, 1] <= bounds[:, 0]) or np.any(bounds < 0) or np.any(bounds > len(output)):
        raise ValueError(f"trial_bounds: windows must be non-empty and inside [0, {len(output)}]")
    if len(bounds) == 0:
        return np.empty((0, output.shape[1]))
    index = np.concatenate([np.arange(a, b) for a, b in bounds])
    starts = np.concatenate([[0], np.cumsum(bounds[:, 1] - bounds[:, 0])[:-1]])
    return window_rmse(output[index] - kinematics[index], starts)


def window_rmse(errors: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per-window RMSE of errors laid out window after window: ``errors`` (L, ...) holds the
    windows' samples in order, window i starting at row ``starts[i]`` (the next one's start,
    or L, ends it). Returns (N, ...): sqrt(mean of squared errors) per window."""
    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.diff(np.append(starts, len(errors))).astype(np.float64)
    sums = np.add.reduceat(errors * errors, starts, axis=0)
    return np.sqrt(sums / lengths.reshape((-1,) + (1,) * (errors.ndim - 1)))


def _mean_or_none(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if values.size else None


def intended_rmse(rmse: np.ndarray, intended: np.ndarray) -> float | None:
    """Mean RMSE over the intended (trial, DOF) pairs; None when there are none."""
    return _mean_or_none(np.asarray(rmse)[np.asarray(intended, dtype=bool)])


def unintended_rmse(rmse: np.ndarray, intended: np.ndarray) -> float | None:
    """Mean RMSE over the unintended (trial, DOF) pairs; None when there are none."""
    return _mean_or_none(np.asarray(rmse)[~np.asarray(intended, dtype=bool)])


def hold_duration(
    output: np.ndarray,
    target: np.ndarray,
    window: float = HOLD_WINDOW,
    rate_hz: float = RATE_HZ,
) -> float:
    """Longest continuous time (seconds) during which every DOF of ``output`` is within
    ±``window`` of ``target`` (both (T, D) or (T,)); the paper's hold duration (sec. 3.6)."""
    output = np.asarray(output, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if output.shape != target.shape:
        raise ValueError(f"output {output.shape} and target {target.shape} differ in shape")
    if window < 0 or rate_hz <= 0:
        raise ValueError(f"window must be >= 0 and rate_hz > 0, got {window}, {rate_hz}")
    if output.size == 0:
        return 0.0
    inside = np.abs(output - target) <= window + 1e-12  # a point on the edge is inside
    if inside.ndim == 2:
        inside = inside.all(axis=1)
    edges = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int(np.max(stops - starts)) if len(starts) else 0
    return longest / float(rate_hz)


@dataclasses.dataclass(frozen=True)
class Scores:
    """Scores of one output on a set of trials.

    ``hold_s`` is the mean over the trials of each trial window's hold duration.
    ``per_dof_*`` give each DOF's mean over its intended / unintended trials (None: none).
    """

    intended_rmse: float | None
    unintended_rmse: float | None
    hold_s: float
    per_dof_intended: tuple[float | None, ...]
    per_dof_unintended: tuple[float | None, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "intended_rmse": self.intended_rmse,
            "unintended_rmse": self.unintended_rmse,
            "hold_s": self.hold_s,
            "per_dof": [
                {"intended_rmse": i, "unintended_rmse": u}
                for i, u in zip(self.per_dof_intended, self.per_dof_unintended)
            ],
        }


def score_output(
    output: np.ndarray,
    kinematics: np.ndarray,
    trial_bounds: np.ndarray,
    intended: np.ndarray,
    rate_hz: float,
    window: float = HOLD_WINDOW,
) -> Scores:
    """All metrics of ``output`` (T, D) against the cue ``kinematics`` (T, D) on the trials
    ``trial_bounds`` (N, 2) with their (N, D) ``intended`` map."""
    rmse = trial_rmse(output, kinematics, trial_bounds)
    intended = np.asarray(intended, dtype=bool)
    if intended.shape != rmse.shape:
        raise ValueError(f"intended: expected shape {rmse.shape}, got {intended.shape}")
    holds = [hold_duration(output[a:b], kinematics[a:b], window, rate_hz) for a, b in trial_bounds]
    return Scores(
        intended_rmse=intended_rmse(rmse, intended),
        unintended_rmse=unintended_rmse(rmse, intended),
        hold_s=float(np.mean(holds)) if holds else 0.0,
        per_dof_intended=tuple(
            _mean_or_none(rmse[intended[:, d], d]) for d in range(rmse.shape[1])
        ),
        per_dof_unintended=tuple(
            _mean_or_none(rmse[~intended[:, d], d]) for d in range(rmse.shape[1])
        ),
    )
