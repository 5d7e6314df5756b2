"""The output-stage registry (issue 28 §6, "A stage is one place"): a stage registered here,
in the test alone, is a field of the parameter model and the API (PATCH/GET, OpenAPI,
GET /api/limits), a choice of the CLI, tuned by the optimiser (and in its result's stages),
applied by the offline scorer and by one live tick. Any consumer that still lists the stages
itself misses it."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from handtune.api.server import serve_in_thread
from handtune.decoder import Decoder, modify
from handtune.decoder import stages as registry
from handtune.evaluate.dof_search import optimize_parameters
from handtune.evaluate.scoring import TrialScorer
from handtune.evaluate.split import split_trials
from handtune.live import LiveParams
from handtune.live.stages import OutputStages
from handtune.params import ParamsError, params_from_dicts, patched
from test_api import _settings, train, upload, wait_job

NAME = "offset"  # a per-DOF offset added to the modified output (then clipped)


def _offset(y: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(y, dtype=np.float64) + values, -1.0, 1.0)


def _term(context: registry.DofContext) -> registry.OutputTerm:
    return registry.OutputTerm(context, lambda y, v: np.clip(y + v, -1.0, 1.0))


@pytest.fixture(scope="module")
def session():
    from handtune.simulate import simulate_session

    return simulate_session("amputee-emg", seed=2, trials=4, hold_s=1.0)


@pytest.fixture()
def offset_stage():
    stage = registry.register(registry.Stage(
        name=NAME, label="output offset", where="output",
        description="an offset added to the output, in [-0.5, 0.5]", default=0.0,
        minimum=-0.5, maximum=0.5, heading="offset", batch=_offset,
        tuning=registry.Tuning(bounds=(-0.5, 0.5), start=0.0, term=_term,
                               back_off=lambda v: 0.0),
    ))
    yield stage
    registry.unregister(NAME)


def _dof(name: str, **extra) -> dict:
    return {"name": name, "threshold": {"pos": 0.2, "neg": 0.2},
            "gain": {"pos": 1.0, "neg": 1.0}, **extra}


def test_the_parameter_model_has_the_stage(offset_stage):
    names = ("a", "b")
    params = params_from_dicts(1, [_dof("a"), _dof("b")], names)
    assert params.dofs[0].to_dict()[NAME] == 0.0 and params.dofs[0].offset == 0.0
    new = patched(params, "b", {NAME: 0.25}, 2)
    assert new.dofs[1].offset == 0.25 and new.leaves()[f"b.{NAME}"] == 0.25
    assert new.tuned_stages()[NAME] == [0.0, 0.25]
    with pytest.raises(ParamsError) as err:
        params_from_dicts(1, [_dof("a", offset=0.9), _dof("b")], names)
    assert err.value.path == f"dofs[0].{NAME}"
    assert new.stage_arrays()[NAME].tolist() == [0.0, 0.25]


def test_the_scorer_optimiser_and_live_tick_apply_it(offset_stage, session):
    train_trials, test = split_trials(session, 0)
    decoder = Decoder(channels=24).fit(session, train_trials)
    scorer = TrialScorer(decoder, session, test)
    d = session.n_dofs
    thresholds, gains = np.full((d, 2), 0.1), np.ones((d, 2))
    shift = np.full(d, 0.2)
    plain = scorer.output(thresholds, gains)
    np.testing.assert_array_equal(scorer.output(thresholds, gains, stages={NAME: shift}),
                                  np.clip(plain + 0.2, -1, 1))
    result = optimize_parameters(scorer, stages=(NAME,))
    assert set(result.stages) == {NAME} and len(result.stages[NAME]) == d
    assert all(-0.5 <= v <= 0.5 for v in result.stages[NAME])
    # one live tick applies it too, and equals the batch form
    params = LiveParams.build(thresholds, gains, stages={NAME: shift})
    assert params.staged and params.offset.tolist() == shift.tolist()
    state = np.linspace(-0.6, 0.6, d)
    output, command = OutputStages(d).step(state, np.zeros(d), params, 1 / 30)
    np.testing.assert_array_equal(output, _offset(modify(state, thresholds, gains), shift))
    np.testing.assert_array_equal(command, output)  # position control
    with pytest.raises(ValueError, match=NAME):
        LiveParams.build(thresholds, gains, stages={NAME: np.full(d, 2.0)})


def test_the_cli_offers_it(offset_stage):
    from handtune.cli.tuning import _stage_names

    assert _stage_names(f"latch,{NAME}") == ("latch", NAME)


def test_the_api_serves_validates_and_tunes_it(offset_stage, tmp_path, session):
    path = tmp_path / "s.npz"
    session.save(path)
    with serve_in_thread(_settings(tmp_path / "data")) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as c:
        described = c.get("/api/limits").json()["params"]
        assert NAME in described["stages"] and described[NAME]["max"] == 0.5
        assert any(s["name"] == NAME and s["tunable"] for s in described["stage_registry"])
        schema = c.get("/openapi.json").json()["components"]["schemas"]
        assert schema["DofParams"]["properties"][NAME]["maximum"] == 0.5
        assert NAME in schema["DofPatch"]["properties"]
        r = upload(c, path.read_bytes())
        assert r.status_code == 201, r.text
        decoder = train(c, r.json()["id"], channels=24)
        did, dof = decoder["id"], decoder["dof_names"][0]
        r = c.patch(f"/api/decoders/{did}/params/{dof}", json={NAME: 0.3})
        assert r.status_code == 200, r.text
        got = c.get(f"/api/decoders/{did}/params").json()
        assert got["dofs"][0][NAME] == 0.3
        r = c.patch(f"/api/decoders/{did}/params/{dof}", json={NAME: 0.8})
        assert r.status_code == 422 and NAME in r.text
        r = c.patch(f"/api/decoders/{did}/params/{dof}", json={"offzet": 0.1})
        assert r.status_code == 422
        r = c.post(f"/api/decoders/{did}/optimize", json={"mode": "per_dof", "stages": [NAME]})
        assert r.status_code == 202, r.text
        job = wait_job(c, r.json()["id"], timeout=300)
        assert job["state"] == "done", job
        assert set(job["result"]["stages"]) == {NAME}
