"""A participant's live feature stream: one 30 Hz frame per step, equal to the batch features
of :meth:`~.participant.Participant.features` (the same arithmetic and random streams)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .noise import _N_DOFS, _Noise
from .presets import _seed_seq

SMOOTH_FRAMES = 9  # 300 ms at 30 Hz


class ParticipantStream:
    """Live features of a participant, one 30 Hz frame per :meth:`step` (smoothing state and
    noise streams kept). Stepping through a trajectory equals :meth:`Participant.features`."""

    def __init__(self, participant: Any, *, seed: int = 0, delay: bool = False,
                 wobble: float = 1.0, involuntary: float = 1.0):
        self.participant = participant
        self.delay = delay
        p = participant
        self._noise = _Noise(p.preset, _seed_seq(p.preset, p.seed, 2, seed), wobble,
                             involuntary)
        self._total = np.zeros(p.n_channels)
        self._history = np.zeros((SMOOTH_FRAMES, p.n_channels))
        self._pending = np.zeros((p.lag_samples if delay else 0, _N_DOFS))
        self._n = 0

    def set_involuntary(self, share: np.ndarray) -> None:
        """(D=6,) share of the preset's involuntary activity on each DOF (both directions)
        from the next frame on (online: the DOFs a participant moves, see .behaviour)."""
        self._noise.set_involuntary(np.repeat(np.asarray(share, dtype=np.float64), 2))

    def step(self, intent: np.ndarray) -> np.ndarray:
        """(D=6,) intent now -> (C,) feature frame."""
        x = self.participant._check_intent(intent, 1)
        if len(self._pending):
            slot = self._n % len(self._pending)
            x, self._pending[slot] = self._pending[slot].copy(), x
        frame = self.participant._frames(x[None, :], self._noise)[0]
        self._total += frame
        slot = self._n % SMOOTH_FRAMES
        if self._n >= SMOOTH_FRAMES:
            out = (self._total - self._history[slot]) / SMOOTH_FRAMES
        else:
            out = self._total / (self._n + 1.0)
        self._history[slot] = self._total
        self._n += 1
        return out
