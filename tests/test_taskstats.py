"""The hand-matching task's statistics and verdicts (handtune.evaluate.taskstats): the paper's
tests per metric, "better" / "worse" only when significant, amounts in words, the CSV, and the
offline verdict the report prints."""

from __future__ import annotations

import csv
import io

import numpy as np

from handtune.evaluate.taskstats import offline_verdict, task_csv, task_statistics


def _result(means: dict[str, tuple[float, float, float]], n: int = 16, noise: float = 0.02,
            seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    trials = []
    for cond, (i, u, h) in means.items():
        for _ in range(n):
            trials.append({"index": len(trials), "block": 0, "repetition": 0, "condition": cond,
                           "movement": "thumb_flex+", "window_s": [1.0, 3.0],
                           "intended_rmse": i + noise * rng.normal(),
                           "unintended_rmse": u + noise * rng.normal(),
                           "hold_s": h + noise * rng.normal()})
    conditions = {c: {"n_trials": n, "intended_rmse": m[0], "unintended_rmse": m[1],
                      "hold_s": m[2]} for c, m in means.items()}
    return {"conditions": conditions, "trials": trials, "lag_s": 0.5}


def test_clear_differences_are_better_or_worse_from_bs_side():
    stats = task_statistics(_result({"kf": (0.30, 0.10, 0.2), "current": (0.20, 0.20, 0.6)}))
    by = {v["metric"]: v for v in stats["verdicts"]}
    assert (by["intended_rmse"]["verdict"], by["intended_rmse"]["better"]) == ("better", "current")
    assert (by["unintended_rmse"]["verdict"], by["unintended_rmse"]["better"]) == ("worse", "kf")
    assert by["hold_s"]["verdict"] == "better" and "s, +0." in by["hold_s"]["text"]
    assert all(v["significant"] and v["p_adjusted"] < 0.05 for v in stats["verdicts"])
    assert "cross-talk: plain KF is better" in by["unintended_rmse"]["text"]
    assert stats["metrics"]["intended_rmse"]["kruskal"]["p_value"] < 0.05


def test_no_clear_difference_without_significance():
    stats = task_statistics(_result({"kf": (0.3, 0.1, 0.4), "current": (0.3, 0.1, 0.4)},
                                    n=3, noise=0.05))
    assert {v["verdict"] for v in stats["verdicts"]} == {"no clear difference"}
    assert all(v["better"] is None for v in stats["verdicts"])
    assert any("Few trials" in s for s in stats["summary"])


def test_three_conditions_give_three_pairs_adjusted():
    stats = task_statistics(_result({"kf": (0.3, 0.1, 0.2), "mkf": (0.35, 0.02, 0.5),
                                     "current": (0.25, 0.05, 0.6)}))
    pairs = {(v["a"], v["b"]) for v in stats["verdicts"]}
    assert pairs == {("kf", "mkf"), ("kf", "current"), ("mkf", "current")}
    for metric in stats["metrics"].values():
        for pair in metric["pairs"]:
            assert pair["p_adjusted"] >= pair["p_value"]


def test_degenerate_input_does_not_raise():
    stats = task_statistics({"conditions": {"kf": {}}, "trials": []})
    assert stats["verdicts"] == [] and stats["metrics"]["hold_s"]["kruskal"]["p_value"] is None


def test_csv_has_a_row_per_trial_and_per_condition():
    result = _result({"kf": (0.3, 0.1, 0.2), "current": (0.2, 0.05, 0.5)}, n=4)
    rows = list(csv.reader(io.StringIO(task_csv({"id": "t1", "decoder": "d", "result": result}))))
    assert rows[0][0].startswith("# handtune") and rows[1][3] == "condition"
    assert len([r for r in rows[2:] if r and r[0].isdigit()]) == 8
    summary = rows[rows.index([]) + 2:]
    assert [r[0] for r in summary] == ["kf", "current"]


def test_offline_verdict_in_words():
    kf = {"intended_rmse": 0.236, "unintended_rmse": 0.110, "hold_s": 0.03}
    cur = {"intended_rmse": 0.185, "unintended_rmse": 0.115, "hold_s": 0.45}
    by = {v["metric"]: v for v in offline_verdict(kf, cur, ref_name="plain KF",
                                                  cand_name="in use")}
    assert by["intended_rmse"]["verdict"] == "better" and "−22 %" in by["intended_rmse"]["text"]
    assert by["unintended_rmse"]["verdict"] == "about the same"  # within 5 %
    assert by["hold_s"]["verdict"] == "better" and "+0.42 s" in by["hold_s"]["text"]
    assert offline_verdict(None, cur, ref_name="a", cand_name="b")[0]["verdict"] == "not computed"


def _holds(a: list[float], b: list[float]) -> dict:
    trials = [{"condition": c, "intended_rmse": 0.2, "unintended_rmse": 0.05, "hold_s": h}
              for c, holds in (("kf", a), ("current", b)) for h in holds]
    return {"conditions": {"kf": {}, "current": {}}, "trials": trials}


def test_equal_medians_with_a_significant_rank_test_say_what_the_data_show():
    many = [0.0] * 11 + [0.3, 0.5, 0.4, 0.6, 0.35, 0.45, 0.5, 0.3, 0.4]
    current = "a hold in 9 of 20 trials with the current parameters, in 0 of 20 with the plain KF"
    kf = "a hold in 0 of 20 trials with the current parameters, in 9 of 20 with the plain KF"
    for a, b, better, words in (([0.0] * 20, many, "current", current),
                                (many, [0.0] * 20, "kf", kf)):
        hold = next(v for v in task_statistics(_holds(a, b))["verdicts"]
                    if v["metric"] == "hold_s")
        assert hold["median_a"] == hold["median_b"] == 0.0 and hold["p_adjusted"] < 0.05
        assert hold["significant"] and hold["better"] == better
        assert hold["verdict"] == ("better" if better == "current" else "worse")
        assert words in hold["text"] and "median 0.00 → 0.00 s" in hold["text"]


def test_significant_exactly_when_better_or_worse():
    for seed in range(6):
        stats = task_statistics(_result({"kf": (0.3, 0.1, 0.2), "current": (0.29, 0.1, 0.22)},
                                        n=12, noise=0.02, seed=seed))
        for v in stats["verdicts"]:
            assert v["significant"] == (v["verdict"] in ("better", "worse")), v
            assert (v["better"] is None) == (v["verdict"] == "no clear difference"), v
