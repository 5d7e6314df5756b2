"""The decoder one frame at a time (docs/design.md, "Kalman filter" and "Live"): baseline,
selection, one clipped Kalman step. numpy only: the live loop and :mod:`handtune.runtime`
(the decoder at home) run this same code.

:class:`DecoderStepper` takes a fitted :class:`~handtune.decoder.Decoder`, or anything with
its ``channels_``, ``baseline_``, ``gains_`` and a ``kf_`` whose ``stepper(lower, upper)``
gives a :class:`~handtune.decoder.kalman.KalmanStepper`: :class:`SteppedFilter` is that filter
rebuilt from a signed export's gain sequence and transitions, no fitting involved.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .kalman import KalmanStepper
from .modify import state_bounds


@dataclasses.dataclass(frozen=True, eq=False)
class SteppedFilter:
    """What stepping reads of a fitted :class:`~handtune.decoder.kalman.KalmanFilter`: the
    gains K_1..K_n (n, D, k) and the transitions (I - K_t H) A (n, D, D), step n holding for
    ever after."""

    gains_: np.ndarray
    transitions_: np.ndarray

    def __post_init__(self) -> None:
        gains = np.asarray(self.gains_, dtype=np.float64)
        transitions = np.asarray(self.transitions_, dtype=np.float64)
        if gains.ndim != 3 or len(gains) == 0:
            raise ValueError(f"gains: expected shape (n, D, k) with n >= 1, got {gains.shape}")
        n, d, _ = gains.shape
        if transitions.shape != (n, d, d):
            raise ValueError(f"transitions: expected shape {(n, d, d)}, got {transitions.shape}")
        object.__setattr__(self, "gains_", gains)
        object.__setattr__(self, "transitions_", transitions)

    @property
    def n_features(self) -> int:
        return self.gains_.shape[2]

    def stepper(self, lower: ArrayLike = -1.0, upper: ArrayLike = 1.0) -> KalmanStepper:
        return KalmanStepper(self, lower, upper)  # type: ignore[arg-type]  # duck: gains_, transitions_


def provided_inputs(decoder: Any) -> tuple[str, ...]:
    """The names of what a decoder gives the output stages beside its state
    (:attr:`~handtune.decoder.stages.Stage.inputs`): ``"activity"`` with a movement gate."""
    return ("activity",) if getattr(decoder, "gate_", None) is not None else ()


class DecoderStepper:
    """One frame at a time: baseline, selection, clipped Kalman step. ``set_gains`` moves the
    state bounds for a live gain change. ``inputs`` holds what the output stages read beside
    the state after the latest step: ``{"activity": (D, 2)}`` with a movement gate, else
    nothing."""

    def __init__(self, decoder: Any):
        self._channels = decoder.channels_
        self._baseline = decoder.baseline_[decoder.channels_]
        self._n_inputs = len(decoder.baseline_)
        self._kalman: KalmanStepper = decoder.kf_.stepper(*state_bounds(decoder.gains_))
        gate = getattr(decoder, "gate_", None)
        self._gate = None if gate is None else gate.stepper()
        self.inputs: dict[str, np.ndarray] = {}
        self.reset()

    def set_gains(self, gains: np.ndarray) -> None:
        self._kalman.set_bounds(*state_bounds(gains))

    def reset(self) -> None:
        self._kalman.reset()
        if self._gate is not None:
            self._gate.reset()
            self.inputs = {"activity": self._gate.activity}

    def step(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame, dtype=np.float64)
        if frame.shape != (self._n_inputs,):
            raise ValueError(f"frame: expected shape ({self._n_inputs},), got {frame.shape}")
        selected = frame[self._channels]
        if self._gate is not None:
            self.inputs = {"activity": self._gate.step(selected)}
        return self._kalman.step(selected - self._baseline)
