"""Synthetic participants: cued training sessions, live feature streams and raw signals.

A participant mimics the cued paradigm of the paper (sections 2.4-2.5): 13 movements (the six
DOFs' two directions and one combination) in blocks of N trials, each a 0.7 s ramp away from
rest, a hold (5 s, 2 s or 0.1 s), a 0.7 s return and a rest. The participant follows the cue
late (a reaction lag drawn once per participant) with a trial-to-trial effort and timing
variability. Their intent drives a muscle model: M muscles, each tuned to one DOF direction
with some synergy to others, saturating (tanh-like), seen by 32 EMG electrodes through a
spatial cross-talk falloff. Features are computed analytically at 30 Hz: the MAV of a sum of
independent muscle carriers is sqrt(2/pi) times the RMS, so an electrode's (or a differential
pair's) MAV is sqrt(2/pi) * sqrt(sum_m (mixing difference)^2 * a_m^2 + noise^2), times a
multiplicative estimation noise, smoothed by a causal 300 ms (9-frame) moving average.
192 neural electrodes fire Poisson spikes (counts per 33 ms bin) at a baseline plus a tuning
to the positive parts of the signed DOF activity; a preset fraction is silent.

On top of the cue-following behaviour, each DOF direction's activity wobbles slowly (an
AR(1) multiplicative fluctuation) and picks up rectified involuntary activity, and each trial
co-activates the unintended DOFs a little: a Kalman filter decodes such a participant well
but with visible cross-talk, which thresholds remove (the paper's point).

The batch path (:meth:`Participant.features`) and the live path (:meth:`Participant.stream`)
run the same per-frame arithmetic with the same random streams; the matrix products work on
binary grids that make every sum exact, so a stream stepped over a trajectory gives
bit-identical features. :func:`simulate_raw` renders 1 kHz EMG and spike trains from the same
model (the raw format of :mod:`handtune.features.raw`).

Channel order: ``neural0..neural{E-1}``, ``emg0..emg31``, then the 496 pairs ``emg{i}-emg{j}``
(i < j, lexicographic).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from .files import write_atomic
from .session import DOF_NAMES, Session

RATE_HZ = 30.0
RAMP_S = 0.7
SMOOTH_FRAMES = 9  # 300 ms at 30 Hz
_CHUNK = 30  # frames per batch step: small products stay on one BLAS thread (no spinning)
_MAV_PER_RMS2 = 2.0 / np.pi  # (MAV / RMS)^2 of a Gaussian signal
_N_DOFS = len(DOF_NAMES)
_N_DIRECTIONS = 2 * _N_DOFS  # [d0+, d0-, d1+, d1-, ...]


def _target(**values: float) -> np.ndarray:
    target = np.zeros(_N_DOFS)
    for name, value in values.items():
        target[DOF_NAMES.index(name)] = value
    target.flags.writeable = False
    return target


def movement_label(target: np.ndarray) -> str:
    """``"thumb_flex- index_flex-"``: the signed DOFs of a (D,) target in DOF order, the
    format of :meth:`Session.movements`."""
    parts = [f"{n}{'+' if v > 0 else '-'}" for n, v in zip(DOF_NAMES, target) if v != 0]
    return " ".join(parts) if parts else "rest"


def movement_target(label: str) -> np.ndarray:
    """(D,) target of a label like ``"thumb_flex- index_flex-"`` (each DOF at +-1)."""
    target = np.zeros(_N_DOFS)
    for part in label.split():
        name, sign = part[:-1], part[-1:]
        if name not in DOF_NAMES or sign not in "+-":
            raise ValueError(f"movement {label!r}: {part!r} is not a DOF name followed by + or -")
        if target[DOF_NAMES.index(name)]:
            raise ValueError(f"movement {label!r}: names {name} twice")
        target[DOF_NAMES.index(name)] = 1.0 if sign == "+" else -1.0
    if not target.any():
        raise ValueError(f"movement {label!r}: moves no DOF")
    return target


def _movement_list(targets: Sequence[np.ndarray]) -> tuple[tuple[str, np.ndarray], ...]:
    return tuple((movement_label(t), t) for t in targets)


_PAPER_ORDER = ("thumb_flex", "index_flex", "middle_flex", "wrist_flex", "wrist_pron", "thumb_abd")
# The paper's 13 trained movements (section 2.5.1) and the 3 untrained combinations (2.5.2).
MOVEMENTS_13: tuple[tuple[str, np.ndarray], ...] = _movement_list(
    [_target(**{name: sign}) for name in _PAPER_ORDER for sign in (1.0, -1.0)]
    + [_target(thumb_flex=-1.0, index_flex=-1.0)]
)
MOVEMENTS_16: tuple[tuple[str, np.ndarray], ...] = MOVEMENTS_13 + _movement_list(
    [
        _target(thumb_flex=1.0, index_flex=1.0, middle_flex=1.0),
        _target(thumb_flex=-1.0, index_flex=-1.0, middle_flex=-1.0),
        _target(thumb_flex=1.0, index_flex=1.0),
    ]
)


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
            # Tuned so that, as for S7 (the paper's Fig. 4, 5), the combined decoder beats
            # either kind alone and the selection keeps a median of ~8 (max ~17) neural
            # channels among 48.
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


def _directions(intent: np.ndarray) -> np.ndarray:
    """(T, D) signed DOF activity -> (T, 2D) positive parts [d0+, d0-, d1+, d1-, ...]."""
    both = np.stack([np.maximum(intent, 0.0), np.maximum(-intent, 0.0)], axis=2)
    return both.reshape(len(intent), 2 * intent.shape[1])


# Exact products: inputs of the matrix products in _frames keep _INPUT_BITS significant bits
# on a binary grid, weights the bits left so that every partial sum is an integer multiple of
# the product grid below 2**52. Float64 then adds exactly, in any order, so BLAS gives the
# same bits for one frame (live) as for a chunk of frames (batch).
_INPUT_BITS = 24
_MAX_ACTIVITY = 4.0  # a direction's activity is clipped here (its drive has long saturated)


def _exponent(bound: float) -> int:
    """Smallest e with bound <= 2**e."""
    return int(np.ceil(np.log2(max(float(bound), 2.0**-30))))


def _snap(x: np.ndarray, bits: int) -> np.ndarray:
    """Round to the nearest multiple of 2**-bits (scaling by powers of two is exact)."""
    return np.round(np.asarray(x, dtype=np.float64) * 2.0**bits) * 2.0**-bits


def _weight_grid(w: np.ndarray, n_terms: int) -> int:
    """Grid exponent for weights ``w`` multiplied by ``n_terms`` inputs of _INPUT_BITS bits."""
    return 52 - _INPUT_BITS - _exponent(n_terms) - _exponent(np.max(np.abs(w), initial=0.0))


_ACTIVITY_GRID = _INPUT_BITS - _exponent(_MAX_ACTIVITY)


def _unit_noise(rng: np.random.Generator, shape: tuple[int, ...], sd: float) -> np.ndarray:
    """Multiplicative noise, mean 1 and standard deviation ``sd`` (< 0.57): uniform, so it is
    always positive and cheap; the 9-frame smoothing makes its sum near Gaussian anyway."""
    width = sd * np.sqrt(12.0)
    return (1.0 - 0.5 * width) + width * rng.random(shape)


class _Noise:
    """Random streams and slow-fluctuation state of one feature generator. One stream per
    source, so drawing n frames at once equals n draws of one frame."""

    def __init__(self, preset: Preset, seed_seq: np.random.SeedSequence):
        self.muscle, self.emg, self.neural, self.slow = (
            np.random.default_rng(s) for s in seed_seq.spawn(4)
        )
        self.rho = float(np.exp(-1.0 / (preset.rate_hz * preset.slow_tau_s)))
        self.kick = float(np.sqrt(1.0 - self.rho**2))
        self.sd = np.repeat([preset.wobble_sd, preset.involuntary_sd], _N_DIRECTIONS)
        self.state = self.slow.standard_normal(2 * _N_DIRECTIONS)  # stationary start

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


@dataclasses.dataclass(frozen=True, eq=False)
class Participant:
    """A synthetic participant: frozen identity (tuning, mixing, lag) drawn from a seed.

    Build with :meth:`from_preset`. Attributes (all read-only arrays):
        muscle_weights: (2D, M) drive of each muscle per DOF direction.
        muscle_gain: (E_emg, M) RMS (uV) each electrode sees of each fully active muscle.
        emg_noise_uv: (E_emg,) electrode noise-floor RMS.
        neural_baseline: (E_neural,) Hz; neural_tuning: (2D, E_neural) Hz per unit activity.
        lag_samples: reaction lag at ``rate_hz`` applied to the cue.
    """

    preset: Preset
    seed: int
    lag_samples: int
    muscle_weights: np.ndarray
    muscle_gain: np.ndarray
    emg_noise_uv: np.ndarray
    neural_baseline: np.ndarray
    neural_tuning: np.ndarray

    def __post_init__(self) -> None:
        # Every weight lives on a binary grid fine enough not to matter (24 significant bits)
        # and coarse enough that each matrix product of _frames is exact: the same bits for
        # one frame (live) or a chunk (batch), whatever order BLAS sums in.
        p = self.preset
        a_max = p.saturation * (1.0 + np.sqrt(3.0) * p.muscle_noise)  # activation ceiling
        m, n_neural = self.muscle_weights.shape[1], self.neural_tuning.shape[1]
        weights = _snap(self.muscle_weights, _weight_grid(self.muscle_weights, _N_DIRECTIONS))
        tuning = _snap(self.neural_tuning, _weight_grid(self.neural_tuning, _N_DIRECTIONS))
        g = np.array(self.muscle_gain, dtype=np.float64)
        pairs = np.triu_indices(g.shape[0], 1)  # i < j, lexicographic
        # Squared MAV per unit squared activation, (M, C_emg), and the squared noise floor.
        power = np.concatenate([g, g[pairs[0]] - g[pairs[1]]]).T ** 2 * _MAV_PER_RMS2
        power = np.ascontiguousarray(_snap(power, _weight_grid(power, m)))
        noise2 = np.asarray(self.emg_noise_uv, dtype=np.float64) ** 2
        floor2 = np.concatenate([noise2, noise2[pairs[0]] + noise2[pairs[1]]]) * _MAV_PER_RMS2
        values = {
            "muscle_weights": weights,
            "muscle_gain": g,
            "emg_noise_uv": np.array(self.emg_noise_uv, dtype=np.float64),
            "neural_baseline": np.array(self.neural_baseline, dtype=np.float64),
            "neural_tuning": tuning,
            "_emg_power": power,
            "_emg_floor2": floor2,
            "_active2_grid": _INPUT_BITS - _exponent(a_max**2),
        }
        for name, value in values.items():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_pairs", pairs)
        if self.neural_baseline.shape != (n_neural,) or self.emg_noise_uv.shape != (len(g),):
            raise ValueError("Participant: inconsistent electrode counts in the parameters")

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_preset(cls, preset: str | Preset = "amputee-emg", seed: int = 0) -> Participant:
        """Draw a participant of ``preset`` (a name in :data:`PRESETS` or a :class:`Preset`)."""
        preset = _preset(preset)
        rng = np.random.default_rng(_seed_seq(preset, seed, 0))
        m = preset.n_muscles
        # Tuning: every direction has a primary muscle, the rest get a random one; synergies.
        primary = np.concatenate(
            [
                rng.permutation(_N_DIRECTIONS),
                rng.integers(0, _N_DIRECTIONS, max(m - _N_DIRECTIONS, 0)),
            ]
        )[:m]
        weights = np.where(
            rng.random((_N_DIRECTIONS, m)) < preset.synergy_prob,
            rng.uniform(0.05, preset.synergy_max, (_N_DIRECTIONS, m)),
            0.0,
        )
        weights[primary, np.arange(m)] = 1.0
        # Geometry (cm): muscles around the forearm, electrodes on them (implanted) or a grid.
        circumference, e = 24.0, preset.emg_electrodes
        muscle_x = circumference * (np.arange(m) + rng.uniform(-0.3, 0.3, m)) / m
        muscle_z = rng.uniform(6.0, 14.0, m)
        if preset.surface:
            muscle_depth = rng.uniform(0.8, 2.0, m)
            rings = 4  # a high-density sleeve: 4 rings around the forearm
            per_ring = -(-e // rings)
            electrode_x = np.tile(np.arange(per_ring) * circumference / per_ring, rings)[:e]
            electrode_z = np.repeat(np.linspace(6.0, 14.0, rings), per_ring)[:e]
        else:
            muscle_depth = np.zeros(m)
            host = rng.permutation(np.arange(e) % m)
            electrode_x = muscle_x[host] + rng.normal(0.0, 0.4, e)
            electrode_z = muscle_z[host] + rng.normal(0.0, 1.5, e)
        dx = np.abs(electrode_x[:, None] - muscle_x[None, :])
        dx = np.minimum(dx, circumference - dx)
        # Muscles are long along the arm: longitudinal distance counts a quarter.
        d2 = dx**2 + (0.5 * (electrode_z[:, None] - muscle_z[None, :])) ** 2 + muscle_depth**2
        falloff = (1.0 + d2 / preset.mixing_width_cm**2) ** -1.5
        strength = rng.uniform(*preset.muscle_strength, m)
        electrode_gain = rng.lognormal(0.0, 0.2, e)
        gain = preset.emg_amplitude_uv * electrode_gain[:, None] * falloff * strength[None, :]
        noise = preset.emg_noise_uv * rng.lognormal(0.0, 0.2, e)
        # Neural: silent, untuned-active and tuned electrodes.
        n = preset.neural_electrodes
        order = rng.permutation(n)
        n_silent = int(np.ceil(preset.neural_silent * n - 1e-9))  # at least the fraction
        n_tuned = round(preset.neural_tuned * (n - n_silent))
        silent, tuned = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        silent[order[:n_silent]] = True
        tuned[order[n_silent : n_silent + n_tuned]] = True
        baseline = np.where(
            silent, rng.uniform(0.0, 0.2, n), rng.uniform(*preset.neural_baseline_hz, n)
        )
        tuning = np.zeros((_N_DIRECTIONS, n))
        if tuned.any():
            k = int(tuned.sum())
            cols = np.flatnonzero(tuned)
            extra = np.where(
                rng.random((_N_DIRECTIONS, k)) < 0.15,
                rng.uniform(0.1, 0.5, (_N_DIRECTIONS, k)),
                0.0,
            )
            extra[rng.integers(0, _N_DIRECTIONS, k), np.arange(k)] = 1.0
            tuning[:, cols] = extra * rng.uniform(*preset.neural_gain_hz, k)
        lag = round(rng.uniform(*preset.lag_s) * preset.rate_hz)
        return cls(preset, int(seed), lag, weights, gain, noise, baseline, tuning)

    # -- description ------------------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        return self.preset.rate_hz

    @property
    def n_channels(self) -> int:
        return self.neural_tuning.shape[1] + self._emg_power.shape[1]

    @property
    def channel_kinds(self) -> tuple[str, ...]:
        return ("neural",) * self.neural_tuning.shape[1] + ("emg",) * self._emg_power.shape[1]

    @property
    def channel_names(self) -> tuple[str, ...]:
        e = self.muscle_gain.shape[0]
        return (
            tuple(f"neural{i}" for i in range(self.neural_tuning.shape[1]))
            + tuple(f"emg{i}" for i in range(e))
            + tuple(f"emg{i}-emg{j}" for i, j in zip(*self._pairs))
        )

    @property
    def smoothing_delay_samples(self) -> int:
        """Group delay of the causal 300 ms moving average (4 samples at 30 Hz)."""
        return (SMOOTH_FRAMES - 1) // 2

    @property
    def effective_lag_samples(self) -> int:
        """Where a cross-correlation of cue and features peaks: reaction lag + smoothing."""
        return self.lag_samples + self.smoothing_delay_samples

    # -- features ---------------------------------------------------------------------------
    def _frames(self, intent: np.ndarray, noise: _Noise) -> np.ndarray:
        """(n, D) intent -> (n, C) unsmoothed 30 Hz frames. Elementwise arithmetic and exact
        matrix products only, so a row does not depend on how many are computed together."""
        p = self.preset
        wobble, involuntary = noise.slow_noise(len(intent))
        r = _directions(intent) * (1.0 + wobble) + involuntary
        r = _snap(np.clip(r, 0.0, _MAX_ACTIVITY), _ACTIVITY_GRID)
        drive = r @ self.muscle_weights + p.muscle_tone
        s = p.saturation
        active = drive / np.sqrt(1.0 + (drive / s) ** 2)  # tanh-like: linear, then ceiling s
        active *= _unit_noise(noise.muscle, active.shape, p.muscle_noise)
        power = _snap(active * active, self._active2_grid) @ self._emg_power + self._emg_floor2
        emg = np.sqrt(power)
        emg *= _unit_noise(noise.emg, emg.shape, p.emg_noise)
        if not self.neural_tuning.shape[1]:
            return emg
        rate = r @ self.neural_tuning + self.neural_baseline
        counts = noise.neural.poisson(rate * (1.0 / p.rate_hz))  # spikes per 33 ms bin
        return np.concatenate([counts * p.rate_hz, emg], axis=1)

    def _features(self, intent: np.ndarray, seed_seq: np.random.SeedSequence) -> np.ndarray:
        """(T, D) intent -> (T, C) smoothed features; the stream's arithmetic, in chunks."""
        noise = _Noise(self.preset, seed_seq)
        out = np.empty((len(intent), self.n_channels))
        total = np.zeros((1, self.n_channels))
        history = np.zeros((SMOOTH_FRAMES, self.n_channels))  # running sums of the last frames
        w = SMOOTH_FRAMES
        for start in range(0, len(intent), _CHUNK):  # chunks stay in cache
            frames = self._frames(intent[start : start + _CHUNK], noise)
            frames[0] += total[0]  # running sum S_t = S_(t-1) + x_t, as the stream adds
            sums = np.cumsum(frames, axis=0, out=frames)
            n = len(sums)
            lagged = np.concatenate([history, sums[: max(n - w, 0)]])[:n]  # S_(t-w)
            block = out[start : start + n]
            np.subtract(sums, lagged, out=block)
            block /= w
            if start < w:  # the first w frames average what there is
                k = min(w - start, n)
                block[:k] = sums[:k] / (start + np.arange(1.0, k + 1.0))[:, None]
            history = np.concatenate([history, sums])[-w:]
            total = sums[-1:]
        return out

    def features(self, intent: np.ndarray, *, seed: int = 0, delay: bool = False) -> np.ndarray:
        """Features of an intended trajectory.

        Args:
            intent: (T, D=6) what the participant tries to do (values outside [-1, 1] are
                allowed: an extra effort saturates).
            seed: noise seed; :meth:`stream` with the same seed gives the same frames.
            delay: treat ``intent`` as a cue and follow it ``lag_samples`` late.
        Returns:
            (T, C) features, channels in :attr:`channel_names` order.
        """
        intent = self._check_intent(intent, 2)
        if delay and self.lag_samples:
            shifted = np.zeros_like(intent)
            shifted[self.lag_samples :] = intent[: len(intent) - self.lag_samples]
            intent = shifted
        return self._features(intent, _seed_seq(self.preset, self.seed, 2, seed))

    def stream(self, *, seed: int = 0, delay: bool = False) -> ParticipantStream:
        """A causal generator of one feature frame per call, equal to :meth:`features`."""
        return ParticipantStream(self, seed=seed, delay=delay)

    def _check_intent(self, intent: np.ndarray, ndim: int) -> np.ndarray:
        intent = np.asarray(intent, dtype=np.float64)
        if intent.ndim != ndim or intent.shape[-1] != _N_DOFS:
            expected = "(T, 6)" if ndim == 2 else "(6,)"
            raise ValueError(
                f"intent: expected shape {expected} (DOFs {DOF_NAMES}), got {intent.shape}"
            )
        if not np.all(np.isfinite(intent)):
            raise ValueError("intent: contains non-finite values")
        return np.ascontiguousarray(intent)

    # -- sessions ---------------------------------------------------------------------------
    def respond(
        self,
        times: np.ndarray,
        bounds: np.ndarray,
        targets: np.ndarray,
        *,
        seed: int = 0,
        ramp_s: float = RAMP_S,
    ) -> np.ndarray:
        """What the participant intends while following a cue, at ``times`` (s).

        Each trial (cue window ``bounds[i]`` in samples at ``rate_hz``, target ``targets[i]``)
        is followed ``lag_samples`` late plus an onset jitter, with an effort ~ N(1, effort_sd)
        and a signed co-activation ~ N(0, spill_sd) of every DOF the target does not move.
        Drawn from session ``seed``; the same for any ``times`` grid.

        Returns:
            (len(times), D) intent (may exceed [-1, 1] slightly: extra effort saturates).
        """
        p = self.preset
        rng = np.random.default_rng(_seed_seq(p, self.seed, 1, seed))
        n = len(bounds)
        effort = np.clip(rng.normal(1.0, p.effort_sd, n), 0.4, 1.8)
        jitter = np.clip(rng.normal(0.0, p.jitter_s, n), -3 * p.jitter_s, 3 * p.jitter_s)
        spill = np.clip(rng.normal(0.0, p.spill_sd, (n, _N_DOFS)), -0.5, 0.5)
        aims = effort[:, None] * targets + np.where(targets == 0, spill, 0.0)
        shift = self.lag_samples / p.rate_hz + jitter
        return _render(times, bounds, aims, p.rate_hz, ramp_s, shift)

    def session(
        self,
        *,
        seed: int = 0,
        trials: int = 4,
        hold_s: float = 5.0,
        rest_s: float = 2.0,
        movements: Sequence[str | tuple[str, np.ndarray]] | None = None,
        ramp_s: float = RAMP_S,
    ) -> Session:
        """A cued training session (see :func:`cue_trajectory`) performed by this participant:
        features follow the cue ``lag_samples`` late, with per-trial effort and timing."""
        p = self.preset
        labels_targets = _movements(movements)
        kinematics, bounds, labels = cue_trajectory(
            labels_targets, trials, hold_s, rest_s, p.rate_hz, ramp_s=ramp_s
        )
        targets = _paradigm(labels_targets, trials, hold_s, rest_s, p.rate_hz, ramp_s)[1]
        times = (np.arange(len(kinematics)) + 0.5) / p.rate_hz
        intent = self.respond(times, bounds, targets, seed=seed, ramp_s=ramp_s)
        features = self.features(intent, seed=seed)  # p.features(p.respond(...)) reproduces it
        return Session(
            features=features,
            kinematics=kinematics,
            rate_hz=p.rate_hz,
            trial_bounds=bounds,
            channel_kinds=self.channel_kinds,
            dof_names=DOF_NAMES,
            channel_names=self.channel_names,
            trial_movements=labels,
            meta=self._meta(
                seed,
                trials=trials,
                hold_s=hold_s,
                rest_s=rest_s,
                ramp_s=ramp_s,
                movements=[label for label, _ in labels_targets],
            ),
        )

    def _meta(self, session: int, **settings: Any) -> dict[str, Any]:
        date = datetime.date(2026, 1, 1) + datetime.timedelta(days=self.seed + session)
        return {
            "participant": f"sim-{self.preset.name}-{self.seed}",
            "date": date.isoformat(),
            "notes": f"synthetic: {self.preset.description}",
            "generator": {
                "name": "handtune.simulate",
                "preset": self.preset.name,
                "seed": self.seed,
                "session": session,
                "true_lag_samples": self.lag_samples,
                "effective_lag_samples": self.effective_lag_samples,
                **settings,
                "preset_settings": dataclasses.asdict(self.preset),
            },
        }


class ParticipantStream:
    """Live features of a participant, one 30 Hz frame per :meth:`step` (smoothing state and
    noise streams kept). Stepping through a trajectory equals :meth:`Participant.features`."""

    def __init__(self, participant: Participant, *, seed: int = 0, delay: bool = False):
        self.participant = participant
        self.delay = delay
        p = participant
        self._noise = _Noise(p.preset, _seed_seq(p.preset, p.seed, 2, seed))
        self._total = np.zeros(p.n_channels)
        self._history = np.zeros((SMOOTH_FRAMES, p.n_channels))
        self._pending = np.zeros((p.lag_samples if delay else 0, _N_DOFS))
        self._n = 0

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


# -- the cued paradigm ----------------------------------------------------------------------
def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _render(
    times: np.ndarray,
    bounds: np.ndarray,
    targets: np.ndarray,
    rate_hz: float,
    ramp_s: float,
    shift_s: np.ndarray,
) -> np.ndarray:
    """(len(times), D) trajectory: trial i's profile (ramp, hold, return) toward
    ``targets[i]``, its cue window ``bounds[i]`` (samples at ``rate_hz``) started
    ``shift_s[i]`` late, evaluated at ``times`` (s, sorted)."""
    ramp = max(round(ramp_s * rate_hz), 1) / rate_hz
    out = np.zeros((len(times), targets.shape[1]))
    for (start, stop), target, shift in zip(bounds, targets, shift_s):
        onset, end = start / rate_hz + shift, stop / rate_hz + shift
        lo, hi = np.searchsorted(times, [onset, end])
        tau = times[lo:hi] - onset
        profile = np.minimum(_min_jerk(tau / ramp), _min_jerk((end - onset - tau) / ramp))
        out[lo:hi] += profile[:, None] * target
    return out


def _movements(
    movements: Sequence[str | tuple[str, np.ndarray]] | None,
) -> list[tuple[str, np.ndarray]]:
    if movements is None:
        return list(MOVEMENTS_13)
    out = []
    for item in movements:
        if isinstance(item, str):
            target = movement_target(item)
        else:
            target = np.asarray(item[1], dtype=np.float64)
            if target.shape != (_N_DOFS,) or not target.any() or np.any(np.abs(target) > 1):
                raise ValueError(
                    f"movements: target of {item[0]!r} must be a nonzero (6,) "
                    f"vector in [-1, 1], got {target}"
                )
        out.append((movement_label(target), target))
    if not out:
        raise ValueError("movements: empty")
    return out


def _paradigm(
    items: list[tuple[str, np.ndarray]],
    trials: int,
    hold_s: float,
    rest_s: float,
    rate_hz: float,
    ramp_s: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Trial bounds (N, 2), per-trial targets (N, D) and the session length in samples."""
    if int(trials) != trials or trials < 1:
        raise ValueError(f"trials: expected a positive integer, got {trials}")
    for name, value in (("hold_s", hold_s), ("rest_s", rest_s)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name}: expected a finite value >= 0, got {value}")
    for name, value in (("ramp_s", ramp_s), ("rate_hz", rate_hz)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a finite value > 0, got {value}")
    n_ramp = max(round(ramp_s * rate_hz), 1)
    n_rest = round(rest_s * rate_hz)
    window = 2 * n_ramp + round(hold_s * rate_hz)
    trials = int(trials)
    starts = n_rest + np.arange(len(items) * trials) * (window + n_rest)
    bounds = np.stack([starts, starts + window], axis=1).astype(np.int64)
    targets = np.repeat(np.stack([target for _, target in items]), trials, axis=0)
    return bounds, targets, int(bounds[-1, 1] + n_rest)


def cue_trajectory(
    movements: Sequence[str | tuple[str, np.ndarray]] | None = None,
    trials: int = 4,
    hold_s: float = 5.0,
    rest_s: float = 2.0,
    rate_hz: float = RATE_HZ,
    *,
    ramp_s: float = RAMP_S,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """The cued paradigm (paper 2.5): every movement ``trials`` times in a block, each trial a
    ``ramp_s`` minimum-jerk ramp from rest to the target, ``hold_s`` hold, ``ramp_s`` return,
    then ``rest_s`` rest; ``rest_s`` of rest before the first trial too. Durations are rounded
    to whole samples.

    Args:
        movements: labels (``"thumb_flex-"``) or (label, (D,) target) pairs; default the 13.
    Returns:
        kinematics (T, 6) in [-1, 1]; trial_bounds (N, 2) ``[ramp start, return end)`` of each
        cue window (exactly the samples where the cue is away from rest); labels (N,).
    """
    items = _movements(movements)
    bounds, targets, total = _paradigm(items, trials, hold_s, rest_s, rate_hz, ramp_s)
    times = (np.arange(total) + 0.5) / rate_hz  # sample centres
    kinematics = _render(times, bounds, targets, rate_hz, ramp_s, np.zeros(len(bounds)))
    labels = tuple(label for label, _ in items for _ in range(int(trials)))
    return kinematics, bounds, labels


# -- entry points ---------------------------------------------------------------------------
def _preset(preset: str | Preset) -> Preset:
    if isinstance(preset, Preset):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"preset: unknown {preset!r} (expected one of {sorted(PRESETS)})")
    return PRESETS[preset]


def _seed_seq(preset: Preset, seed: int, purpose: int, sub: int = 0) -> np.random.SeedSequence:
    if int(seed) != seed or seed < 0 or int(sub) != sub or sub < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed} / {sub}")
    return np.random.SeedSequence([int(seed), zlib.crc32(preset.name.encode()), purpose, int(sub)])


def simulate_session(
    preset: str | Preset = "amputee-emg",
    seed: int = 0,
    trials: int = 4,
    hold_s: float = 5.0,
    rest_s: float = 2.0,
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


def parse_cohort(spec: str | Mapping[str, int]) -> dict[str, int]:
    """``"amputee-emg:66,amputee-neural:22"`` (or that dict) -> {preset: count}."""
    if isinstance(spec, str):
        items: dict[str, int] = {}
        for part in filter(None, (s.strip() for s in spec.split(","))):
            name, sep, count = part.partition(":")
            if not sep or not count.strip().isdigit():
                raise ValueError(f"cohort: {part!r} is not 'preset:count'")
            items[name.strip()] = items.get(name.strip(), 0) + int(count)
    else:
        items = {str(k): int(v) for k, v in spec.items()}
    for name, count in items.items():
        _preset(name)
        if count < 0:
            raise ValueError(f"cohort: negative count {count} for {name!r}")
    return items


def simulate_cohort(
    spec: str | Mapping[str, int],
    out_dir: str | os.PathLike[str],
    seed: int = 0,
    **session_kwargs: Any,
) -> list[Path]:
    """Write one session file per participant: ``{preset}-{i:03d}.npz`` simulated with seed
    ``seed + i`` (presets differ in their seeding, so equal seeds are different people)."""
    out_dir = Path(out_dir)
    paths = []
    for name, count in parse_cohort(spec).items():
        for i in range(count):
            path = out_dir / f"{name}-{i:03d}.npz"
            simulate_session(name, seed + i, **session_kwargs).save(path)
            paths.append(path)
    return paths


# -- raw mode (issue 4) ---------------------------------------------------------------------
def simulate_raw(
    preset: str | Preset = "amputee-emg",
    seed: int = 0,
    trials: int = 4,
    hold_s: float = 5.0,
    rest_s: float = 2.0,
    movements: Sequence[str | tuple[str, np.ndarray]] | None = None,
    *,
    session: int = 0,
    ramp_s: float = RAMP_S,
    emg_rate_hz: float = 1000.0,
    hum_uv: float = 2.0,
) -> dict[str, np.ndarray]:
    """Raw signals of the session :func:`simulate_session` describes (same participant, cue
    and per-trial behaviour; the signal noise is drawn anew).

    EMG: each muscle an independent Gaussian carrier band-limited to 20-300 Hz, amplitude-
    modulated by its activation, mixed into 32 electrodes by ``muscle_gain``, plus the
    electrode's band-limited noise floor and 60 Hz mains hum (``hum_uv`` amplitude, random
    phase). Neural: inhomogeneous Poisson spike trains by thinning at 1 ms resolution.

    Returns the raw session arrays (format: :mod:`handtune.features.raw`): ``emg`` (N, 32)
    float32 uV, ``emg_rate_hz``; with neural electrodes ``spike_times`` (S,) s sorted,
    ``spike_electrodes`` (S,) int64, ``neural_electrodes``, ``duration_s``; ``kinematics``
    (T, 6) at ``kinematics_rate_hz``, ``trial_bounds_s`` (N, 2), ``dof_names``,
    ``trial_movements``, ``channel_names`` (neural then EMG), ``meta`` (JSON string).
    """
    p = Participant.from_preset(preset, seed)
    pr = p.preset
    items = _movements(movements)
    kinematics, bounds, labels = cue_trajectory(
        items, trials, hold_s, rest_s, pr.rate_hz, ramp_s=ramp_s
    )
    targets = _paradigm(items, trials, hold_s, rest_s, pr.rate_hz, ramp_s)[1]
    duration = len(kinematics) / pr.rate_hz
    n = round(duration * emg_rate_hz)
    times = np.arange(n) / emg_rate_hz
    intent = p.respond(times, bounds, targets, seed=session, ramp_s=ramp_s)
    noise = _Noise(pr, _seed_seq(pr, p.seed, 4, session))
    wobble, involuntary = noise.slow_noise(len(kinematics))  # at the frame rate, held
    frame = np.minimum((times * pr.rate_hz).astype(np.int64), len(kinematics) - 1)

    def directions(index: np.ndarray) -> np.ndarray:
        k = frame[index]
        r = _directions(intent[index]) * (1.0 + wobble[k]) + involuntary[k]
        return np.clip(r, 0.0, _MAX_ACTIVITY)

    rng = noise.emg
    sos = signal.butter(4, [20.0, 300.0], btype="bandpass", fs=emg_rate_hz, output="sos")
    unit = 1.0 / np.sqrt(np.sum(signal.sosfilt(sos, np.r_[1.0, np.zeros(4095)]) ** 2))
    m, e = pr.n_muscles, p.muscle_gain.shape[0]
    zi = np.zeros((sos.shape[0], 2, m + e))
    emg = np.empty((n, e), dtype=np.float32)
    phase = rng.uniform(0.0, 2 * np.pi, e)
    peak = np.zeros(_N_DIRECTIONS)
    for a in range(0, n, 1 << 15):  # chunks bound the memory
        index = np.arange(a, min(a + (1 << 15), n))
        r = directions(index)
        peak = np.maximum(peak, r.max(axis=0))
        drive = r @ p.muscle_weights + pr.muscle_tone
        active = drive / np.sqrt(1.0 + (drive / pr.saturation) ** 2)
        sources, zi = signal.sosfilt(sos, rng.standard_normal((len(index), m + e)), 0, zi)
        sources *= unit  # white unit variance -> band-limited unit RMS
        chunk = (active * sources[:, :m]) @ p.muscle_gain.T + sources[:, m:] * p.emg_noise_uv
        chunk += hum_uv * np.sin(2 * np.pi * 60.0 * times[index, None] + phase)
        emg[index] = chunk
    meta = p._meta(
        session,
        trials=trials,
        hold_s=hold_s,
        rest_s=rest_s,
        ramp_s=ramp_s,
        movements=[label for label, _ in items],
        raw=True,
        hum_uv=hum_uv,
    )
    out = {
        "emg": emg,
        "emg_rate_hz": np.asarray(float(emg_rate_hz)),
        "kinematics": kinematics,
        "kinematics_rate_hz": np.asarray(pr.rate_hz),
        "trial_bounds_s": bounds / pr.rate_hz,
        "dof_names": np.asarray(DOF_NAMES),
        "trial_movements": np.asarray(labels),
        "meta": np.asarray(json.dumps(meta)),
    }
    n_neural = p.neural_tuning.shape[1]
    if n_neural:
        out.update(_spikes(p, directions, peak, n, emg_rate_hz, noise.neural))
        out["duration_s"] = np.asarray(duration)
    out["channel_names"] = np.asarray(
        [f"neural{i}" for i in range(n_neural)] + [f"emg{i}" for i in range(e)]
    )
    return out


def _spikes(
    p: Participant,
    directions: Any,
    peak: np.ndarray,
    n: int,
    rate_hz: float,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Inhomogeneous Poisson spike trains by thinning: candidates at an electrode's peak rate
    (``peak``: (2D,) the highest direction activity), each kept with probability rate / peak;
    the rate is evaluated at the candidate's sample (``directions(index)`` -> (k, 2D))."""
    duration = n / rate_hz
    times, electrodes = [np.zeros(0)], [np.zeros(0, dtype=np.int64)]
    for k in range(p.neural_tuning.shape[1]):
        top = p.neural_baseline[k] + peak @ p.neural_tuning[:, k]
        if top <= 0:
            continue
        candidates = np.sort(rng.uniform(0.0, duration, rng.poisson(top * duration)))
        index = np.minimum((candidates * rate_hz).astype(np.int64), n - 1)
        rate = p.neural_baseline[k] + directions(index) @ p.neural_tuning[:, k]
        keep = candidates[rng.random(len(candidates)) * top < rate]
        times.append(keep)
        electrodes.append(np.full(len(keep), k, dtype=np.int64))
    all_times = np.concatenate(times)
    order = np.argsort(all_times, kind="stable")
    return {
        "spike_times": all_times[order],
        "spike_electrodes": np.concatenate(electrodes)[order],
        "neural_electrodes": np.asarray(p.neural_tuning.shape[1], dtype=np.int64),
    }


def save_raw(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> None:
    """Write raw arrays (as :func:`simulate_raw` returns) to ``.npz`` atomically, no pickles."""
    path = Path(path)
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for key, value in arrays.items():
        if value.dtype.hasobject:
            raise ValueError(f"{key}: object arrays cannot be saved (no pickles)")
    write_atomic(path, lambda f: np.savez(f, **arrays))
