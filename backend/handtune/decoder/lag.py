"""Reaction lag between the cue and the participant's activity (DESIGN.md, "Lag")."""

from __future__ import annotations

import numpy as np

MAX_LAG_S = 1.0


def estimate_lag(
    kinematics: np.ndarray, features: np.ndarray, rate_hz: float, max_lag_s: float = MAX_LAG_S
) -> int:
    """Lag L in samples (0..max_lag_s) maximising the correlation of the summed |cue| at t with
    the summed z-scored feature activity at t + L.

    Firing rates and EMG MAV rise with effort, so the signed sum of z-scores follows the
    participant's total activity (a magnitude would peak at rest when the cue is mostly on).

    Args:
        kinematics: (T, D) cue.
        features: (T, C) features.
    """
    cue = np.abs(np.asarray(kinematics, dtype=np.float64)).sum(axis=1)
    z = np.asarray(features, dtype=np.float64)
    std = z.std(axis=0)
    informative = std > 0
    if not informative.any() or cue.std() == 0:
        return 0
    activity = ((z[:, informative] - z[:, informative].mean(axis=0)) / std[informative]).sum(axis=1)
    cue = cue - cue.mean()
    activity = activity - activity.mean()
    n = len(cue)
    max_lag = int(min(round(max_lag_s * rate_hz), n - 2))
    scores = np.array(
        [
            np.dot(cue[: n - lag], activity[lag:])
            / (np.linalg.norm(cue[: n - lag]) * np.linalg.norm(activity[lag:]) + 1e-300)
            for lag in range(max_lag + 1)
        ]
    )
    return int(np.argmax(scores))
