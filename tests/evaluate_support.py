"""Small hand-made sessions for the evaluation tests: a few DOFs, ramp-hold-ramp cues, and
features that respond to each DOF direction with cross-talk, so that thresholds and gains
have something to trade off."""

from __future__ import annotations

import numpy as np

from handtune.session import DOF_NAMES, Session


def make_eval_session(
    *,
    n_dofs: int = 3,
    reps: int = 4,
    n_channels: int = 24,
    hold_s: float = 2.0,
    rest_s: float = 1.5,
    lag: int = 4,
    noise: float = 0.4,
    crosstalk: float = 0.5,
    never_cued: tuple[int, ...] = (),
    one_way: tuple[int, ...] = (),
    seed: int = 0,
) -> Session:
    """Trials cue one DOF direction each (``reps`` of each), in a shuffled order.

    ``never_cued``: DOFs no trial moves. ``one_way``: DOFs only ever cued positive.
    """
    rng = np.random.default_rng(seed)
    rate = 30.0
    moves = [
        (d, s)
        for d in range(n_dofs)
        if d not in never_cued
        for s in (1.0, -1.0)
        if not (s < 0 and d in one_way)
    ]
    order = [m for m in moves for _ in range(reps)]
    rng.shuffle(order)
    ramp, hold, rest = int(0.7 * rate), int(hold_s * rate), int(rest_s * rate)
    profile = np.concatenate([np.linspace(0, 1, ramp), np.ones(hold), np.linspace(1, 0, ramp)])
    n = rest + len(order) * (len(profile) + rest)
    kinematics = np.zeros((n, n_dofs))
    bounds, labels = [], []
    t = rest
    for d, s in order:
        kinematics[t : t + len(profile), d] = s * profile * rng.uniform(0.8, 1.0)
        bounds.append((t, t + len(profile)))
        labels.append(f"{DOF_NAMES[d]}{'+' if s > 0 else '-'}")
        t += len(profile) + rest
    drive = np.concatenate([np.maximum(kinematics, 0), np.maximum(-kinematics, 0)], axis=1)
    delayed = np.zeros_like(drive)
    delayed[lag:] = drive[: n - lag]
    mixing = np.abs(rng.normal(size=(2 * n_dofs, n_channels))) * (
        rng.random((2 * n_dofs, n_channels)) < 0.3
    ) + crosstalk * np.abs(rng.normal(0, 0.3, (2 * n_dofs, n_channels)))
    features = 1.0 + delayed @ mixing + noise * rng.normal(size=(n, n_channels))
    return Session(
        features=features,
        kinematics=kinematics,
        rate_hz=rate,
        trial_bounds=np.asarray(bounds),
        channel_kinds=("emg",) * n_channels,
        dof_names=DOF_NAMES[:n_dofs],
        trial_movements=tuple(labels),
    )
