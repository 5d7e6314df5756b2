"""handtune.services: the dashboard's use cases against a real Store in a temporary directory —
train and store a decoder, take parameters from a finished optimisation or frontier job and
apply them, import a decoder document (linked only to a session it fits), and the downsampled
traces of a session's arrays."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from handtune import services
from handtune.errors import Refused
from handtune.evaluate import fit_on_split
from handtune.params import ParamsError, patched
from handtune.store import StaleVersion, Store
from store_support import (
    add_session,
    decoder_fixture,  # noqa: F401 - a fixture
    session_fixture,  # noqa: F401 - a fixture
)


@pytest.fixture()
def store(tmp_path):
    store = Store(tmp_path / "data")
    yield store
    store.close()


@pytest.fixture(scope="module")
def trained(session):
    return services.train(session, channels=8, seed=3, protocol="paper")


# -- train and store_trained --------------------------------------------------------------------
def test_train_then_store_trained_round_trips(store, tmp_path, session, trained):
    srow = add_session(store, session, tmp_path)
    job = store.create_job("train", srow["id"])
    row = services.store_trained(store, trained, session_id=srow["id"], actor="dr who",
                                 job_id=job["id"])
    info = trained["info"]
    assert row["session"] == srow["id"]
    assert {k: row[k] for k in ("lag_samples", "selected_channels", "split", "seed")} == {
        k: info[k] for k in ("lag_samples", "selected_channels", "split", "seed")}
    assert (info["channels"], info["seed"], info["protocol"], info["origin"]) == (
        8, 3, "paper", "trained")
    assert sum(info["selected"].values()) == 8 == len(info["selected_channels"])
    split = info["split"]
    assert sorted(split["train"] + split["test"]) == list(range(session.n_trials))
    assert not set(split["train"]) & set(split["test"])
    assert info["dof_names"] == list(session.dof_names)
    assert info["lag_ms"] == pytest.approx(1000 * info["lag_samples"] / session.rate_hz, abs=0.05)

    # The stored model is the one train() fitted: the same as fitting that split directly.
    direct, train_trials, _ = fit_on_split(session, channels=8, seed=3)
    model = store.decoder_model(row["id"])
    assert model.lag_ == direct.lag_ == info["lag_samples"]
    np.testing.assert_array_equal(model.channels_, direct.channels_)
    np.testing.assert_array_equal(model.train_trials_, train_trials)
    assert json.loads(store.decoder_path(row["id"]).read_text()) == json.loads(
        trained["document"])

    # Version 1: the MKF defaults, as train() described them.
    params = store.params(row["id"])
    assert params.version == 1
    assert [d.to_dict() for d in params.dofs] == trained["params"]
    _, gains, _, _ = params.arrays()
    np.testing.assert_array_equal(gains, np.where(direct.cued_, 1.0, 0.0))
    [first] = store.history(row["id"])
    assert (first["actor"], first["source"], first["reason"]) == (
        "dr who", "api", "trained defaults")
    assert store.get_job(job["id"])["state"] == "done"
    assert store.get_job(job["id"])["result"] == {"decoder": row["id"]}


def test_train_is_plain_values_a_worker_can_send(trained):
    assert json.loads(json.dumps(trained)) == trained  # JSON through and through
    assert set(trained) == {"document", "info", "params"}


def test_store_trained_refuses_params_of_other_dofs(store, trained):
    wrong = {**trained, "params": trained["params"][:-1]}
    with pytest.raises(ParamsError, match="missing DOF"):
        services.store_trained(store, wrong, session_id=None, actor="a")
    assert store.list_decoders() == []


# -- job_parameters and apply_parameters --------------------------------------------------------
OPTIMISED = {"thresholds": [[0.1, 0.3]] * 6, "gains": [[1.5, 0.5]] * 6, "mode": "per_dof",
             "protocol": "paper"}
FRONTIER = {"points": [{"thresholds": [[0.05, 0.05]] * 6, "gains": [[2.0, 2.0]] * 6,
                        "intended_weight": 0.5},
                       {"thresholds": [[0.4, 0.4]] * 6, "gains": [[1.0, 1.0]] * 6,
                        "intended_weight": 3.0}]}


def done_job(store, kind, subject, result):
    job = store.create_job(kind, subject)
    store.finish_job(job["id"], result)
    return job["id"]


def test_job_parameters_of_an_optimisation_and_of_a_frontier_point(store, decoder):
    did = store.add_decoder(decoder, {}, session_id=None)["id"]
    opt = done_job(store, "optimize", did, OPTIMISED)
    thresholds, gains, label = services.job_parameters(store, did, opt, None)
    assert (thresholds, gains) == (OPTIMISED["thresholds"], OPTIMISED["gains"])
    assert label == f"optimize job {opt} (per_dof, paper)"
    front = done_job(store, "frontier", did, FRONTIER)
    thresholds, gains, label = services.job_parameters(store, did, front, 1)
    assert (thresholds, gains) == (FRONTIER["points"][1]["thresholds"],
                                   FRONTIER["points"][1]["gains"])
    assert label == f"frontier job {front} point 1 (intended weight 3.0)"


def test_job_parameters_refusals(store, decoder):
    did = store.add_decoder(decoder, {}, session_id=None)["id"]
    other = store.add_decoder(decoder, {}, session_id=None)["id"]
    train = done_job(store, "train", did, {"decoder": did})
    foreign = done_job(store, "optimize", other, OPTIMISED)
    queued = store.create_job("optimize", did)["id"]
    running = store.create_job("frontier", did)["id"]
    store.update_job(running, state="running")
    opt = done_job(store, "optimize", did, OPTIMISED)
    front = done_job(store, "frontier", did, FRONTIER)
    cases = [
        (train, None, 409, (f"job {train!r} is not an optimisation or frontier job of "
                            f"decoder {did!r}")),
        (foreign, None, 409, f"job {foreign!r} is not an optimisation or frontier job"),
        (queued, None, 409, f"job {queued!r} is queued, not done"),
        (running, 0, 409, f"job {running!r} is running, not done"),
        (front, None, 422, "point: expected an index in [0, 2)"),
        (front, 2, 422, "point: expected an index in [0, 2)"),
        (opt, 0, 422, f"point: job {opt!r} is an optimisation, not a frontier; leave point out"),
    ]
    for job_id, point, status, words in cases:
        with pytest.raises(Refused) as info:
            services.job_parameters(store, did, job_id, point)
        assert info.value.status == status and words in str(info.value), (
            job_id, point, info.value.status, str(info.value))


def test_apply_parameters_makes_an_optimiser_version_keeping_modes_and_switches(store,
                                                                                decoder):
    did = store.add_decoder(decoder, {}, session_id=None)["id"]
    store.update_params(did, lambda cur: patched(cur, "thumb_abd", {"mode": "velocity",
                                                                    "enabled": False}, 0),
                        actor="dr who", source="page")
    thresholds = np.array(OPTIMISED["thresholds"])
    gains = np.array(OPTIMISED["gains"])
    new = services.apply_parameters(store, did, thresholds, gains, actor="dr who",
                                    reason="optimize job job-x (per_dof, paper)")
    assert new.version == 3 and store.params(did) == new
    t, _, enabled, modes = new.arrays()
    np.testing.assert_array_equal(t, thresholds)
    assert [d.gain.to_dict() for d in new.dofs] == [{"pos": 1.5, "neg": 0.5}] * 6
    assert modes[1] == "velocity" and not enabled[1]  # kept
    last = store.history(did)[-1]
    assert (last["version"], last["source"], last["actor"], last["reason"]) == (
        3, "optimiser", "dr who", "optimize job job-x (per_dof, paper)")
    rows = [r for r in store.audit(decoder=did) if r["version"] == 3]
    assert rows and {r["source"] for r in rows} == {"optimiser"}
    assert {r["path"] for r in rows} >= {"thumb_flex.threshold.pos", "wrist_pron.gain.neg"}

    with pytest.raises(ParamsError, match=r"dofs\[0\].threshold.pos: must be < 0.95"):
        services.apply_parameters(store, did, np.full((6, 2), 0.95), gains, actor="a",
                                  reason="r")
    with pytest.raises(ParamsError, match=r"expected shape \(6, 2\)"):
        services.apply_parameters(store, did, thresholds[:5], gains[:5], actor="a", reason="r")
    assert store.params(did).version == 3  # refused: no version


def test_apply_never_overwrites_a_value_changed_after_the_job_started(store, decoder):
    did = store.add_decoder(decoder, {}, session_id=None)["id"]
    job = store.create_job("optimize", did, {"params_version": 1})["id"]
    store.finish_job(job, OPTIMISED)
    assert services.job_base_version(store, job) == 1
    store.update_params(did, lambda cur: patched(cur, "index_flex", {"gain": {"neg": 2.5}}, 0),
                        actor="ana", source="page")  # version 2, while the job ran
    thresholds, gains = np.array(OPTIMISED["thresholds"]), np.array(OPTIMISED["gains"])
    with pytest.raises(services.ApplyConflict) as conflict:
        services.apply_parameters(store, did, thresholds, gains, actor="bo", reason="r",
                                  based_on=1, what=f"optimize job {job}")
    assert (conflict.value.status, conflict.value.based_on, conflict.value.current) == (
        409, 1, 2)
    assert conflict.value.paths == ["index_flex.gain.neg"]
    assert str(conflict.value).startswith(
        f"params of decoder {did!r}: optimize job {job} started from parameter version 1; "
        "version 2 changed index_flex.gain.neg since")
    assert store.params(did).version == 2 and store.params(did).dofs[2].gain.neg == 2.5
    # A later change the result does not touch (a mode) is no conflict, and it is kept.
    store.update_params(did, lambda cur: patched(cur, "index_flex", {"gain": {"neg": 0.5}}, 0),
                        actor="ana", source="page")  # back to what the result sets
    store.update_params(did, lambda cur: patched(cur, "wrist_flex", {"mode": "velocity"}, 0),
                        actor="ana", source="page")
    new = services.apply_parameters(store, did, thresholds, gains, actor="bo", reason="r",
                                    based_on=1)
    assert new.version == 5 and new.dofs[4].mode == "velocity"
    # With If-Match the caller has seen the current version: applied on top of it; stale: 412.
    store.update_params(did, lambda cur: patched(cur, "thumb_flex", {"threshold": {"pos": 0.4}},
                                                 0), actor="ana", source="page")
    with pytest.raises(StaleVersion):
        services.apply_parameters(store, did, thresholds, gains, actor="bo", reason="r",
                                  based_on=1, expected_version=5)
    new = services.apply_parameters(store, did, thresholds, gains, actor="bo", reason="r",
                                    based_on=1, expected_version=6)
    assert new.version == 7 and new.dofs[0].threshold.pos == 0.1


# -- import_decoder -----------------------------------------------------------------------------
def document_of(store, decoder_id: str) -> dict:
    """What ``GET /api/decoders/{id}/export`` sends: the file, the parameters, the session."""
    data = json.loads(store.decoder_path(decoder_id).read_text())
    params = store.params(decoder_id)
    thresholds, gains, _, _ = params.arrays()
    data.update(thresholds=thresholds.tolist(), gains=gains.tolist(), params=params.to_dict(),
                session=store.get_decoder(decoder_id)["session"])
    return data


def test_import_links_the_session_only_when_it_fits(store, tmp_path, session, decoder):
    srow = add_session(store, session, tmp_path)
    did = store.add_decoder(decoder, {}, session_id=srow["id"])["id"]
    store.update_params(did, lambda cur: patched(cur, "index_flex", {"mode": "velocity"}, 0),
                        actor="a", source="api")
    document = document_of(store, did)

    linked = services.import_decoder(store, document, actor="dr who", source="api")
    assert linked["session"] == srow["id"] and linked["origin"] == "imported"
    expected_test = sorted(set(range(session.n_trials)) - set(decoder.train_trials_.tolist()))
    assert linked["split"] == {"train": decoder.train_trials_.tolist(), "test": expected_test}
    assert store.params(linked["id"]).dofs == store.params(did).dofs  # modes came along
    assert store.params(linked["id"]).version == 1

    # Another recording of the same shape (a different fingerprint), fewer channels, or no
    # such session: the import stands alone, without a test split.
    other = add_session(store, dataclasses.replace(session, features=session.features * 1.01),
                        tmp_path)
    keep = slice(0, 32)
    narrow = add_session(store, dataclasses.replace(
        session, features=session.features[:, keep], channel_kinds=session.channel_kinds[keep],
        channel_names=session.channel_names[keep]), tmp_path)
    for session_id in (other["id"], narrow["id"], "ses-000000000000", 5):
        row = services.import_decoder(store, {**document, "session": session_id}, actor="a",
                                      source="api")
        assert (row["session"], row["split"]["test"]) == (None, None), session_id
    assert len(store.list_decoders()) == 1 + 1 + 4


def test_import_without_params_takes_the_documents_arrays(store, decoder):
    did = store.add_decoder(decoder, {}, session_id=None)["id"]
    document = document_of(store, did)
    document.pop("params")
    document["thresholds"] = [[0.3, 0.1]] * 6
    row = services.import_decoder(store, document, actor="a", source="api")
    assert [d.threshold.to_dict() for d in store.params(row["id"]).dofs] == [
        {"pos": 0.3, "neg": 0.1}] * 6


def test_import_refusals_name_what_is_wrong(store, decoder):
    did = store.add_decoder(decoder, {}, session_id=None)["id"]
    document = document_of(store, did)
    bad_params = json.loads(json.dumps(document))
    bad_params["params"]["dofs"][0]["gain"]["pos"] = 11
    cases = [({"format": "something-else"}, "not a handtune-decoder"),
             (bad_params, "decoder: params: dofs[0].gain.pos: must be <= 10.0"),
             ({**document, "params": {"dofs": document["params"]["dofs"][:2]}},
              "decoder: params: dofs: missing DOF")]
    for data, words in cases:
        with pytest.raises(Refused) as info:
            services.import_decoder(store, data, actor="a", source="api")
        assert info.value.status == 422 and words in str(info.value), str(info.value)
    assert [d["id"] for d in store.list_decoders()] == [did]


# -- session_traces -----------------------------------------------------------------------------
def arrays(names=None) -> dict:
    n = 100
    features = np.column_stack([np.arange(n), 2 * np.arange(n), np.full(n, 7.0)]).astype(float)
    kinematics = np.column_stack([np.linspace(-1, 1, n), np.zeros(n)])
    return {"features": features, "kinematics": kinematics,
            "channel_kinds": np.asarray(["emg", "emg", "neural"]), "channel_names": names,
            "trial_bounds": np.asarray([[10, 20], [40, 60], [80, 95]]), "rate_hz": 10.0,
            "dof_names": ["thumb_flex", "thumb_abd"]}


def test_session_traces_step_means_channels_and_trials():
    a = arrays()
    out = services.session_traces(a, start=5, stop=50, max_points=10, channels=[2])
    index = np.arange(5, 50, 5)  # step = ceil(45 / 10) = 5
    assert (out["start"], out["stop"], out["step"], out["rate_hz"]) == (5, 50, 5, 10.0)
    assert out["t_s"] == pytest.approx(index / 10.0)
    assert out["cue"]["thumb_flex"] == pytest.approx(np.round(a["kinematics"][index, 0], 4))
    assert out["cue"]["thumb_abd"] == [0.0] * len(index)
    assert out["features"]["emg (mean)"] == pytest.approx(1.5 * index)
    assert out["features"]["neural (mean)"] == [7.0] * len(index)
    assert out["features"]["channel 2"] == [7.0] * len(index)
    assert list(out["features"]) == ["neural (mean)", "emg (mean)", "channel 2"]
    assert out["trials"] == [[10, 20], [40, 60]]  # the trials that overlap [5, 50)


def test_session_traces_bounds():
    a = arrays(names=["e0", "e1", "n0"])
    whole = services.session_traces(a, start=0, stop=None, max_points=1000, channels=[0])
    assert (whole["stop"], whole["step"], len(whole["t_s"])) == (100, 1, 100)
    assert whole["features"]["e0"] == pytest.approx(np.arange(100))  # named channels
    assert whole["trials"] == [[10, 20], [40, 60], [80, 95]]
    clipped = services.session_traces(a, start=90, stop=10_000, max_points=3, channels=[])
    assert (clipped["stop"], clipped["step"]) == (100, 4)  # ceil(10 / 3)
    assert clipped["t_s"] == pytest.approx([9.0, 9.4, 9.8])
    assert clipped["trials"] == [[80, 95]]
    for start, stop in ((50, 50), (60, 40), (100, None), (150, 200)):
        with pytest.raises(Refused) as info:
            services.session_traces(a, start=start, stop=stop, max_points=10, channels=[])
        assert info.value.status == 422
        assert str(info.value).startswith(f"query start: {start} must be below stop "
                                          f"{100 if stop is None else min(stop, 100)}")
        assert "the session has 100 samples" in str(info.value)
