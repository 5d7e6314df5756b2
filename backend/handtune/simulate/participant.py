"""A synthetic participant: a frozen identity drawn from ``(preset, seed)`` and the model that
turns their intent into 30 Hz features, in batch (:meth:`Participant.features`) or live
(:class:`ParticipantStream`).

Intent drives a muscle model: M muscles, each tuned to one DOF direction with some synergy to
others, saturating (tanh-like), seen by 32 EMG electrodes through a spatial cross-talk
falloff. Features are computed analytically: the MAV of a sum of independent muscle carriers
is sqrt(2/pi) times the RMS, so an electrode's (or a differential pair's) MAV is
sqrt(2/pi) * sqrt(sum_m (mixing difference)^2 * a_m^2 + noise^2), times a multiplicative
estimation noise, smoothed by a causal 300 ms (9-frame) moving average. 192 neural electrodes
fire Poisson spikes (counts per 33 ms bin) at a baseline plus a tuning to the positive parts
of the signed DOF activity; a preset fraction is silent.

The batch and the live path run the same per-frame arithmetic with the same random streams;
the matrix products work on binary grids (:mod:`.exact`) that make every sum exact, so a
stream stepped over a trajectory gives bit-identical features.

Channel order: ``neural0..neural{E-1}``, ``emg0..emg31``, then the 496 pairs ``emg{i}-emg{j}``
(i < j, lexicographic).
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..movements import TRAINING
from ..session import DOF_NAMES, Session
from .behaviour import ONLINE_BEHAVIOURS, Behaviour, Controller
from .exact import _ACTIVITY_GRID, _INPUT_BITS, _MAX_ACTIVITY, _exponent, _snap, _weight_grid
from .mimic import mimic_rng, trial_draws
from .noise import _N_DIRECTIONS, _N_DOFS, _directions, _Noise, _unit_noise
from .paradigm import RAMP_S, _movements, _paradigm, _render, cue_trajectory
from .presets import Preset, _preset, _seed_seq
from .stream import SMOOTH_FRAMES, ParticipantStream

_CHUNK = 30  # frames per batch step: small products stay on one BLAS thread (no spinning)
_MAV_PER_RMS2 = 2.0 / np.pi  # (MAV / RMS)^2 of a Gaussian signal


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

    def stream(self, *, seed: int = 0, delay: bool = False, wobble: float = 1.0,
               involuntary: float = 1.0) -> ParticipantStream:
        """A causal generator of one feature frame per call, equal to :meth:`features` (with
        ``wobble`` and ``involuntary`` 1: the shares of the preset's slow multiplicative and
        additive fluctuations that the stream keeps)."""
        return ParticipantStream(self, seed=seed, delay=delay, wobble=wobble,
                                 involuntary=involuntary)

    def online_behaviour(self) -> Behaviour:
        """How this participant behaves in the closed-loop task (:mod:`.behaviour`): the
        preset's :data:`~.behaviour.ONLINE_BEHAVIOURS` entry (the default for other presets),
        reacting ``lag_samples`` late."""
        base = ONLINE_BEHAVIOURS.get(self.preset.name, Behaviour())
        if base.reaction_s is None:
            base = base.replace(reaction_s=self.lag_samples / self.rate_hz)
        return base

    def controller(self, n_dofs: int, *, seed: int = 0, behaviour: Behaviour | None = None,
                   reaction: int | None = None) -> Controller:
        """The visuomotor loop of this participant for ``n_dofs`` DOFs (:class:`Controller`),
        its noise drawn from session ``seed``'s behaviour stream."""
        b = behaviour if behaviour is not None else self.online_behaviour()
        if reaction is None:
            reaction = (self.lag_samples if b.reaction_s is None
                        else round(b.reaction_s * self.rate_hz))
        rng = np.random.default_rng(_seed_seq(self.preset, self.seed, 3, seed))
        return Controller(b, n_dofs, reaction, self.rate_hz, rng)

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
        and a signed co-activation ~ N(0, spill_sd) of every DOF the target does not move
        (:mod:`.mimic`; :class:`~.mimic.CueFollower` is the same, frame by frame). Drawn from
        session ``seed``; the same for any ``times`` grid.

        Returns:
            (len(times), D) intent (may exceed [-1, 1] slightly: extra effort saturates).
        """
        p = self.preset
        rng = mimic_rng(self, seed)
        # Trial by trial, in the order the live CueFollower draws them (one model, .mimic).
        draws = [trial_draws(rng, p) for _ in range(len(bounds))]
        effort = np.array([d[0] for d in draws])
        jitter = np.array([d[1] for d in draws])
        spill = np.array([d[2] for d in draws]).reshape(len(bounds), _N_DOFS)
        aims = effort[:, None] * targets + np.where(targets == 0, spill, 0.0)
        shift = self.lag_samples / p.rate_hz + jitter
        return _render(times, bounds, aims, p.rate_hz, ramp_s, shift)

    def session(
        self,
        *,
        seed: int = 0,
        trials: int = TRAINING.trials,
        hold_s: float = TRAINING.hold_s,
        rest_s: float = TRAINING.rest_s,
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
