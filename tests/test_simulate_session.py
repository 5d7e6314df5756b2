"""Simulated training sessions: size, labels, file round trip, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handtune.session import load_session
from handtune.simulate import PRESETS, simulate_session

SHORT = {"trials": 2, "hold_s": 2.0}  # 26 trials, ~5 k samples


@pytest.fixture(scope="module")
def standard() -> dict:
    """A standard session (13 x 4, hold 5 s) of every preset."""
    return {name: simulate_session(name, seed=0) for name in PRESETS}


def test_standard_session_size_and_labels(standard):
    session = standard["amputee-emg"]
    assert 12_500 <= session.n_samples <= 13_500
    assert session.n_trials == 52
    derived = dataclasses.replace(session, trial_movements=None).movements()
    assert derived == session.trial_movements  # labels match the derived format
    assert session.trial_movements[-1] == "thumb_flex- index_flex-"


def test_sessions_validate_and_round_trip(tmp_path, standard):
    for name, session in standard.items():
        session.save(tmp_path / f"{name}.npz")
        loaded = load_session(tmp_path / f"{name}.npz")
        np.testing.assert_array_equal(loaded.features, session.features)
        assert np.all(session.features >= 0)
        assert loaded.meta["participant"] == f"sim-{name}-0"
        assert loaded.meta["date"] == "2026-01-01"
        assert loaded.meta["generator"]["preset"] == name


def test_deterministic_for_a_seed():
    a = simulate_session("amputee-neural", seed=3, **SHORT)
    b = simulate_session("amputee-neural", seed=3, **SHORT)
    assert np.array_equal(a.features, b.features)
    assert a.meta == b.meta
    other = simulate_session("amputee-neural", seed=4, **SHORT)
    assert not np.allclose(a.features, other.features)
    again = simulate_session("amputee-neural", seed=3, session=1, **SHORT)
    assert not np.allclose(a.features, again.features)  # a new session of the same person
    assert again.meta["generator"]["true_lag_samples"] == a.meta["generator"]["true_lag_samples"]
    assert simulate_session("amputee-neural", seed=4, **SHORT).meta["date"] == "2026-01-05"
