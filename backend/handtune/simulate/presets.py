"""Kinds of synthetic participant: the generator settings of each (:class:`Preset`), the
named presets (:data:`PRESETS`) and the seeding that makes ``(preset, seed)`` one person."""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from ..session import RATE_HZ


@dataclasses.dataclass(frozen=True)
class Preset:
    """Generator settings of one kind of participant (amplitudes in uV, rates in Hz)."""

    name: str
    description: str = ""
    # muscles
    n_muscles: int = 16
    synergy_prob: float = 0.25  # chance that a muscle also serves another direction
    synergy_max: float = 0.35  # that weight, drawn from U(0.05, synergy_max)
    muscle_tone: float = 0.03  # drive at rest
    muscle_strength: tuple[float, float] = (0.6, 1.0)  # residual muscle strength, uniform
    saturation: float = 1.0  # activation ceiling of the tanh-like saturation
    muscle_noise: float = 0.3  # per-frame multiplicative fluctuation of each muscle (< 0.57)
    # EMG electrodes (32 -> 528 features) on a forearm of 24 cm circumference
    emg_electrodes: int = 32
    surface: bool = False  # surface array (more volume conduction) or implanted leads
    mixing_width_cm: float = 0.7  # distance at which the falloff has dropped to ~0.35
    emg_amplitude_uv: float = 60.0  # RMS of a fully active muscle at an electrode on it
    emg_noise_uv: float = 3.0  # RMS of each electrode's noise floor
    emg_noise: float = 0.15  # per-frame multiplicative estimation noise of each feature
    # neural electrodes
    neural_electrodes: int = 192
    neural_silent: float = 0.3  # fraction firing at < 0.2 Hz
    neural_tuned: float = 0.5  # fraction of the others tuned to DOF directions
    neural_gain_hz: tuple[float, float] = (20.0, 80.0)
    neural_baseline_hz: tuple[float, float] = (2.0, 20.0)
    # behaviour
    lag_s: tuple[float, float] = (0.2, 0.4)  # reaction lag, uniform, per participant
    effort_sd: float = 0.15  # trial amplitude ~ N(1, effort_sd)
    jitter_s: float = 0.05  # trial onset jitter (s, sd)
    spill_sd: float = 0.1  # per-trial co-activation of each unintended DOF (signed, sd)
    wobble_sd: float = 0.3  # slow multiplicative fluctuation of each direction's activity
    involuntary_sd: float = 0.05  # slow additive activity of each direction (rectified)
    slow_tau_s: float = 0.5  # time constant of those slow fluctuations (AR(1))
    rate_hz: float = RATE_HZ


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "amputee-emg",
            "implanted EMG informative, neural nearly silent (like S6)",
            neural_silent=0.95,
            neural_tuned=0.3,
            neural_gain_hz=(3.0, 10.0),
            neural_baseline_hz=(1.0, 8.0),
        ),
        Preset(
            "amputee-neural",
            "informative neural, weaker residual EMG (like S7)",
            # Tuned so that, as for S7 (Fig. 4, 5 of George et al., "Intuitive
            # Neuromyoelectric Control of a Dexterous Bionic Arm Using a Modified Kalman
            # Filter"), the combined decoder beats either kind alone and the selection keeps
            # a median of ~8 (max ~17) neural channels among 48.
            muscle_strength=(0.25, 0.7),
            emg_amplitude_uv=35.0,
            emg_noise_uv=5.0,
            emg_noise=0.3,
            neural_silent=0.3,
            neural_tuned=0.2,
            neural_gain_hz=(6.0, 25.0),
        ),
        Preset(
            "intact-semg",
            "32 surface EMG electrodes on an intact forearm, no neural recording",
            surface=True,
            mixing_width_cm=2.0,
            muscle_strength=(0.8, 1.0),
            emg_amplitude_uv=80.0,
            emg_noise_uv=4.0,
            neural_electrodes=0,
        ),
    )
}


def _preset(preset: str | Preset) -> Preset:
    if isinstance(preset, Preset):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"preset: unknown {preset!r} (expected one of {sorted(PRESETS)})")
    return PRESETS[preset]


def _seed_seq(preset: Preset, seed: int, purpose: int, sub: int = 0) -> np.random.SeedSequence:
    """The random stream of participant ``(preset, seed)`` for one ``purpose`` (0 identity,
    1 behaviour in a session, 2 features, 3 behaviour online, 4 raw signals) and session
    ``sub``."""
    if int(seed) != seed or seed < 0 or int(sub) != sub or sub < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed} / {sub}")
    return np.random.SeedSequence([int(seed), zlib.crc32(preset.name.encode()), purpose, int(sub)])
