"""What a stage's tuning term sees (docs/design.md, "Output stages"): :class:`DofContext`,
one DOF's state, parameters, objective column and the stages tuned so far, and
:class:`OutputTerm`, the term of a stage acting on the DOF's own output stream."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .batch import staged_output
from .registry import get


@dataclasses.dataclass
class DofContext:
    """What a stage's tuning term sees for DOF ``d``: ``x`` (T,) its state with its tuned
    gains, ``reference`` (T, D) the others' (the latest full decode), the parameters,
    ``coefficients`` its objective column, the scorer (duck-typed: the evaluate layer's
    TrialScorer), and ``values`` the DOF's stage values tuned so far (name -> value).
    For a stage that couples the DOFs (``Tuning.sweeps``): ``objective`` the whole
    objective's (N, D) coefficients and ``stage_arrays`` every stage's (D,) values so far
    on every DOF (``values`` then overrides DOF d's)."""

    scorer: Any
    d: int
    x: np.ndarray
    reference: np.ndarray
    thresholds: np.ndarray
    gains: np.ndarray
    coefficients: np.ndarray
    values: dict[str, float] = dataclasses.field(default_factory=dict)
    objective: np.ndarray | None = None
    stage_arrays: Mapping[str, np.ndarray] | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The tuned-so-far values as (D,) arrays (off on the other DOFs, unless
        ``stage_arrays`` gives theirs)."""
        n = self.reference.shape[1]
        out = {k: np.array(v) for k, v in (self.stage_arrays or {}).items()}
        for name, value in self.values.items():
            stage = get(name)
            array = out.get(name)
            if array is None:
                array = out[name] = np.full(n, stage.fill, dtype=stage.dtype)
            array[self.d] = value
        return out

    def states(self) -> np.ndarray:
        states = np.array(self.reference, dtype=np.float64)
        states[:, self.d] = self.x
        return states

    def output(self) -> np.ndarray:
        """(T,) the DOF's output with the stages tuned so far."""
        return staged_output(self.states(), self.thresholds, self.gains, self.arrays(),
                             getattr(self.scorer, "inputs", None))[:, self.d]

    def term(self, out: np.ndarray) -> float:
        """The DOF's objective term of its (T' >= last scored sample,) output stream."""
        scorer = self.scorer
        err = out[scorer.window_index] - scorer.cue_windows[:, self.d]
        sums = np.bincount(scorer.window_trial, err * err, len(scorer.trials))
        return float(self.coefficients @ scorer.column_rmse_from_sums(sums))


class OutputTerm:
    """The term of a stage acting on the DOF's output stream: ``transform(y, v)`` of the
    output so far, run up to the last scored sample; values seen are cached (the search asks
    its best again)."""

    def __init__(self, context: DofContext, transform: Callable[[np.ndarray, float],
                                                                np.ndarray]):
        end = int(context.scorer.bounds[:, 1].max())
        self._y = context.output()[:end]
        self._context, self._transform = context, transform
        self._seen: dict[float, float] = {}

    def off(self) -> float:
        return self._context.term(self._y)

    def __call__(self, v: float) -> float:
        v = float(v)
        if v not in self._seen:
            self._seen[v] = self._context.term(self._transform(self._y, v))
        return self._seen[v]
