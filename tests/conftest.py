"""Shared fixtures: small hand-made sessions and the location of the real recordings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from browser_support import shared_live_server  # noqa: F401 - the browser modules' shared server
from handtune.session import Session

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
NINAPRO = SHARED_DATA / "ninapro-db1"


def make_session(
    n_trials: int = 4, n_channels: int = 5, n_dofs: int = 2, seed: int = 0, **overrides
) -> Session:
    """A small valid session: trials of 30 samples with 20 samples of rest between them, each
    trial cueing one DOF (alternating DOFs and signs). Features behave like MAV or firing
    rates: non-negative, each channel rising with effort in some DOF directions."""
    rng = np.random.default_rng(seed)
    trial_len, rest = 30, 20
    t = rest + n_trials * (trial_len + rest)
    kinematics = np.zeros((t, n_dofs))
    bounds = []
    for i in range(n_trials):
        start = rest + i * (trial_len + rest)
        sign = 1.0 if (i // n_dofs) % 2 == 0 else -1.0
        ramp = np.sin(np.linspace(0, np.pi, trial_len))
        kinematics[start : start + trial_len, i % n_dofs] = sign * ramp
        bounds.append((start, start + trial_len))
    mixing = rng.normal(size=(n_dofs, n_channels))
    activity = np.maximum(kinematics @ mixing, 0) + np.maximum(-kinematics @ mixing[::-1], 0)
    features = 1.0 + activity + 0.1 * rng.normal(size=(t, n_channels))
    fields = {
        "features": features,
        "kinematics": kinematics,
        "rate_hz": 30.0,
        "trial_bounds": np.asarray(bounds),
        "channel_kinds": ["emg"] * n_channels,
        "dof_names": ["thumb_flex", "thumb_abd", "index_flex", "middle_flex", "wrist_flex",
                   "wrist_pron"][:n_dofs],
    }
    fields.update(overrides)
    return Session(**fields)


@pytest.fixture
def small_session() -> Session:
    return make_session()


def require_ninapro() -> Path:
    if not NINAPRO.is_dir():
        pytest.skip(f"real NinaPro DB1 recordings not found at {NINAPRO} (../shared/data absent)")
    return NINAPRO
