"""Raw mode: 1 kHz EMG and spike trains of a simulated session, from the same participant
model as the 30 Hz features (the raw format of :mod:`handtune.features.raw`)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from ..files import write_atomic
from ..session import DOF_NAMES
from .exact import _MAX_ACTIVITY
from .noise import _N_DIRECTIONS, _directions, _Noise
from .paradigm import RAMP_S, _movements, _paradigm, cue_trajectory
from .participant import Participant
from .presets import Preset, _seed_seq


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
