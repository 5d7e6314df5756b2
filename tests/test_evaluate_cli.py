"""`handtune evaluate`, `optimize`, `frontier` and the protocols behind them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from evaluate_support import make_eval_session
from handtune.cli import main
from handtune.decoder import Decoder
from handtune.evaluate import evaluate_decoder, evaluate_session, split_trials

ISSUE_KEYS = {
    "lag_samples",
    "selected_channels",
    "split",
    "protocol",
    "kf",
    "mkf",
    "okf",
    "timing_s",
}


def no_nan(value):
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(no_nan(v) for v in value.values())
    if isinstance(value, list):
        return all(no_nan(v) for v in value)
    return True


@pytest.fixture(scope="module")
def never_cued_file(tmp_path_factory):
    """Three DOFs, the last never cued, the second only ever positive."""
    path = tmp_path_factory.mktemp("eval") / "never.npz"
    make_eval_session(n_dofs=3, reps=4, never_cued=(2,), one_way=(1,), seed=5).save(path)
    return path


def run_json(capsys, argv):
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)  # exactly one JSON document: anything else on stdout fails here


def test_evaluate_json_with_a_never_cued_dof(capsys, never_cued_file):
    result = run_json(capsys, ["evaluate", str(never_cued_file), "--json", "--channels", "10"])
    assert ISSUE_KEYS <= set(result)
    assert no_nan(result)
    assert isinstance(result["lag_samples"], int)
    assert len(result["selected_channels"]) == 10
    assert set(result["split"]) == {"train", "test"}
    assert result["protocol"] == "paper"
    for name in ("kf", "mkf", "okf"):
        assert isinstance(result[name]["intended_rmse"], float)
        assert isinstance(result[name]["unintended_rmse"], float)
    for name in ("mkf", "okf"):
        assert np.shape(result[name]["thresholds"]) == (3, 2)
        assert np.shape(result[name]["gains"]) == (3, 2)
    assert result["mkf"]["gains"] == [[1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
    assert result["okf"]["gains"][2] == [0.0, 0.0] and result["okf"]["gains"][1][1] == 0.0
    assert result["okf"]["per_dof"][2]["intended_rmse"] is None  # never intended: absent
    assert set(result["timing_s"]) == {"train", "optimize"}
    assert result["okf"]["unintended_rmse"] < result["kf"]["unintended_rmse"]


def test_evaluate_table_and_protocols(capsys, never_cued_file):
    assert main(["evaluate", str(never_cued_file), "--channels", "10"]) == 0
    out = capsys.readouterr().out
    for word in ("KF", "MKF", "OKF", "intended RMSE", "thumb_flex", "index_flex"):
        assert word in out
    nested = run_json(
        capsys,
        [
            "evaluate",
            str(never_cued_file),
            "--json",
            "--channels",
            "10",
            "--protocol",
            "nested",
            "--intended-weight",
            "2",
        ],
    )
    assert nested["protocol"] == "nested" and nested["intended_weight"] == 2.0
    inner = nested["inner_split"]
    assert sorted(inner["train"] + inner["test"]) == nested["split"]["train"]
    assert set(inner["test"]).isdisjoint(nested["split"]["test"])
    assert no_nan(nested)


def test_evaluate_session_matches_cli(never_cued_file, capsys):
    from handtune.session import load_session

    session = load_session(never_cued_file)
    direct = evaluate_session(session, channels=10, seed=2)
    cli = run_json(
        capsys, ["evaluate", str(never_cued_file), "--json", "--channels", "10", "--seed", "2"]
    )
    assert cli["okf"]["thresholds"] == direct["okf"]["thresholds"]
    assert cli["split"] == direct["split"]
    assert direct["split"]["train"] == split_trials(session, 2)[0].tolist()


def test_invalid_session_exits_2_with_a_message(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, features=np.zeros((10, 2)), kinematics=np.zeros((9, 1)))
    for command in ("evaluate", "frontier"):
        assert main([command, str(bad), "--json"]) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        assert "handtune: error:" in captured.err and "missing key" in captured.err
    assert main(["evaluate", str(tmp_path / "absent.npz")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_optimize_writes_the_decoder_file(tmp_path, capsys, never_cued_file):
    from handtune.session import load_session

    session = load_session(never_cued_file)
    train, _ = split_trials(session)
    decoder = Decoder(channels=10).fit(session, train)
    path = tmp_path / "decoder.json"
    path.write_text(decoder.to_json())
    assert main(["optimize", str(never_cued_file), "-d", str(path)]) == 0
    assert "wrote" in capsys.readouterr().out
    tuned = Decoder.from_json(path.read_text())
    assert not np.array_equal(tuned.thresholds_, decoder.thresholds_)
    assert tuned.gains_[2].tolist() == [0.0, 0.0]
    np.testing.assert_array_equal(tuned.kf_.H_, decoder.kf_.H_)  # no retraining
    assert main(["optimize", str(never_cued_file), "-d", str(path), "--uniform"]) == 0
    uniform = Decoder.from_json(path.read_text())
    assert np.all(uniform.thresholds_ == uniform.thresholds_[0, 0])
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_optimize_decoder_trained_on_everything_warns(tmp_path, capsys, never_cued_file):
    path = tmp_path / "decoder.json"
    assert main(["train", str(never_cued_file), "-o", str(path), "--channels", "10", "--all-trials"]) == 0
    capsys.readouterr()
    assert main(["optimize", str(never_cued_file), "-d", str(path)]) == 0
    assert "warning" in capsys.readouterr().err


def test_optimize_refuses_another_session_and_keeps_the_file(tmp_path, capsys,
                                                             never_cued_file):
    other = tmp_path / "other.npz"
    make_eval_session(n_dofs=3, reps=4, never_cued=(2,), one_way=(1,), seed=6).save(other)
    path = tmp_path / "decoder.json"
    assert main(["train", str(never_cued_file), "-o", str(path), "--channels", "10"]) == 0
    before = path.read_text()
    capsys.readouterr()
    assert main(["optimize", str(other), "-d", str(path)]) == 2
    assert "handtune: error: session: not the one this decoder was trained on" in (
        capsys.readouterr().err)
    assert path.read_text() == before


def test_frontier_json(capsys, never_cued_file):
    result = run_json(
        capsys,
        ["frontier", str(never_cued_file), "--json", "--channels", "10", "--weights", "0.5,1,3"],
    )
    assert {"kf", "points", "timing_s"} <= set(result)
    assert set(result["kf"]) >= {"intended_rmse", "unintended_rmse"}
    assert [p["intended_weight"] for p in result["points"]] == [0.5, 1.0, 3.0]
    for point in result["points"]:
        assert {
            "intended_weight",
            "intended_rmse",
            "unintended_rmse",
            "thresholds",
            "gains",
            "dominated",
            "beats_kf",
            "hold_s",
        } <= set(point)
    assert isinstance(result["timing_s"], float)
    assert no_nan(result)
    assert (
        main(
            [
                "frontier",
                str(never_cued_file),
                "--channels",
                "10",
                "--weights",
                "1,2",
                "--refine",
                "2",
            ]
        )
        == 0
    )
    assert "beats KF" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["frontier", str(never_cued_file), "--weights", "1,x"])


def test_frontier_compare_stages(capsys, never_cued_file):
    # issue 25: --compare-stages adds the stages' curve beside today's, same weights
    base = ["frontier", str(never_cued_file), "--channels", "10", "--weights", "0.5,2"]
    result = run_json(capsys, [*base, "--json", "--compare-stages", "latch,competition"])
    assert [p["intended_weight"] for p in result["stages_points"]] == [0.5, 2.0]
    assert result["compare_stages"] == ["latch", "competition"]
    assert set(result["stages_points"][0]) == set(result["points"][0])
    assert all(set(p["stages"]) == {"latch", "competition"} for p in result["stages_points"])
    assert all(p["stages"] is None for p in result["points"]) and no_nan(result)
    assert "stages_points" not in run_json(capsys, [*base, "--json"])  # default unchanged
    assert main([*base, "--compare-stages", "competition"]) == 0
    out = capsys.readouterr().out
    assert "with competition tuned too" in out and "Δ unintended" in out
    assert out.count("beats KF") == 2
    with pytest.raises(SystemExit):
        main([*base, "--compare-stages", "brake"])


def test_evaluate_decoder_for_the_api(never_cued_file):
    from handtune.session import load_session

    session = load_session(never_cued_file)
    train, test = split_trials(session)
    decoder = Decoder(channels=10).fit(session, train)
    result = evaluate_decoder(decoder, session, max_points=200)
    assert result["trials"] == test.tolist()  # default: the trials it did not train on
    assert set(result) == {
        "trials", "movements", "intended", "dof_names", "kf", "mkf", "current", "traces"
    }
    assert len(result["movements"]) == len(test)
    assert np.asarray(result["intended"]).shape == (len(test), 3)
    per_trial = np.asarray(result["kf"]["trial_rmse"], dtype=float)
    assert per_trial.shape == (len(test), 3)
    intended = np.asarray(result["intended"])
    assert np.mean(per_trial[intended]) == pytest.approx(result["kf"]["intended_rmse"], abs=1e-5)
    assert result["mkf"] == {
        k: v for k, v in result["current"].items() if k not in ("thresholds", "gains")
    }  # fresh decoder = defaults
    traces = result["traces"]
    assert len(traces["t_s"]) <= 200 and len(traces["cue"]) == 3
    assert all(len(trace) == len(traces["t_s"]) for trace in traces["current"])
    assert np.asarray(traces["mkf"]).shape == np.asarray(traces["kf"]).shape
    assert len(traces["trial_windows_s"]) == len(test)
    assert no_nan(result)
    json.dumps(result, allow_nan=False)
