"""Execution level: PID + EPS step response, limits, anti-windup, column, damping, determinism, pickling."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.config import EpsParams, PidGains, PlantConfig, RateParams, SteeringParams, VehicleParams
from sharedenv.physics.steering import (
    ICURRENT,
    IINTEGRAL,
    IPSI,
    ITHETA,
    IY,
    NSTATE,
    ExecutionLoop,
    damping,
    response_metrics,
    self_aligning_torque,
    step_response,
)

CFG = PlantConfig()
MS = PlantConfig(rates=RateParams(control_dt=0.001))  # one substep per advance: every sample observed


def test_damping_formula() -> None:
    assert damping(0.65, 1.0) == pytest.approx(0.65)
    assert damping(0.65, 0.0) == pytest.approx(0.65 * math.sqrt(0.5))
    assert damping(0.65, 12.0) == pytest.approx(0.65 * math.sqrt(6.5))


def test_self_aligning_torque_model() -> None:
    s, v = SteeringParams(), VehicleParams()
    assert self_aligning_torque(1000.0, s, v) == pytest.approx(
        s.sat_efficiency * (s.pneumatic_trail + s.mechanical_trail) * 1000.0 / v.kr)
    assert self_aligning_torque(-500.0, s, v) < 0.0


@pytest.mark.parametrize("input_mode", [0, 1])
def test_step_response_bounds(input_mode: int) -> None:
    t, y = step_response(CFG, step=3.0, duration=0.25, input_mode=input_mode)
    m = response_metrics(t, y, 3.0)
    assert m["rise_time"] <= 0.025
    assert m["rise_time"] >= 0.008  # 15-30 Hz, not faster
    assert m["overshoot"] <= 0.05
    assert m["settling_time"] <= 0.060
    assert y[-1] == pytest.approx(3.0, rel=1e-3)


def _gain(freq: float, amp: float = 2.0) -> float:
    loop = ExecutionLoop(MS)
    loop.reset(0.0, 0.0, 0.0, 25.0)
    dt = 1e-3
    n = round((8.0 / freq + 0.2) / dt)
    ref = amp * np.sin(2 * math.pi * freq * np.arange(n + 1) * dt)
    y = np.empty(n)
    for k in range(n):
        loop.advance(ref[k], ref[k + 1], 12.0, 0.0, 1, 0.0)
        y[k] = loop.torque_motor
    t = np.arange(1, n + 1) * dt
    keep = t > 0.2
    basis = np.c_[np.sin(2 * math.pi * freq * t[keep]), np.cos(2 * math.pi * freq * t[keep])]
    coef = np.linalg.lstsq(basis, y[keep], rcond=None)[0]
    return float(np.hypot(*coef) / amp)


def test_closed_loop_bandwidth_15_to_30_hz() -> None:
    assert _gain(15.0) > 1 / math.sqrt(2)
    assert _gain(30.0) < 1 / math.sqrt(2)


def test_reference_saturated_at_authority_and_actuator() -> None:
    t, y = step_response(CFG, step=20.0, duration=0.3, authority=6.0)
    assert y.max() <= 6.0 * 1.05 and y[-1] == pytest.approx(6.0, rel=1e-3)
    small = dataclasses.replace(CFG, eps=EpsParams(i_max=10.0))
    t, y = step_response(small, step=12.0, duration=0.3, authority=12.0)
    limit = small.eps.column_torque_max
    assert y.max() <= limit + 1e-12 and y[-1] == pytest.approx(limit, rel=1e-9)


def test_anti_windup_recovers() -> None:
    small = dataclasses.replace(MS, eps=EpsParams(i_max=10.0))   # 6.2 N·m at the column
    loop = ExecutionLoop(small)
    loop.reset(0.0, 0.0, 0.0, 25.0)
    for _ in range(1000):                                          # 1 s pinned at the current limit
        loop.advance(12.0, 12.0, 12.0, 0.0, 1, 0.0)
    assert loop.state[ICURRENT] == pytest.approx(10.0)
    assert abs(loop.state[IINTEGRAL]) < 1.0                        # clamped, not wound up to u_max
    torque = []
    for _ in range(100):
        loop.advance(2.0, 2.0, 12.0, 0.0, 1, 0.0)
        torque.append(loop.torque_motor)
    settled = np.nonzero(np.abs(np.array(torque) - 2.0) > 0.04)[0]
    assert settled.size == 0 or settled[-1] < 60                    # back within 2 % in < 60 ms


def test_derivative_path_stable() -> None:
    cfg = dataclasses.replace(CFG, pid=PidGains(kp=0.0183, ki=7.07, kd=2e-4, d_filter=0.005))
    t, y = step_response(cfg, step=3.0, duration=0.3)
    assert np.all(np.isfinite(y)) and y[-1] == pytest.approx(3.0, rel=1e-3)


def test_column_follows_driver_torque() -> None:
    loop = ExecutionLoop(CFG)
    loop.reset(0.0, 0.0, 0.0, 20.0)
    for _ in range(40):
        tm, td, ts = loop.advance(0.0, 0.0, 0.0, 2.0, 0, 0.0)
    assert td == 2.0 and loop.steering_angle > 0.0 and loop.state[IY] > 0.0 and loop.state[IPSI] > 0.0
    assert ts > 0.0  # the aligning torque opposes the left steer
    assert loop.road_wheel_angle == pytest.approx(loop.steering_angle / CFG.vehicle.kr)


def test_arm_holds_intended_angle() -> None:
    loop = ExecutionLoop(CFG)
    loop.reset(0.0, 0.0, 0.0, 20.0)
    for _ in range(60):
        tm, td, ts = loop.advance(0.0, 0.0, 0.0, 0.3, 1, 0.0)
    # Static balance K_arm (θ* − θ) = T_sat: θ below θ*, driver torque equals the aligning torque.
    assert 0.1 < loop.steering_angle < 0.3
    assert td == pytest.approx(ts, rel=0.02)
    assert td == pytest.approx(CFG.arm.K_arm * (0.3 - loop.steering_angle), rel=0.02)


def _run(loop: ExecutionLoop, inputs: np.ndarray) -> np.ndarray:
    out = []
    for ref0, ref1, lam, drv, ax in inputs:
        out.append(loop.advance(ref0, ref1, lam, drv, 1 if drv > 10 else 0, ax))
    return np.array(out)


def _inputs(seed: int, n: int = 40) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-12, 12, (n, 2)), rng.uniform(0, 12, n), rng.uniform(-5, 5, n), rng.uniform(-3, 1, n)]


def test_mirror_symmetry_whole_loop_exact() -> None:
    inputs = _inputs(1)
    a, b = ExecutionLoop(CFG), ExecutionLoop(CFG)
    a.reset(0.0, 0.0, 0.0, 22.0)
    b.reset(0.0, 0.0, 0.0, 22.0)
    mirrored = inputs * np.array([-1, -1, 1, -1, 1])
    ra, rb = _run(a, inputs), _run(b, mirrored)
    np.testing.assert_array_equal(rb, -ra)
    sign = np.ones(NSTATE)
    sign[[1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12]] = -1.0
    np.testing.assert_array_equal(b.state, a.state * sign)


def test_deterministic_pickle_and_deepcopy() -> None:
    inputs = _inputs(2)
    a = ExecutionLoop(CFG)
    a.reset(5.0, -1.0, 0.1, 25.0)
    _run(a, inputs[:20])
    b, c = pickle.loads(pickle.dumps(a)), copy.deepcopy(a)
    ra, rb, rc = _run(a, inputs[20:]), _run(b, inputs[20:]), _run(c, inputs[20:])
    np.testing.assert_array_equal(ra, rb)
    np.testing.assert_array_equal(ra, rc)
    np.testing.assert_array_equal(a.state, b.state)
    assert not np.may_share_memory(a.state, c.state)


def test_ramp_reaches_end_value() -> None:
    loop = ExecutionLoop(CFG)
    loop.reset(0.0, 0.0, 0.0, 25.0)
    for _ in range(10):
        loop.advance(4.0, 4.0, 12.0, 0.0, 1, 0.0)
    tm, _, _ = loop.advance(4.0, -4.0, 12.0, 0.0, 1, 0.0)
    assert abs(tm) < 1.0                         # mean of a symmetric ramp (delayed by the loop)
    assert loop.torque_motor < -2.0


def test_reset_and_input_mode_validation() -> None:
    loop = ExecutionLoop(CFG)
    loop.reset(1.0, 2.0, 0.5, 10.0)
    loop.advance(3.0, 3.0, 5.0, 1.0, 0, 0.0)
    loop.reset(1.0, 2.0, 0.5, 10.0)
    assert loop.state[ITHETA] == 0.0 and loop.state[ICURRENT] == 0.0 and loop.state[IINTEGRAL] == 0.0
    with pytest.raises(ValueError, match="input_mode"):
        loop.advance(0.0, 0.0, 1.0, 0.0, 2, 0.0)


@settings(max_examples=40, deadline=None)
@given(ref0=st.floats(-50, 50), ref1=st.floats(-50, 50), lam=st.floats(0, 12), drv=st.floats(-15, 15),
       mode=st.integers(0, 1), ax=st.floats(-8, 3), vx=st.floats(0, 40))
def test_finite_and_within_limits(ref0: float, ref1: float, lam: float, drv: float, mode: int, ax: float,
                                  vx: float) -> None:
    loop = ExecutionLoop(CFG)
    loop.reset(0.0, 0.0, 0.0, vx)
    limit = CFG.eps.column_torque_max
    for _ in range(4):
        tm, td, ts = loop.advance(ref0, ref1, lam, drv if mode == 0 else drv / 10, mode, ax)
        assert np.all(np.isfinite(loop.state)) and math.isfinite(td) and math.isfinite(ts)
        assert abs(tm) <= limit + 1e-9 and abs(loop.torque_motor) <= limit + 1e-9
        assert abs(loop.torque_motor) <= lam * 1.05 + 0.05


def test_numba_cache_key_tracks_vehicle_source() -> None:
    # numba hashes closure contents into its cache key; the cached kernels close over a hash of vehicle.py,
    # so an edited vehicle model cannot load a stale compiled loop.
    import hashlib
    import inspect

    from sharedenv.physics import steering, vehicle

    key = hashlib.sha256(inspect.getsource(vehicle).encode()).hexdigest()
    for kernel in (steering._advance_kernel, steering._simulate_kernel, steering._vehicle_terms_kernel):
        cells = [c.cell_contents for c in kernel.py_func.__closure__]
        assert cells == [key]


def test_batched_loops_equal_single_loops_bit_for_bit():
    """ExecutionLoopBatch: the same compiled period per loop, so states and torques equal ExecutionLoop.advance
    exactly; loops keep their own parameters (here two driver arms) and only the selected rows move."""
    from sharedenv.config import ArmParams
    from sharedenv.physics.steering import ExecutionLoopBatch

    cfgs = [PlantConfig(), PlantConfig(arm=ArmParams(K_arm=20.0, B_arm=1.0)), PlantConfig()]
    single = [ExecutionLoop(c) for c in cfgs]
    batched = [ExecutionLoop(c) for c in cfgs]
    for loop in single + batched:
        loop.reset(1.0, 2.0, 0.1, 22.0)
    batch = ExecutionLoopBatch(batched)
    rng = np.random.default_rng(5)
    for step in range(120):
        rows = np.array([0, 2] if step % 3 == 0 else [0, 1, 2], dtype=np.int64)
        inputs = np.column_stack([rng.normal(0, 3, len(rows)), rng.normal(0, 3, len(rows)),
                                  rng.uniform(0, 12, len(rows)), rng.normal(0, 0.3, len(rows)),
                                  rng.integers(0, 2, len(rows)).astype(float), rng.normal(0, 1, len(rows))])
        out = batch.advance(rows, inputs)
        for k, i in enumerate(rows):
            u = inputs[k]
            assert single[i].advance(u[0], u[1], u[2], u[3], int(u[4]), u[5]) == tuple(out[k])
        assert all(np.array_equal(s.state, b.state) for s, b in zip(single, batched, strict=True))
    assert batched[1].state.base is batch.states
    with pytest.raises(ValueError, match="input_mode"):
        batch.advance(np.array([0], dtype=np.int64), np.array([[0.0, 0.0, 1.0, 0.0, 2.0, 0.0]]))
