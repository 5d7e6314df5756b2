"""One simulated training session: participant ``(preset, seed)`` performing the cued
paradigm (:func:`simulate_session`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..movements import TRAINING
from ..session import Session
from .paradigm import RAMP_S
from .participant import Participant
from .presets import Preset


def simulate_session(
    preset: str | Preset = "amputee-emg",
    seed: int = 0,
    trials: int = TRAINING.trials,
    hold_s: float = TRAINING.hold_s,
    rest_s: float = TRAINING.rest_s,
    movements: Sequence[str | tuple[str, np.ndarray]] | None = None,
    *,
    session: int = 0,
    ramp_s: float = RAMP_S,
) -> Session:
    """A training session of participant ``(preset, seed)``; ``session`` numbers further
    sessions of the same participant (new noise, effort and timing)."""
    participant = Participant.from_preset(preset, seed)
    return participant.session(
        seed=session,
        trials=trials,
        hold_s=hold_s,
        rest_s=rest_s,
        movements=movements,
        ramp_s=ramp_s,
    )
