"""Small-study statistics against hand-computed examples and scipy (sharedenv/stats.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from sharedenv.study.stats import TestResult, holm, mann_whitney, mcnemar_exact, paired_wilcoxon, with_holm


def brute_force_signed_rank_p(d: np.ndarray) -> float:
    """Two-sided exact p by enumerating all 2^n sign assignments of the mid-ranks."""
    d = d[d != 0]
    ranks = sps.rankdata(np.abs(d))
    w = ranks[d > 0].sum()
    sums = np.array([sum(r for r, s in zip(ranks, signs, strict=True) if s)
                     for signs in itertools.product([0, 1], repeat=len(d))])
    lower = np.mean(sums <= w + 1e-9)
    upper = np.mean(sums >= w - 1e-9)
    return min(1.0, 2 * min(lower, upper))


def test_wilcoxon_all_one_sign_eight_drivers() -> None:
    res = paired_wilcoxon([0.0] * 8, [1, 2, 3, 4, 5, 6, 7, 8])
    assert res.p_value == pytest.approx(2 / 256)
    assert res.effect_size == 1.0 and res.statistic == 36.0 and res.n == 8
    assert paired_wilcoxon([1, 2, 3, 4, 5, 6, 7, 8], [0.0] * 8).effect_size == -1.0


def test_wilcoxon_matches_scipy_exact_untied() -> None:
    a = np.array([3.1, 2.0, 5.5, 4.2, 1.0, 6.3, 2.7, 3.9])
    b = a + np.array([0.5, -0.25, 1.5, 2.0, -1.25, 0.75, 1.75, 3.0])
    res = paired_wilcoxon(a, b)
    ref = sps.wilcoxon(b - a, method="exact")
    assert res.p_value == pytest.approx(ref.pvalue, rel=1e-12)
    # W+ = ranks of the positive |d|: |d| ranks 0.25:1 0.5:2 0.75:3 1.25:4 1.5:5 1.75:6 2:7 3:8 -> W- = 1 + 4
    assert res.statistic == 31.0
    assert res.effect_size == pytest.approx((31 - 5) / 36)


def test_wilcoxon_exact_with_ties_and_zeros() -> None:
    d = np.array([1.0, 1.0, 2.0, -2.0, 3.0, 0.0, -0.5])
    res = paired_wilcoxon(np.zeros(7), d)
    assert res.n == 6 and "1 zero difference(s) dropped" in res.note
    assert res.p_value == pytest.approx(brute_force_signed_rank_p(d), rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(-4, 4), min_size=2, max_size=9))
def test_wilcoxon_property_brute_force(values: list[int]) -> None:
    d = np.array(values, dtype=float)
    res = paired_wilcoxon(np.zeros(len(d)), d)
    if np.all(d == 0):
        assert res.p_value == 1.0
    else:
        assert res.p_value == pytest.approx(brute_force_signed_rank_p(d), rel=1e-9)
        assert -1.0 <= res.effect_size <= 1.0


def test_wilcoxon_degenerate() -> None:
    zero = paired_wilcoxon([1, 2, 3], [1, 2, 3])
    assert zero.p_value == 1.0 and zero.effect_size == 0.0 and "all differences zero" in zero.note
    one = paired_wilcoxon([1.0], [2.0])
    assert one.p_value is None and "fewer than 2" in one.note
    dropped = paired_wilcoxon([1.0, None, math.inf, 2.0], [2.0, 3.0, math.inf, 4.0])  # type: ignore[list-item]
    assert dropped.n == 2 and "2 undefined value(s) dropped" in dropped.note
    assert paired_wilcoxon([1.0, 1.0], [math.inf, 2.0]).effect_size == 1.0  # inf ranks highest
    with pytest.raises(ValueError, match="length"):
        paired_wilcoxon([1, 2], [1, 2, 3])


def test_mann_whitney_hand_and_scipy() -> None:
    res = mann_whitney([1, 2, 3], [4, 5, 6])
    assert res.statistic == 0.0 and res.effect_size == 1.0
    assert res.p_value == pytest.approx(2 / 20)  # exact: 1 of C(6,3)=20 orderings per tail
    a = [0.1, 0.4, 0.35, 0.8, 0.05, 0.22, 0.5]
    b = [0.6, 0.3, 0.9, 0.75, 1.2, 0.45]
    res = mann_whitney(a, b)
    ref = sps.mannwhitneyu(a, b, alternative="two-sided")
    assert res.p_value == pytest.approx(ref.pvalue) and res.statistic == ref.statistic
    assert res.effect_size == pytest.approx(1 - 2 * ref.statistic / 42)


def test_mann_whitney_degenerate() -> None:
    assert mann_whitney([], [1.0]).p_value is None
    same = mann_whitney([2.0, 2.0], [2.0])
    assert same.p_value == 1.0 and same.effect_size == 0.0
    assert mann_whitney([None, 1.0, 2.0], [3.0]).n == 3  # type: ignore[list-item]


def test_mcnemar_exact() -> None:
    a = [True] * 6 + [False] * 2
    b = [False] * 8
    res = mcnemar_exact(a, b)
    assert res.p_value == pytest.approx(2 * 0.5**6) and res.effect_size == pytest.approx(-6 / 8)
    five = mcnemar_exact([True] * 5 + [False] * 3, [False] * 8)
    assert five.p_value == pytest.approx(0.0625)
    mixed = mcnemar_exact([True, True, True, False, False], [False, False, True, True, False])
    assert mixed.p_value == pytest.approx(min(1.0, 2 * sps.binom.cdf(1, 3, 0.5)))  # 2 vs 1 discordant -> 1.0
    assert mcnemar_exact([True, False], [True, False]).p_value == 1.0
    assert mcnemar_exact([True], [False]).p_value is None


def test_holm() -> None:
    adj = holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": None})
    assert adj == {"a": pytest.approx(0.03), "b": pytest.approx(0.06), "c": pytest.approx(0.06), "d": None}
    assert holm({"x": 0.6, "y": 0.7}) == {"x": 1.0, "y": 1.0}  # capped, then monotone
    res = with_holm({"k1": TestResult("wilcoxon", 8, 36.0, 0.0078125, 1.0),
                     "k2": TestResult("wilcoxon", 1, None, None, None)})
    assert res["k1"].p_holm == pytest.approx(0.0078125) and res["k2"].p_holm is None
    assert res["k1"].as_dict()["p_holm"] == pytest.approx(0.0078125)


def test_wilson_interval_known_values() -> None:
    from sharedenv.study.stats import wilson_interval

    # Brown, Cai & DasGupta (2001) / textbook values: 5 of 10 -> [0.2366, 0.7634]; 0 of 10 -> [0, 0.2775]
    assert wilson_interval(5, 10) == pytest.approx((0.236593, 0.763407), abs=1e-6)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.277533), abs=1e-6)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1.0 - 0.277533, abs=1e-6)
    assert wilson_interval(0, 0) is None
    with pytest.raises(ValueError, match="k = 11"):
        wilson_interval(11, 10)


def test_bootstrap_median_interval_deterministic_and_covers_the_median() -> None:
    from sharedenv.study.stats import bootstrap_median_interval

    x = [float(v) for v in range(1, 22)]
    lo, hi = bootstrap_median_interval(x)
    assert lo < 11.0 < hi and bootstrap_median_interval(x) == (lo, hi)
    assert bootstrap_median_interval([3.0]) == (3.0, 3.0)
    assert bootstrap_median_interval([]) is None and bootstrap_median_interval([None, math.nan]) is None
    lo_inf, hi_inf = bootstrap_median_interval([1.0, 2.0, math.inf, math.inf, math.inf])
    assert hi_inf == math.inf and lo_inf >= 1.0          # inf is a valid value, never NaN


def test_bootstrap_bounds_are_outward_order_statistics_of_the_resampled_medians() -> None:
    """The same resamples drawn by hand: the bounds are the floor/ceil order statistics (no interpolation, so
    an upper bound between two inf medians is inf, not nan)."""
    from sharedenv.study.stats import bootstrap_ci

    values = [1.0, 2.0, 3.0, math.inf, math.inf]
    v, lo, hi = bootstrap_ci(values, "median", 0.9, 400, np.random.default_rng(7))
    a = np.asarray(values)
    idx = np.random.default_rng(7).integers(0, len(a), size=(400, len(a)))
    boot = np.sort(np.sort(a[idx], axis=1)[:, 2])
    assert v == 3.0 and lo == boot[int(math.floor(0.05 * 399))] and hi == boot[int(math.ceil(0.95 * 399))]
    assert hi == math.inf
    m, mlo, mhi = bootstrap_ci([1.0, 2.0, 4.0, 8.0], "mean", 0.95, 300, np.random.default_rng(3))
    assert m == 3.75 and 1.0 <= mlo < m < mhi <= 8.0
