"""The optimiser's gate mode (issue 24): no dead zone (thresholds 0, gains 1), the movement
gate tuned per DOF, a latch of GATE_MODE_LATCH on every DOF; the mode the API and the CLI
choose when none is asked for on a decoder with its movement classifier, the paper's per-DOF
search otherwise; refused where it cannot run."""

from __future__ import annotations

import copy
import json

import httpx
import numpy as np
import pytest

from handtune.api.server import serve_in_thread
from handtune.decoder import Decoder
from handtune.evaluate import TrialScorer, fit_on_split, recommended_mode
from handtune.evaluate.dof_search import GATE_MODE_LATCH, optimize_parameters
from test_api import _settings, train, upload, wait_job


@pytest.fixture(scope="module")
def simulated():
    from handtune.simulate import simulate_session

    session = simulate_session("amputee-emg", seed=4, trials=4, hold_s=1.0)
    decoder, _, test = fit_on_split(session, channels=24, seed=0)
    return session, decoder, TrialScorer(decoder, session, test)


def test_the_gate_mode_tunes_the_gate_sets_the_latch_and_searches_no_dead_zone(simulated):
    _, decoder, scorer = simulated
    cued = np.asarray(decoder.cued_, dtype=bool)
    paper = optimize_parameters(scorer)
    gated = optimize_parameters(scorer, mode="gate")
    assert gated.mode == "gate"
    assert (gated.thresholds[cued] == 0.0).all()  # no dead zone
    assert (gated.gains[cued] >= 1.0).all() and np.median(gated.gains[cued]) == 1.0
    assert set(gated.stage_arrays) == {"gate", "latch"}
    strength = gated.stage_arrays["gate"]
    assert ((strength >= 0) & (strength <= 0.15)).all() and (strength > 0).sum() >= 4
    assert gated.stage_arrays["latch"].tolist() == [GATE_MODE_LATCH] * len(cued)
    assert gated.on_bounds == []  # nothing searched ended on a bound: nothing was searched
    assert gated.n_evaluations < paper.n_evaluations / 2
    # Against the plain filter on the tuning trials: far less cross-talk.
    kf = scorer.scores(scorer.output(np.zeros_like(paper.thresholds),
                                     np.ones_like(paper.gains)))
    assert gated.unintended_rmse < 0.6 * kf.unintended_rmse
    assert gated.reachable


def test_a_stage_asked_for_in_the_gate_mode_is_tuned_not_set(simulated):
    _, _, scorer = simulated
    gated = optimize_parameters(scorer, mode="gate", stages=("latch", "dominance"))
    assert set(gated.stage_arrays) == {"gate", "latch", "dominance"}
    latch = gated.stage_arrays["latch"]
    assert not np.any(latch == GATE_MODE_LATCH)  # searched: off (NaN) or a searched value


def test_the_modes_are_checked(simulated):
    _, _, scorer = simulated
    with pytest.raises(ValueError, match="mode 'per_dof' or 'gate'"):
        optimize_parameters(scorer, mode="uniform", stages=("gate",))
    with pytest.raises(ValueError, match="mode: expected one of"):
        optimize_parameters(scorer, mode="gated")


def scorer_trials(decoder, session):
    return np.setdiff1d(np.arange(session.n_trials), decoder.train_trials_)


def test_the_recommended_mode_needs_the_movement_classifier(simulated):
    session, decoder, _ = simulated
    assert recommended_mode(decoder) == "gate"
    older = copy.copy(decoder)
    older.gate_ = None  # a decoder file from before the gate
    assert recommended_mode(older) == "per_dof"
    # asked for anyway, the gate mode says why it cannot (not a proposal without its gate)
    scorer = TrialScorer(older, session, scorer_trials(decoder, session))
    with pytest.raises(ValueError, match="gate: this decoder has no activity to act on"):
        optimize_parameters(scorer, mode="gate")


def test_the_api_default_is_the_gate_mode_and_the_paper_is_one_word_away(tmp_path, simulated):
    session, _, _ = simulated
    path = tmp_path / "s.npz"
    session.save(path)
    with serve_in_thread(_settings(tmp_path / "data")) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as c:
        r = upload(c, path.read_bytes())
        assert r.status_code == 201, r.text
        did = train(c, r.json()["id"], channels=24)["id"]
        job = wait_job(c, c.post(f"/api/decoders/{did}/optimize",
                                 json={"apply": True}).json()["id"], timeout=300)
        assert job["state"] == "done", job
        assert job["request"]["mode"] == "gate"  # what ran, not the missing field
        result = job["result"]
        assert result["mode"] == "gate" and set(result["stages"]) == {"gate", "latch"}
        assert all(t == [0.0, 0.0] for t in result["thresholds"])
        applied = c.get(f"/api/decoders/{did}/params").json()
        assert applied["version"] == result["applied_version"]
        assert [d["latch"] for d in applied["dofs"]] == [GATE_MODE_LATCH] * 6
        assert [d["gate"] for d in applied["dofs"]] == result["stages"]["gate"]
        assert all(d["threshold"] == {"pos": 0.0, "neg": 0.0} for d in applied["dofs"])
        history = c.get(f"/api/decoders/{did}/params/history").json()
        assert "(gate, paper)" in history[-1]["reason"]
        job = wait_job(c, c.post(f"/api/decoders/{did}/optimize",
                                 json={"mode": "per_dof"}).json()["id"], timeout=300)
        assert job["result"]["mode"] == "per_dof" and job["result"]["stages"] is None
        assert any(t > 0.02 for row in job["result"]["thresholds"] for t in row)
        r = c.post(f"/api/decoders/{did}/optimize", json={"mode": "uniform", "stages": ["gate"]})
        assert r.status_code == 422 and "per_dof or gate" in r.text
        r = c.post(f"/api/decoders/{did}/optimize", json={"mode": "gated"})
        assert r.status_code == 422 and "mode" in r.text


def test_the_cli_takes_the_mode(tmp_path, simulated, capsys):
    from handtune import cli

    session, _, _ = simulated
    path, decoder = tmp_path / "s.npz", tmp_path / "d.json"
    session.save(path)
    assert cli.main(["train", str(path), "-o", str(decoder), "--channels", "24"]) == 0
    assert cli.main(["optimize", str(path), "-d", str(decoder)]) == 0
    assert "optimised (gate," in capsys.readouterr().out
    saved = Decoder.from_json(decoder.read_text())
    assert saved.stages_["latch"] == [GATE_MODE_LATCH] * 6
    assert np.all(np.asarray(json.loads(decoder.read_text())["thresholds"])[saved.cued_] == 0)
    assert cli.main(["optimize", str(path), "-d", str(decoder), "--uniform",
                     "--mode", "gate"]) == 2
    assert "contradict" in capsys.readouterr().err


def test_a_decoder_older_than_the_gate_gets_the_paper_and_refuses_the_gate(tmp_path, simulated):
    session, _, _ = simulated
    path = tmp_path / "s.npz"
    session.save(path)
    data = tmp_path / "data"
    with serve_in_thread(_settings(data)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as c:
        assert upload(c, path.read_bytes()).status_code == 201
        sid = c.get("/api/sessions").json()[0]["id"]
        did = train(c, sid, channels=24)["id"]
        decoder_file = running.app.state.store.decoder_path(did)
    doc = json.loads(decoder_file.read_text())
    del doc["gate"]  # as a decoder file from before the movement gate
    decoder_file.write_text(json.dumps(doc))
    with serve_in_thread(_settings(data)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as c:
        for body, field in (({"mode": "gate"}, "mode"), ({"stages": ["gate"]}, "stages"),
                            ({"mode": "per_dof", "stages": ["latch", "gate"]}, "stages")):
            r = c.post(f"/api/decoders/{did}/optimize", json=body)
            assert r.status_code == 422, (body, r.text)
            assert f"{field}: this decoder has no activity to act on" in r.text
            assert "movement gate" in r.text
        assert c.get("/api/jobs", params={"kind": "optimize"}).json() == []  # no job made
        job = wait_job(c, c.post(f"/api/decoders/{did}/optimize", json={}).json()["id"],
                       timeout=300)
        assert job["state"] == "done" and job["result"]["mode"] == "per_dof"


def test_under_an_intended_limit_the_set_latch_is_what_the_limit_cannot_hold(simulated):
    # The latch the gate mode sets costs intended error on the recorded cues by itself, so a
    # 5 % limit is not met with it (the page then points at searching it); searched, it is.
    session, decoder, _ = simulated
    from handtune.evaluate import optimize_decoder

    test = scorer_trials(decoder, session)
    set_latch = optimize_decoder(decoder, session, test, mode="gate", max_intended_increase=0.05)
    assert set_latch.constraint["fallback"] == "limit-not-met"
    assert set_latch.constraint["intended_change"] > 0.05
    searched = optimize_decoder(decoder, session, test, mode="gate", stages=("latch",),
                                max_intended_increase=0.05)
    assert searched.constraint["met"] and searched.constraint["fallback"] is None
    assert searched.constraint["predicted"]["unintended_change"] < -0.3


def test_the_gate_mode_keeps_every_cued_movement_reachable_and_says_what_it_raised():
    # DOF 2 responds a thirtieth as much: gain 1 cannot reach its cue, so reach raises its
    # gains (one past the searched 3, reported) and backs the set latch off where it bites.
    from test_evaluate_reach import weak_session

    session = weak_session(strength=0.03, seed=1)
    decoder, _, test = fit_on_split(session, channels=24, seed=0)
    gated = optimize_parameters(TrialScorer(decoder, session, test), mode="gate")
    assert gated.reachable
    assert (gated.thresholds == 0).all() and (gated.gains[2] > 1.5).all()
    assert [(b["dof"], b["bound"]) for b in gated.on_bounds] == [(decoder.dof_names_[2],
                                                                  "widened")]
    assert not np.all(gated.stage_arrays["latch"] == GATE_MODE_LATCH)
