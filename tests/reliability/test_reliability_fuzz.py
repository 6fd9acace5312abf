"""Reliability: property-based fuzzing (hypothesis) of the envs and the arbitration.

Random action sequences (inside and outside the action space) on random scenarios drawn within the documented
ranges of every randomised parameter (speeds, gaps, traffic, visibility, event timing, road curvature) must
never raise, must give finite observations inside the observation space, infos with every contract key, and
termination flags consistent with the episode log and the KPIs. Random arbitration contexts must give
in-range decisions. Episodes are kept short (a few seconds) and ``max_examples`` bounded.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.config import NMPC_PRESETS
from sharedenv.control.arbitration import make_arbitration
from sharedenv.control.arbitration.base import MODES, ArbitrationContext
from sharedenv.envs.shared_control import INFO_KEYS, CorrectiveEnv, EvasiveEnv
from sharedenv.episode_log import EpisodeLog

FUZZ = settings(max_examples=30, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _range(low: float, high: float) -> st.SearchStrategy[list[float]]:
    """A documented [a, b] range with low ≤ a ≤ b ≤ high (a point range half the time)."""
    return st.tuples(st.floats(low, high), st.floats(low, high)).map(lambda p: [min(p), max(p)])


KAPPA_MAX = 0.5 / (1.5 * 4.0 + 1.0)     # RoadConfig's bound for the widest fuzzed lane


def _segments() -> st.SearchStrategy[list[list[float]]]:
    # subnormal curvatures are excluded here: see test_subnormal_curvature (known gap)
    kappa = st.one_of(st.just(0.0), st.floats(1e-6, KAPPA_MAX), st.floats(-KAPPA_MAX, -1e-6))
    return st.lists(st.tuples(st.floats(20.0, 400.0), kappa).filter(
        lambda s: abs(s[0] * s[1]) < 6.0).map(list), max_size=3)


COMMON = {
    "duration": st.floats(0.5, 4.0),
    "sensor_range": _range(50.0, 600.0),
    "road": st.fixed_dictionaries({"segments": _segments(), "lane_width": st.floats(3.0, 4.0)}),
    "ego": st.fixed_dictionaries({"speed": _range(5.0, 35.0)}),
    "driver": st.fixed_dictionaries({"visibility": _range(10.0, 400.0), "overtake_time": _range(0.0, 3.0)}),
}
CORRECTIVE = st.fixed_dictionaries({
    **COMMON,
    "truck": st.fixed_dictionaries({"enabled": st.booleans(), "model": st.sampled_from(["constant", "idm"]),
                                    "speed": _range(5.0, 30.0), "gap": _range(5.0, 150.0)}),
    "oncoming": st.fixed_dictionaries({"count": st.integers(0, 5), "speed": _range(5.0, 35.0),
                                       "first_meet": _range(-2.0, 6.0), "headway": _range(0.0, 5.0)}),
})
EVASIVE = st.fixed_dictionaries({
    **COMMON,
    "motorcycle": st.fixed_dictionaries({
        "speed": _range(5.0, 35.0), "invasion_time": _range(0.0, 2.0), "time_to_meet": _range(0.5, 3.0),
        "depth": _range(0.0, 2.5), "ramp_in": _range(0.1, 1.5), "hold": _range(0.0, 2.0),
        "ramp_out": _range(0.1, 2.0)}),
})
ACTIONS = st.lists(st.floats(-1.5, 1.5, allow_nan=False), min_size=1, max_size=80)


def _check_episode(env: gym.Env, actions: list[float], seed: int) -> None:
    space = env.observation_space
    obs, info = env.reset(seed=seed)
    assert obs.dtype == np.float32 and space.contains(obs)
    assert set(INFO_KEYS) <= set(info)
    k = 0
    terminated = truncated = False
    while not (terminated or truncated):
        a = actions[k % len(actions)]
        k += 1
        obs, reward, terminated, truncated, info = env.step(np.array([a], dtype=np.float32))
        assert np.all(np.isfinite(obs)) and space.contains(obs), obs
        assert math.isfinite(reward)
        assert set(INFO_KEYS) <= set(info)
        assert info["action_clipped"] == (abs(a) > 1.0)
        for key in ("authority", "torque_mpc", "torque_motor", "torque_driver", "steering_angle", "e_y"):
            assert math.isfinite(info[key]), key
        assert info["mode"] in MODES
        assert info["nmpc_status"] in (-1, 0, 1, 2)
        assert terminated == (info["crashed"] or info["road_departure"])
        assert not (terminated and truncated)
    base = env.unwrapped
    log = base.episode_log
    ep = info["kpis"]
    assert len(log) == k == ep["l"] == ep["steps"]
    assert terminated == bool(log["crashed"][-1] or log["road_departure"][-1])
    assert ep["crashed"] == bool(log["crashed"].any()) and ep["road_departure"] == bool(log["road_departure"].any())
    assert terminated == (ep["crashed"] or ep["road_departure"])
    if truncated:
        assert math.isclose(log["t"][-1], base.episode_spec.duration, abs_tol=0.05 + 1e-9)
    assert not np.isnan(np.column_stack(list(log.columns.values()))).any()
    EpisodeLog.from_columns(log.columns, log.meta)      # every value is legal for its column (finite or "none")
    assert ep["nmpc_failures"] == int((log["nmpc_status"] > 0).sum())


@pytest.mark.parametrize("action_mode", ["angle", "torque"])
@FUZZ
@given(scenario=CORRECTIVE, actions=ACTIONS, seed=st.integers(0, 2**31 - 1),
       arbitration=st.sampled_from(["fuzzy", "baseline", "manual", "fixed:8.0"]))
def test_fuzz_corrective(action_mode: str, scenario: dict[str, Any], actions: list[float], seed: int,
                         arbitration: str) -> None:
    _check_episode(CorrectiveEnv(arbitration, action_mode, scenario), actions, seed)


@pytest.mark.parametrize("action_mode", ["angle", "torque"])
@FUZZ
@given(scenario=EVASIVE, actions=ACTIONS, seed=st.integers(0, 2**31 - 1),
       arbitration=st.sampled_from(["rules", "baseline", "fixed:12.0"]))
def test_fuzz_evasive(action_mode: str, scenario: dict[str, Any], actions: list[float], seed: int,
                      arbitration: str) -> None:
    _check_episode(EvasiveEnv(arbitration, action_mode, scenario), actions, seed)


@FUZZ
@given(actions=st.lists(st.floats(-1.0, 1.0), min_size=60, max_size=60), seed=st.integers(0, 2**31 - 1))
def test_fuzz_bang_bang_driver_hits_the_edge_cleanly(actions: list[float], seed: int) -> None:
    """Full-lock inputs drive the car off the road: termination is clean and consistent with the KPIs."""
    env = CorrectiveEnv("manual", "torque", {"duration": 3.0})
    _check_episode(env, [math.copysign(1.0, a) if abs(a) > 0.2 else a for a in actions], seed)


def test_subnormal_curvature_is_rejected_by_name() -> None:
    """A tiny non-zero curvature would overflow 1/κ in the road geometry: validation refuses it, naming it."""
    from sharedenv.config import ConfigError

    with pytest.raises(ConfigError, match="curvature"):
        CorrectiveEnv(scenario={"duration": 0.5, "road": {"segments": [[20.0, 2.2e-311]]}})
    env = CorrectiveEnv(scenario={"duration": 0.5, "road": {"segments": [[20.0, 1e-6]]}})
    _check_episode(env, [0.0], 0)


# ------------------------------------------------------------------------------------------------ arbitration

REAL = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def _contexts(draw: st.DrawFn, horizon: int) -> ArbitrationContext:
    def pred() -> np.ndarray:
        s0 = draw(st.floats(0.0, 3000.0))
        v = draw(st.floats(-40.0, 40.0))
        l0 = draw(st.floats(-6.0, 10.0))
        dl = draw(st.floats(-3.0, 3.0))
        k = np.arange(horizon + 1) * 0.05
        return np.column_stack([s0 + v * k, l0 + dl * k])

    others = tuple(pred() for _ in range(draw(st.integers(0, 2))))
    return ArbitrationContext(
        t=draw(st.floats(0.0, 3600.0)), e_y=draw(st.floats(-20.0, 20.0)), e_y_rate=draw(st.floats(-30.0, 30.0)),
        dtc_oncoming=draw(st.one_of(st.just(math.inf), st.floats(0.0, 1e4))),
        rel_speed_oncoming=draw(st.floats(-100.0, 100.0)), torque_driver=draw(st.floats(-50.0, 50.0)),
        ego_prediction=pred() if draw(st.booleans()) else None, others_prediction=others, horizon=horizon)


@pytest.mark.parametrize(("spec", "use_case"), [
    ("manual", "corrective"), ("baseline", "corrective"), ("fixed:4.0", "corrective"), ("fuzzy", "corrective"),
    ("fuzzy:mamdani", "corrective"), ("manual", "evasive"), ("baseline", "evasive"), ("rules", "evasive"),
])
@settings(max_examples=100, deadline=None, derandomize=True)
@given(data=st.data())
def test_fuzz_arbitration_decisions_in_range(spec: str, use_case: str, data: st.DataObject) -> None:
    horizon = NMPC_PRESETS[use_case].N
    arb = make_arbitration(spec, use_case, horizon)
    arb.reset()
    lam_max = NMPC_PRESETS[use_case].authority_max
    for _ in range(data.draw(st.integers(1, 5))):      # a short sequence: stateful variants too
        ctx = data.draw(_contexts(horizon))
        d = arb.decide(ctx)
        assert isinstance(d.authority, float) and 0.0 <= d.authority <= lam_max
        assert d.mode in MODES
        for b in (d.ey_lower, d.ey_upper):
            assert b.shape == (horizon + 1,) and np.all(np.isfinite(b))
        assert np.all(d.ey_lower <= d.ey_upper)
        if spec == "manual":
            assert d.authority == 0.0 and d.mode == "manual"
        elif spec.startswith("fixed"):
            assert d.authority == 4.0


@settings(max_examples=60, deadline=None, derandomize=True)
@given(name=st.sampled_from(["t", "e_y", "e_y_rate", "rel_speed_oncoming", "torque_driver", "dtc_oncoming"]),
       value=st.sampled_from([math.nan, -math.inf, math.inf, "1.0", None, True]))
def test_fuzz_arbitration_context_rejects_bad_values(name: str, value: Any) -> None:
    if name == "dtc_oncoming" and value == math.inf:
        return      # +inf = "none sensed" is allowed
    fields: dict[str, Any] = {"t": 0.0, "e_y": 0.0, "e_y_rate": 0.0, "dtc_oncoming": 10.0,
                              "rel_speed_oncoming": 0.0, "torque_driver": 0.0, name: value}
    with pytest.raises(ValueError, match=name):
        ArbitrationContext(**fields)
