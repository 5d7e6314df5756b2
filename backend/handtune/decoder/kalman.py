"""The Kalman filter of Wu et al. (2003), as used by George et al. (sec. 2.6), with the
state clipped to per-DOF bounds after every update (sec. 2.8).

P, and so the Kalman gain K, never depends on the observations. The gain sequence from
P0 = 0 is computed once, until it converges; decoding then runs the cheap recursion
``x_t = clip((I - K_t H) A x_{t-1} + K_t z_t)`` with K_t constant after convergence.

Both recursions run compiled (:mod:`.kernels`, numba) where numba is installed, and as the
numpy steps of :func:`covariance_gains` and :func:`stepwise_decode` otherwise; those two are
also the references the compiled forms are tested against (tests/test_decoder_equivalence.py).
This module imports numpy alone: the live stepper runs without scipy or numba.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from . import kernels

# Above this (an upper bound on cond(Q) from its Cholesky factor) the gains come from the
# covariance form, whose k x k solve is as accurate as Q allows; below it the compiled D x D
# form agrees with it to ~1e-13 (docs/design.md, "Kalman filter").
_MAX_NOISE_CONDITION = 1e8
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
    x1, x2 = x[:-1][pairs], x[1:][pairs]  # (M1, D)
    m1 = len(x1)
    if m1 == 0 or n == 0:
        raise ValueError("no consecutive sample pairs to fit the state model")
    # W and Q as the covariances of the residuals: X2X2ᵀ - A X1X2ᵀ loses ~1e-12 of Q to
    # cancellation (the decoded states moved by up to 9e-13 against a long-double fit); the
    # residuals' products are exact to ~1e-14, for one (T, k) product more than Z Zᵀ.
    a = (x2.T @ x1) @ np.linalg.pinv(x1.T @ x1)
    r = x2 - x1 @ a.T
    w = r.T @ r / m1
    h = (z.T @ x) @ np.linalg.pinv(x.T @ x)
    e = z - x @ h.T
    q = e.T @ e / n
    return a, (w + w.T) / 2, h, (q + q.T) / 2


def gain_sequence(
    a: np.ndarray, w: np.ndarray, h: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """Kalman gains K_1..K_n from P0 = 0 until K stops changing; K_n then holds for ever.

    Returns:
        (n, D, k) gains.
    """
    return gains_and_transitions(a, w, h, q)[0]


def gains_and_transitions(
    a: np.ndarray, w: np.ndarray, h: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The gain sequence of :func:`gain_sequence` and each step's transition (I - K_t H) A.

    Compiled in the D-dimensional form of :func:`.kernels.gain_recursion` where numba runs
    and Q is well conditioned; :func:`covariance_gains` otherwise.

    Returns:
        (n, D, k) gains and (n, D, D) transitions, C-contiguous.
    """
    a, w, h, q = (np.ascontiguousarray(m, dtype=np.float64) for m in (a, w, h, q))
    compiled = kernels.compiled()
    reduced = None if compiled is None else _reduced_observation(h, q)
    if reduced is None:
        gains = covariance_gains(a, w, h, q)
        return gains, np.ascontiguousarray((np.eye(a.shape[0]) - gains @ h) @ a)
    return compiled.gain_recursion(a, w, *reduced, GAIN_TOLERANCE, MAX_GAIN_STEPS)


def _reduced_observation(h: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, B) of :func:`.kernels.gain_recursion`: Q = L Lᵀ, L⁻¹H = U R, B = Uᵀ L⁻¹; None when
    Q is not positive definite or too ill-conditioned for its inverse factor."""
    k = q.shape[0]
    if k == 0 or not np.all(np.isfinite(q)) or not np.all(np.isfinite(h)):
        return None
    try:
        lower = np.linalg.cholesky(q)
    except np.linalg.LinAlgError:
        return None
    inverse = np.linalg.solve(lower, np.eye(k))  # L⁻¹
    # cond(Q) = cond(L)² <= (||L||_F ||L⁻¹||_F)²
    if not (np.linalg.norm(lower) * np.linalg.norm(inverse)) ** 2 <= _MAX_NOISE_CONDITION:
        return None  # (NaN from an overflow too)
    u, r = np.linalg.qr(inverse @ h)  # (k, m), (m, D), m = min(k, D)
    return np.ascontiguousarray(r), np.ascontiguousarray(u.T @ inverse)


def covariance_gains(
    a: np.ndarray, w: np.ndarray, h: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """The gain sequence in the covariance form of Wu et al. (2003), one numpy step per gain:
    P⁻ = A P Aᵀ + W, K = P⁻Hᵀ(H P⁻Hᵀ + Q)⁻¹, P = (I - K H)P⁻, from P = 0 until K's largest
    change is at most :data:`GAIN_TOLERANCE` of its largest entry (that K is not kept).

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


def stepwise_decode(
    transitions: np.ndarray, drive: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """The clipped recursion one numpy step per sample: x_t = clip(M_t x_{t-1} + drive_t,
    lower, upper) from x_0 = 0, M_t = transitions[min(t, n - 1)]. (T, D) states."""
    out = np.empty_like(drive)
    x = np.zeros(drive.shape[1])
    last = len(transitions) - 1
    for t in range(len(drive)):
        x = np.minimum(np.maximum(transitions[min(t, last)] @ x + drive[t], lower), upper)
        out[t] = x
    return out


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
        # (n, D, k) gains and the recursion's transition per gain step, (I - K H) A (n, D, D).
        self.gains_, self.transitions_ = gains_and_transitions(self.A_, self.W_, self.H_,
                                                               self.Q_)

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
        lo, hi = _bounds(lower, upper, self.n_dofs)
        drive = self.drive(z)
        compiled = kernels.compiled()
        if compiled is None:
            return stepwise_decode(self.transitions_, drive, lo, hi)
        out = np.empty_like(drive)
        # C-contiguous float64 throughout: the one signature compiled (another would compile).
        compiled.clipped_recursion(np.ascontiguousarray(self.transitions_), drive, lo, hi, out)
        return out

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
