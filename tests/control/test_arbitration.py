"""sharedenv.control.arbitration: eq. (20)-(21), the fuzzy rule table, the simpful oracle, the paper's sequence."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.config import ConfigError, from_mapping, to_mapping
from sharedenv.control.arbitration import make_arbitration
from sharedenv.control.arbitration.base import DEFAULT_BOUNDS, Arbitration, ArbitrationContext, ArbitrationDecision
from sharedenv.control.arbitration.fuzzy import (
    FuzzyArbitration,
    FuzzyConfig,
    fuzzy_authority,
    fuzzy_config_from_mapping,
)
from sharedenv.control.arbitration.rules import RulesArbitration, RulesConfig, rules_bounds, stage_distances
from sharedenv.control.arbitration.simple import BaselineArbitration, BaselineConfig, FixedAuthority, ManualArbitration

N = 30
METHODS = ("sugeno", "mamdani")
INF = math.inf

# The design's rule table (README), written out independently of FuzzyConfig's defaults.
EXPECTED_TABLE = {
    ("Right", "DriftAway", "Far"): "Low",
    ("Right", "Stay", "Far"): "Medium",
    ("Right", "Return", "Far"): "Medium",
    ("Edge", "DriftAway", "Far"): "Low",
    ("Edge", "Stay", "Far"): "Low",
    ("Edge", "Return", "Far"): "Low",
    ("Left", "DriftAway", "Far"): "Low",
    ("Left", "Stay", "Far"): "Low",
    ("Left", "Return", "Far"): "Low",
    ("Right", "DriftAway", "Near"): "High",
    ("Right", "Stay", "Near"): "Medium",
    ("Right", "Return", "Near"): "Medium",
    ("Edge", "DriftAway", "Near"): "High",
    ("Edge", "Stay", "Near"): "High",
    ("Edge", "Return", "Near"): "Medium",
    ("Left", "DriftAway", "Near"): "High",
    ("Left", "Stay", "Near"): "High",
    ("Left", "Return", "Near"): "High",
}
# A point where each label's membership is 1 and every other label of the same input is 0.
PEAKS = {
    "Right": 0.0,
    "Edge": 1.75,
    "Left": 3.5,
    "DriftAway": 0.6,
    "Stay": 0.0,
    "Return": -0.6,
    "Far": 200.0,
    "Near": 20.0,
}


def ctx(
    e_y: float = 0.0,
    e_y_rate: float = 0.0,
    dtc: float = INF,
    torque: float = 0.0,
    t: float = 0.0,
    ego: np.ndarray | None = None,
    others: tuple[np.ndarray, ...] = (),
    horizon: int = N,
) -> ArbitrationContext:
    return ArbitrationContext(
        t=t,
        e_y=e_y,
        e_y_rate=e_y_rate,
        dtc_oncoming=dtc,
        rel_speed_oncoming=0.0,
        torque_driver=torque,
        ego_prediction=ego,
        others_prediction=others,
        horizon=horizon,
    )


def label_value(cfg: FuzzyConfig, label: str) -> float:
    """The crisp output of a single fully fired rule with output ``label``."""
    o = cfg.out_labels.index(label)
    if cfg.method == "sugeno":
        return cfg.out_singletons[o]
    grid = np.linspace(0.0, cfg.authority_max, cfg.grid_points)
    a, b, c, d = cfg.out_mf[o]
    mu = np.ones_like(grid)
    mu = np.minimum(mu, (grid - a) / (b - a)) if b > a else np.where(grid < a, 0.0, mu)
    mu = np.minimum(mu, (d - grid) / (d - c)) if d > c else np.where(grid > d, 0.0, mu)
    mu = np.clip(mu, 0.0, 1.0)
    return float((mu * grid).sum() / mu.sum())


# ----------------------------------------------------------------------------- evasive rules, eq. (20)-(21)


def _predictions(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego on the lane centre moving at 30 m/s; the motorcycle at the same s, laterally d(k) away."""
    s = 30.0 * 0.05 * np.arange(d.size)
    ego = np.column_stack([s, np.zeros_like(s)])
    moto = np.column_stack([s, d])
    return ego, moto


def test_eq20_21_per_stage_with_boundary_at_50m() -> None:
    d = np.full(N + 1, 80.0)
    d[3], d[4], d[5], d[6], d[7] = 50.0, 49.999999, 50.000001, 0.0, 49.0
    ego, moto = _predictions(d)
    assert np.array_equal(stage_distances(ego, (moto,)), d)
    dec = RulesArbitration().decide(ctx(ego=ego, others=(moto,)))
    expected_upper = np.full(N + 1, 1.5)
    expected_upper[[4, 6, 7]] = -1.25  # d(k) < 50 m; d = 50 m exactly keeps 1.5 m (eq. 20 "≥")
    assert np.array_equal(dec.ey_upper, expected_upper)
    assert np.array_equal(dec.ey_lower, np.full(N + 1, -1.5))
    assert dec.authority == 12.0 and dec.mode == "evade"  # eq. (21): min d < 50


def test_eq21_min_distance_exactly_50_is_safe() -> None:
    d = np.full(N + 1, 120.0)
    d[10] = 50.0
    ego, moto = _predictions(d)
    dec = RulesArbitration().decide(ctx(ego=ego, others=(moto,)))
    assert dec.authority == 3.0 and dec.mode == "assist"
    assert np.array_equal(dec.ey_upper, np.full(N + 1, 1.5))
    assert np.array_equal(dec.ey_lower, np.full(N + 1, -1.5))
    d[10] = np.nextafter(50.0, 0.0)
    ego, moto = _predictions(d)
    dec = RulesArbitration().decide(ctx(ego=ego, others=(moto,)))
    assert dec.authority == 12.0 and dec.mode == "evade" and dec.ey_upper[10] == -1.25
    assert np.count_nonzero(dec.ey_upper == -1.25) == 1


def test_rules_nearest_of_several_users_and_euclidean_distance() -> None:
    s = np.linspace(0.0, 45.0, N + 1)
    ego = np.column_stack([s, np.zeros(N + 1)])
    far = np.column_stack([s + 300.0, np.full(N + 1, 3.5)])
    near = np.column_stack([s + 40.0, np.full(N + 1, 30.0)])  # d = hypot(40, 30) = 50 exactly
    assert np.array_equal(stage_distances(ego, (far, near)), np.full(N + 1, 50.0))
    assert RulesArbitration().decide(ctx(ego=ego, others=(far, near))).authority == 3.0
    near2 = near.copy()
    near2[-1, 0] -= 1.0
    dec = RulesArbitration().decide(ctx(ego=ego, others=(far, near2)))
    assert dec.authority == 12.0 and dec.ey_upper[-1] == -1.25 and (dec.ey_upper[:-1] == 1.5).all()


def test_rules_return_to_assistance_without_risk() -> None:
    rules = RulesArbitration()
    for c in (
        ctx(),
        ctx(ego=_predictions(np.full(N + 1, 10.0))[0]),
        ctx(others=(_predictions(np.full(N + 1, 10.0))[1],)),
    ):
        dec = rules.decide(c)
        assert dec.authority == 3.0 and dec.mode == "assist"
        assert np.array_equal(dec.ey_upper, np.full(N + 1, 1.5))
        assert np.array_equal(dec.ey_lower, np.full(N + 1, -1.5))
    ego, moto = _predictions(np.linspace(80.0, 10.0, N + 1))
    assert rules.decide(ctx(ego=ego, others=(moto,))).mode == "evade"
    ego, moto = _predictions(np.linspace(60.0, 90.0, N + 1))  # the motorcycle is gone: back to (1)
    assert rules.decide(ctx(ego=ego, others=(moto,))).mode == "assist"


def test_rules_configurable_and_batched() -> None:
    cfg = RulesConfig(
        distance_threshold=30.0,
        ey_upper_safe=1.0,
        ey_upper_risk=-1.0,
        ey_lower=-1.75,
        authority_safe=2.0,
        authority_risk=9.5,
    )
    d = np.full(N + 1, 40.0)
    d[2] = 29.0
    ego, moto = _predictions(d)
    dec = RulesArbitration(cfg).decide(ctx(ego=ego, others=(moto,)))
    assert dec.authority == 9.5 and dec.ey_upper[2] == -1.0 and dec.ey_upper[3] == 1.0
    assert (dec.ey_lower == -1.75).all()
    batch = np.stack([d, np.full(N + 1, 40.0)])
    lam, lo, hi = rules_bounds(batch, cfg)
    assert np.array_equal(lam, [9.5, 2.0]) and np.array_equal(hi[0], dec.ey_upper) and (lo == -1.75).all()
    with pytest.raises(ConfigError, match="ey_upper_risk"):
        RulesConfig(ey_upper_risk=-2.0)
    with pytest.raises(ValueError, match="NaN"):
        rules_bounds(np.array([np.nan, 1.0]))


# ---------------------------------------------------------------------------------------------- fuzzy system


def test_default_rule_table_is_the_documented_one() -> None:
    cfg = FuzzyConfig()
    assert len(cfg.rules) == 18
    assert {tuple(r[:3]): r[3] for r in cfg.rules} == EXPECTED_TABLE


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("antecedent", sorted(EXPECTED_TABLE))
def test_rule_table_at_label_peaks(method: str, antecedent: tuple[str, str, str]) -> None:
    cfg = FuzzyConfig(method=method)
    ey, rate, dtc = (PEAKS[x] for x in antecedent)
    lam = FuzzyArbitration(cfg).authority(ey, rate, dtc)
    assert lam == pytest.approx(label_value(cfg, EXPECTED_TABLE[antecedent]), abs=1e-12)


def test_label_values() -> None:
    assert [label_value(FuzzyConfig(), x) for x in ("Low", "Medium", "High")] == [0.5, 4.0, 8.0]
    mam = [label_value(FuzzyConfig(method="mamdani"), x) for x in ("Low", "Medium", "High")]
    assert mam == pytest.approx([1.0, 4.0, 7.0], abs=0.02)  # continuous centroids 1, 4, 7; grid of 161


@pytest.mark.parametrize("method", METHODS)
def test_monotonic_in_risk(method: str) -> None:
    cfg = FuzzyConfig(method=method)
    f = FuzzyArbitration(cfg)
    dtc = np.linspace(0.0, 200.0, 401)
    for pos in ("Right", "Edge", "Left"):
        for intent in ("DriftAway", "Stay", "Return"):
            near = f.authority(PEAKS[pos], PEAKS[intent], PEAKS["Near"])
            far = f.authority(PEAKS[pos], PEAKS[intent], PEAKS["Far"])
            assert near >= far, (pos, intent)
            lam = fuzzy_authority(PEAKS[pos], PEAKS[intent], dtc, cfg)
            assert (np.diff(lam) <= 1e-12).all(), (pos, intent)  # non-increasing as the DTC grows
            assert f.authority(PEAKS[pos], PEAKS[intent], INF) == far


@pytest.mark.parametrize("method", METHODS)
def test_batched_equals_scalar_exactly(method: str) -> None:
    f = FuzzyArbitration(FuzzyConfig(method=method))
    rng = np.random.default_rng(1)
    n = 3000
    ey = rng.uniform(-3.0, 7.0, n)
    rate = rng.uniform(-1.5, 1.5, n)
    dtc = rng.uniform(0.0, 200.0, n)
    ey[:300] = rng.choice([0.5, 0.75, 1.25, 1.75, 2.25, 2.75, 3.0], 300)  # breakpoints
    rate[300:600] = rng.choice([-0.3, 0.0, 0.3], 300)
    dtc[600:900] = rng.choice([0.0, 50.0, 100.0, INF], 300)
    lam, modes = f.decide_batch(ey, rate, dtc)
    for i in range(n):
        dec = f.decide(ctx(float(ey[i]), float(rate[i]), float(dtc[i])))
        assert dec.authority == lam[i] and dec.mode == modes[i], i


@pytest.mark.parametrize("method", METHODS)
def test_range_on_grid(method: str) -> None:
    cfg = FuzzyConfig(method=method)
    e, r, d = np.meshgrid(np.linspace(-5, 10, 61), np.linspace(-3, 3, 41), [0, 25, 50, 75, 100, 150, INF])
    lam = fuzzy_authority(e.ravel(), r.ravel(), d.ravel(), cfg)
    lo, hi = cfg.output_range()
    assert np.isfinite(lam).all() and (lam >= 0.0).all() and (lam <= 8.0).all()
    assert (lam >= lo).all() and (lam <= hi).all()
    if method == "sugeno":
        assert lam.min() == 0.5 and lam.max() == 8.0  # the full Low..High range


def _simpful_system(cfg: FuzzyConfig):  # type: ignore[no-untyped-def]
    simpful = pytest.importorskip("simpful")

    def fuzzy_set(mf: tuple[float, ...], term: str):  # type: ignore[no-untyped-def]
        a, b, c, d = mf
        if a == -INF:
            pts = [[c, 1.0], [d, 0.0]]
        elif d == INF:
            pts = [[a, 0.0], [b, 1.0]]
        else:
            pts = [[a, 0.0], [b, 1.0]] + ([[c, 1.0]] if c > b else []) + [[d, 0.0]]
        return simpful.FuzzySet(points=pts, term=term)

    fs = simpful.FuzzySystem(show_banner=False, verbose=False)
    for name, labels, mfs, uod in (
        ("ey", cfg.ey_labels, cfg.ey_mf, [-5, 10]),
        ("rate", cfg.rate_labels, cfg.rate_mf, [-3, 3]),
        ("dtc", cfg.dtc_labels, cfg.dtc_mf, [0, 300]),
    ):
        fs.add_linguistic_variable(
            name,
            simpful.LinguisticVariable(
                [fuzzy_set(m, t) for m, t in zip(mfs, labels, strict=True)], universe_of_discourse=uod
            ),
        )
    if cfg.method == "sugeno":
        for label, z in zip(cfg.out_labels, cfg.out_singletons, strict=True):
            fs.set_crisp_output_value(label, z)
    else:
        out = []
        for label, (a, b, c, d) in zip(cfg.out_labels, cfg.out_mf, strict=True):
            pts = (
                ([[a, 0.0]] if b > a else [])
                + [[b, 1.0]]
                + ([[c, 1.0]] if c > b else [])
                + ([[d, 0.0]] if d > c else [])
            )
            out.append(simpful.FuzzySet(points=pts, term=label))
        fs.add_linguistic_variable(
            "lam", simpful.LinguisticVariable(out, universe_of_discourse=[0.0, cfg.authority_max])
        )
    fs.add_rules(
        [f"IF (ey IS {a}) AND (rate IS {b}) AND (dtc IS {c}) THEN (lam IS {o})" for a, b, c, o in cfg.rules]
    )
    return fs


@pytest.mark.parametrize("method", METHODS)
def test_matches_simpful_oracle(method: str) -> None:
    cfg = FuzzyConfig(method=method)
    fs = _simpful_system(cfg)
    if method == "sugeno":
        eys = [-1.0, 0.3, 0.5, 0.9, 1.0, 1.25, 1.5, 1.75, 2.4, 2.75, 3.2, 4.0]
        rates = [-0.8, -0.3, -0.12, 0.0, 0.07, 0.2, 0.3, 0.9]
        dtcs = [10.0, 50.0, 62.5, 80.0, 100.0, 250.0]
    else:  # simpful's Mamdani is pure Python (~15 ms per inference): a coarser grid with the overlaps
        eys = [0.3, 0.9, 1.1, 1.75, 2.4, 2.6, 3.2]
        rates = [-0.5, -0.12, 0.0, 0.07, 0.2, 0.9]
        dtcs = [20.0, 62.5, 80.0, 250.0]
    e, r, d = (x.ravel() for x in np.meshgrid(eys, rates, dtcs, indexing="ij"))
    ours = fuzzy_authority(e, r, d, cfg)
    worst = 0.0
    for i in range(e.size):
        fs.set_variable("ey", float(e[i]))
        fs.set_variable("rate", float(r[i]))
        fs.set_variable("dtc", float(d[i]))
        if method == "sugeno":
            ref = fs.Sugeno_inference(["lam"])["lam"]
        else:
            ref = fs.Mamdani_inference(["lam"], subdivisions=cfg.grid_points)["lam"]
        worst = max(worst, abs(ref - ours[i]))
    assert worst < 1e-6


def test_membership_matches_scikit_fuzzy() -> None:
    fuzz = pytest.importorskip("skfuzzy")
    cfg = FuzzyConfig()
    x = np.linspace(-4.0, 8.0, 1201)
    # A zero-antecedent check: Edge alone on e_y, Stay on ė_y (finite trapezoids) against skfuzzy.trapmf.
    f = FuzzyArbitration(cfg)
    eng = f._engine
    edge = eng._mus_np(x, eng.ey_c)[1]
    assert np.allclose(edge, fuzz.trapmf(x, list(cfg.ey_mf[1])), atol=1e-12)
    v = np.linspace(-1.0, 1.0, 401)
    assert np.allclose(eng._mus_np(v, eng.rate_c)[1], fuzz.trapmf(v, list(cfg.rate_mf[1])), atol=1e-12)


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(ey=finite, rate=finite, dtc=st.one_of(finite, st.just(INF)), method=st.sampled_from(METHODS))
def test_property_finite_inputs_give_finite_in_range(ey: float, rate: float, dtc: float, method: str) -> None:
    cfg = FuzzyConfig(method=method)
    f = FuzzyArbitration(cfg)
    dec = f.decide(ctx(ey, rate, dtc))
    lo, hi = cfg.output_range()
    assert math.isfinite(dec.authority) and lo <= dec.authority <= hi and 0.0 <= dec.authority <= 8.0
    assert dec.mode in ("assist", "intervene", "manual")
    lam, _ = f.decide_batch([ey], [rate], [dtc])
    assert lam[0] == dec.authority


@pytest.mark.parametrize(
    "field", ["t", "e_y", "e_y_rate", "dtc_oncoming", "rel_speed_oncoming", "torque_driver"]
)
@pytest.mark.parametrize("bad", [math.nan, -INF, np.float32("nan")])
def test_nan_in_context_names_the_field(field: str, bad: float) -> None:
    kw = dict(t=0.0, e_y=0.0, e_y_rate=0.0, dtc_oncoming=INF, rel_speed_oncoming=0.0, torque_driver=0.0)
    kw[field] = bad
    with pytest.raises(ValueError, match=f"ArbitrationContext.{field}"):
        ArbitrationContext(**kw)  # type: ignore[arg-type]


def test_inf_dtc_is_no_vehicle_and_numpy_scalars_are_converted() -> None:
    c = ArbitrationContext(
        t=np.float32(1.5),
        e_y=np.float64(0.0),
        e_y_rate=0,
        dtc_oncoming=np.float32(np.inf),
        rel_speed_oncoming=0.0,
        torque_driver=0.0,
    )
    assert type(c.t) is float and type(c.e_y_rate) is float and c.dtc_oncoming == INF
    with pytest.raises(ValueError, match=r"ArbitrationContext.e_y_rate"):
        ctx(e_y_rate=INF)
    with pytest.raises(ValueError, match="torque_driver"):
        ArbitrationContext(0.0, 0.0, 0.0, 1.0, 0.0, "1")  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2), st.integers(0, 9))
def test_property_nan_in_batch_names_the_input(which: int, index: int) -> None:
    cols = [np.zeros(10), np.zeros(10), np.full(10, 80.0)]
    cols[which][index] = np.nan
    name = ("e_y", "e_y_rate", "dtc_oncoming")[which]
    with pytest.raises(ValueError, match=rf"{name}\[{index}\]"):
        fuzzy_authority(*cols)


def test_of_floats_builds_the_constructors_context_and_falls_back_to_its_checks() -> None:
    args = (1.5, 0.25, -0.1, INF, 0.0, -0.0)
    fast = ArbitrationContext.of_floats(*args, None, (), N)
    assert fast == ArbitrationContext(*args, horizon=N) and repr(fast) == repr(ArbitrationContext(*args, horizon=N))
    assert math.copysign(1.0, fast.torque_driver) == -1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.t = 2.0  # type: ignore[misc]
    slow = ArbitrationContext.of_floats(np.float32(1.5), 0, -0.1, INF, 0.0, 0.0, None, (), N)  # type: ignore[arg-type]
    assert type(slow.t) is float and type(slow.e_y) is float              # converted by the constructor
    with pytest.raises(ValueError, match="ArbitrationContext.e_y_rate"):
        ArbitrationContext.of_floats(0.0, 0.0, math.nan, INF, 0.0, 0.0, None, (), N)
    with pytest.raises(ValueError, match="dtc_oncoming"):
        ArbitrationContext.of_floats(0.0, 0.0, 0.0, -INF, 0.0, 0.0, None, (), N)
    with pytest.raises(ValueError, match="ego_prediction"):
        ArbitrationContext.of_floats(0.0, 0.0, 0.0, INF, 0.0, 0.0, np.zeros((N, 2)), (), N)


def test_of_floats_with_predictions_matches_the_constructor_and_keeps_its_errors() -> None:
    ego, moto = np.arange(2.0 * (N + 1)).reshape(N + 1, 2), np.full((N + 1, 2), 40.0)
    args = (1.5, 0.25, -0.1, 30.0, 2.0, 0.5)
    fast = ArbitrationContext.of_floats(*args, ego, (moto,), N)
    slow = ArbitrationContext(*args, ego, (moto,), N)
    assert repr(fast) == repr(slow)
    assert fast.ego_prediction is ego and fast.others_prediction[0] is moto      # the arrays, not copies
    for bad, name in ((np.full((N + 1, 2), math.nan), "ego_prediction"), (np.full((N + 1, 2), 1e308), None)):
        if name is None:        # a finite array whose sum overflows: the element-wise check passes it
            with pytest.warns(RuntimeWarning, match="overflow"):           # numpy's note on the overflowing sum
                assert ArbitrationContext.of_floats(*args, bad, (moto,), N).ego_prediction is bad
        else:
            with pytest.raises(ValueError, match=name):
                ArbitrationContext.of_floats(*args, bad, (moto,), N)
    with pytest.raises(ValueError, match=r"others_prediction\[0\]"):
        ArbitrationContext.of_floats(*args, ego, (np.full((N + 1, 2), math.inf),), N)
    listed = ArbitrationContext.of_floats(*args, ego.astype(np.float32), [moto], N)  # type: ignore[arg-type]
    assert repr(listed) == repr(slow) and type(listed.others_prediction) is tuple
    assert listed.ego_prediction is not None and listed.ego_prediction.dtype == np.float64


def test_repeated_decisions_are_one_shared_object_that_keeps_the_sign_of_zero() -> None:
    manual = ManualArbitration("evasive")
    assert manual.decide(ctx()) is manual.decide(ctx(e_y=1.0))
    assert manual.decide(ctx(horizon=10)).ey_upper.shape == (11,)
    plus, minus = FixedAuthority(0.0).decide(ctx()), FixedAuthority(-0.0).decide(ctx())
    assert math.copysign(1.0, plus.authority) == 1.0 and math.copysign(1.0, minus.authority) == -1.0
    rules = RulesArbitration()
    assert rules.decide(ctx()) is rules.decide(ctx(t=1.0)) and rules.decide(ctx()).mode == "assist"


def test_predictions_validated() -> None:
    ego = np.zeros((N + 1, 2))
    with pytest.raises(ValueError, match="ego_prediction"):
        ctx(ego=np.zeros((N, 2)))
    bad = ego.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"others_prediction\[1\]"):
        ctx(ego=ego, others=(ego, bad))
    with pytest.raises(ValueError, match="horizon"):
        ctx(horizon=0)


# ------------------------------------------------------------------------------------ the paper's sequence


def _lane_change(y0: float, y1: float, duration: float, dt: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration + 1e-9, dt)
    ey = y0 + (y1 - y0) * 0.5 * (1.0 - np.cos(np.pi * t / duration))
    rate = (y1 - y0) * 0.5 * np.pi / duration * np.sin(np.pi * t / duration)
    return ey, rate


@pytest.mark.parametrize("method", METHODS)
def test_paper_sequence_on_a_synthetic_overtake(method: str) -> None:
    f = FuzzyArbitration(FuzzyConfig(method=method))
    # (1) assistance: following the truck in the right lane, nothing oncoming sensed
    d1 = f.decide(ctx(0.05, 0.0, INF))
    assert d1.mode == "assist" and d1.authority == pytest.approx(4.0, abs=0.05)
    assert np.array_equal(d1.ey_lower, np.full(N + 1, DEFAULT_BOUNDS["corrective"][0]))
    assert np.array_equal(d1.ey_upper, np.full(N + 1, 5.0))
    # (2) unsafe: the driver starts to overtake while an oncoming car closes from 60 m to 15 m
    ey, rate = _lane_change(0.0, 3.5, 4.0)
    dtc = np.linspace(60.0, 15.0, ey.size)
    lam = np.array(
        [f.decide(ctx(a, b, c)).authority for a, b, c in zip(ey[:40], rate[:40], dtc[:40], strict=True)]
    )
    modes = [f.decide(ctx(a, b, c)).mode for a, b, c in zip(ey[:40], rate[:40], dtc[:40], strict=True)]
    assert lam.max() >= 6.5 and lam[-1] > d1.authority and "intervene" in modes
    assert modes[-1] == "intervene"
    # (3) safe: oncoming lane clear, lane change out, 3 s alongside the truck, lane change back
    out_e, out_r = _lane_change(0.0, 3.5, 4.0)
    back_e, back_r = _lane_change(3.5, 0.0, 4.0)
    path_e = np.concatenate([out_e, np.full(60, 3.5), back_e, np.zeros(20)])
    path_r = np.concatenate([out_r, np.zeros(60), back_r, np.zeros(20)])
    decisions = [f.decide(ctx(float(a), float(b), INF)) for a, b in zip(path_e, path_r, strict=True)]
    lam = np.array([d.authority for d in decisions])
    n_out = out_e.size + 60
    overtaking = np.zeros(path_e.size, bool)
    overtaking[:n_out] = (path_e[:n_out] >= 0.75) | (path_r[:n_out] >= 0.3)  # initiated, out, alongside
    overtaking[n_out:] = path_e[n_out:] >= 1.75  # returning, until the car crosses back over the lane line
    assert overtaking.sum() > 100
    # the driver overtakes without fighting the wheel; Sugeno stays at the Low singleton, Mamdani's centroid
    # of a partly fired Low set drifts towards 1.5 N·m (the clipped triangle widens)
    assert (lam[overtaking] <= (0.5 if method == "sugeno" else 1.5)).all()
    assert all(d.mode == "manual" for d, o in zip(decisions, overtaking, strict=True) if o)
    # (4) completed: back in the right lane, assistance reactivated (λ rises again once e_y < 1.25 m)
    back = np.flatnonzero(path_e[n_out:] < 1.25)[0] + n_out
    assert (np.diff(lam[back:]) >= -1e-12).all()
    assert decisions[-1].mode == "assist" and decisions[-1].authority == pytest.approx(4.0, abs=0.05)


# ------------------------------------------------------------------------------- other variants / factory


def test_manual_and_fixed() -> None:
    for use_case, (lo, hi) in DEFAULT_BOUNDS.items():
        dec = make_arbitration("manual", use_case).decide(ctx())
        assert dec.authority == 0.0 and dec.mode == "manual"
        assert np.array_equal(dec.ey_lower, np.full(N + 1, lo)) and np.array_equal(
            dec.ey_upper, np.full(N + 1, hi)
        )
    fixed = make_arbitration("fixed:4", "corrective")
    assert isinstance(fixed, FixedAuthority) and fixed.authority == 4.0
    assert make_arbitration(" Fixed : 2.5 ", "evasive").decide(ctx(dtc=1.0)).authority == 2.5
    assert make_arbitration("fixed", "corrective").decide(ctx()).mode == "assist"
    dec = FixedAuthority(6.0).decide(ctx(horizon=10))
    assert dec.ey_upper.shape == (11,) and dec.authority == 6.0
    with pytest.raises(ValueError):
        dec.ey_upper[0] = 1.0  # shared read-only bounds
    with pytest.raises(ValueError, match="fixed"):
        make_arbitration("fixed:abc", "corrective")
    with pytest.raises(ValueError, match="FixedAuthority"):
        FixedAuthority(-1.0)


def test_baseline_yields_on_overtake_and_resumes() -> None:
    b = make_arbitration("baseline", "corrective")
    assert isinstance(b, BaselineArbitration)
    seq = [  # (e_y, ė_y, driver torque, dtc) -> (λ, mode)
        ((0.0, 0.0, 0.0, 30.0), (3.0, "assist")),  # lane centring, never more, even with a car near
        ((0.1, 0.1, 2.0, 30.0), (0.0, "manual")),  # driver torque to the left: yields
        ((1.0, 0.0, 0.0, INF), (0.0, "manual")),  # out of the lane
        ((3.5, 0.0, -0.5, INF), (0.0, "manual")),  # in the left lane
        ((0.6, -0.5, 0.0, INF), (0.0, "manual")),  # returning, not yet back (hysteresis band)
        ((0.4, -0.5, 0.0, INF), (3.0, "assist")),  # back in the right lane: resumes
        ((0.2, 0.35, 0.0, INF), (0.0, "manual")),  # ė_y initiation
    ]
    for (ey, rate, torque, dtc), (lam, mode) in seq:
        dec = b.decide(ctx(ey, rate, dtc, torque))
        assert (dec.authority, dec.mode) == (lam, mode), (ey, rate, torque)
    b.reset()
    assert b.decide(ctx(0.4, 0.0)).mode == "assist"
    with pytest.raises(ConfigError, match="ey_resume"):
        BaselineConfig(ey_resume=1.0)


def test_factory_names_objects_and_errors() -> None:
    assert isinstance(make_arbitration("fuzzy", "corrective"), FuzzyArbitration)
    assert make_arbitration("fuzzy:mamdani", "corrective").config.method == "mamdani"  # type: ignore[attr-defined]
    assert isinstance(make_arbitration("rules", "evasive"), RulesArbitration)
    assert isinstance(make_arbitration("manual", "evasive"), ManualArbitration)

    class Mine:
        def reset(self) -> None:
            pass

        def decide(self, c: ArbitrationContext) -> ArbitrationDecision:
            return ArbitrationDecision(1.0, np.zeros(c.horizon + 1), np.ones(c.horizon + 1), "assist")

    mine = Mine()
    assert make_arbitration(mine, "corrective") is mine and isinstance(mine, Arbitration)

    class Broken:
        decide = 3

        def reset(self) -> None:
            pass

    for bad in (Broken(), object(), 3):
        with pytest.raises(TypeError, match="Arbitration protocol"):
            make_arbitration(bad, "corrective")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown arbitration"):
        make_arbitration("fuzzzy", "corrective")
    with pytest.raises(ValueError, match="use_case"):
        make_arbitration("fuzzy", "highway")
    with pytest.raises(ValueError, match="takes no parameter"):
        make_arbitration("rules:3", "evasive")


def test_fuzzy_config_from_mapping_and_validation() -> None:
    cfg = FuzzyConfig()
    assert from_mapping(FuzzyConfig, to_mapping(cfg)) == cfg
    data = {
        "method": "mamdani",
        "ey_mf": [[-INF, -INF, 0.4, 1.2], [0.75, 1.75, 1.75, 2.75], [2.25, 3.0, INF, INF]],
        "rules": [["Right", "Stay", "Far", "Low"]],
    }
    c = fuzzy_config_from_mapping(data)
    assert c.ey_mf[0] == (-INF, -INF, 0.4, 1.2) and c.rules == (("Right", "Stay", "Far", "Low"),)
    lam_gap = FuzzyArbitration(c).authority(3.5, 0.0, 200.0)  # no rule fires -> no_rule_authority
    assert lam_gap == 0.0
    for bad, field in (
        ({"ey_mf": [[1.0, 0.0, 2.0, 3.0]] * 3}, "ey_mf"),
        ({"rules": [["Right", "Stay", "Far", "Huge"]]}, "rules"),
        ({"rules": [["Right", "Stay", "Far", "Low"], ["Right", "Stay", "Far", "High"]]}, "duplicate"),
        ({"method": "tsk"}, "method"),
        ({"out_singletons": [0.5, 4.0, 9.0]}, "out_singletons"),
        ({"manual_below": 7.0}, "manual_below"),
        ({"bogus": 1}, "bogus"),
    ):
        with pytest.raises(ConfigError, match=field):
            fuzzy_config_from_mapping(bad)
    custom = dataclasses.replace(cfg, out_singletons=(0.0, 3.0, 6.0))
    assert FuzzyArbitration(custom).authority(3.5, 0.0, 20.0) == 6.0


def test_pure_numpy_module() -> None:
    mods: set[str] = set()
    for src in (Path(__file__).resolve().parents[2] / "sharedenv" / "control" / "arbitration").glob("*.py"):
        tree = ast.parse(src.read_text(encoding="utf-8"))
        mods |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        mods |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert mods <= {
        "__future__",
        "dataclasses",
        "math",
        "numbers",
        "collections",
        "typing",
        "numpy",
        "sharedenv",
    }


def test_deterministic() -> None:
    for name in ("fuzzy", "fuzzy:mamdani", "rules", "baseline", "manual", "fixed:3"):
        a, b = make_arbitration(name, "corrective"), make_arbitration(name, "corrective")
        ego, moto = _predictions(np.linspace(100.0, 20.0, N + 1))
        cs = [
            ctx(0.3 * i, 0.1 * (i % 5) - 0.2, 200.0 - 20.0 * i, 0.5 * i, ego=ego, others=(moto,))
            for i in range(10)
        ]
        for c in cs:
            da, db = a.decide(c), b.decide(c)
            assert da.authority == db.authority and da.mode == db.mode
            assert np.array_equal(da.ey_upper, db.ey_upper) and np.array_equal(da.ey_lower, db.ey_lower)
