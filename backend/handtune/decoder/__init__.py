"""Channel selection, Kalman filter, output modification and the trained decoder."""

from typing import TYPE_CHECKING

from ..lazy import lazy_names

# Eager: numpy only, and ``modify`` must name the function, not its submodule.
from .modify import (
    DEFAULT_GAIN,
    DEFAULT_THRESHOLD,
    default_parameters,
    effective_gains,
    modify,
    state_bounds,
)

# The rest loads on first use, so that the per-tick modules (``modify``, ``stages``,
# ``kalman``'s stepper, ``step``) import with nothing but numpy: ``handtune.runtime`` runs a
# decoder at home without scipy or threadpoolctl (training and batch decoding need them).
_LAZY = {
    "KalmanFilter": ".kalman", "KalmanStepper": ".kalman", "fit_kalman": ".kalman",
    "gain_sequence": ".kalman", "estimate_lag": ".lag", "Decoder": ".model",
    "cued_directions": ".model", "training_samples": ".model", "DecoderStepper": ".step",
    "select_channels": ".selection",
}

if TYPE_CHECKING:
    from .kalman import KalmanFilter, KalmanStepper, fit_kalman, gain_sequence
    from .lag import estimate_lag
    from .model import Decoder, cued_directions, training_samples
    from .selection import select_channels
    from .step import DecoderStepper


__getattr__ = lazy_names(__name__, _LAZY)


__all__ = [
    "DEFAULT_GAIN",
    "DEFAULT_THRESHOLD",
    "Decoder",
    "DecoderStepper",
    "KalmanFilter",
    "KalmanStepper",
    "cued_directions",
    "default_parameters",
    "effective_gains",
    "estimate_lag",
    "fit_kalman",
    "gain_sequence",
    "modify",
    "select_channels",
    "state_bounds",
    "training_samples",
]
