"""The latching filter on the modified output y (docs/design.md, "Output stages"):
out_t = out_{t-1} + min(1, C·Δ²)·Δ with Δ = y_t - out_{t-1}, from out = 0. A change of at
least 1/√C passes at once; smaller ones (jitter while holding) are damped quadratically. C
per DOF; None (NaN in arrays) is off, out = y. The optimiser searches log10 C ∈ [0, 4] on the
DOF's output; for reach C is widened tenfold, and switched off past 10⁴.

:func:`latch_filter` (batch) and :class:`LatchState` (the live loop, one tick at a time) do
the same floating-point operations, so a live stream equals its batch decoding bit for bit.
"""

from __future__ import annotations

import numpy as np

from .context import DofContext, OutputTerm
from .registry import Stage, Tuning, register

LATCH_MAX = 1e6  # C above this is indistinguishable from no latch (|Δ| >= 0.001 passes)
LATCH_LOG_BOUNDS = (0.0, 4.0)  # the optimiser's search interval, log10 of C
LATCH_XATOL = 0.1  # in log10 C: C to ~25 % (the term is flat in C near its optimum)
LATCH_CEILING = 1e4  # widened past this (the optimiser's largest) for reach, it is off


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

    def step(self, y: np.ndarray, latch: np.ndarray, **context: object) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        on = np.isfinite(latch)
        c = np.where(on, latch, 0.0)
        d = y - self.out
        k = c * d * d
        out = np.where(on & (k < 1.0), self.out + k * d, y)
        self.out = out
        return out.copy()


def _term(context: DofContext) -> OutputTerm:
    return OutputTerm(context, lambda y, log_c: latch_column(y, 10.0 ** log_c))


def _back_off(c: float) -> float:
    wider = 10.0 * float(c)  # larger steps pass at once
    return wider if wider <= LATCH_CEILING else np.nan


STAGE = register(Stage(
    name="latch", label="latching filter", where="output",
    description=f"the latching filter's C in (0, {LATCH_MAX:g}]; null: off",
    default=None, minimum=0.0, maximum=LATCH_MAX, min_exclusive=True, nullable=True,
    heading="latch C", batch=latch_filter, ticker=LatchState,
    tuning=Tuning(bounds=LATCH_LOG_BOUNDS, start=LATCH_LOG_BOUNDS[1], term=_term,
                  back_off=_back_off, value=lambda log_c: 10.0 ** log_c, xatol=LATCH_XATOL),
))
