"""What a proposal's intended change is expected to be on trials the optimiser never saw
(docs/design.md, "Optimisation", "Constrained"; issue 25): cross-validation over the tuning
trials, folds by trial.

The tuning trials are dealt into k folds per movement (a seeded permutation of each
movement's trials, dealt in turn, so every fold holds every movement it can). For one
intended weight, each fold's parameters are optimised on the other folds and scored on it;
the held-out RMSEs of all folds together give the predicted intended change against the KF,
sum(OKF intended RMSE) / sum(KF intended RMSE) - 1 over the held-out intended pairs, and a
bootstrap over the trials (the pairs of a trial resampled together) its interval.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .dof_search import optimize_parameters
from .objective import OptimizationResult
from .scoring import TrialScorer

CV_FOLDS = 3
CV_LEVEL = 0.8  # the two-sided coverage of the reported interval
CV_BOOTSTRAP = 400


def trial_folds(scorer: TrialScorer, folds: int = CV_FOLDS, seed: int = 0) -> np.ndarray:
    """(N,) fold of each of the scorer's trials: per movement label (in order of first
    appearance), a ``default_rng(seed)`` permutation of its trials dealt to folds 0, 1, ...
    in turn, continuing where the previous movement stopped (so folds stay balanced)."""
    labels = [scorer.aligned.movements()[i] for i in scorer.trials]
    rng = np.random.default_rng(seed)
    out = np.zeros(len(labels), dtype=np.int64)
    nxt = 0
    for label in dict.fromkeys(labels):
        members = np.flatnonzero([m == label for m in labels])
        for i in rng.permutation(members):
            out[i] = nxt % folds
            nxt += 1
    return out


class FoldPredictor:
    """Cross-validated intended change of the optimisation at any intended weight.

    Args:
        scorer: the tuning trials' scorer (its decoder and session).
        folds: k; fewer when there are fewer trials (at least 2 needed, else no prediction).
        seed: the fold permutation's and the bootstrap's seed.
    """

    def __init__(self, scorer: TrialScorer, *, folds: int = CV_FOLDS, seed: int = 0):
        self.scorer = scorer
        self.seed = seed
        k = int(min(folds, len(scorer.trials)))
        self.fold = trial_folds(scorer, k, seed) if k >= 2 else np.zeros(len(scorer.trials), int)
        self.k = k if k >= 2 else 0
        kf = scorer.kf_output()
        self._kf = scorer.rmse(kf[scorer.window_index])
        self._scorers: dict[int, TrialScorer] = {}
        self._seen: dict[tuple[float, tuple], dict[str, Any]] = {}
        self.fold_results: dict[tuple[float, tuple], list[OptimizationResult]] = {}

    def _fold_scorer(self, f: int) -> TrialScorer:
        if f not in self._scorers:
            keep = self.scorer.trials[self.fold != f]
            self._scorers[f] = TrialScorer(self.scorer.decoder, self.scorer.session,
                                           keep, window=self.scorer.window)
        return self._scorers[f]

    def predict(self, intended_weight: float, **options: Any) -> dict[str, Any] | None:
        """``{"intended_change", "interval": [low, high], "level", "folds",
        "fold_changes"}`` for :func:`optimize_parameters` at ``intended_weight`` with
        ``options``; None when the trials cannot be split (fewer than 2) or hold no
        intended pair."""
        if self.k < 2:
            return None
        key = (float(intended_weight), tuple(sorted((k, repr(v)) for k, v in options.items())))
        if key in self._seen:
            return self._seen[key]
        scorer = self.scorer
        held = np.empty_like(self._kf)
        self.fold_results[key] = []
        for f in range(self.k):
            r = optimize_parameters(self._fold_scorer(f), intended_weight=intended_weight,
                                    **options)
            self.fold_results[key].append(r)
            out = scorer.output(r.thresholds, r.gains, stages=r.stage_arrays)
            rows = self.fold == f
            held[rows] = scorer.rmse(out[scorer.window_index])[rows]
        intended = scorer.intended
        okf_t = np.where(intended, held, 0.0).sum(axis=1)  # per trial sums of intended RMSE
        kf_t = np.where(intended, self._kf, 0.0).sum(axis=1)
        okf_u = np.where(intended, 0.0, held).sum(axis=1)  # and of unintended RMSE
        kf_u = np.where(intended, 0.0, self._kf).sum(axis=1)
        if kf_t.sum() <= 0:
            return None
        rng = np.random.default_rng(self.seed)
        draws = rng.integers(0, len(kf_t), size=(CV_BOOTSTRAP, len(kf_t)))
        ratios = okf_t[draws].sum(axis=1) / np.maximum(kf_t[draws].sum(axis=1), 1e-300) - 1.0
        ratios_u = okf_u[draws].sum(axis=1) / np.maximum(kf_u[draws].sum(axis=1), 1e-300) - 1.0
        tail = (1.0 - CV_LEVEL) / 2.0
        fold_changes = []
        for f in range(self.k):
            rows = self.fold == f
            base = kf_t[rows].sum()
            fold_changes.append(float(okf_t[rows].sum() / base - 1.0) if base > 0 else None)
        result = {
            "intended_change": float(okf_t.sum() / kf_t.sum() - 1.0),
            "interval": [float(np.quantile(ratios, tail)), float(np.quantile(ratios, 1 - tail))],
            "unintended_change": (float(okf_u.sum() / kf_u.sum() - 1.0) if kf_u.sum() > 0
                                  else None),
            "unintended_interval": ([float(np.quantile(ratios_u, tail)),
                                     float(np.quantile(ratios_u, 1 - tail))]
                                    if kf_u.sum() > 0 else None),
            "level": CV_LEVEL,
            "folds": self.k,
            "fold_changes": fold_changes,
        }
        self._seen[key] = result
        return result
