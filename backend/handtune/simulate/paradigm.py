"""The cued paradigm: blocks of trials, each a minimum-jerk ramp from rest to a movement's
target, a hold, a return and a rest (sections 2.4-2.5 of George et al., "Intuitive
Neuromyoelectric Control of a Dexterous Bionic Arm Using a Modified Kalman Filter").

:func:`cue_trajectory` renders the cue; :func:`_render` the same profile for a participant
following each trial late and with its own effort (:meth:`Participant.respond`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..movements import MOVEMENTS_13, TRAINING, movement_label, movement_target
from ..session import DOF_NAMES
from .presets import RATE_HZ

RAMP_S = TRAINING.ramp_s  # the training session's phases: movements.TRAINING
_N_DOFS = len(DOF_NAMES)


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
    trials: int = TRAINING.trials,
    hold_s: float = TRAINING.hold_s,
    rest_s: float = TRAINING.rest_s,
    rate_hz: float = RATE_HZ,
    *,
    ramp_s: float = RAMP_S,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """The cued paradigm (George et al., section 2.5; see above): every movement ``trials``
    times in a block, each trial a ``ramp_s`` minimum-jerk ramp from rest to the target,
    ``hold_s`` hold, ``ramp_s`` return, then ``rest_s`` rest; ``rest_s`` of rest before the
    first trial too. Durations are rounded to whole samples.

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
