"""Optional output stages around the modification (docs/design.md, "Output stages").

Per DOF, each off by default (today's behaviour exactly):

* **DOF competition** (dynamic thresholds): a DOF's thresholds rise with the other DOFs'
  activity, t'_d = t_d + c_d · max_{j≠d} |x_j| (x the filter state, j over the *active* DOFs,
  those with a non-zero gain), capped at :data:`COMPETING_THRESHOLD_MAX`; c_d = 0 is off.
  Acts sample by sample, before ``modify``.
* **Latching filter** on the modified output y: out_t = out_{t-1} + min(1, C·Δ²)·Δ with
  Δ = y_t - out_{t-1}, from out = 0. A change of at least 1/√C passes at once; smaller ones
  (jitter while holding) are damped quadratically. C per DOF; None (NaN in arrays) is off,
  out = y.
* **DOF lock** (the command held at a fixed position in [-1, 1]) and **DOF link** (one DOF's
  command following another's, as ring and little follow middle in the hand itself) act on
  the command, after control (:func:`lock_and_link`).

The batch functions here (offline scoring, the optimiser) and :class:`LatchState` (the live
loop, one tick at a time) do the same floating-point operations in the same order, so a
stream decoded live equals its batch decoding bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from .modify import modify

COMPETING_THRESHOLD_MAX = 0.95  # a competing threshold never goes beyond this (t < 1 needed)
LATCH_MAX = 1e6  # C above this is indistinguishable from no latch (|Δ| >= 0.001 passes)
COMPETITION_MAX = 2.0


def active_dofs(gains: np.ndarray) -> np.ndarray:
    """(D,) bool: DOFs with a non-zero gain in some direction (a disabled DOF never
    competes)."""
    return np.any(np.asarray(gains, dtype=np.float64) > 0.0, axis=-1)


def competition_level(x: np.ndarray, active: np.ndarray) -> np.ndarray:
    """max_{j≠d, j active} |x_j| for every d; ``x`` (T, D) or (D,), result of x's shape (0
    where no other DOF is active)."""
    x = np.asarray(x, dtype=np.float64)
    size = np.where(np.asarray(active, dtype=bool), np.abs(x), 0.0)
    if size.shape[-1] < 2:
        return np.zeros_like(size)
    if size.ndim == 1:  # one tick (the live loop): the same elements picked, without a sort
        top = int(np.argmax(size))
        out = np.full_like(size, size[top])
        out[top] = np.max(np.delete(size, top))
        return out
    order = np.argsort(size, axis=-1)
    top = np.take_along_axis(size, order[..., -1:], axis=-1)
    second = np.take_along_axis(size, order[..., -2:-1], axis=-1)
    is_top = np.arange(size.shape[-1]) == order[..., -1:]
    return np.where(is_top, second, top)


def competing_thresholds(
    thresholds: np.ndarray, level: np.ndarray, competition: np.ndarray
) -> np.ndarray:
    """t' = t + c · level per DOF and direction, capped at :data:`COMPETING_THRESHOLD_MAX`
    (never below t). ``thresholds`` (D, 2), ``level`` (..., D), ``competition`` (D,);
    returns (..., D, 2). Where c = 0, t' = t exactly."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    competition = np.asarray(competition, dtype=np.float64)
    rise = (competition * np.asarray(level, dtype=np.float64))[..., None]
    raised = np.maximum(thresholds, np.minimum(thresholds + rise,
                                               COMPETING_THRESHOLD_MAX))
    return np.where(competition[:, None] > 0.0, raised, thresholds)


def modify_varying(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """:func:`~handtune.decoder.modify` with thresholds that vary by sample: ``x`` (..., D),
    ``thresholds`` (..., D, 2), ``gains`` (D, 2). Same formula, same operations."""
    x = np.asarray(x, dtype=np.float64)
    gains = np.asarray(gains, dtype=np.float64)
    t_pos, t_neg = thresholds[..., 0], thresholds[..., 1]
    positive = (x * gains[:, 0] - t_pos) / (1.0 - t_pos)
    negative = (x * gains[:, 1] + t_neg) / (1.0 - t_neg)
    y = np.where(x >= 0.0, np.maximum(positive, 0.0), np.minimum(negative, 0.0))
    return np.clip(y, -1.0, 1.0)


def modify_competing(
    x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray, competition: np.ndarray | None
) -> np.ndarray:
    """The modified output with DOF competition (None or all 0: plain ``modify``)."""
    if competition is None or not np.any(np.asarray(competition) > 0.0):
        return modify(x, thresholds, gains)
    level = competition_level(x, active_dofs(gains))
    return modify_varying(x, competing_thresholds(thresholds, level, competition), gains)


def latch_column(y: np.ndarray, c: float, initial: float = 0.0) -> np.ndarray:
    """The latching filter over one DOF's output stream (T,): the reference loop, in Python
    floats (~0.1 µs a sample)."""
    c = float(c)
    o = float(initial)
    out: list[float] = []
    append = out.append
    for yt in np.asarray(y, dtype=np.float64).tolist():
        d = yt - o
        k = c * d * d
        if k >= 1.0:
            o = yt
        else:
            o += k * d
        append(o)
    return np.array(out, dtype=np.float64)


def latch_filter(y: np.ndarray, latch: np.ndarray | None) -> np.ndarray:
    """The latching filter over a (T, D) output stream, C per DOF (NaN: off)."""
    y = np.asarray(y, dtype=np.float64)
    if latch is None:
        return y
    latch = np.asarray(latch, dtype=np.float64)
    out = y.copy()
    for d in np.flatnonzero(np.isfinite(latch)):
        out[:, d] = latch_column(y[:, d], latch[d])
    return out


def latch_array(values: object, n_dofs: int) -> np.ndarray:
    """(D,) float latch constants from a list of numbers or None (None: off, NaN)."""
    if values is None:
        return np.full(n_dofs, np.nan)
    out = np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)  # type: ignore[union-attr]
    if out.shape != (n_dofs,):
        raise ValueError(f"latch: expected {n_dofs} values, got {out.shape}")
    finite = out[np.isfinite(out)]
    if np.any(finite <= 0) or np.any(finite > LATCH_MAX) or np.any(np.isinf(out)):
        raise ValueError(f"latch: each value must be None or in (0, {LATCH_MAX:g}]")
    return out


def latch_list(latch: np.ndarray | None) -> list[float | None] | None:
    """JSON form of a latch array: None where off."""
    if latch is None:
        return None
    return [None if not math.isfinite(v) else float(v) for v in np.asarray(latch, float)]


class LatchState:
    """The latching filter of the live loop: one (D,) output per tick. A DOF whose latch is
    off follows its output, so switching the latch on starts from where the output is."""

    def __init__(self, n_dofs: int):
        self.out = np.zeros(n_dofs)

    def reset(self) -> None:
        self.out = np.zeros_like(self.out)

    def follow(self, y: np.ndarray) -> None:
        """No latch this tick: remember the output."""
        self.out = np.array(y, dtype=np.float64)

    def step(self, y: np.ndarray, latch: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        on = np.isfinite(latch)
        c = np.where(on, latch, 0.0)
        d = y - self.out
        k = c * d * d
        out = np.where(on & (k < 1.0), self.out + k * d, y)
        self.out = out
        return out.copy()


def lock_and_link(command: np.ndarray, lock: np.ndarray | None,
                  link: np.ndarray | None) -> np.ndarray:
    """The command (..., D) with locked DOFs at their lock position (``lock`` (D,), NaN:
    not locked) and linked DOFs following their leader's command (``link`` (D,) indices,
    -1: not linked; a leader is never itself linked)."""
    out = np.array(command, dtype=np.float64)
    if lock is not None:
        locked = np.isfinite(lock)
        if locked.any():
            out[..., locked] = np.asarray(lock)[locked]
    if link is not None:
        for d in np.flatnonzero(np.asarray(link) >= 0):
            out[..., d] = out[..., int(link[d])]
    return out
