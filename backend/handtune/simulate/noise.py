"""What perturbs a participant's activity: the per-direction activity of a signed intent, its
slow AR(1) fluctuations (multiplicative wobble and rectified involuntary activity) and the
per-frame multiplicative noise of muscles and features, each from its own random stream."""

from __future__ import annotations

import numpy as np

from ..session import DOF_NAMES
from .presets import Preset

_N_DOFS = len(DOF_NAMES)
_N_DIRECTIONS = 2 * _N_DOFS  # [d0+, d0-, d1+, d1-, ...]


def _directions(intent: np.ndarray) -> np.ndarray:
    """(T, D) signed DOF activity -> (T, 2D) positive parts [d0+, d0-, d1+, d1-, ...]."""
    both = np.stack([np.maximum(intent, 0.0), np.maximum(-intent, 0.0)], axis=2)
    return both.reshape(len(intent), 2 * intent.shape[1])


def _unit_noise(rng: np.random.Generator, shape: tuple[int, ...], sd: float) -> np.ndarray:
    """Multiplicative noise, mean 1 and standard deviation ``sd`` (< 0.57): uniform, so it is
    always positive and cheap; the 9-frame smoothing makes its sum near Gaussian anyway."""
    width = sd * np.sqrt(12.0)
    return (1.0 - 0.5 * width) + width * rng.random(shape)


class _Noise:
    """Random streams and slow-fluctuation state of one feature generator. One stream per
    source, so drawing n frames at once equals n draws of one frame."""

    def __init__(self, preset: Preset, seed_seq: np.random.SeedSequence, wobble: float = 1.0,
                 involuntary: float = 1.0):
        self.muscle, self.emg, self.neural, self.slow = (
            np.random.default_rng(s) for s in seed_seq.spawn(4)
        )
        self.rho = float(np.exp(-1.0 / (preset.rate_hz * preset.slow_tau_s)))
        self.kick = float(np.sqrt(1.0 - self.rho**2))
        # ``wobble`` and ``involuntary`` scale the two slow fluctuations (1: the preset's; a
        # participant with visual feedback keeps a share of them, see .behaviour).
        self.sd = np.repeat([preset.wobble_sd * wobble, preset.involuntary_sd * involuntary],
                            _N_DIRECTIONS)
        self._involuntary_sd = preset.involuntary_sd
        self.state = self.slow.standard_normal(2 * _N_DIRECTIONS)  # stationary start

    def set_involuntary(self, share: np.ndarray) -> None:
        """(2D,) share of the preset's involuntary activity per direction from now on."""
        self.sd[_N_DIRECTIONS:] = self._involuntary_sd * np.asarray(share, dtype=np.float64)

    def slow_noise(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2D) multiplicative and (n, 2D) additive AR(1) fluctuations."""
        kicks = self.slow.standard_normal((n, 2 * _N_DIRECTIONS))
        out = np.empty_like(kicks)
        z = self.state
        for i in range(n):  # a recursion: the same arithmetic for one frame or many
            z = self.rho * z + self.kick * kicks[i]
            out[i] = z
        self.state = z
        out *= self.sd
        return out[:, :_N_DIRECTIONS], out[:, _N_DIRECTIONS:]
