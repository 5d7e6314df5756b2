"""Reaction lag: one normalised cross-correlation, computed by FFT, for the decoder's lag (cue
against feature activity) and the hand-matching task's scoring (target against command)
(docs/design.md, "Lag").

The score of lag L is the normalised correlation over the overlap,

    s(L) = <a[:n-L], b[L:]> / (||a[:n-L]|| ||b[L:]|| + 1e-300),    L = 0..max_lag,

summed over columns when a and b are (T, D). One FFT gives every numerator, running sums of
squares every denominator. The FFT's result differs from the direct dot products by rounding
only, within a bound known in advance, so every lag whose FFT score comes within that bound of
the best is scored again directly: the lag returned is exactly the direct computation's first
argmax, at the cost of one or two dot products instead of max_lag + 1 of them.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

MAX_LAG_S = 1.0  # the longest reaction lag searched, seconds (docs/design.md, "Lag": 0-1 s)
_EPS = np.finfo(np.float64).eps
_LOOSE = 1e-9  # a score bound above which the lag is scored directly
_BLOCK_ROWS = 512  # rows of the features centred at a time (never a centred copy of them all)


def max_lag_samples(rate_hz: float, max_lag_s: float = MAX_LAG_S) -> int:
    """The longest lag searched at ``rate_hz``, in samples (30 at 30 Hz)."""
    return round(float(max_lag_s) * float(rate_hz))


def direct_lag_scores(leading: np.ndarray, following: np.ndarray, max_lag: int) -> np.ndarray:
    """s(L) for L = 0..max_lag by one dot product per lag: the reference :func:`best_lag`
    reproduces. ``leading`` and ``following``: (T,) or (T, D), of one shape; ``max_lag`` is
    clipped to T - 2 (so one lag at least is scored when T >= 2)."""
    a, b, max_lag = _checked(leading, following, max_lag)
    return np.array([_direct_score(a, b, lag) for lag in range(max_lag + 1)])


def lag_scores(leading: np.ndarray, following: np.ndarray, max_lag: int) -> np.ndarray:
    """s(L) for L = 0..max_lag by FFT: equal to :func:`direct_lag_scores` to rounding.

    Args:
        leading: (T,) or (T, D) the signal that comes first (the cue, the target).
        following: the same shape, the signal that follows it L samples late (the activity,
            the command).
        max_lag: the longest lag in samples, clipped to T - 2.

    Returns:
        (max_lag + 1,) scores, each in [-1, 1] up to rounding; empty when T < 2.
    """
    a, b, max_lag = _checked(leading, following, max_lag)
    return _fft_scores(a, b, max_lag)[0]


def best_lag(leading: np.ndarray, following: np.ndarray, max_lag: int) -> int:
    """The lag L in 0..max_lag maximising s(L), exactly the first argmax of
    :func:`direct_lag_scores` (the first on a tie; 0 when T < 3 or a signal is all zero).

    Centre the signals first: s(L) is a correlation coefficient only for centred ones.

    Args:
        leading, following, max_lag: as for :func:`lag_scores`.
    """
    a, b, max_lag = _checked(leading, following, max_lag)
    if max_lag <= 0:
        return 0
    scores, bound = _fft_scores(a, b, max_lag)
    with np.errstate(invalid="ignore"):
        floor = np.nanmax(scores - bound) if np.isfinite(scores - bound).any() else np.nan
        # NaN (an overflow, or no usable bound) keeps a lag a candidate.
        candidates = np.flatnonzero(~(scores + bound < floor))
    if len(candidates) == 1:
        return int(candidates[0])
    direct = np.array([_direct_score(a, b, int(lag)) for lag in candidates])
    return int(candidates[np.argmax(direct)])


def estimate_lag(
    kinematics: np.ndarray, features: np.ndarray, rate_hz: float, max_lag_s: float = MAX_LAG_S
) -> int:
    """Lag L in samples (0..max_lag_s) maximising the correlation of the summed |cue| at t with
    the summed z-scored feature activity at t + L (docs/design.md, "Lag").

    Firing rates and EMG MAV rise with effort, so the signed sum of z-scores follows the
    participant's total activity (a magnitude would peak at rest when the cue is mostly on).
    Constant feature columns carry no activity and are left out.

    Args:
        kinematics: (T, D) cue.
        features: (T, C) features.
        rate_hz: sample rate.
        max_lag_s: the longest lag searched, seconds.
    """
    cue = np.abs(np.asarray(kinematics, dtype=np.float64)).sum(axis=1)
    activity = _summed_zscores(features)
    if activity is None or cue.std() == 0:
        return 0
    return best_lag(cue - cue.mean(), activity, max_lag_samples(rate_hz, max_lag_s))


# -- internals ------------------------------------------------------------------------------
def _checked(leading: np.ndarray, following: np.ndarray,
             max_lag: int) -> tuple[np.ndarray, np.ndarray, int]:
    a = np.ascontiguousarray(leading, dtype=np.float64)
    b = np.ascontiguousarray(following, dtype=np.float64)
    if a.shape != b.shape or a.ndim not in (1, 2):
        raise ValueError(
            f"lag: expected two (T,) or (T, D) signals of one shape, got {a.shape} and {b.shape}"
        )
    return a, b, int(min(int(max_lag), len(a) - 2))


def _direct_score(a: np.ndarray, b: np.ndarray, lag: int) -> float:
    x, y = a[: len(a) - lag].ravel(), b[lag:].ravel()
    return float(np.dot(x, y) / (np.linalg.norm(x) * np.linalg.norm(y) + 1e-300))


def _fft_scores(a: np.ndarray, b: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """FFT scores s(L), L = 0..max_lag, and a bound on their distance from the direct ones."""
    if max_lag < 0:
        return np.zeros(0), np.zeros(0)
    n = len(a)
    a2, b2 = a.reshape(n, -1), b.reshape(n, -1)
    size = scipy.fft.next_fast_len(n + max_lag, real=True)  # no wrap-around up to max_lag
    spectrum = np.conj(scipy.fft.rfft(a2, size, axis=0)) * scipy.fft.rfft(b2, size, axis=0)
    numerator = scipy.fft.irfft(spectrum.sum(axis=1), size)[: max_lag + 1]
    # ||a[:n-L]||² and ||b[L:]||² as sums of non-negative terms (no cancellation).
    lags = np.arange(max_lag + 1)
    head = np.cumsum(np.einsum("td,td->t", a2, a2))[n - 1 - lags]
    tail = np.cumsum(np.einsum("td,td->t", b2, b2)[::-1])[::-1][lags]
    with np.errstate(all="ignore"):
        norms = np.sqrt(head) * np.sqrt(tail)
        scores = numerator / (norms + 1e-300)
        # Rounding of the FFT (relative to ||a|| ||b||, growing with log n) and of the direct
        # dot products and running sums (growing at worst with the n D terms summed), with a
        # margin of 8; a lag whose norms vanish gets no bound (inf or NaN), so stays a candidate.
        terms = a2.size + 64 * np.log2(size)
        whole = np.sqrt(head[0]) * np.sqrt(tail[0])
        bound = 8 * _EPS * terms * (whole / norms + 1.0)
    # Where that bound is loose (an overlap with almost no energy: the FFT's rounding of the
    # whole signals swamps it), the lag is scored directly.
    loose = np.flatnonzero(~(bound <= _LOOSE))
    scores[loose] = [_direct_score(a, b, int(lag)) for lag in loose]
    bound[loose] = 0.0
    return scores, bound


def _summed_zscores(features: np.ndarray) -> np.ndarray | None:
    """(T, C) -> (T,) centred sum over the non-constant columns of (z - mean) / std; None when
    every column is constant. Two passes over the features in blocks of rows, one BLAS
    matrix-vector product per block."""
    z = np.asarray(features, dtype=np.float64)
    n = len(z)
    if z.ndim != 2 or n == 0:
        return None
    mean = z.mean(axis=0)
    squares = np.zeros(z.shape[1])
    for start in range(0, n, _BLOCK_ROWS):
        block = z[start : start + _BLOCK_ROWS] - mean
        squares += np.einsum("tc,tc->c", block, block)
    std = np.sqrt(squares / n)
    informative = std > 0  # False for a column with NaN or inf too
    if not informative.any():
        return None
    if not np.isfinite(squares).all():  # NaN, inf or overflow: column by column, as it was
        kept = z[:, informative]
        with np.errstate(all="ignore"):
            activity = ((kept - mean[informative]) / std[informative]).sum(axis=1)
        return activity - activity.mean()
    weights = np.zeros_like(std)
    weights[informative] = 1.0 / std[informative]
    activity = np.empty(n)
    for start in range(0, n, _BLOCK_ROWS):
        np.dot(z[start : start + _BLOCK_ROWS] - mean, weights,
               out=activity[start : start + _BLOCK_ROWS])
    return activity - activity.mean()
