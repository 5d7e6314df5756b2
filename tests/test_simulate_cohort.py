"""Cohorts: the spec, and one session file per simulated participant."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.session import load_session
from handtune.simulate import parse_cohort, simulate_cohort


def test_cohort_writes_one_session_per_participant(tmp_path):
    assert parse_cohort("amputee-emg:66, amputee-neural:22") == {
        "amputee-emg": 66,
        "amputee-neural": 22,
    }
    with pytest.raises(ValueError, match="cohort"):
        parse_cohort("amputee-emg")
    with pytest.raises(ValueError, match="preset"):
        parse_cohort({"nobody": 2})
    paths = simulate_cohort("amputee-emg:2,intact-semg:1", tmp_path, seed=10, trials=1, hold_s=0.1)
    assert [p.name for p in paths] == [
        "amputee-emg-000.npz",
        "amputee-emg-001.npz",
        "intact-semg-000.npz",
    ]
    sessions = [load_session(p) for p in paths]
    assert [s.meta["participant"] for s in sessions] == [
        "sim-amputee-emg-10",
        "sim-amputee-emg-11",
        "sim-intact-semg-10",
    ]
    assert not np.allclose(sessions[0].features, sessions[1].features)
