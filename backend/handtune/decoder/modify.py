"""Output modification: per-DOF, per-direction thresholds and gains (George et al., sec. 2.8).

The modified output is applied to a copy of the filter state and never fed back; the only
coupling to the filter is the state bound, [-1/g_neg, 1/g_pos] per DOF.
"""

from __future__ import annotations

import numpy as np

DEFAULT_THRESHOLD = 0.2
DEFAULT_GAIN = 1.0


def _pair_array(name: str, value: np.ndarray, n_dofs: int | None = None) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (D, 2) [pos, neg], got {array.shape}")
    if n_dofs is not None and array.shape[0] != n_dofs:
        raise ValueError(f"{name}: expected {n_dofs} rows (one per DOF), got {array.shape[0]}")
    return array


def modify(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Threshold and gain the filter output.

    Args:
        x: (T, D) or (D,) filter state.
        thresholds, gains: (D, 2) columns [positive, negative].

    Returns:
        y of x's shape: ``(x g+ - t+)/(1 - t+)`` for x >= 0, ``(x g- + t-)/(1 - t-)`` for
        x < 0, 0 where that flips the sign, clipped to [-1, 1]. The gain comes before the
        threshold "to ease movement initiation" (paper, sec. 2.8).
    """
    x = np.asarray(x, dtype=np.float64)
    d = x.shape[-1]
    thresholds = _pair_array("thresholds", thresholds, d)
    gains = _pair_array("gains", gains, d)
    t_pos, t_neg = thresholds[:, 0], thresholds[:, 1]
    positive = (x * gains[:, 0] - t_pos) / (1.0 - t_pos)
    negative = (x * gains[:, 1] + t_neg) / (1.0 - t_neg)
    y = np.where(x >= 0.0, np.maximum(positive, 0.0), np.minimum(negative, 0.0))
    return np.clip(y, -1.0, 1.0)


def state_bounds(gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-DOF bounds of the filter state for the given gains: (-1/g_neg, 1/g_pos).

    A gain of 0 (a disabled direction) keeps the bound at 1 so the filter still tracks.
    """
    gains = _pair_array("gains", gains)
    if np.any(gains < 0) or not np.all(np.isfinite(gains)):
        raise ValueError("gains: must be finite and >= 0")
    safe = np.where(gains > 0.0, gains, 1.0)
    return -1.0 / safe[:, 1], 1.0 / safe[:, 0]


def default_parameters(cued: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MKF defaults (t = 0.2, g = 1) for a (D, 2) bool map of cued directions; a direction
    no training trial cues starts disabled (g = 0)."""
    cued = np.asarray(cued, dtype=bool)
    thresholds = np.full(cued.shape, DEFAULT_THRESHOLD)
    gains = np.where(cued, DEFAULT_GAIN, 0.0)
    return thresholds, gains


def effective_gains(gains: np.ndarray, enabled: np.ndarray) -> np.ndarray:
    """Gains with every disabled DOF set to 0 in both directions: a disabled DOF's output is 0
    and its state bound is the unmodified [-1, 1]. ``enabled``: (D,) bool."""
    gains = _pair_array("gains", gains)
    enabled = np.asarray(enabled, dtype=bool)
    if enabled.shape != (gains.shape[0],):
        raise ValueError(f"enabled: expected shape ({gains.shape[0]},), got {enabled.shape}")
    return np.where(enabled[:, None], gains, 0.0)
