"""handtune.evaluate.stats: the paper's statistics equal scipy.stats on fixed data; the
Dunn–Šidák correction and the outlier rule by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from handtune.evaluate import stats

# Fixed samples (three "filters" over eight sessions), with ties and one clear outlier in B.
A = [0.31, 0.28, 0.35, 0.30, 0.29, 0.33, 0.30, 0.36]
B = [0.22, 0.25, 0.21, 0.24, 0.23, 0.26, 0.22, 0.90]  # 0.90 is > Q3 + 1.5 IQR
C = [0.30, 0.27, 0.34, 0.31, 0.28, 0.32, 0.29, 0.35]


def test_outliers_follow_the_1_5_iqr_rule():
    # Q1 = 2, Q3 = 4 (linear interpolation), IQR = 2: keep [-1, 7].
    x = [1.0, 2.0, 3.0, 4.0, 100.0]
    assert stats.outlier_mask(x).tolist() == [True, True, True, True, False]
    assert stats.remove_outliers(x).tolist() == [1.0, 2.0, 3.0, 4.0]
    # Exactly on the fence is kept; missing values (None / NaN) are dropped.
    assert stats.remove_outliers([1.0, 2.0, 3.0, 4.0, 7.0, None, float("nan")]).tolist() == [
        1.0,
        2.0,
        3.0,
        4.0,
        7.0,
    ]
    assert 0.90 not in stats.remove_outliers(B)
    assert len(stats.remove_outliers(A)) == len(A)


def test_describe_and_median_change_by_hand():
    d = stats.describe([1.0, 2.0, 3.0, 4.0, 100.0, None])
    assert d == {"n": 5, "median": 3.0, "q1": 2.0, "q3": 4.0, "iqr": 2.0, "min": 1.0, "max": 100.0}
    assert stats.describe([])["median"] is None
    # Median 0.30 -> 0.12 is a 60 % reduction.
    assert stats.median_change([0.2, 0.3, 0.4], [0.1, 0.12, 0.5]) == pytest.approx(-60.0)
    assert stats.median_change([0.0, 0.0], [0.1]) is None
    assert stats.median_change([], [0.1]) is None


def test_sidak_by_hand():
    # 1 - (1 - 0.02)^3 = 1 - 0.941192
    assert stats.sidak_p(0.02, 3) == pytest.approx(0.058808, abs=1e-12)
    # 1 - 0.95^(1/3)
    assert stats.sidak_alpha(0.05, 3) == pytest.approx(0.0169524275, abs=1e-9)
    assert stats.sidak_p(0.3, 1) == pytest.approx(0.3)
    assert stats.sidak_p(1.0, 3) == 1.0
    assert math.isnan(stats.sidak_p(math.nan, 3))
    # The two forms agree: p < alpha_adj exactly when p_adj < alpha.
    for p in (0.001, 0.0169, 0.017, 0.03):
        assert (p < stats.sidak_alpha(0.05, 3)) == (stats.sidak_p(p, 3) < 0.05)
    # Tiny p-values keep their precision (m p to first order).
    assert stats.sidak_p(1e-17, 3) == pytest.approx(3e-17, rel=1e-9)
    with pytest.raises(ValueError, match="m: expected"):
        stats.sidak_p(0.1, 0)


def test_kruskal_wallis_equals_scipy():
    got = stats.kruskal_wallis({"a": A, "b": B, "c": C}, outliers=False)
    want = sps.kruskal(A, B, C)
    assert got.statistic == pytest.approx(want.statistic, rel=1e-12)
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)
    assert got.n == (8, 8, 8)
    # With outlier removal the test runs on the kept values.
    got = stats.kruskal_wallis({"a": A, "b": B, "c": C})
    want = sps.kruskal(A, [v for v in B if v != 0.90], C)
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)
    assert got.n == (8, 7, 8)


def test_rank_sum_equals_scipy():
    got = stats.rank_sum(A, B, outliers=False)
    want = sps.mannwhitneyu(A, B, alternative="two-sided", method="auto")
    assert got.statistic == pytest.approx(want.statistic)
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)
    # Large samples with ties: the tie-corrected normal approximation.
    rng = np.random.default_rng(0)
    x, y = np.round(rng.normal(0, 1, 60), 1), np.round(rng.normal(0.4, 1, 70), 1)
    got = stats.rank_sum(x, y, outliers=False)
    want = sps.mannwhitneyu(x, y, alternative="two-sided")
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)


def test_pairwise_rank_sum_is_sidak_adjusted_for_three_pairs():
    comparison = stats.compare({"a": A, "b": B, "c": C})
    assert [(p.a, p.b) for p in comparison.pairs] == [("a", "b"), ("a", "c"), ("b", "c")]
    b_kept = [v for v in B if v != 0.90]
    raw = {
        ("a", "b"): sps.mannwhitneyu(A, b_kept).pvalue,
        ("a", "c"): sps.mannwhitneyu(A, C).pvalue,
        ("b", "c"): sps.mannwhitneyu(b_kept, C).pvalue,
    }
    for pair in comparison.pairs:
        p = raw[(pair.a, pair.b)]
        assert pair.test.p_value == pytest.approx(p, rel=1e-12)
        assert pair.p_adjusted == pytest.approx(1 - (1 - p) ** 3, rel=1e-9)
    # B differs from A and C; A and C do not differ.
    assert comparison.kruskal.significant()
    assert comparison.pair_significant("a", "b") and comparison.pair_significant("c", "b")
    assert not comparison.pair_significant("a", "c")
    data = comparison.to_dict()
    assert [p["significant"] for p in data["pairs"]] == [True, False, True]


def test_pairs_are_not_significant_without_a_significant_kruskal_wallis():
    same = stats.compare({"a": A, "c": C, "d": [v + 0.001 for v in A]})
    assert not same.kruskal.significant()
    assert not any(same.pair_significant(p.a, p.b) for p in same.pairs)


def test_signed_rank_equals_scipy():
    thresholds = [0.12, 0.05, 0.18, 0.0, 0.09, 0.15, 0.11, 0.07, 0.2, 0.14]
    got = stats.signed_rank(thresholds, 0.0, alternative="greater", outliers=False)
    want = sps.wilcoxon(thresholds, alternative="greater")
    assert got.statistic == pytest.approx(want.statistic)
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)
    gains = [1.1, 1.3, 0.95, 1.2, 1.25, 1.05, 1.4, 1.15]
    got = stats.signed_rank(gains, 1.0, outliers=False)
    want = sps.wilcoxon(np.asarray(gains) - 1.0)
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)


def test_friedman_equals_scipy_and_drops_outlier_blocks():
    got = stats.friedman({"a": A, "b": B, "c": C}, outliers=False)
    want = sps.friedmanchisquare(A, B, C)
    assert got.statistic == pytest.approx(want.statistic, rel=1e-12)
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)
    # Outlier removal drops B's last session from every sample, keeping the pairing.
    got = stats.friedman({"a": A, "b": B, "c": C})
    want = sps.friedmanchisquare(A[:-1], B[:-1], C[:-1])
    assert got.p_value == pytest.approx(want.pvalue, rel=1e-12)
    assert got.n == (7, 7, 7)
    with pytest.raises(ValueError, match="paired"):
        stats.friedman({"a": A, "b": B[:5], "c": C})


def test_degenerate_input_gives_nan_with_a_note_not_a_warning():
    # pytest turns warnings into errors: none of these may warn.
    assert "equal" in stats.kruskal_wallis({"a": [1.0, 1.0], "b": [1.0, 1.0]}).note
    assert "two" in stats.kruskal_wallis({"a": [1.0, 2.0], "b": []}).note
    assert math.isnan(stats.rank_sum([], [1.0]).p_value)
    result = stats.signed_rank([0.0, 0.0, 0.0], 0.0)
    assert math.isnan(result.p_value) and "reference" in result.note
    assert result.to_dict()["p_value"] is None
    assert "three" in stats.friedman({"a": A, "b": B}).note
    assert "block" in stats.friedman({"a": [1.0, 2.0], "b": [1.0, 2.0], "c": [1.0, 2.0]}).note
    with pytest.raises(ValueError, match="finite"):
        stats.kruskal_wallis({"a": [1.0, math.inf], "b": [1.0, 2.0]})
