"""The trained decoder: lag, baseline, channel selection and Kalman filter in one object,
with the per-DOF thresholds and gains that modify its output (docs/design.md, "Algorithms")."""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from ..session import CHANNEL_KINDS, DOF_NAMES, Session
from .document import Document, checked_stages, finite
from .gate import REST, MovementGate
from .kalman import KalmanFilter
from .lag import estimate_lag
from .modify import default_parameters, modify, state_bounds
from .selection import select_channels
from .step import DecoderStepper
from .threads import blas_threads, one_blas_thread

DECODER_FORMAT = "handtune-decoder"
DECODER_VERSION = 1
MAX_LAG_SAMPLES = 10_000  # a reaction lag of minutes is no lag


def training_samples(session: Session, trials: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the given trials' segments and the (len-1,) mask of pairs that are
    consecutive in time (both samples inside one segment)."""
    segments = session.segments()[np.asarray(trials, dtype=int)]
    if len(segments) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    index = np.concatenate([np.arange(a, b) for a, b in segments]).astype(np.int64)
    # A pair is valid unless its second sample starts a segment: adjacent training trials'
    # segments touch; a transition stays in one segment (docs/design.md, "Trial segments").
    starts_segment = np.zeros(len(index), dtype=bool)
    starts_segment[np.cumsum([b - a for a, b in segments])[:-1]] = True
    return index, ~starts_segment[1:]


def gate_samples(aligned: Session, trials: np.ndarray, index: np.ndarray,
                 channels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the movement gate's classifier (:mod:`.gate`) learns from: the training samples
    ``index`` of the aligned session, (N, k) selected channels, a class per sample and the
    (N, D) cue. A sample is its trial's movement where the trial's cue moves (the whole
    window of a trial whose cue never moves: a movement no DOF follows), rest elsewhere."""
    labels = np.full(aligned.n_samples, REST, dtype=object)
    movements = aligned.movements()
    for i in trials:
        start, stop = aligned.trial_bounds[i]
        moving = np.any(aligned.kinematics[start:stop] != 0.0, axis=1)
        labels[start:stop][moving if moving.any() else slice(None)] = movements[i]
    return aligned.features[index][:, channels], labels[index], aligned.kinematics[index]


def fit_gate(aligned: Session, trials: np.ndarray, index: np.ndarray,
             channels: np.ndarray) -> MovementGate | None:
    """The movement gate's classifier on :func:`gate_samples`; None when they hold fewer
    than two classes."""
    x, labels, cues = gate_samples(aligned, trials, index, channels)
    if len(set(labels.tolist())) < 2:
        return None
    return MovementGate().fit(x, labels, cues, aligned.rate_hz)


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
        exclude: feature columns training skips (e.g. the channels a clinician switched off
            in the signal check): never selected, left out of the lag estimate too. Their
            baseline and range are still kept (the decoder takes every column live).

    Fitted attributes: ``lag_`` (samples), ``baseline_`` (C,), ``channels_`` (k indices into
    the session's columns, in selection order), ``kf_``, ``cued_`` (D, 2), ``thresholds_`` and
    ``gains_`` (D, 2, the MKF defaults after fit; the optimiser or a clinician changes them),
    ``train_trials_``, ``session_fingerprint_`` (:meth:`Session.fingerprint` of the training
    session; None for files older than it), ``dof_names_``, ``channel_kinds_`` (of all C
    columns), ``rate_hz_``, ``timings_`` (seconds), ``gate_`` (the movement gate's
    :class:`~.gate.MovementGate`; None when the training trials hold one class, or in files
    older than it).
    """

    def __init__(self, channels: int = 48, exclude: Any = ()):
        self.channels = channels
        self.exclude = tuple(sorted({int(c) for c in exclude}))

    # -- training ---------------------------------------------------------------------------
    def fit(self, session: Session, train_trials: np.ndarray | None = None) -> Decoder:
        """Train on the segments of ``train_trials`` (all trials when None); one BLAS thread
        unless the session's features are large (:mod:`.threads`)."""
        with blas_threads(session.features.size):
            return self._fit(session, train_trials)

    def _fit(self, session: Session, train_trials: np.ndarray | None) -> Decoder:
        if int(self.channels) < 1:
            raise ValueError(f"channels: expected >= 1, got {self.channels}")
        trials = np.arange(session.n_trials) if train_trials is None else np.asarray(train_trials)
        trials = np.unique(trials.astype(np.int64))
        if len(trials) == 0 or trials.min() < 0 or trials.max() >= session.n_trials:
            raise ValueError(f"train_trials: expected indices in [0, {session.n_trials})")
        started = time.perf_counter()
        keep = None
        if self.exclude:
            if self.exclude[0] < 0 or self.exclude[-1] >= session.n_channels:
                raise ValueError(f"exclude: expected columns in [0, {session.n_channels})")
            keep = np.setdiff1d(np.arange(session.n_channels), self.exclude)
            if not len(keep):
                raise ValueError("exclude: every channel is excluded")
        index, _ = training_samples(session, trials)
        lag_features = session.features[index]
        self.lag_ = estimate_lag(
            session.kinematics[index], lag_features if keep is None else lag_features[:, keep],
            session.rate_hz,
        )
        aligned = session.aligned(self.lag_)
        trials = trials[trials < aligned.n_trials]
        index, pairs = training_samples(aligned, trials)
        kinematics = aligned.kinematics[index]
        rest = np.all(kinematics == 0.0, axis=1)
        features = aligned.features[index]
        self.baseline_ = (features[rest] if rest.any() else features).mean(axis=0)
        self.input_range_ = np.stack([features.min(axis=0), features.max(axis=0)], axis=1)
        features = features - self.baseline_
        lagged = time.perf_counter()
        if keep is None:
            chosen = select_channels(kinematics, features, self.channels)
        else:  # selected among the kept columns, indices into all of them
            chosen = keep[select_channels(kinematics, features[:, keep], self.channels)]
        self.channels_ = np.asarray(chosen, dtype=np.int64)
        if len(self.channels_) == 0:
            raise ValueError(
                f"selection: no channel explains any of the cue in the {len(trials)} training "
                "trials (the cue never moves, or the features are constant there)"
            )
        selected = time.perf_counter()
        self.kf_ = KalmanFilter().fit(kinematics, features[:, self.channels_], pairs)
        fitted = time.perf_counter()
        self.cued_ = cued_directions(aligned, trials)
        self.gate_ = fit_gate(aligned, trials, index, self.channels_)
        gated = time.perf_counter()
        self.thresholds_, self.gains_ = default_parameters(self.cued_)
        self.stages_ = None
        self.train_trials_ = trials
        self.session_fingerprint_ = session.fingerprint()
        self.dof_names_ = session.dof_names
        self.channel_kinds_ = session.channel_kinds
        self.rate_hz_ = session.rate_hz
        self.timings_ = {
            "lag_baseline": lagged - started,
            "selection": selected - lagged,
            "kalman": fitted - selected,
            "gate": gated - fitted,
        }
        return self

    # -- decoding ---------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "kf_"):
            raise RuntimeError("Decoder is not fitted: call fit() first")

    def _features(self, features: np.ndarray) -> np.ndarray:
        self._check_fitted()
        features = np.asarray(features, dtype=np.float64)
        if features.ndim != 2 or features.shape[1] != len(self.baseline_):
            raise ValueError(
                f"features: expected shape (T, {len(self.baseline_)}), got {features.shape}"
            )
        return features

    def observations(self, features: np.ndarray) -> np.ndarray:
        """(T, C) session features -> (T, k) baseline-subtracted selected channels."""
        return self._features(features)[:, self.channels_] - self.baseline_[self.channels_]

    @one_blas_thread
    def decode(self, features: np.ndarray, gains: np.ndarray | None = None) -> np.ndarray:
        """(T, C) features -> (T, D) filter state, bounded by ``gains`` (default ``gains_``)."""
        lower, upper = state_bounds(self.gains_ if gains is None else gains)
        return self.kf_.decode(self.observations(features), lower, upper)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(T, C) features -> (T, D) modified output with the current thresholds and gains."""
        return modify(self.decode(features), self.thresholds_, self.gains_)

    def activity(self, features: np.ndarray) -> np.ndarray | None:
        """(T, C) features -> (T, D, 2) the movement gate's activity (:mod:`.gate`); None
        without a gate."""
        features = self._features(features)
        if getattr(self, "gate_", None) is None:
            return None
        return self.gate_.activity(features[:, self.channels_])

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

    def set_stages(self, stages: dict[str, Any] | None) -> Decoder:
        """Keep tuned output stages with the decoder file (docs/design.md, "Output stages"):
        ``{name: [value per DOF]}`` of the registry's tunable stages (each optional), or
        None. Stored and checked only; the live loop takes stages from parameter sets."""
        self.stages_ = checked_stages(stages, len(self.dof_names_))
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
            "input_range": None if self.input_range_ is None else self.input_range_.tolist(),
            "selected_channels": [int(c) for c in self.channels_],
            "excluded_channels": [int(c) for c in self.exclude],
            "train_trials": [int(t) for t in self.train_trials_],
            "cued": self.cued_.tolist(),
            "thresholds": self.thresholds_.tolist(),
            "gains": self.gains_.tolist(),
            "timings_s": dict(self.timings_),
            "session_fingerprint": self.session_fingerprint_,
            **({} if getattr(self, "gate_", None) is None else {"gate": self.gate_.to_dict()}),
            **({} if getattr(self, "stages_", None) is None else {"stages": self.stages_}),
            "kalman": {"A": kf.A_.tolist(), "W": kf.W_.tolist(), "H": kf.H_.tolist(),
                       "Q": kf.Q_.tolist()},
        }

    def to_json(self) -> str:
        """Portable decoder file (JSON; floats round-trip exactly)."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Decoder:
        """A decoder from :meth:`to_dict`'s document, every field checked: a ValueError names
        the field and the problem (a decoder file may come from anywhere)."""
        if not isinstance(data, dict) or data.get("format") != DECODER_FORMAT:
            raise ValueError(f"decoder: not a {DECODER_FORMAT} document")
        version = data.get("version")
        if type(version) is not int or version != DECODER_VERSION:
            raise ValueError(f"decoder: version {version!r} is not {DECODER_VERSION}")
        doc = Document(data)
        dof_names = doc.names("dof_names", allowed=DOF_NAMES)
        kinds = doc.names("channel_kinds", unique=False, allowed=CHANNEL_KINDS)
        d, n_channels = len(dof_names), len(kinds)
        selected = doc.integers("selected_channels", high=n_channels, empty_ok=False)
        k = len(selected)
        channels = doc.integer("channels", low=1)
        if k > channels:
            raise ValueError(f"decoder: channels: {channels}, but {k} channels are selected")
        # Absent in files older than the signal check's channel switches.
        excluded = (doc.integers("excluded_channels", high=n_channels)
                    if doc.get("excluded_channels", None) is not None else ())
        decoder = cls(channels=channels, exclude=excluded)
        decoder.lag_ = doc.integer("lag_samples", low=0, high=MAX_LAG_SAMPLES)
        decoder.rate_hz_ = doc.number("rate_hz", low=1e-3, high=1e6)
        decoder.dof_names_, decoder.channel_kinds_ = dof_names, kinds
        decoder.baseline_ = doc.array("baseline", (n_channels,))
        # Absent in files older than the live loop's plausibility check (then only non-finite
        # input is a fault).
        decoder.input_range_ = (doc.array("input_range", (n_channels, 2))
                                if doc.get("input_range", None) is not None else None)
        if decoder.input_range_ is not None and np.any(
                decoder.input_range_[:, 0] > decoder.input_range_[:, 1]):
            raise ValueError("decoder: input_range: a channel's minimum is above its maximum")
        decoder.channels_ = selected
        decoder.train_trials_ = doc.integers("train_trials", empty_ok=False)
        decoder.cued_ = doc.flags("cued", (d, 2))
        timings = doc.get("timings_s", {})
        if not isinstance(timings, dict) or not all(
            isinstance(key, str) and finite(value, 0.0, 1e6) for key, value in timings.items()
        ):
            raise ValueError("decoder: timings_s: expected an object of seconds in [0, 1e6]")
        decoder.timings_ = {key: float(value) for key, value in timings.items()}
        fingerprint = doc.get("session_fingerprint", None)  # absent in older files
        if fingerprint is not None and not isinstance(fingerprint, str):
            raise ValueError("decoder: session_fingerprint: expected a string")
        decoder.session_fingerprint_ = fingerprint
        gate = doc.get("gate", None)  # absent in files older than the movement gate
        decoder.gate_ = None if gate is None else MovementGate.from_dict(gate, k, d)
        kalman = doc.get("kalman")
        if not isinstance(kalman, dict):
            raise ValueError("decoder: kalman: expected an object with A, W, H and Q")  # noqa: TRY004
        matrices = [Document(kalman, "kalman.").array(m, shape)
                    for m, shape in (("A", (d, d)), ("W", (d, d)), ("H", (k, d)), ("Q", (k, k)))]
        with np.errstate(all="ignore"):  # judged by the result below
            decoder.kf_ = KalmanFilter.from_matrices(*matrices)
        if not (np.all(np.isfinite(decoder.kf_.gains_))
                and np.all(np.isfinite(decoder.kf_.transitions_))):
            raise ValueError("decoder: kalman: the filter has no gain (its matrices overflow)")
        thresholds, gains = doc.array("thresholds", (d, 2)), doc.array("gains", (d, 2))
        try:
            decoder.set_parameters(thresholds, gains)  # their ranges
            decoder.set_stages(doc.get("stages", None))  # absent in files without stages
        except ValueError as exc:
            raise ValueError(f"decoder: {exc}") from None
        return decoder

    @classmethod
    def from_json(cls, text: str) -> Decoder:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"decoder: not valid JSON: {exc}") from None
        except RecursionError:
            raise ValueError("decoder: not valid JSON: nested too deeply") from None
        return cls.from_dict(data)
