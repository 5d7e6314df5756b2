"""The Kalman filter's two loops, compiled (docs/design.md, "Kalman filter"): the clipped
recursion over a batch of samples and the gain recursion of the covariance.

Both are sequential, one cheap step after another, so in Python each step costs more in the
interpreter than in arithmetic (a clipped step ~3 us for ~40 flops). numba compiles them on
first use (``cache=True``: the machine code is kept in ``__pycache__`` and loaded again by
later processes); :func:`compiled` returns None where numba is missing or cannot compile, and
:mod:`.kalman` then runs the same recursions as numpy steps. The loops are written in numba's
subset: explicit loops over arrays allocated once per call, never per sample or per step.
numba is imported only by :func:`compiled`, so the stepper (:mod:`.step`) needs numpy alone.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

_INITIAL_STEPS = 512  # gain steps allocated at first; doubled when a recursion needs more


def clipped_recursion(
    transitions: np.ndarray, drive: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[t] = clip(M_t out[t-1] + drive[t], lower, upper) from out[-1] = 0, with
    M_t = transitions[min(t, n - 1)].

    Args:
        transitions: (n, D, D) the per-step transitions (I - K_t H) A, C-contiguous.
        drive: (T, D) the Kalman drive K_t z_t.
        lower, upper: (D,) state bounds.
        out: (T, D) written in place.
    """
    n_samples, d = drive.shape
    last = transitions.shape[0] - 1
    x = np.zeros(d)
    y = np.empty(d)
    for t in range(n_samples):
        m = transitions[min(t, last)]
        for i in range(d):
            s = 0.0
            for j in range(d):
                s += m[i, j] * x[j]
            s += drive[t, i]
            if s < lower[i]:  # comparisons, not min/max: NaN goes through, as in numpy
                s = lower[i]
            elif s > upper[i]:
                s = upper[i]
            y[i] = s
        for i in range(d):
            x[i] = y[i]
            out[t, i] = y[i]


def gain_recursion(
    a: np.ndarray, w: np.ndarray, r: np.ndarray, b: np.ndarray, tolerance: float,
    max_steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The Riccati recursion from P0 = 0 in m = min(k, D) dimensions: with Q = L Lᵀ,
    L⁻¹H = U R (thin QR: U k×m with orthonormal columns, R m×D) and B = Uᵀ L⁻¹ (m×k),

        P⁻ = A P Aᵀ + W,  T = R P⁻,  C = I + T Rᵀ,  N = P⁻ Rᵀ C⁻¹,  K = N B,  P = P⁻ − N T,

    which is K = P⁻Hᵀ(H P⁻Hᵀ + Q)⁻¹ and P = (I − K H)P⁻ (push-through identity, K H = N R)
    with an m×m solve per step where the covariance form solves k×k (48×48 against 6×6).
    C ≥ I, so its Cholesky factor always exists. Stops as :func:`.kalman.covariance_gains`
    does: when K's largest change is at most ``tolerance`` of K's largest entry (that K is
    not kept), or after ``max_steps``.

    Args:
        a, w: (D, D) state model. r: (m, D). b: (m, k).

    Returns:
        (n, D, k) gains K_1..K_n and (n, D, D) transitions (I − N_t R) A.
    """
    d = a.shape[0]
    m, k = b.shape
    capacity = min(_INITIAL_STEPS, max_steps)
    gains = np.empty((capacity, d, k))
    transitions = np.empty((capacity, d, d))
    p = np.zeros((d, d))
    ap = np.empty((d, d))
    prior = np.empty((d, d))
    t = np.empty((m, d))
    c = np.empty((m, m))
    n_t = np.empty((m, d))  # Nᵀ = C⁻¹ T
    nr = np.empty((d, d))
    gain = np.empty((d, k))
    n = 0
    for _ in range(max_steps):
        for i in range(d):  # A P
            for j in range(d):
                s = 0.0
                for e in range(d):
                    s += a[i, e] * p[e, j]
                ap[i, j] = s
        for i in range(d):  # P⁻ = (A P) Aᵀ + W
            for j in range(d):
                s = 0.0
                for e in range(d):
                    s += ap[i, e] * a[j, e]
                prior[i, j] = s + w[i, j]
        for i in range(m):  # T = R P⁻
            for j in range(d):
                s = 0.0
                for e in range(d):
                    s += r[i, e] * prior[e, j]
                t[i, j] = s
        for i in range(m):  # C = T Rᵀ + I (lower triangle), then its Cholesky factor there
            for j in range(i + 1):
                s = 0.0
                for e in range(d):
                    s += t[i, e] * r[j, e]
                c[i, j] = s + (1.0 if i == j else 0.0)
        for j in range(m):
            s = c[j, j]
            for e in range(j):
                s -= c[j, e] * c[j, e]
            c[j, j] = np.sqrt(s)
            for i in range(j + 1, m):
                s = c[i, j]
                for e in range(j):
                    s -= c[i, e] * c[j, e]
                c[i, j] = s / c[j, j]
        for col in range(d):  # Nᵀ = C⁻¹ T: forward, then back substitution
            for i in range(m):
                s = t[i, col]
                for e in range(i):
                    s -= c[i, e] * n_t[e, col]
                n_t[i, col] = s / c[i, i]
            for i in range(m - 1, -1, -1):
                s = n_t[i, col]
                for e in range(i + 1, m):
                    s -= c[e, i] * n_t[e, col]
                n_t[i, col] = s / c[i, i]
        largest = 0.0
        change = 0.0
        for i in range(d):  # K = N B, and how far it moved since the last step
            for j in range(k):
                s = 0.0
                for e in range(m):
                    s += n_t[e, i] * b[e, j]
                gain[i, j] = s
                largest = max(largest, abs(s))
                if n > 0:
                    change = max(change, abs(s - gains[n - 1, i, j]))
        if n > 0 and change <= tolerance * max(largest, 1e-300):
            break
        for i in range(d):  # P = P⁻ − N T
            for j in range(d):
                s = 0.0
                for e in range(m):
                    s += n_t[e, i] * t[e, j]
                p[i, j] = prior[i, j] - s
        if n == capacity:
            capacity = min(2 * capacity, max_steps)
            grown = np.empty((capacity, d, k))
            grown[:n] = gains[:n]
            gains = grown
            moved = np.empty((capacity, d, d))
            moved[:n] = transitions[:n]
            transitions = moved
        gains[n] = gain
        for i in range(d):  # N R
            for j in range(d):
                s = 0.0
                for e in range(m):
                    s += n_t[e, i] * r[e, j]
                nr[i, j] = s
        for i in range(d):  # (I − N R) A
            for j in range(d):
                s = a[i, j]
                for e in range(d):
                    s -= nr[i, e] * a[e, j]
                transitions[n, i, j] = s
        n += 1
    return gains[:n].copy(), transitions[:n].copy()


class Kernels(NamedTuple):
    """The compiled forms of :func:`clipped_recursion` and :func:`gain_recursion`."""

    clipped_recursion: Callable[..., None]
    gain_recursion: Callable[..., tuple[np.ndarray, np.ndarray]]


_lock = threading.Lock()
_kernels: Kernels | None = None
_tried = False


def compiled() -> Kernels | None:
    """The kernels compiled by numba (loaded from its cache when compiled before), or None
    when numba is not installed or fails; looked up once per process."""
    global _kernels, _tried
    if _tried:
        return _kernels
    with _lock:
        if not _tried:
            _kernels = _compile()
            _tried = True
    return _kernels


def _compile() -> Kernels | None:
    try:
        import numba
    except ImportError:
        return None

    def jit(func: Callable[..., Any]) -> Callable[..., Any]:
        # nogil: a decode in one thread leaves the others running; no parallel=True, so
        # numba starts no threads of its own (no oversubscribed cores under load).
        return numba.njit(cache=True, nogil=True, error_model="numpy")(func)

    try:  # compile (or load from the cache) now, for the one signature the callers use
        kernels = Kernels(jit(clipped_recursion), jit(gain_recursion))
        eye = np.eye(2)
        kernels.gain_recursion(0.5 * eye, eye, eye, eye, 1e-13, 3)
        kernels.clipped_recursion(eye[None], eye, -np.ones(2), np.ones(2), np.empty((2, 2)))
    except Exception as error:  # noqa: BLE001  # any numba failure: the numpy forms run
        warnings.warn(f"handtune.decoder: numba could not compile the Kalman loops ({error}); "
                      "decoding runs in numpy, slower", RuntimeWarning, stacklevel=3)
        return None
    return kernels
