"""Shared fixtures and helpers of the ``test_store_*`` modules (no tests of its own)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from handtune.decoder import Decoder
from handtune.session import load_session
from handtune.simulate import simulate_session
from handtune.store import session_summary


@pytest.fixture(scope="module", name="session")
def session_fixture():
    return simulate_session("amputee-emg", seed=1, trials=2, hold_s=1.0)


@pytest.fixture(scope="module", name="decoder")
def decoder_fixture(session):
    return Decoder(channels=16).fit(session, np.arange(0, session.n_trials, 2))


def add_session(store, session, tmp_path, compressed=False):
    path = tmp_path / f"in-{time.perf_counter_ns()}.npz"
    if compressed:
        np.savez_compressed(path, features=session.features, kinematics=session.kinematics,
                            rate_hz=session.rate_hz, trial_bounds=session.trial_bounds,
                            channel_kinds=np.asarray(session.channel_kinds),
                            dof_names=np.asarray(session.dof_names))
    else:
        session.save(path)
    tmp = store.tmp_path(".npz")
    os.replace(path, tmp)
    return store.add_session(tmp, session_summary(session), original_name="in.npz",
                             source="upload", session=load_session(tmp))
