"""Tuning the movement gate through the registry (handtune.decoder.stages.gate; issue 25):
per DOF after its gains, never worse than off on the DOF's term, yielding for reach step by
step, carried through the nested protocol, offered by the CLI and the API (PATCH, GET
/api/limits); and on NinaPro DB1 S1-S3 (skipped without ../shared/data) the stated limit
``--max-intended-increase 0.05`` holds on the untouched test trials of every subject with
the gate on, and the median unintended cut is at least 40 %."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from conftest import require_ninapro
from handtune.api.server import serve_in_thread
from handtune.decoder.stages.gate import gate
from handtune.evaluate import TrialScorer, evaluate_session, fit_on_split, tune_parameters
from handtune.evaluate.dof_search import optimize_parameters
from handtune.evaluate.reach import ensure_reachable
from handtune.importers import import_ninapro
from test_api import _settings, train, upload
from test_evaluate_reach import weak_session


@pytest.fixture(scope="module")
def scored():
    session = weak_session(strength=0.3, seed=2)
    decoder, _, test = fit_on_split(session, channels=24, seed=0)
    return session, decoder, TrialScorer(decoder, session, test)


def _objective(scorer, coefficients, result, strength):
    out = scorer.output(result.thresholds, result.gains, stages={"gate": strength})
    return float(np.sum(coefficients * scorer.rmse(out[scorer.window_index])))


def test_the_gate_is_tuned_per_dof_and_never_worse_than_off(scored):
    _, _, scorer = scored
    plain = optimize_parameters(scorer, intended_weight=0.5)
    staged = optimize_parameters(scorer, intended_weight=0.5, stages=("gate",))
    np.testing.assert_array_equal(staged.thresholds, plain.thresholds)  # fixed before it
    strength = staged.stage_arrays["gate"]
    assert strength.shape == (3,) and (strength >= 0).all() and (strength <= 1).all()
    assert (strength > 0).any(), strength  # this session's cross-talk is worth gating
    coef = scorer.coefficients(0.5, 1.0)
    assert (_objective(scorer, coef, staged, strength)
            <= _objective(scorer, coef, staged, np.zeros(3)) + 1e-12)
    assert staged.reachable and staged.stages["gate"] == strength.tolist()
    assert staged.unintended_rmse < plain.unintended_rmse


class _Stream:
    """A scorer and reach windows over a fixed output: DOF 1's direction believed at 0.04."""

    def __init__(self):
        self.y = np.full((40, 3), 0.99)
        self.activity = np.ones((40, 3, 2))
        self.activity[:, 1, 0] = 0.04
        self.amplitude = np.ones((3, 2))
        self.required = np.full((3, 2), 0.95)
        self.required[:, 1] = -np.inf

    def output(self, thresholds, gains, *, stages=None):
        return gate(self.y, (stages or {}).get("gate"), self.activity)

    def state(self, gains):
        return self.y

    def reached(self, output):
        return np.column_stack([output.max(axis=0), np.full(3, np.inf)])


def test_the_gate_yields_for_reach_step_by_step():
    stream = _Stream()
    _, _, stages, _ = ensure_reachable(stream, stream, np.zeros((3, 2)), np.ones((3, 2)),
                                       {"gate": np.full(3, 0.12)}, (0.5, 2.0))
    # DOF 1 reaches 0.99 x 0.04 / s: 0.12 -> 0.06 -> 0.03 (belief above s: whole); others kept.
    assert stages["gate"].tolist() == [0.12, 0.03, 0.12]
    stream.activity[:, 1, 0] = 0.0  # never believed: halved below the floor, off
    _, _, stages, _ = ensure_reachable(stream, stream, np.zeros((3, 2)), np.ones((3, 2)),
                                       {"gate": np.full(3, 0.12)}, (0.5, 2.0))
    assert stages["gate"].tolist() == [0.12, 0.0, 0.12]


def test_the_nested_protocol_carries_the_gate_to_the_refitted_decoder(scored):
    session, decoder, _ = scored
    tuned = tune_parameters(decoder, session, "nested", stages=("gate",))
    assert tuned.reachable and set(tuned.stages) == {"gate"}
    assert decoder.gate_ is not None


def test_the_cli_offers_the_gate():
    from handtune import cli

    args = cli.build_parser().parse_args(["evaluate", "s.npz", "--stages", "gate,dominance"])
    assert args.stages == ("gate", "dominance")


def test_the_api_patches_and_describes_the_gate(tmp_path):
    from handtune.simulate import simulate_session

    path = tmp_path / "s.npz"
    simulate_session("amputee-emg", seed=2, trials=4, hold_s=1.0).save(path)
    with serve_in_thread(_settings(tmp_path / "data")) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as c:
        described = c.get("/api/limits").json()["params"]
        entry = next(s for s in described["stage_registry"] if s["name"] == "gate")
        assert entry["tunable"] and entry["max"] == 0.15 and entry["default"] == 0.0
        r = upload(c, path.read_bytes())
        assert r.status_code == 201, r.text
        decoder = train(c, r.json()["id"], channels=24)
        did, dof = decoder["id"], decoder["dof_names"][1]
        base = f"/api/decoders/{did}/params"
        assert all(d["gate"] == 0.0 for d in c.get(base).json()["dofs"])
        r = c.patch(f"{base}/{dof}", json={"gate": 0.1})
        assert r.status_code == 200, r.text
        assert [d["gate"] for d in c.get(base).json()["dofs"]][1] == 0.1
        r = c.patch(f"{base}/{dof}", json={"gate": 0.5})
        assert r.status_code == 422 and "gate" in r.text
        # A decoder file older than the gate: it imports, and refuses the gate at its field
        # before anything is stored (the live loop would have nothing to run it on).
        doc = c.get(f"/api/decoders/{did}/export").json()
        assert isinstance(doc["gate"]["weights"], list)
        broken = {**doc, "gate": {**doc["gate"], "scale": [0.0] * len(doc["gate"]["scale"])}}
        r = c.post("/api/decoders/import", json=broken)
        assert r.status_code == 422 and "gate.scale" in r.text, r.text
        older = {k: v for k, v in doc.items() if k != "gate"}
        r = c.post("/api/decoders/import", json=older)  # its parameters switch the gate on
        assert r.status_code == 422 and "dofs[1].gate" in r.text, r.text
        for d in older["params"]["dofs"]:
            d["gate"] = 0.0
        r = c.post("/api/decoders/import", json=older)
        assert r.status_code == 201, r.text
        old = f"/api/decoders/{r.json()['id']}/params"
        version = c.get(old).json()["version"]
        r = c.patch(f"{old}/{dof}", json={"gate": 0.1})
        assert r.status_code == 422, r.text
        assert "dofs[1].gate" in r.text and "no activity" in r.text
        assert c.get(old).json()["version"] == version  # nothing stored
        assert c.patch(f"{old}/{dof}", json={"threshold": {"pos": 0.3}}).status_code == 200


@pytest.mark.realdata
def test_on_ninapro_the_stated_limit_holds_on_new_trials_with_a_40_percent_cut():
    root = require_ninapro()
    cuts, changes = {}, {}
    for subject in ("S1", "S2", "S3"):
        session = import_ninapro(root / f"{subject}_A1_E1.mat")
        result = evaluate_session(session, protocol="nested", stages=("gate",),
                                  max_intended_increase=0.05)
        okf, kf = result["okf"], result["kf"]
        assert okf["reachable"], subject
        changes[subject] = okf["intended_rmse"] / kf["intended_rmse"] - 1
        cuts[subject] = 1 - okf["unintended_rmse"] / kf["unintended_rmse"]
    # Measured on the untouched test trials: intended -4.7, -0.7, -0.7 %; unintended cut
    # 51, 53, 34 % (without the gate, the same limit: -6.9 / +11.8, -3.3 / -1.1, +1.8 / -1.5).
    assert all(c <= 0.05 for c in changes.values()), changes
    assert np.median(list(cuts.values())) >= 0.40, cuts
