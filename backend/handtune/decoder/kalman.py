"""The Kalman filter of Wu et al. (2003), as used by George et al. (sec. 2.6), with the
state clipped to per-DOF bounds after every update (sec. 2.8).

P, and so the Kalman gain K, never depends on the observations. The gain sequence from
P0 = 0 is computed once, until it converges; decoding then runs the cheap recursion
``x_t = clip((I - K_t H) A x_{t-1} + K_t z_t)`` with K_t constant after convergence.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import lfilter

# Converged decoding alternates linear runs (chunks of _FIRST_CHUNK.._MAX_CHUNK samples) with
# clipped steps one by one (_FIRST_STEPS.._MAX_STEPS of them) where the state meets a bound.
_FIRST_CHUNK, _MAX_CHUNK = 64, 4096
_FIRST_STEPS, _MAX_STEPS = 4, 512
_MAX_MODE_CONDITION = 1e6
GAIN_TOLERANCE = 1e-13  # relative change of K at which the gain sequence is taken as converged
MAX_GAIN_STEPS = 5000


def fit_kalman(
    kinematics: np.ndarray, features: np.ndarray, pairs: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares Kalman model (Wu et al. 2003, eqs. 3-4), with pseudo-inverses so that a
    DOF that never moves does not break training.

    Args:
        kinematics: (T, D) state samples.
        features: (T, k) observation samples.
        pairs: (T-1,) bool, True where samples t and t+1 are consecutive in time (inside one
            trial segment); None means all are.

    Returns:
        A (D, D), W (D, D), H (k, D), Q (k, k).
    """
    x = np.asarray(kinematics, dtype=np.float64)
    z = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or z.ndim != 2:
        raise ValueError(f"expected 2-D kinematics and features, got {x.shape} and {z.shape}")
    if x.shape[0] != z.shape[0]:
        raise ValueError(f"kinematics has {x.shape[0]} samples but features has {z.shape[0]}")
    n = x.shape[0]
    if pairs is None:
        pairs = np.ones(max(n - 1, 0), dtype=bool)
    pairs = np.asarray(pairs, dtype=bool)
    if pairs.shape != (max(n - 1, 0),):
        raise ValueError(f"pairs: expected shape ({n - 1},), got {pairs.shape}")
    if not np.all(np.isfinite(x)) or not np.all(np.isfinite(z)):
        raise ValueError("kinematics and features must be finite")
    x1 = x[:-1][pairs].T  # (D, M1)
    x2 = x[1:][pairs].T
    m1 = x1.shape[1]
    if m1 == 0 or n == 0:
        raise ValueError("no consecutive sample pairs to fit the state model")
    a = x2 @ x1.T @ np.linalg.pinv(x1 @ x1.T)
    w = (x2 @ x2.T - a @ x1 @ x2.T) / m1
    xt, zt = x.T, z.T
    h = zt @ xt.T @ np.linalg.pinv(xt @ xt.T)
    q = (zt @ zt.T - h @ xt @ zt.T) / n
    return a, (w + w.T) / 2, h, (q + q.T) / 2


def gain_sequence(
    a: np.ndarray, w: np.ndarray, h: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """Kalman gains K_1..K_n from P0 = 0 until K stops changing; K_n then holds for ever.

    Returns:
        (n, D, k) gains.
    """
    d = a.shape[0]
    p = np.zeros((d, d))
    gains = []
    eye = np.eye(d)
    for _ in range(MAX_GAIN_STEPS):
        p_prior = a @ p @ a.T + w
        s = h @ p_prior @ h.T + q
        ph = p_prior @ h.T
        try:
            k = np.linalg.solve(s, ph.T).T  # K = P⁻Hᵀ S⁻¹ (S symmetric)
        except np.linalg.LinAlgError:
            k = ph @ np.linalg.pinv(s)
        p = (eye - k @ h) @ p_prior
        if gains and np.max(np.abs(k - gains[-1])) <= GAIN_TOLERANCE * max(
            np.max(np.abs(k)), 1e-300
        ):
            break
        gains.append(k)
    return np.asarray(gains)


def _bounds(lower: ArrayLike, upper: ArrayLike, d: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (d,)).copy()
    hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (d,)).copy()
    if np.any(lo > hi):
        raise ValueError(f"state bounds: lower {lo} exceeds upper {hi}")
    return lo, hi


class KalmanFilter:
    """Kalman filter decoder: state = kinematics (D), observation = features (k).

    ``fit`` learns A, W, H, Q (Wu et al. 2003) and the gain sequence; ``decode`` runs the
    clipped recursion over a batch, ``stepper`` gives the same recursion one frame at a time.
    """

    def fit(
        self, kinematics: np.ndarray, features: np.ndarray, pairs: np.ndarray | None = None
    ) -> KalmanFilter:
        self.A_, self.W_, self.H_, self.Q_ = fit_kalman(kinematics, features, pairs)
        self._prepare()
        return self

    @classmethod
    def from_matrices(cls, a: ArrayLike, w: ArrayLike, h: ArrayLike, q: ArrayLike) -> KalmanFilter:
        """A fitted filter from stored matrices (a decoder file)."""
        kf = cls()
        kf.A_, kf.W_, kf.H_, kf.Q_ = (np.asarray(m, dtype=np.float64) for m in (a, w, h, q))
        kf._prepare()
        return kf

    def _prepare(self) -> None:
        self.__dict__.pop("modes_", None)
        self.__dict__.pop("powers_", None)
        self.gains_ = gain_sequence(self.A_, self.W_, self.H_, self.Q_)  # (n, D, k)
        d = self.A_.shape[0]
        # Transition of the recursion per gain step: (I - K H) A.
        self.transitions_ = (np.eye(d) - self.gains_ @ self.H_) @ self.A_  # (n, D, D)

    @property
    def n_dofs(self) -> int:
        return self.A_.shape[0]

    @property
    def n_features(self) -> int:
        return self.H_.shape[0]

    def _check_fitted(self) -> None:
        if not hasattr(self, "gains_"):
            raise RuntimeError("KalmanFilter is not fitted: call fit() first")

    def drive(self, z: np.ndarray) -> np.ndarray:
        """(T, D) Kalman drive K_t z_t of (T, k) observations: the data's part of each update,
        x_t = (I - K_t H) A x_{t-1} + K_t z_t. The gain sequence K_t is data-independent and
        constant once converged, so the drive is computed once, outside any recursion."""
        head = min(len(self.gains_), len(z))
        drive = z @ self.gains_[-1].T  # the converged gain
        drive[:head] = np.einsum("tdk,tk->td", self.gains_[:head], z[:head])
        return drive

    def decode(
        self, features: np.ndarray, lower: ArrayLike = -1.0, upper: ArrayLike = 1.0
    ) -> np.ndarray:
        """Decode (T, k) features to (T, D) states from x0 = 0, P0 = 0, clipping the state to
        [lower, upper] per DOF after each update and keeping the clipped state."""
        self._check_fitted()
        z = np.asarray(features, dtype=np.float64)
        if z.ndim != 2 or z.shape[1] != self.n_features:
            raise ValueError(f"features: expected shape (T, {self.n_features}), got {z.shape}")
        d = self.n_dofs
        lo, hi = _bounds(lower, upper, d)
        drive = self.drive(z)
        head = min(len(self.gains_), len(z))
        out = np.empty_like(drive)
        x = np.zeros(d)
        transitions = self.transitions_
        for t in range(head):
            x = np.minimum(np.maximum(transitions[t] @ x + drive[t], lo), hi)
            out[t] = x
        if head < len(z):
            self._steady(drive, out, x, head, lo, hi)
        return out

    def _steady(
        self, drive: np.ndarray, out: np.ndarray, x: np.ndarray, t: int, lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        """The converged part of the recursion, written into ``out[t:]``.

        While the state stays inside its bounds the recursion is linear, x_t = M x_{t-1} + b_t;
        in M's eigenbasis that is one first-order IIR filter per mode, y_j = λ y_{j-1} + w_j,
        solved for a whole run at once as y_j = λ^j (λ y_{-1} + Σ_{s≤j} w_s λ^-s) (one cumulative
        sum over every mode; runs short enough that λ^-s stays finite, :meth:`_powers`; a mode
        with |λ| < 1e-8 is y_j = w_j + λ w_{j-1}, exact to λ²), or with ``lfilter`` per mode
        when a mode is unstable. The cumulative sum costs a few numpy calls where six
        ``lfilter`` calls cost ~0.2 ms, which matters on recordings whose state meets its
        bounds every few samples (NinaPro DB1: 2.4x faster decodes). Where a run leaves the
        bounds, plain clipped steps take over until the state has been inside for a few steps.
        The result equals the step-by-step loop to rounding.
        """
        m = self.transitions_[-1]
        dot, minimum, maximum = np.dot, np.minimum, np.maximum
        n = len(drive)
        modes = self._modes()
        chunk, stepped = _FIRST_CHUNK, _FIRST_STEPS
        while t < n:
            if modes is not None:
                eigenvalues, basis, inverse = modes
                powers = self._powers()
                stop = min(n, t + (chunk if powers is None else min(chunk, len(powers[0]))))
                w = drive[t:stop] @ inverse.T
                y0 = inverse @ x
                if powers is None:
                    y = np.empty_like(w)
                    for k, lam in enumerate(eigenvalues):
                        y[:, k] = lfilter([1.0], [1.0, -lam], w[:, k], zi=[lam * y0[k]])[0]
                else:
                    table, inverse_table, slow = powers
                    length = stop - t
                    y = table[:length] * (eigenvalues * y0 + np.cumsum(
                        w * inverse_table[:length], axis=0))
                    if slow.any():  # |λ| < 1e-8: y_j = w_j + λ y_{j-1}, to λ²
                        lam = eigenvalues[slow]
                        y[:, slow] = w[:, slow]
                        y[0, slow] += lam * y0[slow]
                        y[1:, slow] += lam * w[:-1, slow]
                run = (y @ basis.T).real
                outside = np.flatnonzero(np.any((run < lo) | (run > hi), axis=1))
                accepted = int(outside[0]) if outside.size else stop - t
                out[t : t + accepted] = run[:accepted]
                if accepted:
                    x = run[accepted - 1].copy()
                t += accepted
                if outside.size == 0:
                    chunk = min(chunk * 2, _MAX_CHUNK)
                    continue
                # Leaving the bounds soon after a linear run began means the state is riding a
                # bound: step longer before trying again.
                chunk = _FIRST_CHUNK
                stepped = _FIRST_STEPS if accepted >= _FIRST_CHUNK // 2 else min(
                    stepped * 2, _MAX_STEPS
                )
            stop = n if modes is None else min(n, t + stepped)
            for i in range(t, stop):
                x = minimum(maximum(dot(m, x) + drive[i], lo), hi)
                out[i] = x
            t = stop

    def _powers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(λ^j, λ^-j for j below the longest run, the modes with |λ| < 1e-8) of the converged
        transition's modes; the run length keeps λ^-j <= 1e250. None when a mode is unstable
        (|λ| > 1), for which ``lfilter`` runs instead."""
        if not hasattr(self, "powers_"):
            eigenvalues = self._modes()[0]  # type: ignore[index]
            size = np.abs(eigenvalues)
            slow = size < 1e-8
            if np.any(size > 1.0 + 1e-9):
                self.powers_ = None
            else:
                smallest = float(size[~slow].min()) if (~slow).any() else 1.0
                longest = _MAX_CHUNK if smallest >= 1.0 else int(min(
                    _MAX_CHUNK, max(_FIRST_CHUNK, 250.0 / -np.log10(smallest))))
                j = np.arange(longest, dtype=np.float64)[:, None]
                lam = np.where(slow, 1.0, eigenvalues)[None, :]
                table = lam ** j
                self.powers_ = (table, 1.0 / table, slow)
        return self.powers_

    def _modes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Eigen-decomposition of the converged transition, or None when it is too
        ill-conditioned to run the recursion in its eigenbasis."""
        if not hasattr(self, "modes_"):
            eigenvalues, basis = np.linalg.eig(self.transitions_[-1])
            if np.linalg.cond(basis) > _MAX_MODE_CONDITION:
                self.modes_ = None
            else:
                self.modes_ = (eigenvalues, basis, np.linalg.inv(basis))
        return self.modes_

    def stepper(self, lower: ArrayLike = -1.0, upper: ArrayLike = 1.0) -> KalmanStepper:
        """A live form of :meth:`decode`: ``step(z)`` gives the same states, frame by frame."""
        self._check_fitted()
        return KalmanStepper(self, lower, upper)


class KalmanStepper:
    """Stateful one-frame-at-a-time decoding; equals :meth:`KalmanFilter.decode` step for step."""

    def __init__(self, kf: KalmanFilter, lower: ArrayLike = -1.0, upper: ArrayLike = 1.0):
        self._gains = kf.gains_
        self._transitions = kf.transitions_
        self._n_features = kf.n_features
        self.set_bounds(lower, upper)
        self.reset()

    def reset(self) -> None:
        """Back to x = 0, P = 0."""
        self._t = 0
        self.x = np.zeros(self._transitions.shape[1])

    def set_bounds(self, lower: ArrayLike, upper: ArrayLike) -> None:
        """Move the state bounds (a gain change); takes effect on the next step."""
        self._lo, self._hi = _bounds(lower, upper, self._transitions.shape[1])

    def step(self, z: np.ndarray) -> np.ndarray:
        """One (k,) observation -> the (D,) clipped state (a copy)."""
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (self._n_features,):
            raise ValueError(f"frame: expected shape ({self._n_features},), got {z.shape}")
        i = min(self._t, len(self._gains) - 1)
        x = self._transitions[i] @ self.x + self._gains[i] @ z
        self.x = np.minimum(np.maximum(x, self._lo), self._hi)
        self._t += 1
        return self.x.copy()
