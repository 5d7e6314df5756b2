"""Helpers for the live tests: a tiny fitted decoder, scripted sources and a tick driver."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from handtune.decoder import Decoder
from handtune.live import Feedback, LiveLoop, LiveParams, Recorder, ReplaySource, VirtualClock
from handtune.session import Session

N_CHANNELS = 6


def frames_for(states: np.ndarray, mixing: np.ndarray) -> np.ndarray:
    """(T, 2) or (2,) states -> features: 5 channels linear in the state (so the filter's
    steady state for a constant frame is that state) and one that rises with total effort,
    like EMG MAV (what the lag estimator follows)."""
    states = np.asarray(states, dtype=np.float64)
    return np.concatenate([states @ mixing, np.abs(states).sum(axis=-1, keepdims=True)],
                          axis=-1)


def linear_session(n_trials: int = 8, seed: int = 0) -> tuple[Session, np.ndarray]:
    """A 2-DOF session with :func:`frames_for` features: trials of 30 samples, 20 of rest
    between them, each cueing one DOF (alternating DOFs and signs)."""
    rng = np.random.default_rng(seed)
    trial_len, rest = 30, 20
    t = rest + n_trials * (trial_len + rest)
    kinematics = np.zeros((t, 2))
    bounds = []
    for i in range(n_trials):
        start = rest + i * (trial_len + rest)
        sign = 1.0 if (i // 2) % 2 == 0 else -1.0
        kinematics[start:start + trial_len, i % 2] = sign * np.sin(np.linspace(0, np.pi,
                                                                               trial_len))
        bounds.append((start, start + trial_len))
    mixing = rng.normal(size=(2, N_CHANNELS - 1))
    features = frames_for(kinematics, mixing) + 0.1 * rng.normal(size=(t, N_CHANNELS))
    session = Session(features=features, kinematics=kinematics, rate_hz=30.0,
                      trial_bounds=np.asarray(bounds), channel_kinds=["emg"] * N_CHANNELS,
                      dof_names=["thumb_flex", "thumb_abd"])
    return session, mixing


def tiny_decoder():
    """A 2-DOF, 6-channel decoder (lag 0) and ``frame(state) -> (6,)`` for it."""
    session, mixing = linear_session()
    decoder = Decoder(channels=N_CHANNELS).fit(session)
    assert decoder.lag_ == 0, decoder.lag_
    return decoder, lambda state: frames_for(state, mixing)


def plain(n_dofs: int = 2, **changes) -> LiveParams:
    """The unmodified filter (output = state), position control."""
    return LiveParams.kalman(n_dofs).with_(**changes)


class ScriptedSource:
    """Frames from a function of the slot (None = silent; raise to simulate a fault)."""

    kind = "scripted"

    def __init__(self, n_channels: int, frame: Callable[[int], np.ndarray | None]):
        self.n_channels = n_channels
        self.frame = frame
        self.opened = self.closed = 0

    def open(self) -> None:
        self.opened += 1

    def read(self, feedback: Feedback) -> np.ndarray | None:
        return self.frame(feedback.slot)

    def close(self) -> None:
        self.closed += 1


class Hook:
    """A sink that calls ``fn(tick)`` (e.g. to change parameters at a given tick)."""

    def __init__(self, fn):
        self.fn = fn

    def emit(self, tick) -> None:
        self.fn(tick)


def run_virtual(decoder, source, params, ticks: int, sinks=()) -> tuple[LiveLoop, Recorder]:
    """Run ``ticks`` ticks in simulated time; return the loop and its recording."""
    recorder = Recorder()
    loop = LiveLoop(decoder, source, params, sinks=[recorder, *sinks], clock=VirtualClock())
    loop.run(max_ticks=ticks)
    return loop, recorder


def replay(features: np.ndarray) -> ReplaySource:
    return ReplaySource(features)
