"""The product's own loop on one fresh simulated participant (issue 24 §4): record the training
session, train, optimise (applied) and run the blinded hand-matching task, through the REST
API of a real server with its live process, as ``bench/product_loop.py`` does for six
participants per preset. Asserts the direction of every effect, not its size and not timing."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import httpx
import numpy as np
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread

BENCH = Path(__file__).resolve().parents[1] / "bench" / "product_loop.py"


def _bench():
    spec = importlib.util.spec_from_file_location("product_loop", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("loop") / "data", port=0,
                        job_executor="thread", live=True, viser_port=None)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=120) as client:
        out = _bench().run_participant(client, "amputee-emg", 2100, trials=4, task_seed=3)
        session = client.get(f"/api/sessions/{out['session']}").json()
        out["session_row"] = session
        yield out


def test_the_recorded_session_has_the_training_phases(run):
    # The recording's defaults are the paper's training session: 13 movements x 4 trials of
    # 0.7 + 5 + 0.7 s with 2 s rests (movements.TRAINING), as simulate_session makes it.
    row = run["session_row"]
    assert row["n_trials"] == 52
    assert row["n_samples"] == 52 * (21 + 150 + 21 + 60) + 60


def test_tuning_makes_the_hand_better_in_the_task(run):
    kf, tuned = run["median_trial"]["kf"], run["median_trial"]["current"]
    # The default optimisation (the gate mode): no dead zone, the gate tuned, the latch set.
    assert run["mode"] == "gate"
    assert np.all(np.asarray(run["thresholds"], dtype=float) == 0.0)
    assert any(s > 0 for s in run["stages"]["gate"]) and set(run["stages"]["latch"]) == {30.0}
    # Less cross-talk and longer holds with the parameters in use than with the plain filter.
    assert tuned["unintended_rmse"] < kf["unintended_rmse"]
    assert tuned["hold_s"] > kf["hold_s"]
    assert tuned["hold_s"] > 0
    # Intended movement: both follow the targets, and tuning costs it little (per-DOF
    # thresholds and gains cost +49 % in the benchmark; the size is the benchmark's).
    assert 0 < kf["intended_rmse"] < 0.5 and 0 < tuned["intended_rmse"] < 0.5
    assert tuned["intended_rmse"] < 1.25 * kf["intended_rmse"]
