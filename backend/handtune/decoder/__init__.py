"""Channel selection, Kalman filter, output modification and the trained decoder."""

from .kalman import KalmanFilter, KalmanStepper, fit_kalman, gain_sequence
from .lag import estimate_lag
from .model import Decoder, DecoderStepper, cued_directions, training_samples
from .modify import (
    DEFAULT_GAIN,
    DEFAULT_THRESHOLD,
    default_parameters,
    effective_gains,
    modify,
    state_bounds,
)
from .selection import select_channels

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
