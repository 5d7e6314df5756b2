"""Tuning a trained decoder's parameters under a protocol (docs/design.md, "Evaluation
protocols"): :func:`tune_parameters`, which :mod:`.protocol` and the API's optimise call use.

``paper`` tunes on the decoder's test trials. ``nested`` keeps them untouched and tunes on
the training trials: by default (``nested_tuning="inner"``) an inner decoder fitted on a
seeded half of them is tuned on the other half and the parameters carried over; with
``"training"`` the decoder itself is tuned on its own training trials (its states there
are the ones it will produce, which the inner decoder's are not; issue 25).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..decoder import Decoder, default_parameters
from ..decoder import stages as registry
from ..decoder.threads import one_blas_thread
from ..session import Session
from .generalise import FoldPredictor
from .metrics import HOLD_WINDOW
from .objective import stages_json
from .optimize import GAIN_BOUNDS, THRESHOLD_BOUNDS, OptimizationResult, Progress, optimize_decoder
from .reach import ReachWindows, bound_report, ensure_reachable, reach_report
from .scoring import TrialScorer
from .split import split_trials

PROTOCOLS = ("paper", "nested")
# What the nested protocol tunes on: an inner decoder's held-out half, or the decoder's own
# training trials.
NESTED_TUNING = ("inner", "training")


@dataclasses.dataclass(frozen=True)
class TunedParameters:
    """Thresholds and gains (D, 2) found for a decoder under a protocol, the search that found
    them, and for ``nested`` the inner split of the training trials it tuned on."""

    thresholds: np.ndarray
    gains: np.ndarray
    result: OptimizationResult
    inner_split: dict[str, list[int]] | None = None
    # The tuned stages' (D,) arrays by name (absent: not tuned; None: none tuned).
    stage_arrays: dict[str, np.ndarray] | None = None
    reach: list[dict[str, Any]] | None = None  # per cued direction (.reach.reach_report)
    on_bounds: list[dict[str, Any]] | None = None  # parameters on a search bound
    # The cross-validated intended (and unintended) change on new trials (.generalise), with
    # its interval; None when not asked for or the tuning trials cannot be split.
    predicted: dict[str, Any] | None = None
    tuning_trials: list[int] | None = None  # the trials the search scored

    @property
    def reachable(self) -> bool:
        """Every cued direction reaches its cue amplitude and the task's target."""
        return all(r["reachable"] for r in self.reach or ())

    @property
    def stages(self) -> dict[str, Any] | None:
        """JSON form of the tuned stages (None: none tuned)."""
        return stages_json(self.stage_arrays)


@one_blas_thread
def tune_parameters(
    decoder: Decoder,
    session: Session,
    protocol: str = "paper",
    *,
    seed: int = 0,
    window: float = HOLD_WINDOW,
    progress: Progress | None = None,
    nested_tuning: str = "inner",
    predict: bool = False,
    **options: Any,
) -> TunedParameters:
    """Optimise a trained decoder's parameters under a protocol (``options``: those of
    :func:`optimize_decoder`, e.g. ``mode``, ``intended_weight``, ``objective``, ``stages``,
    ``max_intended_increase``: a constraint judged on the tuning trials, the inner test half
    in the nested protocol).

    ``paper``: search on the trials the decoder did not train on, the ones it is scored on (as
    the paper did). ``nested``: fit an inner decoder on a seeded half of the training trials,
    search on the other half, and carry the parameters over to this decoder; its test trials
    stay untouched, so their score is honest. ``nested_tuning="training"``: search on this
    decoder's own training trials instead (:data:`NESTED_TUNING`; test trials untouched too).
    ``predict``: also cross-validate an unconstrained proposal (a constrained one always
    carries its prediction), ``predicted``.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
    if nested_tuning not in NESTED_TUNING:
        raise ValueError(f"nested_tuning: expected one of {NESTED_TUNING}, got {nested_tuning!r}")
    if protocol == "paper" or nested_tuning == "training":
        trials = None if protocol == "paper" else np.asarray(decoder.train_trials_)
        result = optimize_decoder(decoder, session, trials, window=window, progress=progress,
                                  **options)
        scorer = TrialScorer(decoder, session, trials, window=window)
        return TunedParameters(result.thresholds, result.gains, result,
                               stage_arrays=result.stage_arrays, reach=result.reach,
                               on_bounds=result.on_bounds,
                               predicted=_predicted(result, scorer, predict, options),
                               tuning_trials=scorer.trials.tolist())
    inner_train, inner_test = split_trials(session, seed, trials=decoder.train_trials_)
    if len(inner_train) == 0 or len(inner_test) == 0:
        raise ValueError("nested protocol: no movement has 2 or more training trials to split again")
    try:
        inner = Decoder(channels=decoder.channels,
                        exclude=getattr(decoder, "exclude", ())).fit(session, inner_train)
    except ValueError as exc:
        raise ValueError(f"nested protocol: the inner training trials {inner_train.tolist()} "
                         f"cannot train a decoder ({exc})") from None
    result = optimize_decoder(inner, session, inner_test, window=window, progress=progress,
                              **options)
    thresholds, gains = _transfer(result, inner, decoder)
    split = {"train": inner_train.tolist(), "test": inner_test.tolist()}
    tuned = (inner.cued_ & decoder.cued_).any(axis=1)  # a DOF whose tuned values carry over
    arrays = None if result.stage_arrays is None else {  # off where nothing carries over
        name: np.where(tuned, values, registry.get(name).fill)
        for name, values in result.stage_arrays.items()}
    # The refitted decoder's states differ: the carried parameters must still reach every
    # cued direction on its own training trials (all the tuning has seen).
    own = TrialScorer(decoder, session, decoder.train_trials_, window=window)
    windows = ReachWindows(own, window=window)
    bounds = (options.get("threshold_bounds", THRESHOLD_BOUNDS),
              options.get("gain_bounds", GAIN_BOUNDS))
    thresholds, gains, arrays, _ = ensure_reachable(
        own, windows, thresholds, gains, arrays, bounds[1])
    output = own.output(thresholds, gains, stages=arrays)
    names = tuple(session.dof_names)
    reach = reach_report(windows, output, decoder.cued_, thresholds, gains, names)
    on_bounds = bound_report(thresholds, gains, decoder.cued_, *bounds, names,
                             options.get("mode", "per_dof"), reach)
    predicted = _predicted(result, TrialScorer(inner, session, inner_test, window=window),
                           predict, options)
    return TunedParameters(thresholds, gains, result, split, stage_arrays=arrays,
                           reach=reach, on_bounds=on_bounds,
                           predicted=predicted, tuning_trials=inner_test.tolist())


def _predicted(result: OptimizationResult, scorer: TrialScorer, predict: bool,
               options: dict[str, Any]) -> dict[str, Any] | None:
    """A constrained result's prediction, or with ``predict`` the cross-validation of the
    result's weight on the tuning ``scorer`` (the same search on each fold's complement)."""
    if result.constraint is not None:
        return result.constraint.get("predicted")
    if not predict:
        return None
    searched = {k: v for k, v in options.items()
                if k not in ("progress", "max_intended_increase", "criterion",
                             "intended_weight")}
    return FoldPredictor(scorer).predict(result.intended_weight, **searched)


def _transfer(
    result: OptimizationResult, inner: Decoder, outer: Decoder
) -> tuple[np.ndarray, np.ndarray]:
    """Parameters tuned on the inner decoder for the refitted one: a direction the inner
    training trials did not cue but the outer ones do gets the MKF defaults; one the outer
    trials do not cue stays disabled."""
    thresholds, gains = default_parameters(outer.cued_)
    tuned = inner.cued_ & outer.cued_
    thresholds[tuned] = result.thresholds[tuned]
    gains[tuned] = result.gains[tuned]
    return thresholds, gains
