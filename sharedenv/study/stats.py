"""Statistics for small paired studies: exact Wilcoxon, Mann-Whitney U, McNemar, Holm.

Conventions. Infinite values (e.g. TTC = inf: never closing) are valid and rank above every finite value;
only undefined values (None, NaN) are dropped. Every two-sample function takes ``(a, b)`` = (reference
condition, compared condition), e.g. (baseline, shared); effect sizes are positive when ``b`` tends to be
larger. All p-values are two-sided.

* :func:`paired_wilcoxon` — per-driver paired test. Differences ``d = b - a``; pairs whose difference is
  undefined (None / NaN, or inf - inf) are dropped (counted in the note); zero differences are dropped
  (Wilcoxon's convention). The null distribution of W+ (sum of the mid-ranks of |d| with d > 0) is
  computed *exactly* by dynamic programming over the doubled mid-ranks, so it is exact with ties too (for
  untied data it equals scipy's ``method="exact"``); its cost grows as n³, so above ``EXACT_MAX_PAIRS`` (400)
  non-zero differences the normal approximation with the tie-corrected variance Σr²/4 and a continuity
  correction is used instead (named in the note; at n = 400 it differs from the exact p by ≈ 1e-3 or less).
  Effect size: matched-pairs rank-biserial correlation
  ``r = (W+ - W-) / (W+ + W-)`` in [-1, 1] (Kerby 2014). With 8 drivers the smallest reachable p is 2/2^8
  = 0.0078.
* :func:`mann_whitney` — event-level (independent samples) U test, scipy's ``mannwhitneyu`` (exact for
  small untied samples, normal approximation with tie correction otherwise). Effect size: rank-biserial
  ``r = P(b > a) - P(b < a) = 1 - 2·U_a / (n_a·n_b)``. None / NaN values are dropped.
* :func:`mcnemar_exact` — paired yes/no outcomes (e.g. crash per driver, or per common event seed in both
  conditions). Discordant counts ``n_ab`` (yes in a only) and ``n_ba`` (yes in b only); exact binomial
  test ``p = min(1, 2·Binom(min(n_ab, n_ba); n_ab + n_ba, 1/2))``. Effect: the difference of the
  yes-proportions ``(n_ba - n_ab) / n``.
* :func:`holm` — Holm's step-down adjustment across KPIs; entries without a p-value are left out and stay
  None.
* :func:`wilson` / :func:`wilson_interval` — Wilson score interval of a proportion k/n (Wilson 1927; Brown,
  Cai & DasGupta 2001 recommend it over the Wald interval for small n), scipy's
  ``binomtest(k, n).proportion_ci(method="wilson")``.
* :func:`bootstrap_ci` / :func:`bootstrap_median_interval` — percentile bootstrap interval of a median or a
  mean (Efron & Tibshirani 1993), scipy's ``bootstrap(method="percentile")`` drawing its resamples from the
  caller's seeded generator, so equal inputs give equal intervals; the bounds are the outward order statistics
  of the bootstrap distribution (numpy's "lower" / "higher" quantiles). inf values are valid (a median may be
  inf: the median of [x, inf] is inf, never nan). A single value gives the degenerate interval [x, x].

Degenerate inputs never raise: fewer than 2 usable pairs / an empty sample gives ``p_value = None`` and a
note; all differences zero (or all values equal, or no discordant pairs) gives ``p_value = 1.0``, effect 0
and a note.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["TestResult", "paired_wilcoxon", "mann_whitney", "mcnemar_exact", "holm", "with_holm", "wilson",
           "bootstrap_ci", "wilson_interval", "bootstrap_median_interval"]


def _sps() -> Any:
    """``scipy.stats``, imported on first use: the import costs ≈ 0.7-1.5 s, and the commands that import this
    module (every ``sharedenv study`` and ``sweep``, through the report) test nothing until their report."""
    from scipy import stats

    return stats


@dataclasses.dataclass(frozen=True)
class TestResult:
    """The result of one test (JSON-safe via :meth:`as_dict`)."""

    __test__ = False  # not a pytest test class

    test: str
    """"wilcoxon" | "mann_whitney" | "mcnemar"."""
    n: int
    """Usable pairs (Wilcoxon: non-zero differences; McNemar: pairs) or total sample size (Mann-Whitney)."""
    statistic: float | None
    """W+ (Wilcoxon), U of sample a (Mann-Whitney), min(n_ab, n_ba) (McNemar)."""
    p_value: float | None
    """Two-sided p; None when no test is possible (see ``note``)."""
    effect_size: float | None
    """Rank-biserial r (Wilcoxon, Mann-Whitney) or difference of proportions (McNemar); + means b larger."""
    note: str = ""
    """Why a result is degenerate, dropped values, the method used."""
    p_holm: float | None = None
    """Holm-adjusted p across the KPIs of one report (set by :func:`with_holm`)."""

    def as_dict(self) -> dict[str, Any]:
        """Plain dict; non-finite floats -> None."""
        def plain(v: Any) -> Any:
            if isinstance(v, float):
                return v if math.isfinite(v) else None
            return v

        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _finite_pairs(a: Sequence[float], b: Sequence[float]) -> tuple[np.ndarray, np.ndarray, int]:
    x = np.asarray([math.nan if v is None else v for v in a], dtype=float)
    y = np.asarray([math.nan if v is None else v for v in b], dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {len(x)} vs {len(y)}")
    with np.errstate(invalid="ignore"):
        ok = ~np.isnan(y - x)
    return x[ok], y[ok], int((~ok).sum())


def _finite(a: Sequence[float]) -> tuple[np.ndarray, int]:
    x = np.asarray([math.nan if v is None else v for v in a], dtype=float)
    ok = ~np.isnan(x)
    return x[ok], int((~ok).sum())


def _note(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


def _dropped(n: int) -> str:
    return f"{n} undefined value(s) dropped" if n else ""


EXACT_MAX_PAIRS = 400
"""Largest number of non-zero paired differences whose Wilcoxon p is computed exactly (O(n³) work)."""


def _signed_rank_normal_p(ranks: np.ndarray, w_plus: float) -> float:
    """Two-sided normal-approximation p of W+ (tie-corrected variance Σr²/4, continuity correction 0.5)."""
    mean = 0.5 * float(ranks.sum())
    sd = math.sqrt(float((ranks * ranks).sum()) / 4.0)
    z = max(abs(w_plus - mean) - 0.5, 0.0) / sd
    return min(1.0, 2.0 * float(_sps().norm.sf(z)))


def _signed_rank_exact_p(ranks2: np.ndarray, w2: int) -> float:
    """Two-sided exact p of W+ given doubled (integer) mid-ranks ``ranks2`` and the observed doubled W+."""
    total = int(ranks2.sum())
    prob = np.zeros(total + 1, dtype=float)
    prob[0] = 1.0
    for r in ranks2:  # each rank joins W+ with probability 1/2 under H0 (probabilities: no 2^n overflow)
        r = int(r)
        shifted = np.zeros_like(prob)
        shifted[r:] = prob[:total + 1 - r]
        prob = 0.5 * (prob + shifted)
    lower = float(prob[:w2 + 1].sum())
    upper = float(prob[w2:].sum())
    return min(1.0, 2.0 * min(lower, upper))


def paired_wilcoxon(a: Sequence[float], b: Sequence[float]) -> TestResult:
    """Exact two-sided Wilcoxon signed-rank test of ``b - a`` with the rank-biserial effect size."""
    x, y, dropped = _finite_pairs(a, b)
    d = y - x
    if len(d) < 2:
        return TestResult("wilcoxon", len(d), None, None, None,
                          _note("fewer than 2 pairs: no test", _dropped(dropped)))
    nz = d[d != 0.0]
    zeros = len(d) - len(nz)
    if len(nz) == 0:
        return TestResult("wilcoxon", 0, 0.0, 1.0, 0.0,
                          _note("all differences zero: p = 1", _dropped(dropped)))
    ranks = _sps().rankdata(np.abs(nz))
    ranks2 = np.rint(2.0 * ranks).astype(int)
    w_plus = float(ranks[nz > 0].sum())
    w_minus = float(ranks[nz < 0].sum())
    exact = len(nz) <= EXACT_MAX_PAIRS
    p = (_signed_rank_exact_p(ranks2, int(round(2.0 * w_plus))) if exact
         else _signed_rank_normal_p(ranks, w_plus))
    r = (w_plus - w_minus) / (w_plus + w_minus)
    method = "exact" if exact else f"normal approximation (n > {EXACT_MAX_PAIRS})"
    note = _note(method, f"{zeros} zero difference(s) dropped" if zeros else "", _dropped(dropped))
    return TestResult("wilcoxon", len(nz), w_plus, p, r, note)


def mann_whitney(a: Sequence[float], b: Sequence[float]) -> TestResult:
    """Two-sided Mann-Whitney U test (a vs b) with the rank-biserial effect size P(b>a) - P(b<a)."""
    x, dx = _finite(a)
    y, dy = _finite(b)
    n = len(x) + len(y)
    note = _dropped(dx + dy)
    if len(x) == 0 or len(y) == 0:
        return TestResult("mann_whitney", n, None, None, None, _note("an empty sample: no test", note))
    if np.all(np.concatenate([x, y]) == x[0]):
        return TestResult("mann_whitney", n, 0.5 * len(x) * len(y), 1.0, 0.0,
                          _note("all values equal: p = 1", note))
    res = _sps().mannwhitneyu(x, y, alternative="two-sided", method="auto")
    u_a = float(res.statistic)
    r = 1.0 - 2.0 * u_a / (len(x) * len(y))
    return TestResult("mann_whitney", n, u_a, float(res.pvalue), r, note)


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> TestResult:
    """Exact McNemar test on paired yes/no outcomes (a, b)."""
    x = np.asarray(a, dtype=bool)
    y = np.asarray(b, dtype=bool)
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {len(x)} vs {len(y)}")
    n = len(x)
    if n < 2:
        return TestResult("mcnemar", n, None, None, None, "fewer than 2 pairs: no test")
    n_ab = int((x & ~y).sum())
    n_ba = int((~x & y).sum())
    effect = (n_ba - n_ab) / n
    note = f"discordant: a only {n_ab}, b only {n_ba}"
    if n_ab + n_ba == 0:
        return TestResult("mcnemar", n, 0.0, 1.0, 0.0, "no discordant pairs: p = 1")
    p = min(1.0, 2.0 * float(_sps().binom.cdf(min(n_ab, n_ba), n_ab + n_ba, 0.5)))
    return TestResult("mcnemar", n, float(min(n_ab, n_ba)), p, effect, note)


def holm(p_values: Mapping[str, float | None]) -> dict[str, float | None]:
    """Holm step-down adjusted p-values (capped at 1, monotone); None entries stay None and do not count."""
    items = sorted(((p, k) for k, p in p_values.items() if p is not None), key=lambda t: (t[0], t[1]))
    m = len(items)
    out: dict[str, float | None] = {k: None for k in p_values}
    running = 0.0
    for i, (p, k) in enumerate(items):
        running = max(running, min(1.0, (m - i) * p))
        out[k] = running
    return out


def with_holm(results: Mapping[str, TestResult]) -> dict[str, TestResult]:
    """The same results with ``p_holm`` set, adjusting across all entries that have a p-value."""
    adj = holm({k: r.p_value for k, r in results.items()})
    return {k: dataclasses.replace(r, p_holm=adj[k]) for k, r in results.items()}


# ------------------------------------------------------------------------------------------- intervals

def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float | None, float | None, float | None]:
    """Proportion k/n and its Wilson score interval (scipy); (None, None, None) for n = 0."""
    if n == 0:
        return None, None, None
    ci = _sps().binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return k / n, (0.0 if k == 0 else float(ci.low)), (1.0 if k == n else float(ci.high))  # exact ends


def _median(samples: np.ndarray, axis: int = -1) -> np.ndarray:
    """Medians along ``axis`` that keep inf meaningful (the middle of [x, inf] is inf, never nan)."""
    s = np.sort(samples, axis=axis)
    n = s.shape[axis]
    lo, hi = np.take(s, (n - 1) // 2, axis=axis), np.take(s, n // 2, axis=axis)
    with np.errstate(invalid="ignore"):  # inf - inf in the branch np.where discards
        return np.where(lo == hi, lo, lo + 0.5 * (hi - lo))


def _mean(samples: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(samples, axis=axis)


def bootstrap_ci(values: Sequence[float], stat: str, confidence: float, resamples: int,
                 rng: np.random.Generator) -> tuple[float | None, float | None, float | None]:
    """``stat`` ("median" or "mean") of ``values`` with a percentile-bootstrap interval (scipy) drawn from
    ``rng``; None when empty, [x, x] for a single value."""
    a = np.asarray(values, dtype=float)
    if len(a) == 0:
        return None, None, None
    f = _median if stat == "median" else _mean
    v = float(f(a))
    if len(a) == 1:
        return v, v, v
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):  # scipy's own bounds/std error with inf
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", _sps().DegenerateDataWarning)
        res = _sps().bootstrap((a,), f, n_resamples=resamples, confidence_level=confidence, method="percentile",
                             vectorized=True, rng=rng)
    # the bounds are the outward order statistics of the bootstrap distribution: scipy's linear interpolation
    # between two inf resamples gives nan (an inf median is a valid TTC outcome)
    alpha = (1.0 - confidence) / 2.0
    boot = res.bootstrap_distribution
    lo = np.quantile(boot, alpha, method="lower")
    hi = np.quantile(boot, 1.0 - alpha, method="higher")
    return v, float(lo), float(hi)


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float] | None:
    """The Wilson score interval (low, high) of k/n (:func:`wilson`); None for n = 0."""
    if not 0 <= k <= max(n, 0):
        raise ValueError(f"wilson_interval: k = {k} must lie in [0, n = {n}]")
    _, lo, hi = wilson(k, n, confidence)
    return None if lo is None or hi is None else (lo, hi)


def bootstrap_median_interval(values: Sequence[float], confidence: float = 0.95, resamples: int = 2000,
                              seed: int = 0) -> tuple[float, float] | None:
    """Percentile-bootstrap interval (low, high) of the median (:func:`bootstrap_ci`) from a generator seeded
    with ``seed`` (equal inputs give equal intervals); None / NaN values dropped, None when nothing is left."""
    x, _ = _finite(values)
    _, lo, hi = bootstrap_ci(x.tolist(), "median", confidence, resamples, np.random.default_rng(seed))
    return None if lo is None or hi is None else (lo, hi)
