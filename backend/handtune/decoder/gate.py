"""The movement classifier behind the movement gate (issue 25; docs/design.md, "Output
stages", the movement gate): a shrinkage linear discriminant over the decoder's selected channels that tells, frame
by frame, which of the training session's movements (or rest) the signals look like.

Its *activity* is the causal, exponentially smoothed class posterior summed over the movements
that cue each DOF direction: (T, D, 2) in [0, 1], [positive, negative] per DOF. The gate stage
(:mod:`.stages.gate`) scales a DOF's output by it, so a DOF moves only while the signals look
like a movement that moves it: cross-talk during another DOF's movement, and the output of
movements no DOF follows, are suppressed. The Kalman filter stays the proportional decoder;
the classifier only says which DOFs may move.

Combinations: a recording rarely holds every combination a person will make (the task's grasp,
pinch and opening are not among the 13 recorded movements), and a classifier passes only what
it knows. With ``combinations`` each pair of recorded movements that move different DOFs gets
a class of its own, its samples made by superposition (one movement's sample plus another's
activity above the rest mean: surface and intramuscular EMG amplitudes and firing rates add
roughly), which cues the directions of both.

Features enter as log(1 + (x - floor) / scale) per channel (floor the training minimum, scale
the training median above it): the class distributions of log-MAV EMG and of firing rates are
closer to the Gaussian the discriminant assumes. numpy only: the live loop and the home runtime
step it (:class:`GateStepper`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .document import Document

REST = "rest"
SHRINKAGE = 0.1  # of the pooled covariance toward its mean variance (a stable inverse)
SMOOTHING_S = 0.3  # the posterior's smoothing time constant (a movement decision in ~1/3 s)
PAIR_SAMPLES = 200  # at most this many made-up samples per combination class
# More pairs than this (a recording of many movements): none are made, which bounds the
# classes, the fit's samples and the activity's memory (T x classes).
MAX_PAIRS = 150


class MovementGate:
    """Shrinkage LDA over movements and rest with a smoothed, per-direction activity.

    Args:
        shrinkage: weight of the scaled identity in the pooled covariance, in [0, 1].
        smoothing_s: time constant of the posterior's exponential smoothing (seconds).
        combinations: add a class per pair of movements on different DOFs (superposed).

    Fitted attributes: ``classes_`` (K,) names (``"rest"`` first when present), ``floor_``
    and ``scale_`` (k,) the feature transform, ``weights_`` (K, k) and ``bias_`` (K,) the
    discriminant, ``involvement_`` (K, D, 2) bool whether class c cues DOF d's direction,
    ``alpha_`` the smoothing's per-frame weight.
    """

    def __init__(self, shrinkage: float = SHRINKAGE, smoothing_s: float = SMOOTHING_S,
                 combinations: bool = True):
        self.shrinkage = shrinkage
        self.smoothing_s = smoothing_s
        self.combinations = combinations

    def fit(self, observations: np.ndarray, labels: Sequence[str], cues: np.ndarray,
            rate_hz: float) -> MovementGate:
        """Fit on (N, k) selected-channel ``observations`` (raw features, not baseline
        subtracted), a class name per sample (``"rest"`` or a movement) and the (N, D) cue:
        a movement's involvement is the directions its samples' cue moves."""
        x = np.asarray(observations, dtype=np.float64)
        labels = np.asarray(labels, dtype=object)
        cues = np.asarray(cues, dtype=np.float64)
        if x.ndim != 2 or len(labels) != len(x) or cues.shape[0] != len(x):
            raise ValueError("gate: observations, labels and cues must have one row per sample")
        if not (0.0 <= float(self.shrinkage) <= 1.0):
            raise ValueError(f"gate: shrinkage must be in [0, 1], got {self.shrinkage}")
        if not (float(self.smoothing_s) >= 0.0 and float(rate_hz) > 0.0):
            raise ValueError("gate: smoothing_s must be >= 0 and rate_hz > 0")
        if len(set(labels.tolist())) < 2:
            raise ValueError("gate: needs at least two classes (rest and a movement)")
        if self.combinations:
            x, labels, cues = _with_pairs(x, labels, cues)
        # The log transform's floor and scale over every sample, the pairs' too (measured: on
        # the recorded ones alone the median cut on NinaPro S1-S3 is 48.5 % against 51.2 %).
        self.floor_ = x.min(axis=0)
        above = x - self.floor_
        scale = np.median(above, axis=0)
        mean = above.mean(axis=0)
        self.scale_ = np.where(scale > 0, scale, np.where(mean > 0, mean, 1.0))
        names = list(dict.fromkeys(labels.tolist()))
        names.sort(key=lambda n: (n != REST,))  # rest first, movements in order of appearance
        z = self.transform(x)
        unique, inverse = np.unique(labels.astype(str), return_inverse=True)
        index = np.array([names.index(n) for n in unique.tolist()])[inverse]
        order = np.argsort(index, kind="stable")
        counts = np.bincount(index, minlength=len(names))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        means = np.add.reduceat(z[order], starts, axis=0) / counts[:, None]
        residual = z - means[index]
        covariance = residual.T @ residual / len(z)
        spread = max(float(np.trace(covariance)) / len(covariance), 1e-12)
        covariance = ((1.0 - self.shrinkage) * covariance
                      + self.shrinkage * spread * np.eye(len(covariance)))
        self.weights_ = np.linalg.solve(covariance, means.T).T
        priors = counts / len(index)
        self.bias_ = -0.5 * np.einsum("ck,ck->c", self.weights_, means) + np.log(priors)
        moved = cues[order]
        involvement = np.stack([np.logical_or.reduceat(moved > 0, starts, axis=0),
                                np.logical_or.reduceat(moved < 0, starts, axis=0)], axis=-1)
        self.classes_ = tuple(names)
        self.involvement_ = involvement
        self.alpha_ = smoothing_weight(self.smoothing_s, rate_hz)
        return self

    # -- frames -> activity -------------------------------------------------------------------
    def transform(self, observations: np.ndarray) -> np.ndarray:
        """(..., k) raw selected channels -> the discriminant's log features."""
        return np.log1p(np.maximum(np.asarray(observations, np.float64) - self.floor_, 0.0)
                        / self.scale_)

    def posterior(self, observations: np.ndarray) -> np.ndarray:
        """(..., K) class probabilities of each frame on its own (no smoothing)."""
        score = self.transform(observations) @ self.weights_.T + self.bias_
        score -= score.max(axis=-1, keepdims=True)
        p = np.exp(score)
        return p / p.sum(axis=-1, keepdims=True)

    def activity(self, observations: np.ndarray) -> np.ndarray:
        """(T, D, 2): the smoothed posterior of the movements cueing each DOF direction, from a
        smoothed posterior of 0 before the first frame (the gate starts closed); equal, row
        by row, to :class:`GateStepper`'s ticks."""
        p = self.posterior(observations)
        smoothed = np.empty_like(p)
        alpha, keep = self.alpha_, 1.0 - self.alpha_
        previous = np.zeros(p.shape[1])
        for t in range(len(p)):  # the stepper's operations, so live = batch
            previous = alpha * p[t] + keep * previous
            smoothed[t] = previous
        return self._directions(smoothed)

    def _directions(self, smoothed: np.ndarray) -> np.ndarray:
        out = np.einsum("...c,cdj->...dj", smoothed, self.involvement_.astype(np.float64))
        return np.clip(out, 0.0, 1.0)

    def stepper(self) -> GateStepper:
        return GateStepper(self)

    # -- persistence --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"classes": list(self.classes_), "shrinkage": float(self.shrinkage),
                "smoothing_s": float(self.smoothing_s), "combinations": bool(self.combinations),
                "alpha": float(self.alpha_),
                "floor": self.floor_.tolist(), "scale": self.scale_.tolist(),
                "weights": self.weights_.tolist(), "bias": self.bias_.tolist(),
                "involvement": self.involvement_.tolist()}

    @classmethod
    def from_dict(cls, data: Any, n_channels: int, n_dofs: int) -> MovementGate:
        """The gate of a decoder document's ``gate`` object, every field checked."""
        if not isinstance(data, dict):
            raise ValueError("decoder: gate: expected an object")  # noqa: TRY004
        doc = Document(data, "gate.")
        classes = data.get("classes")
        if (not isinstance(classes, list) or len(classes) < 2
                or not all(isinstance(c, str) and c for c in classes)
                or len(set(classes)) != len(classes)):
            raise ValueError("decoder: gate.classes: expected two or more distinct names")
        k, n = len(classes), int(n_channels)
        combinations = data.get("combinations", False)
        if not isinstance(combinations, bool):
            raise ValueError("decoder: gate.combinations: expected true or false")  # noqa: TRY004
        gate = cls(shrinkage=doc.number("shrinkage", 0.0, 1.0),
                   smoothing_s=doc.number("smoothing_s", 0.0, 1e3), combinations=combinations)
        gate.classes_ = tuple(classes)
        gate.alpha_ = doc.number("alpha", 1e-9, 1.0)
        gate.floor_ = doc.array("floor", (n,))
        gate.scale_ = doc.array("scale", (n,))
        if np.any(gate.scale_ <= 0):
            raise ValueError("decoder: gate.scale: every scale must be > 0")
        gate.weights_ = doc.array("weights", (k, n))
        gate.bias_ = doc.array("bias", (k,))
        gate.involvement_ = doc.flags("involvement", (k, int(n_dofs), 2))
        return gate


def _with_pairs(x: np.ndarray, labels: np.ndarray, cues: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The samples with a made-up class per pair of movements that move disjoint DOFs: a's
    sample plus b's activity above the rest mean, cueing both (seeded: a fit is repeatable).
    Unchanged without rest samples (no mean to superpose on) or with more than
    :data:`MAX_PAIRS` pairs."""
    rest = labels == REST
    if not rest.any():
        return x, labels, cues
    base = x[rest].mean(axis=0)
    moved = {}
    for name in dict.fromkeys(labels[~rest].tolist()):
        rows = np.flatnonzero(labels == name)
        dofs = np.any(cues[rows] != 0.0, axis=0)
        if dofs.any():
            moved[name] = (rows, dofs)
    names = list(moved)
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
             if not (moved[a][1] & moved[b][1]).any()]
    if len(pairs) > MAX_PAIRS:
        return x, labels, cues
    rng = np.random.default_rng(0)
    xs, ls, cs = [x], [labels], [cues]
    for a, b in pairs:
        rows_a, rows_b = moved[a][0], moved[b][0]
        n = min(PAIR_SAMPLES, len(rows_a), len(rows_b))
        pick_a, pick_b = rng.choice(rows_a, n), rng.choice(rows_b, n)
        xs.append(x[pick_a] + np.maximum(x[pick_b] - base, 0.0))
        ls.append(np.full(n, f"{a} + {b}", dtype=object))
        cs.append(cues[pick_a] + cues[pick_b])
    return np.vstack(xs), np.concatenate(ls), np.vstack(cs)


def smoothing_weight(smoothing_s: float, rate_hz: float) -> float:
    """Per-frame weight of the new posterior for a time constant (1: no smoothing)."""
    if smoothing_s <= 0:
        return 1.0
    return 1.0 - math.exp(-1.0 / (float(smoothing_s) * float(rate_hz)))


class GateStepper:
    """The gate's activity one frame at a time (the live loop's), equal to
    :meth:`MovementGate.activity` row by row."""

    def __init__(self, gate: MovementGate):
        self._gate = gate
        self._alpha, self._keep = gate.alpha_, 1.0 - gate.alpha_
        self.reset()

    def reset(self) -> None:
        self._smoothed = np.zeros(len(self._gate.classes_))
        self.activity = self._gate._directions(self._smoothed)

    def step(self, observation: np.ndarray) -> np.ndarray:
        """(k,) raw selected channels -> (D, 2) activity."""
        p = self._gate.posterior(np.asarray(observation, dtype=np.float64)[None, :])[0]
        self._smoothed = self._alpha * p + self._keep * self._smoothed
        self.activity = self._gate._directions(self._smoothed)
        return self.activity
