"""One tick of the output stages, between the decoder's step and the safety rules
(docs/design.md, "Output stages" and "Control"): the registry's ``"thresholds"`` stages,
``modify``, its ``"output"`` stages, control (position, velocity, leaky, latching), then its
``"command"`` stages (:mod:`handtune.decoder.stages`).

The only state is that of the stages with a per-tick object (their ``ticker``), owned by the
loop thread. A snapshot without stages (``LiveParams.staged`` false) runs exactly ``modify``
and ``control_step``, as the loop did before stages existed.
"""

from __future__ import annotations

import numpy as np

from ..decoder import modify
from ..decoder import stages as registry
from .control import LiveParams, control_step


class OutputStages:
    """The loop's output stages for ``n_dofs`` DOFs."""

    def __init__(self, n_dofs: int):
        self.n_dofs = n_dofs
        self._tickers: dict[str, registry.Ticker] = {}
        for stage in registry.stages():
            self._ticker(stage)

    def _ticker(self, stage: registry.Stage) -> registry.Ticker | None:
        """The stage's per-tick object (made on first use: a stage registered later)."""
        if stage.ticker is None:
            return None
        if stage.name not in self._tickers:
            self._tickers[stage.name] = stage.ticker(self.n_dofs)
        return self._tickers[stage.name]

    def reset(self) -> None:
        for ticker in self._tickers.values():
            ticker.reset()

    def step(self, state: np.ndarray, command: np.ndarray, params: LiveParams,
             dt: float, inputs: dict[str, np.ndarray] | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """(output, wanted command) for one tick from the filter ``state`` (D,), the
        previous ``command`` (D,) and the decoder's ``inputs`` of this tick (the stepper's)."""
        if not params.staged:
            output = modify(state, params.thresholds, params.gains)
            for stage in registry.stages("output"):
                ticker = self._ticker(stage)
                if ticker is not None:  # switched on later, it starts from here
                    ticker.follow(output)
            return output, control_step(command, output, params.velocity, params.top_speed, dt)
        arrays = params.stages or {}
        thresholds = params.thresholds
        for stage in registry.stages("thresholds"):
            values = arrays[stage.name]
            if stage.is_on(values).any():
                thresholds = stage.batch(state, thresholds, params.gains, values)  # type: ignore[misc]
        output = modify(state, thresholds, params.gains)
        for stage in registry.stages("output"):
            values = arrays[stage.name]
            ticker = self._ticker(stage)
            if ticker is not None:  # every tick: off, it follows the output
                output = ticker.step(output, values)
            elif stage.is_on(values).any():
                output = stage.batch(output, values,  # type: ignore[misc]
                                     **registry.stage_inputs(stage, inputs))
        wanted = control_step(command, output, params.velocity, params.top_speed, dt,
                              leaky=params.leaky, latching=params.latching, leak=params.leak)
        return output, registry.staged_command(wanted, arrays)
