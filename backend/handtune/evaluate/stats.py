"""Statistics across sessions, as in the paper (George et al., sec. 2.9 and 2.10.3).

Outliers (more than 1.5 IQR beyond the quartiles) are removed before every inferential test;
three or more filters (or channel sets) are compared by a Kruskal–Wallis one-way ANOVA on
ranks, followed by pairwise Wilcoxon rank-sum tests with the Dunn–Šidák correction; a
parameter's median is tested against a reference value (threshold 0, gain 1) by the Wilcoxon
signed-rank test; paired samples (every filter on the same sessions) by Friedman's test.

Every test is a thin wrapper of ``scipy.stats``. Degenerate input (too few values, all values
equal) gives a :class:`TestResult` whose p-value is NaN and whose ``note`` says why, rather
than a warning or an exception, so one degenerate group never stops a study's report.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats as _scipy

OUTLIER_WHISKER = 1.5
ALPHA = 0.05


@dataclasses.dataclass(frozen=True)
class TestResult:
    """One test's outcome.

    Attributes:
        test: the test's name, e.g. ``"kruskal"``.
        statistic: the test statistic (H, U, W or chi-square; NaN when not computed).
        p_value: two-sided unless ``alternative`` says otherwise; NaN when not computed.
        n: sample size of each group, after outlier removal.
        alternative: ``"two-sided"``, ``"greater"`` or ``"less"``.
        note: why the test could not be computed, else ``""``.
    """

    __test__ = False  # not a pytest class

    test: str
    statistic: float
    p_value: float
    n: tuple[int, ...]
    alternative: str = "two-sided"
    note: str = ""

    def significant(self, alpha: float = ALPHA) -> bool:
        return bool(self.p_value < alpha)  # NaN compares False

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: NaN becomes None."""
        return {
            "test": self.test,
            "statistic": _json_float(self.statistic),
            "p_value": _json_float(self.p_value),
            "n": list(self.n),
            "alternative": self.alternative,
            "note": self.note,
        }


@dataclasses.dataclass(frozen=True)
class PairResult:
    """A pairwise rank-sum test with its Dunn–Šidák adjusted p-value."""

    a: str
    b: str
    test: TestResult
    p_adjusted: float

    def significant(self, alpha: float = ALPHA) -> bool:
        return bool(self.p_adjusted < alpha)

    def to_dict(self) -> dict[str, Any]:
        return {
            "a": self.a,
            "b": self.b,
            **self.test.to_dict(),
            "p_adjusted": _json_float(self.p_adjusted),
        }


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Kruskal–Wallis over all groups, then every pair by rank sum (Dunn–Šidák adjusted).

    The paper only ran the pairwise tests when the Kruskal–Wallis test was significant;
    ``pairs`` are always computed (they are cheap and worth seeing), and
    :meth:`pair_significant` applies the paper's rule.
    """

    kruskal: TestResult
    pairs: tuple[PairResult, ...]
    alpha: float = ALPHA

    def pair_significant(self, a: str, b: str, alpha: float | None = None) -> bool:
        alpha = self.alpha if alpha is None else alpha
        if not self.kruskal.significant(alpha):
            return False
        for pair in self.pairs:
            if {pair.a, pair.b} == {a, b}:
                return pair.significant(alpha)
        raise KeyError(f"no pair ({a!r}, {b!r}) in this comparison")

    def to_dict(self) -> dict[str, Any]:
        return {
            "alpha": self.alpha,
            "kruskal": self.kruskal.to_dict(),
            "pairs": [
                {**pair.to_dict(), "significant": self.pair_significant(pair.a, pair.b)}
                for pair in self.pairs
            ],
        }


# -- descriptive ------------------------------------------------------------------------------
def _floats(x: Any) -> np.ndarray:
    """x flattened to float64 with None as NaN (a missing figure, e.g. a DOF never intended);
    inf is an error (an RMSE is never infinite: something upstream broke)."""
    array = np.array(
        [np.nan if v is None else float(v) for v in np.ravel(np.asarray(x, dtype=object))],
        dtype=np.float64,
    )
    if np.any(np.isinf(array)):
        raise ValueError("values must be finite (got inf)")
    return array


def _values(x: Any) -> np.ndarray:
    """1-D values of x, missing ones (None, NaN) dropped."""
    array = _floats(x)
    return array[~np.isnan(array)]


def outlier_mask(x: Any, whisker: float = OUTLIER_WHISKER) -> np.ndarray:
    """(n,) bool, True where x is *kept*: within [Q1 - w IQR, Q3 + w IQR] and not NaN.

    Quartiles by linear interpolation (``np.percentile``'s default, the same as matplotlib's
    box plots, so a figure's outlier markers are exactly the values the tests drop).
    """
    array = _floats(x)
    finite = ~np.isnan(array)
    if not finite.any():
        return finite
    q1, q3 = np.percentile(array[finite], [25, 75])
    iqr = q3 - q1
    with np.errstate(invalid="ignore"):
        return finite & (array >= q1 - whisker * iqr) & (array <= q3 + whisker * iqr)


def remove_outliers(x: Any, whisker: float = OUTLIER_WHISKER) -> np.ndarray:
    """The values of x (NaN dropped) within ``whisker`` IQRs of the quartiles (paper, 2.10.3)."""
    array = _floats(x)
    return array[outlier_mask(array, whisker)]


def describe(x: Any) -> dict[str, Any]:
    """Median, quartiles, IQR, min, max and n of x (NaN dropped; outliers kept); JSON-safe."""
    array = _values(x)
    if len(array) == 0:
        return {
            "n": 0,
            "median": None,
            "q1": None,
            "q3": None,
            "iqr": None,
            "min": None,
            "max": None,
        }
    q1, median, q3 = np.percentile(array, [25, 50, 75])
    return {
        "n": len(array),
        "median": float(median),
        "q1": float(q1),
        "q3": float(q3),
        "iqr": float(q3 - q1),
        "min": float(array.min()),
        "max": float(array.max()),
    }


def median_change(before: Any, after: Any) -> float | None:
    """Relative change of the median, in percent: 100 (median(after) - median(before)) /
    median(before), as the paper reports it ("reduced the median RMSE by 63 %" = -63).
    None when either sample is empty or the median before is 0."""
    b, a = _values(before), _values(after)
    if len(b) == 0 or len(a) == 0:
        return None
    mb = float(np.median(b))
    if mb == 0.0:
        return None
    return 100.0 * (float(np.median(a)) - mb) / mb


# -- corrections ------------------------------------------------------------------------------
def sidak_alpha(alpha: float, m: int) -> float:
    """Per-comparison significance level for m comparisons: 1 - (1 - alpha)^(1/m)."""
    _check_m(m)
    return 1.0 - (1.0 - alpha) ** (1.0 / m)


def sidak_p(p: float, m: int) -> float:
    """Dunn–Šidák adjusted p-value for one of m comparisons: 1 - (1 - p)^m (NaN stays NaN).

    ``sidak_p(p, m) < alpha`` exactly when ``p < sidak_alpha(alpha, m)``. Computed with
    ``-expm1(m log1p(-p))`` so tiny p-values keep their precision.
    """
    _check_m(m)
    if math.isnan(p):
        return math.nan
    if p >= 1.0:
        return 1.0
    return float(-math.expm1(m * math.log1p(-p)))


def _check_m(m: int) -> None:
    if int(m) != m or m < 1:
        raise ValueError(f"m: expected a positive number of comparisons, got {m!r}")


# -- tests ------------------------------------------------------------------------------------
def _not_computed(test: str, n: Sequence[int], note: str, alternative: str = "two-sided"):
    return TestResult(test, math.nan, math.nan, tuple(int(k) for k in n), alternative, note)


def _prepare(samples: Mapping[str, Any], outliers: bool) -> dict[str, np.ndarray]:
    if outliers:
        return {name: remove_outliers(x) for name, x in samples.items()}
    return {name: _values(x) for name, x in samples.items()}


def kruskal_wallis(samples: Mapping[str, Any], *, outliers: bool = True) -> TestResult:
    """Kruskal–Wallis H test over two or more independent samples (``scipy.stats.kruskal``).

    Args:
        samples: name -> 1-D values; empty samples are left out.
        outliers: remove outliers from each sample first (the paper did).
    """
    groups = [x for x in _prepare(samples, outliers).values() if len(x) > 0]
    n = [len(x) for x in groups]
    if len(groups) < 2:
        return _not_computed("kruskal", n, "fewer than two non-empty samples")
    if np.ptp(np.concatenate(groups)) == 0.0:
        return _not_computed("kruskal", n, "all values are equal")
    result = _scipy.kruskal(*groups)
    return TestResult("kruskal", float(result.statistic), float(result.pvalue), tuple(n))


def rank_sum(
    x: Any, y: Any, *, outliers: bool = True, alternative: str = "two-sided"
) -> TestResult:
    """Wilcoxon rank-sum test of two independent samples (``scipy.stats.mannwhitneyu``,
    the same test as MATLAB's ``ranksum``: exact for small samples without ties, the
    tie-corrected normal approximation otherwise). The statistic is U of x."""
    x, y = (remove_outliers(v) if outliers else _values(v) for v in (x, y))
    n = (len(x), len(y))
    if min(n) == 0:
        return _not_computed("rank_sum", n, "an empty sample", alternative)
    if np.ptp(np.concatenate([x, y])) == 0.0:
        return _not_computed("rank_sum", n, "all values are equal", alternative)
    result = _scipy.mannwhitneyu(x, y, alternative=alternative, method="auto")
    return TestResult("rank_sum", float(result.statistic), float(result.pvalue), n, alternative)


def pairwise_rank_sum(
    samples: Mapping[str, Any], *, outliers: bool = True
) -> tuple[PairResult, ...]:
    """Every pair of samples by rank sum, each p-value Dunn–Šidák adjusted for the number of
    pairs actually tested. Pairs are in the order of ``itertools.combinations``."""
    names = [name for name, x in samples.items() if len(_values(x)) > 0]
    pairs = list(itertools.combinations(names, 2))
    tests = [rank_sum(samples[a], samples[b], outliers=outliers) for a, b in pairs]
    m = max(1, sum(not math.isnan(t.p_value) for t in tests))
    return tuple(PairResult(a, b, t, sidak_p(t.p_value, m)) for (a, b), t in zip(pairs, tests))


def compare(
    samples: Mapping[str, Any], *, alpha: float = ALPHA, outliers: bool = True
) -> Comparison:
    """The paper's comparison of filters (or channel sets): Kruskal–Wallis, then pairwise rank
    sums with the Dunn–Šidák correction."""
    return Comparison(
        kruskal=kruskal_wallis(samples, outliers=outliers),
        pairs=pairwise_rank_sum(samples, outliers=outliers),
        alpha=alpha,
    )


def signed_rank(
    x: Any, reference: float = 0.0, *, alternative: str = "two-sided", outliers: bool = True
) -> TestResult:
    """Wilcoxon signed-rank test of x - reference (``scipy.stats.wilcoxon``; zero
    differences dropped, scipy's default). E.g. thresholds against 0, gains against 1."""
    values = remove_outliers(x) if outliers else _values(x)
    diff = values - reference
    nonzero = int(np.count_nonzero(diff))
    if nonzero == 0:
        return _not_computed(
            "signed_rank",
            (len(values),),
            f"no value differs from the reference {reference:g}",
            alternative,
        )
    result = _scipy.wilcoxon(diff, alternative=alternative)
    return TestResult(
        "signed_rank", float(result.statistic), float(result.pvalue), (len(values),), alternative
    )


def friedman(samples: Mapping[str, Any], *, outliers: bool = True) -> TestResult:
    """Friedman's test of three or more paired samples (``scipy.stats.friedmanchisquare``).

    Args:
        samples: name -> (n,) values, the same n blocks (sessions) in the same order.
        outliers: drop every block in which any sample's value is an outlier of that sample
            (pairing must survive outlier removal) or missing.
    """
    names = list(samples)
    columns = [_floats(samples[k]) for k in names]
    lengths = {len(c) for c in columns}
    if len(lengths) > 1:
        raise ValueError(f"friedman: samples must be paired (equal lengths), got {sorted(lengths)}")
    if len(columns) < 3:
        return _not_computed("friedman", [len(c) for c in columns], "fewer than three samples")
    keep = np.ones(lengths.pop(), dtype=bool)
    for column in columns:
        keep &= outlier_mask(column) if outliers else ~np.isnan(column)
    table = np.column_stack([c[keep] for c in columns])
    n = (int(keep.sum()),) * len(columns)
    if table.shape[0] < 2:
        return _not_computed("friedman", n, "fewer than two complete blocks")
    # Every block tied across samples makes the statistic 0/0.
    if np.all(np.ptp(table, axis=1) == 0.0):
        return _not_computed("friedman", n, "no block has differing values")
    result = _scipy.friedmanchisquare(*table.T)
    return TestResult("friedman", float(result.statistic), float(result.pvalue), n)


def _json_float(value: float) -> float | None:
    return None if value is None or math.isnan(value) else float(value)
