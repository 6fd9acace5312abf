"""Reliability: injected NMPC solver faults are absorbed by the fallback inside ``env.step``.

Injection point: the controller's QP solver object ``env.unwrapped.nmpc._daqp`` (DAQP's C API behind
ctypes; ``SharedSteeringNMPC._solve_rti`` calls it and reads its ``x``), wrapped by :class:`FaultyQP`, which
at chosen solve indices returns a failing exit flag (infeasible, iteration limit = "timeout"), a NaN or an
out-of-bound answer, or raises. The compiled QP-build kernel is also failed through ``nmpc._cfun``. Nothing in
sharedenv/nmpc.py is edited. Checked per episode: the fallback status is in ``info["nmpc_status"]`` and the
log, every fault is counted in the KPIs (``nmpc_failures``), the commanded torque honours |T| ≤ λ (or the
rate-limited ramp-down from above) and |Ṫ| ≤ Ṫ_max, the motor torque stays within the effective bound, and the
episode completes with finite observations.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.drivers import load_population
from sharedenv.envs.shared_control import INFO_KEYS
from sharedenv.study.run import run_episode

# an overtake starts at 2 s so the NMPC commands real torques while the faults hit
OVERTAKE = {"duration": 9.0, "driver": {"overtake_time": [2.0, 2.0]}, "oncoming": {"first_meet": [4.0, 6.0]}}
EVADE = {"duration": 9.0, "motorcycle": {"invasion_time": [2.0, 3.0]}}
CASES = [("Corrective", "fuzzy", OVERTAKE), ("Corrective", "fixed:6.0", OVERTAKE), ("Evasive", "rules", EVADE)]
TOL = 1e-6


class FaultyQP:
    """Wraps the NMPC's QP solver; at the solve indices in ``faults`` it misbehaves as ``mode`` says."""

    def __init__(self, real: Any, faults: Iterable[int], mode: str) -> None:
        self._real = real
        self.faults = set(faults)
        self.mode = mode
        self.calls = 0
        self.injected = 0
        self.x = real.x

    def __getattr__(self, name: str) -> Any:       # sense, cold_set, ... of the real solver
        return getattr(self._real, name)

    def __call__(self) -> tuple[int, int]:
        k = self.calls
        self.calls += 1
        flag, iters = self._real()
        self.x = self._real.x
        if k not in self.faults:
            return flag, iters
        self.injected += 1
        if self.mode == "infeasible":
            return -1, iters
        if self.mode == "timeout":      # DAQP's iteration-limit exit flag
            return -3, 1000
        if self.mode == "nan":
            self.x = np.full_like(self._real.x, np.nan)
        elif self.mode == "huge":
            self.x = np.full_like(self._real.x, 1e9)
        elif self.mode == "raise":
            raise RuntimeError("injected QP solver exception")
        return flag, iters


@pytest.fixture(scope="module")
def driver() -> Any:
    return load_population("default")[2]


def _make(use_case: str, arbitration: str, scenario: dict[str, Any]) -> gym.Env:
    return gym.make(f"sharedenv/{use_case}-v1", arbitration=arbitration, scenario=scenario)


def _check_bounds(env: gym.Env) -> None:
    log = env.unwrapped.episode_log
    cfg = env.unwrapped.nmpc_config
    lam, T, Tm = log["authority"], log["torque_mpc"], log["torque_motor"]
    T_prev = np.r_[0.0, T[:-1]]
    bound = np.maximum(lam, np.abs(T_prev) - cfg.torque_rate_max * cfg.Ts)     # ramp-down from above λ
    assert np.all(np.abs(T) <= bound + TOL), np.max(np.abs(T) - bound)
    assert np.all(np.abs(T - T_prev) / cfg.Ts <= cfg.torque_rate_max + TOL)
    assert np.all(np.abs(log["torque_mpc_rate"]) <= cfg.torque_rate_max + TOL)
    lam_eff = np.maximum(lam, np.maximum(np.abs(T_prev), np.abs(T)))       # the env's execution-level bound
    # the motor's step mean lags its saturated reference when the bound shrinks (PID + current loop): bound
    # of this or the previous step, 1 mN·m for the decaying tail
    motor_bound = np.maximum(lam_eff, np.r_[lam_eff[:1], lam_eff[:-1]])
    assert np.all(np.abs(Tm) <= motor_bound + 1e-3), np.max(np.abs(Tm) - motor_bound)
    assert np.all(np.abs(T) <= cfg.authority_max + TOL)


def _weave(env: gym.Env, seed: int) -> None:
    """Open-loop driver weaving ±0.2 rad at the wheel (period 3 s): the automation always has work to do."""
    env.reset(seed=seed)
    t, done = 0.0, False
    while not done:
        a = np.array([0.13 * np.sin(2.0 * np.pi * t / 3.0)], dtype=np.float32)
        _, _, terminated, truncated, _ = env.step(a)
        t += 0.05
        done = terminated or truncated


def _run_with_faults(env: gym.Env, driver: Any, seed: int, faults: Iterable[int], mode: str
                     ) -> tuple[FaultyQP, list[dict[str, Any]]]:
    nmpc = env.unwrapped.nmpc
    real = nmpc._daqp
    qp = nmpc._daqp = FaultyQP(real, faults, mode)
    infos: list[dict[str, Any]] = []
    step = env.step

    def recording_step(action: Any) -> Any:
        out = step(action)
        infos.append(out[4])
        return out

    env.step = recording_step         # type: ignore[method-assign]
    try:
        if driver == "weave":
            _weave(env, seed)
        else:
            run_episode(env, driver, seed)
    finally:
        nmpc._daqp = real
        del env.step
    return qp, infos


@pytest.mark.parametrize("mode", ["infeasible", "timeout", "nan", "huge"])
@pytest.mark.parametrize(("use_case", "arbitration", "scenario"), CASES, ids=[f"{u}-{a}" for u, a, _ in CASES])
def test_injected_qp_faults_use_the_fallback(use_case: str, arbitration: str, scenario: dict[str, Any],
                                             mode: str) -> None:
    env = _make(use_case, arbitration, scenario)
    failures0 = env.unwrapped.nmpc.failures
    faults = set(range(3, 400, 7)) | {40, 41, 42, 43, 44, 45}      # singles and a streak (ramp to zero)
    qp, infos = _run_with_faults(env, "weave", seed=7, faults=faults, mode=mode)
    log = env.unwrapped.episode_log
    status = log["nmpc_status"]
    assert qp.injected > 10
    assert len(log) == round(scenario["duration"] / 0.05) or infos[-1]["crashed"] or infos[-1]["road_departure"]
    # every injected fault is a fallback step, flagged in info and the log, counted in the KPIs
    assert int((status > 0).sum()) == qp.injected
    assert [i["nmpc_status"] for i in infos] == status.astype(int).tolist()
    assert set(np.unique(status)) <= {-1, 0, 1, 2}
    assert 2 in status      # the streak of 6 > fallback_ramp_after = 3 ramps the torque to zero
    assert infos[-1]["kpis"]["nmpc_failures"] == qp.injected
    assert env.unwrapped.nmpc.failures - failures0 == qp.injected
    assert np.any((status[:-1] > 0) & (status[1:] == 0))     # the solver recovers after a fault
    assert np.max(np.abs(log["torque_mpc"])) > 1.0           # the automation was working when the faults hit
    _check_bounds(env)
    assert all(set(INFO_KEYS) <= set(i) for i in infos)
    assert np.all(np.isfinite(np.column_stack([log[k] for k in ("torque_mpc", "torque_motor", "e_y")])))


@pytest.mark.parametrize("seed", [100, 7])
def test_faults_with_a_scripted_driver(seed: int, driver: Any) -> None:
    """The study's episode loop (scripted driver from the default population) under random faults."""
    env = _make(*CASES[0])
    rng = np.random.default_rng(seed)
    qp, infos = _run_with_faults(env, driver, seed=seed, faults=set(rng.integers(0, 180, 40).tolist()),
                                 mode="nan")
    log = env.unwrapped.episode_log
    assert int((log["nmpc_status"] > 0).sum()) == qp.injected == infos[-1]["kpis"]["nmpc_failures"]
    _check_bounds(env)


@pytest.mark.parametrize(("use_case", "arbitration", "scenario"), CASES[:1] + CASES[2:],
                         ids=["Corrective-fuzzy", "Evasive-rules"])
def test_every_solve_failing_ramps_to_zero(use_case: str, arbitration: str, scenario: dict[str, Any]) -> None:
    """A solver that never succeeds: the torque reference ramps to 0 and stays there; the episode completes."""
    env = _make(use_case, arbitration, scenario)
    qp, infos = _run_with_faults(env, "weave", seed=3, faults=range(10_000), mode="infeasible")
    log = env.unwrapped.episode_log
    status = log["nmpc_status"]
    ran = status >= 0
    assert np.all(status[ran] > 0)
    assert infos[-1]["kpis"]["nmpc_failures"] == int(ran.sum()) == qp.injected
    assert np.all(log["torque_mpc"] == 0.0)
    _check_bounds(env)


def test_compiled_kernel_failure_uses_the_fallback() -> None:
    env = _make(*CASES[1])
    nmpc = env.unwrapped.nmpc
    if nmpc.backend != "compiled":
        pytest.skip("the compiled QP-build kernel is not in use (no gcc / cache)")
    real = nmpc._cfun
    calls = {"n": 0}

    class FailingKernel:
        def __getattr__(self, name: str) -> Any:
            return getattr(real, name)

        def __call__(self) -> int:
            calls["n"] += 1
            return real() if calls["n"] % 4 else 1

    nmpc._cfun = FailingKernel()
    try:
        _weave(env, 5)
    finally:
        nmpc._cfun = real
    log = env.unwrapped.episode_log
    assert int((log["nmpc_status"] > 0).sum()) == calls["n"] // 4
    _check_bounds(env)


def test_solver_exception_is_absorbed() -> None:
    env = _make(*CASES[1])
    qp, infos = _run_with_faults(env, "weave", seed=1, faults={10, 20}, mode="raise")
    assert qp.injected == 2
    assert infos[-1]["kpis"]["nmpc_failures"] == 2


_FAULT_ENV: list[gym.Env] = []


def _fault_env() -> gym.Env:
    if not _FAULT_ENV:
        _FAULT_ENV.append(_make("Corrective", "fixed:8.0", {**OVERTAKE, "duration": 6.0}))
    return _FAULT_ENV[0]


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(faults=st.sets(st.integers(0, 120), max_size=60), mode=st.sampled_from(["infeasible", "nan", "huge"]),
       seed=st.integers(0, 2**16))
def test_random_fault_steps_property(faults: set[int], mode: str, seed: int) -> None:
    env = _fault_env()
    qp, infos = _run_with_faults(env, "weave", seed=seed, faults=faults, mode=mode)
    log = env.unwrapped.episode_log
    assert int((log["nmpc_status"] > 0).sum()) == qp.injected == infos[-1]["kpis"]["nmpc_failures"]
    _check_bounds(env)
    assert infos[-1]["kpis"]["l"] == len(log)
