"""The term of a stage that couples the DOFs (``Tuning.sweeps`` > 0; docs/design.md, "Output
stages"): the whole objective as a function of one DOF's value, the others' fixed."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .batch import staged_output
from .context import DofContext
from .registry import chain, get


class WholeTerm:
    """The whole objective as a function of DOF d's value of a stage ``name`` acting on the
    output that couples the DOFs (``Tuning.sweeps``): ``transform(y, values)`` of the (L, D)
    output at the window samples of the stages before it in the chain (every DOF's values
    so far; the stages after it left out), ``values`` (D,) every DOF's with d's at the
    value searched. ``off()`` is the term at DOF d's value so far (off the first time)."""

    def __init__(self, context: DofContext, name: str,
                 transform: Callable[[np.ndarray, np.ndarray], np.ndarray]):
        if context.objective is None:
            raise ValueError(f"stage {name}: its term needs the whole objective")
        arrays = context.arrays()
        upstream = chain()[:[s.name for s in chain()].index(name)]
        before = {s.name: arrays[s.name] for s in upstream if s.name in arrays}
        end = int(context.scorer.bounds[:, 1].max())
        self._y = staged_output(context.states()[:end], context.thresholds, context.gains,
                                before, getattr(context.scorer, "inputs", None))[
            context.scorer.window_index]
        stage = get(name)
        self._values = np.array(arrays.get(name, np.full(len(context.gains), stage.fill)),
                                dtype=np.float64)
        self._context, self._transform, self._d = context, transform, context.d
        self._seen: dict[float, float] = {}

    def off(self) -> float:
        return self(float(self._values[self._d]))

    def __call__(self, v: float) -> float:
        v = float(v)
        if v not in self._seen:
            values = self._values.copy()
            values[self._d] = v
            out = self._transform(self._y, values)
            self._seen[v] = float(np.sum(self._context.objective
                                         * self._context.scorer.rmse(out)))
        return self._seen[v]
