"""How a participant mimics a cue (the training session of George et al., sec. 2.5: "we
instructed the participants to mimic preprogrammed hand movements performed by a prosthetic
or virtual hand"): one model, in batch (:meth:`Participant.respond`, the offline session) and
causally, frame by frame, from the cue the participant sees (:class:`CueFollower`: a
recording through ``/api/recordings``, a participant behind an LSL outlet).

Per trial the participant draws, in this order, from the session's behaviour stream (seed
purpose 1): an effort ~ N(1, ``effort_sd``) clipped to [0.4, 1.8], an onset jitter ~ N(0,
``jitter_s``) clipped to +-3 sd, and a co-activation ~ N(0, ``spill_sd``) of each of the six
DOFs, clipped to +-0.5 and used on the DOFs the trial does not move (:func:`trial_draws`).
They intend ``effort * cue(t - s) + spill * profile(t - s)``, ``s`` = reaction lag + jitter,
``profile`` the cue's ramp from 0 to 1. While mimicking, the hand shows the cue, not what the
decoder makes of the participant: there is no error to see and none is corrected (the
closed-loop behaviour of the task is :mod:`.behaviour`).

Because both forms draw the same numbers in the same order, a recording of participant
``(preset, seed)`` whose stream seed is ``s`` is session ``s`` of :func:`simulate_session`:
the same intent (to the cue's interpolation between frames, ~1e-3) and the same feature
noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..movements import DOF_NAMES
from .presets import Preset, _seed_seq

_N_DOFS = len(DOF_NAMES)


def trial_draws(rng: np.random.Generator, preset: Preset) -> tuple[float, float, np.ndarray]:
    """One trial's (effort, onset jitter in s, (6,) co-activation of every DOF)."""
    effort = float(np.clip(rng.normal(1.0, preset.effort_sd), 0.4, 1.8))
    limit = 3 * preset.jitter_s
    jitter = float(np.clip(rng.normal(0.0, preset.jitter_s), -limit, limit))
    spill = np.clip(rng.normal(0.0, preset.spill_sd, _N_DOFS), -0.5, 0.5)
    return effort, jitter, spill


def mimic_rng(participant: Any, seed: int) -> np.random.Generator:
    """The behaviour stream of session ``seed`` of ``participant`` (purpose 1)."""
    return np.random.default_rng(_seed_seq(participant.preset, participant.seed, 1, seed))


class CueFollower:
    """A participant following the cue they see, causally (the live form of
    :meth:`Participant.respond`; the module docstring has the model).

    A trial starts when the seen cue leaves rest: its draws are made then
    (:func:`trial_draws`), and the participant follows the cue ``s`` frames late, the seen
    cue interpolated linearly between frames.

    Args:
        participant: whose lag and variability.
        seed: the session whose behaviour stream this is (``respond(..., seed=seed)``).
        rate_hz: frames per second of :meth:`step`.
        lag: the reaction lag in frames; default the participant's ``lag_samples``.
    """

    def __init__(self, participant: Any, *, seed: int = 0, rate_hz: float = 30.0,
                 lag: float | None = None):
        p = participant.preset
        self.participant = participant
        self.rate_hz = float(rate_hz)
        self._rng = mimic_rng(participant, seed)
        self._lag = (participant.lag_samples / participant.rate_hz * self.rate_hz
                     if lag is None else float(lag))
        self._limit = 3 * p.jitter_s * self.rate_hz
        depth = int(np.ceil(self._lag + self._limit)) + 3
        self._seen = np.zeros((depth, _N_DOFS))
        self._n = 0
        self._moving = False
        self._shift = self._lag
        self._effort = 1.0
        self._spill = np.zeros(_N_DOFS)  # on the DOFs the trial does not move, else 0

    def step(self, seen: Any) -> np.ndarray:
        """The cue seen now ((6,), DOF order) -> (6,) intent now."""
        cue = np.asarray(seen, dtype=np.float64)
        moving = bool(cue.any())
        if moving and not self._moving:  # a trial's cue leaves rest
            effort, jitter, spill = trial_draws(self._rng, self.participant.preset)
            self._effort = effort
            self._shift = max(self._lag + jitter * self.rate_hz, 0.5)
            self._spill = np.where(cue != 0, 0.0, spill)
        self._moving = moving
        depth = len(self._seen)
        self._seen[self._n % depth] = cue
        self._n += 1
        delayed = self._delayed(self._shift)
        profile = float(np.max(np.abs(delayed)))
        return self._effort * delayed + self._spill * profile

    def _delayed(self, shift: float) -> np.ndarray:
        """The seen cue ``shift`` frames ago (linear between frames; rest before the start)."""
        now = self._n - 1
        lo = int(shift)
        frac = shift - lo
        out = np.zeros(_N_DOFS)
        for k, w in ((now - lo, 1.0 - frac), (now - lo - 1, frac)):
            if k >= 0 and w:
                out += w * self._seen[k % len(self._seen)]
        return out
