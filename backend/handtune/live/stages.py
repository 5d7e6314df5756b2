"""One tick of the output stages, between the decoder's step and the safety rules
(docs/design.md, "Output stages" and "Control"): DOF competition, ``modify``, the latching
filter, control (position, velocity, leaky, latching), then DOF lock and link.

The only state is the latching filter's output (:class:`~handtune.decoder.stages.LatchState`),
owned by the loop thread. A snapshot without stages (``LiveParams.staged`` false) runs exactly
``modify`` and ``control_step``, as the loop did before stages existed.
"""

from __future__ import annotations

import numpy as np

from ..decoder import modify
from ..decoder.stages import (
    LatchState,
    active_dofs,
    competing_thresholds,
    competition_level,
    lock_and_link,
)
from .control import LiveParams, control_step


class OutputStages:
    """The loop's output stages for ``n_dofs`` DOFs."""

    def __init__(self, n_dofs: int):
        self.latch = LatchState(n_dofs)

    def reset(self) -> None:
        self.latch.reset()

    def step(self, state: np.ndarray, command: np.ndarray, params: LiveParams,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(output, wanted command) for one tick from the filter ``state`` (D,) and the
        previous ``command`` (D,)."""
        if not params.staged:
            output = modify(state, params.thresholds, params.gains)
            self.latch.follow(output)
            return output, control_step(command, output, params.velocity, params.top_speed, dt)
        thresholds = params.thresholds
        if np.any(params.competition > 0.0):
            level = competition_level(state, active_dofs(params.gains))
            thresholds = competing_thresholds(thresholds, level, params.competition)
        output = modify(state, thresholds, params.gains)
        output = self.latch.step(output, params.latch)
        wanted = control_step(command, output, params.velocity, params.top_speed, dt,
                              leaky=params.leaky, latching=params.latching, leak=params.leak)
        return output, lock_and_link(wanted, params.lock, params.link)
