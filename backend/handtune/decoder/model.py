"""The trained decoder: lag, baseline, channel selection and Kalman filter in one object,
with the per-DOF thresholds and gains that modify its output (DESIGN.md, "Algorithms")."""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from ..session import Session
from .kalman import KalmanFilter, KalmanStepper
from .lag import estimate_lag
from .modify import default_parameters, modify, state_bounds
from .selection import select_channels

DECODER_FORMAT = "handtune-decoder"
DECODER_VERSION = 1


def training_samples(session: Session, trials: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the given trials' segments and the (len-1,) mask of pairs that are
    consecutive in time (both samples inside one segment)."""
    segments = session.segments()[np.asarray(trials, dtype=int)]
    if len(segments) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    index = np.concatenate([np.arange(a, b) for a, b in segments]).astype(np.int64)
    # A pair is valid unless its second sample starts a segment: adjacent training trials'
    # segments touch, but DESIGN.md keeps transitions inside one trial segment.
    starts_segment = np.zeros(len(index), dtype=bool)
    starts_segment[np.cumsum([b - a for a, b in segments])[:-1]] = True
    return index, ~starts_segment[1:]


def cued_directions(session: Session, trials: np.ndarray) -> np.ndarray:
    """(D, 2) bool: whether any of the trials' cue moves DOF d in the [positive, negative]
    direction."""
    cued = np.zeros((session.n_dofs, 2), dtype=bool)
    for start, stop in session.trial_bounds[np.asarray(trials, dtype=int)]:
        window = session.kinematics[start:stop]
        cued[:, 0] |= np.any(window > 0, axis=0)
        cued[:, 1] |= np.any(window < 0, axis=0)
    return cued


class Decoder:
    """Lag-aligned, baseline-subtracted, channel-selected Kalman filter with per-DOF
    [positive, negative] thresholds and gains.

    Args:
        channels: number of channels to keep by Gram-Schmidt selection.

    Fitted attributes: ``lag_`` (samples), ``baseline_`` (C,), ``channels_`` (k indices into
    the session's columns, in selection order), ``kf_``, ``cued_`` (D, 2), ``thresholds_`` and
    ``gains_`` (D, 2, the MKF defaults after fit; the optimiser or a clinician changes them),
    ``train_trials_``, ``dof_names_``, ``channel_kinds_`` (of all C columns), ``rate_hz_``,
    ``timings_`` (seconds).
    """

    def __init__(self, channels: int = 48):
        self.channels = channels

    # -- training ---------------------------------------------------------------------------
    def fit(self, session: Session, train_trials: np.ndarray | None = None) -> Decoder:
        """Train on the segments of ``train_trials`` (all trials when None)."""
        if int(self.channels) < 1:
            raise ValueError(f"channels: expected >= 1, got {self.channels}")
        trials = np.arange(session.n_trials) if train_trials is None else np.asarray(train_trials)
        trials = np.unique(trials.astype(np.int64))
        if len(trials) == 0 or trials.min() < 0 or trials.max() >= session.n_trials:
            raise ValueError(f"train_trials: expected indices in [0, {session.n_trials})")
        started = time.perf_counter()
        index, _ = training_samples(session, trials)
        self.lag_ = estimate_lag(
            session.kinematics[index], session.features[index], session.rate_hz
        )
        aligned = session.aligned(self.lag_)
        trials = trials[trials < aligned.n_trials]
        index, pairs = training_samples(aligned, trials)
        kinematics = aligned.kinematics[index]
        rest = np.all(kinematics == 0.0, axis=1)
        features = aligned.features[index]
        self.baseline_ = (features[rest] if rest.any() else features).mean(axis=0)
        features = features - self.baseline_
        lagged = time.perf_counter()
        self.channels_ = np.asarray(select_channels(kinematics, features, self.channels))
        selected = time.perf_counter()
        self.kf_ = KalmanFilter().fit(kinematics, features[:, self.channels_], pairs)
        fitted = time.perf_counter()
        self.cued_ = cued_directions(aligned, trials)
        self.thresholds_, self.gains_ = default_parameters(self.cued_)
        self.train_trials_ = trials
        self.dof_names_ = session.dof_names
        self.channel_kinds_ = session.channel_kinds
        self.rate_hz_ = session.rate_hz
        self.timings_ = {
            "lag_baseline": lagged - started,
            "selection": selected - lagged,
            "kalman": fitted - selected,
        }
        return self

    # -- decoding ---------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "kf_"):
            raise RuntimeError("Decoder is not fitted: call fit() first")

    def observations(self, features: np.ndarray) -> np.ndarray:
        """(T, C) session features -> (T, k) baseline-subtracted selected channels."""
        self._check_fitted()
        features = np.asarray(features, dtype=np.float64)
        if features.ndim != 2 or features.shape[1] != len(self.baseline_):
            raise ValueError(
                f"features: expected shape (T, {len(self.baseline_)}), got {features.shape}"
            )
        return features[:, self.channels_] - self.baseline_[self.channels_]

    def decode(self, features: np.ndarray, gains: np.ndarray | None = None) -> np.ndarray:
        """(T, C) features -> (T, D) filter state, bounded by ``gains`` (default ``gains_``)."""
        lower, upper = state_bounds(self.gains_ if gains is None else gains)
        return self.kf_.decode(self.observations(features), lower, upper)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(T, C) features -> (T, D) modified output with the current thresholds and gains."""
        return modify(self.decode(features), self.thresholds_, self.gains_)

    def stepper(self) -> DecoderStepper:
        """Live decoding, one (C,) frame at a time, equal to :meth:`decode` step for step."""
        self._check_fitted()
        return DecoderStepper(self)

    def set_parameters(self, thresholds: np.ndarray, gains: np.ndarray) -> Decoder:
        """Replace thresholds and gains ((D, 2) each); no retraining."""
        thresholds = np.array(thresholds, dtype=np.float64)
        gains = np.array(gains, dtype=np.float64)
        shape = (len(self.dof_names_), 2)
        if thresholds.shape != shape or gains.shape != shape:
            raise ValueError(f"thresholds and gains: expected shape {shape}")
        if not (np.all(np.isfinite(thresholds)) and np.all((thresholds >= 0) & (thresholds < 1))):
            raise ValueError("thresholds: must be finite and in [0, 1)")
        state_bounds(gains)  # validates gains
        self.thresholds_, self.gains_ = thresholds, gains
        return self

    # -- persistence ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        self._check_fitted()
        kf = self.kf_
        return {
            "format": DECODER_FORMAT,
            "version": DECODER_VERSION,
            "channels": int(self.channels),
            "lag_samples": int(self.lag_),
            "rate_hz": float(self.rate_hz_),
            "dof_names": list(self.dof_names_),
            "channel_kinds": list(self.channel_kinds_),
            "baseline": self.baseline_.tolist(),
            "selected_channels": [int(c) for c in self.channels_],
            "train_trials": [int(t) for t in self.train_trials_],
            "cued": self.cued_.tolist(),
            "thresholds": self.thresholds_.tolist(),
            "gains": self.gains_.tolist(),
            "timings_s": dict(self.timings_),
            "kalman": {"A": kf.A_.tolist(), "W": kf.W_.tolist(), "H": kf.H_.tolist(),
                       "Q": kf.Q_.tolist()},
        }

    def to_json(self) -> str:
        """Portable decoder file (JSON; floats round-trip exactly)."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Decoder:
        if not isinstance(data, dict) or data.get("format") != DECODER_FORMAT:
            raise ValueError(f"decoder: not a {DECODER_FORMAT} document")
        if data.get("version") != DECODER_VERSION:
            raise ValueError(f"decoder: version {data.get('version')!r} is not {DECODER_VERSION}")
        try:
            decoder = cls(channels=int(data["channels"]))
            kalman = data["kalman"]
            d, k = len(data["dof_names"]), len(data["selected_channels"])
            matrices = [np.asarray(kalman[m], dtype=np.float64) for m in ("A", "W", "H", "Q")]
            shapes = tuple(m.shape for m in matrices)
            if shapes != ((d, d), (d, d), (k, d), (k, k)):
                raise ValueError(
                    f"decoder: Kalman matrices A, W, H, Q have shapes {shapes}; {d} DOFs and "
                    f"{k} selected channels need {((d, d), (d, d), (k, d), (k, k))}"
                )
            if not all(np.all(np.isfinite(m)) for m in matrices):
                raise ValueError("decoder: Kalman matrices must be finite")
            decoder.kf_ = KalmanFilter.from_matrices(*matrices)
            decoder.lag_ = int(data["lag_samples"])
            decoder.rate_hz_ = float(data["rate_hz"])
            decoder.dof_names_ = tuple(data["dof_names"])
            decoder.channel_kinds_ = tuple(data["channel_kinds"])
            decoder.baseline_ = np.asarray(data["baseline"], dtype=np.float64)
            decoder.channels_ = np.asarray(data["selected_channels"], dtype=np.int64)
            decoder.train_trials_ = np.asarray(data["train_trials"], dtype=np.int64)
            decoder.cued_ = np.asarray(data["cued"], dtype=bool)
            decoder.timings_ = dict(data.get("timings_s", {}))
            decoder.thresholds_ = np.zeros((len(decoder.dof_names_), 2))
            decoder.gains_ = np.ones((len(decoder.dof_names_), 2))
            decoder.set_parameters(data["thresholds"], data["gains"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"decoder: missing or malformed field {exc}") from None
        k = len(decoder.channels_)
        if len(decoder.baseline_) != len(decoder.channel_kinds_) or (
            k and decoder.channels_.max() >= len(decoder.baseline_)
        ):
            raise ValueError("decoder: baseline / selected_channels do not match channel_kinds")
        if decoder.cued_.shape != (len(decoder.dof_names_), 2):
            raise ValueError(f"decoder: cued has shape {decoder.cued_.shape}, expected (D, 2)")
        return decoder

    @classmethod
    def from_json(cls, text: str) -> Decoder:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"decoder: not valid JSON: {exc}") from None
        return cls.from_dict(data)


class DecoderStepper:
    """One frame at a time: baseline, selection, clipped Kalman step. ``set_gains`` moves the
    state bounds for a live gain change."""

    def __init__(self, decoder: Decoder):
        self._channels = decoder.channels_
        self._baseline = decoder.baseline_[decoder.channels_]
        self._n_inputs = len(decoder.baseline_)
        self._kalman: KalmanStepper = decoder.kf_.stepper(*state_bounds(decoder.gains_))

    def set_gains(self, gains: np.ndarray) -> None:
        self._kalman.set_bounds(*state_bounds(gains))

    def reset(self) -> None:
        self._kalman.reset()

    def step(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame, dtype=np.float64)
        if frame.shape != (self._n_inputs,):
            raise ValueError(f"frame: expected shape ({self._n_inputs},), got {frame.shape}")
        return self._kalman.step(frame[self._channels] - self._baseline)
