"""handtune.evaluate.study and .report: a small simulated cohort studied end to end, on a
process pool, a dask cluster and through the CLI; the report's files and its page."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from chromium import CHROMIUM, launch_chromium
from handtune.cli import main
from handtune.evaluate import stats
from handtune.evaluate.study import StudyError, channel_subsession, open_executor, run_study
from handtune.evaluate.study_report import FIGURES, ProgressBar, write_report
from handtune.evaluate.summary import session_rows, summarize_study
from handtune.session import load_session
from handtune.simulate import simulate_cohort, simulate_session

COHORT = "amputee-emg:2,amputee-neural:1,intact-semg:1"
SHORT = {"trials": 2, "hold_s": 2.0}  # 26 trials, ~2 min of data: a study in seconds


@pytest.fixture(scope="module")
def cohort(tmp_path_factory) -> list[Path]:
    return simulate_cohort(COHORT, tmp_path_factory.mktemp("cohort"), seed=0, **SHORT)


@pytest.fixture(scope="module")
def results(cohort) -> list[dict]:
    return run_study(cohort, executor="process", workers=2)


@pytest.fixture(scope="module")
def summary(results) -> dict:
    return summarize_study(results, settings={"seed": 0})


@pytest.fixture(scope="module")
def report(results, summary, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report")
    write_report(results, summary, out)
    return out


def _without_timing(value):
    if isinstance(value, dict):
        return {k: _without_timing(v) for k, v in value.items() if k != "timing_s"}
    if isinstance(value, list):
        return [_without_timing(v) for v in value]
    return value


# -- per-session records ----------------------------------------------------------------------
def test_every_session_is_evaluated_in_order(cohort, results):
    assert [r["session"] for r in results] == [p.name for p in cohort]
    assert all(r["error"] is None for r in results)
    assert [r["group"] for r in results] == [
        "amputee-emg",
        "amputee-emg",
        "amputee-neural",
        "intact-semg",
    ]
    for r in results:
        ev = r["evaluation"]
        assert set(ev) >= {"lag_samples", "selected_channels", "split", "kf", "mkf", "okf"}
        assert r["n_selected"] == len(ev["selected_channels"]) == 48
        # The optimised filter beats the unmodified one on the objective it minimised.
        kf = ev["kf"]["intended_rmse"] + ev["kf"]["unintended_rmse"]
        okf = ev["okf"]["intended_rmse"] + ev["okf"]["unintended_rmse"]
        assert okf < kf


def test_neural_channel_count_matches_the_selection(cohort, results):
    for path, r in zip(cohort, results):
        kinds = np.asarray(load_session(path).channel_kinds)
        selected = r["evaluation"]["selected_channels"]
        assert r["n_neural_selected"] == int(np.sum(kinds[selected] == "neural"))
    by_group = {r["group"]: r for r in results}
    assert by_group["intact-semg"]["n_neural_selected"] == 0  # no neural channels at all

    # Useful neural recordings: a neural-only decoder works for the S7-like participant and
    # not for the S6-like ones, whose arrays are nearly silent.
    def neural_only(r: dict) -> float:
        return r["sources"]["neural"]["intended_rmse"] + r["sources"]["neural"]["unintended_rmse"]

    emg_group = [neural_only(r) for r in results if r["group"] == "amputee-emg"]
    assert neural_only(by_group["amputee-neural"]) < 0.8 * min(emg_group)


def test_sources_skip_an_absent_kind_and_reuse_the_combined_decoder(results):
    for r in results:
        sources = r["sources"]
        combined = {m: r["evaluation"]["mkf"][m] for m in ("intended_rmse", "unintended_rmse")}
        assert sources["combined"] == combined
        if r["group"] == "intact-semg":
            assert sources["neural"] is None
            assert sources["emg"] == combined  # EMG only is the whole session
        else:
            assert sources["neural"] is not None and sources["emg"] is not None
            assert sources["emg"] != combined
    neural = next(r for r in results if r["group"] == "amputee-neural")["sources"]
    emg = next(r for r in results if r["group"] == "amputee-emg")["sources"]
    # Neural recordings carry information for amputee-neural, not for amputee-emg (Fig. 4).
    assert neural["neural"]["intended_rmse"] < emg["neural"]["intended_rmse"]


def test_channel_subsession_selects_columns_by_kind():
    session = simulate_session("amputee-neural", 0, **SHORT)
    neural = channel_subsession(session, "neural")
    kinds = np.asarray(session.channel_kinds)
    assert neural.n_channels == int(np.sum(kinds == "neural"))
    assert set(neural.channel_kinds) == {"neural"}
    np.testing.assert_array_equal(neural.features, session.features[:, kinds == "neural"])
    assert channel_subsession(simulate_session("intact-semg", 0, **SHORT), "neural") is None


def test_a_bad_file_is_recorded_not_fatal(tmp_path, results):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip file")
    records = run_study([bad], executor="thread", workers=1)
    assert records[0]["session"] == "broken.npz"
    assert records[0]["error"].startswith("SessionError: broken.npz: not a .npz")
    with pytest.raises(StudyError, match="no session could be evaluated"):
        summarize_study(records)
    # Beside good sessions it is listed as failed and left out of the statistics.
    good = results[-1:]
    summary = summarize_study(records + good)
    assert summary["n_sessions"] == 2 and summary["n_evaluated"] == 1
    assert summary["failed"] == [{"session": "broken.npz", "error": records[0]["error"]}]
    rows = session_rows(records + good)
    assert rows[0] == {"session": "broken.npz", "error": records[0]["error"]}


def test_executor_specs_are_checked():
    with pytest.raises(StudyError, match="unknown 'gpu'"), open_executor("gpu"):
        pass
    with pytest.raises(StudyError, match="scheduler address"), open_executor("dask:"):
        pass
    with pytest.raises(StudyError, match="workers"), open_executor("process", workers=0):
        pass
    with pytest.raises(StudyError, match="no sessions"):
        run_study([])


def test_dask_cluster_gives_the_process_pool_results(cohort, results):
    distributed = pytest.importorskip("distributed")
    calls = []
    with distributed.LocalCluster(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as cluster:
        on_dask = run_study(
            cohort[1:3],  # two sessions keep it quick; the in-process worker shares the GIL
            executor=f"dask:{cluster.scheduler_address}",
            progress=lambda done, total, name: calls.append((done, total)),
        )
    assert calls == [(0, 2), (1, 2), (2, 2)]
    # Bit for bit: both run BLAS single-threaded (OpenBLAS sums in another order with more
    # threads, and the optimiser's path would drift).
    assert _without_timing(on_dask) == _without_timing(results[1:3])


# -- summary ----------------------------------------------------------------------------------
def test_summary_statistics_follow_the_records(results, summary):
    assert summary["n_sessions"] == summary["n_evaluated"] == 4 and summary["failed"] == []
    assert list(summary["groups"]) == ["amputee-emg", "amputee-neural", "intact-semg"]
    emg = [r for r in results if r["group"] == "amputee-emg"]
    block = summary["groups"]["amputee-emg"]
    kf = [r["evaluation"]["kf"]["unintended_rmse"] for r in emg]
    okf = [r["evaluation"]["okf"]["unintended_rmse"] for r in emg]
    assert block["filters"]["unintended_rmse"]["describe"]["kf"]["median"] == pytest.approx(
        float(np.median(kf))
    )
    assert block["changes_pct"]["kf_to_okf"]["unintended_rmse"] == pytest.approx(
        100 * (np.median(okf) - np.median(kf)) / np.median(kf)
    )
    cohort = summary["cohort"]
    all_kf = [r["evaluation"]["kf"]["intended_rmse"] for r in results]
    all_okf = [r["evaluation"]["okf"]["intended_rmse"] for r in results]
    assert cohort["changes_pct"]["kf_to_okf"]["intended_rmse"] == pytest.approx(
        stats.median_change(all_kf, all_okf)
    )
    # Fig. 7: the optimal thresholds, pooled over DOFs, directions and sessions.
    pooled = [
        t
        for r in emg
        for dof_t, dof_g in zip(
            r["evaluation"]["okf"]["thresholds"], r["evaluation"]["okf"]["gains"]
        )
        for t, g in zip(dof_t, dof_g)
        if g > 0
    ]
    thresholds = block["parameters"]["thresholds"]
    assert thresholds["describe"]["n"] == len(pooled)
    assert thresholds["signed_rank"]["p_value"] == pytest.approx(
        stats.signed_rank(pooled, 0.0, alternative="greater").p_value
    )
    # Fig. 5 and Fig. 4 blocks exist per group; intact-semg has no neural source.
    assert not summary["groups"]["intact-semg"]["neural_selected"]["has_neural"]
    assert "neural" not in summary["groups"]["intact-semg"]["sources"]["intended_rmse"]["describe"]
    json.dumps(summary, allow_nan=False)  # strictly JSON


# -- report -----------------------------------------------------------------------------------
def test_report_writes_csv_json_figures_and_index(report, results):
    rows = list(csv.DictReader((report / "sessions.csv").open()))
    assert [row["session"] for row in rows] == [r["session"] for r in results]
    for row, r in zip(rows, results):
        assert float(row["okf_unintended_rmse"]) == pytest.approx(
            r["evaluation"]["okf"]["unintended_rmse"], rel=1e-5
        )
        assert int(row["n_neural_selected"]) == r["n_neural_selected"]
    assert rows[-1]["neural_mkf_intended_rmse"] == ""  # intact-semg: no neural channels
    summary = json.loads((report / "summary.json").read_text())
    assert summary["n_evaluated"] == 4
    for name in FIGURES:
        assert (report / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (report / "index.html").read_text()
    sources = re.findall(r"<img src='([^']+)'", page)
    assert sorted(sources) == sorted(FIGURES)
    assert "http://" not in page and "https://" not in page  # self-contained
    assert "sessions.csv" in page and "summary.json" in page


def test_progress_bar_writes_lines_to_a_log(tmp_path):
    log = tmp_path / "log.txt"
    with log.open("w") as stream:
        bar = ProgressBar(stream=stream, width=10)
        for done in range(21):
            bar(done, 20, f"s{done}.npz")
    lines = log.read_text().splitlines()
    assert lines[0].startswith("[..........]  0/20 sessions")
    assert lines[-1].startswith("[##########] 20/20 sessions") and lines[-1].endswith("s20.npz")
    assert len(lines) == 11  # not a tty: one line per 10 %


@pytest.mark.browser
def test_index_shows_every_figure_in_chromium(report):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} not installed (apt-get install -y chromium)")
    playwright = pytest.importorskip("playwright.sync_api")
    with playwright.sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            page = browser.new_page()
            page.goto((report / "index.html").as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate(
                "Array.from(document.images).map(i => "
                "({src: i.getAttribute('src'), complete: i.complete, width: i.naturalWidth}))"
            )
        finally:
            browser.close()
    assert sorted(i["src"] for i in images) == sorted(FIGURES)
    assert all(i["complete"] and i["width"] > 0 for i in images), images


# -- CLI --------------------------------------------------------------------------------------
def test_cli_simulates_a_cohort_and_studies_it(tmp_path, capsys):
    sessions, out = tmp_path / "cohort", tmp_path / "report"
    argv = ["simulate", "--cohort", "amputee-neural:1,intact-semg:1", "--trials", "2"]
    assert main([*argv, "--hold", "2", str(sessions)]) == 0
    assert sorted(p.name for p in sessions.glob("*.npz")) == [
        "amputee-neural-000.npz",
        "intact-semg-000.npz",
    ]
    assert "wrote 2 sessions" in capsys.readouterr().out
    assert main(["study", str(sessions), "--out", str(out), "--workers", "2"]) == 0
    captured = capsys.readouterr()
    assert "studied 2 of 2 sessions" in captured.out
    assert re.search(
        r"whole cohort \(n = 2\): median RMSE .*KF -> OKF intended [+-]\d+ %", captured.out
    )
    assert "2/2 sessions" in captured.err  # the progress bar
    for name in ("sessions.csv", "summary.json", "index.html", *FIGURES):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["protocol"] == "paper" and summary["n_evaluated"] == 2
    assert not math.isnan(summary["settings"]["wall_time_s"])


def test_cli_study_errors_are_clear(tmp_path, capsys):
    assert main(["study", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert main(["study", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "no session files" in capsys.readouterr().err
    assert main(["simulate", "--cohort", "amputee-emg:1", str(tmp_path / "x.npz")]) == 2
    assert "directory" in capsys.readouterr().err
