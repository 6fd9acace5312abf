"""Tests of the shared-steering NMPC (sharedenv/control/nmpc/).

The compiled QP code is built at most once per test session (``rti`` fixture, backend "auto": the on-disk
cache or one gcc build; the uncompiled CasADi path when no compiler is available).

Golden regeneration (after an intended change of the problem or the solver):

    .venv/bin/python tests/test_nmpc.py --regenerate-golden
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from model_plant import ModelPlant

from sharedenv.config import CORRECTIVE_NMPC, EVASIVE_NMPC, NmpcConfig
from sharedenv.control.nmpc.codegen import NO_COMPILER, load_kernel
from sharedenv.control.nmpc.model import (
    NX,
    P_EPSI,
    P_EY,
    P_OMEGA,
    P_PSI,
    P_R,
    P_T,
    P_THETA,
    P_VX,
    P_VY,
    P_Y,
    lane_local_state,
)
from sharedenv.control.nmpc.solver import SharedSteeringNMPC, solve_many

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "nmpc_golden_corrective.npz"
TOL = 1e-6


@pytest.fixture(scope="session")
def rti() -> SharedSteeringNMPC:
    return SharedSteeringNMPC(CORRECTIVE_NMPC, backend="auto")


@pytest.fixture(scope="session")
def rti_evasive() -> SharedSteeringNMPC:
    return SharedSteeringNMPC(EVASIVE_NMPC, backend="auto")


@pytest.fixture(scope="session")
def plant() -> ModelPlant:
    return ModelPlant()


class ExecutionPlant:
    """sharedenv.physics.steering.ExecutionLoop (1 kHz PID + EPS + column + vehicle) on a straight road, hands off,
    seen through the NMPC's lane-local state (X = 0, Y = e_y, Ψ = e_Ψ; T = the last command)."""

    def __init__(self) -> None:
        from sharedenv.physics.steering import ExecutionLoop

        self.loop = ExecutionLoop()

    def reset(self, e_y: float, vx: float) -> None:
        self.loop.reset(0.0, e_y, 0.0, vx)

    def advance(self, torque_start: float, torque_end: float, authority: float) -> None:
        self.loop.advance(torque_start, torque_end, authority, 0.0, 0, 0.0)

    def local_state(self) -> np.ndarray:
        from sharedenv.physics import steering as st

        s = self.loop.state
        return lane_local_state(s[st.IY], s[st.IPSI], s[st.IVX], s[st.IVY], s[st.IR], s[st.ITHETA], s[st.IOMEGA], 0.0)


@pytest.fixture(scope="session")
def exec_plant() -> ExecutionPlant | ModelPlant:
    """The plant helper's 1 kHz execution loop when available, else the NMPC's own model at 1 ms."""
    try:
        return ExecutionPlant()
    except ImportError:
        return ModelPlant()


def closed_loop(nmpc: SharedSteeringNMPC, plant: ModelPlant, authority: float | np.ndarray, steps: int,
                e_y0: float = 1.0, vx: float = 25.0, ey_upper=None, T0: float = 0.0,
                shadow: SharedSteeringNMPC | None = None) -> dict[str, np.ndarray]:
    """Closed loop NMPC + 1 kHz plant; ``ey_upper(t)`` -> (N+1,) bounds; ``shadow`` solves the same states."""
    nmpc.reset()
    if shadow is not None:
        shadow.reset()
    plant.reset(e_y0, vx)
    lam = np.broadcast_to(np.asarray(authority, dtype=float), (steps,))
    T = T0
    log: dict[str, list] = {k: [] for k in ("t", "e_y", "T", "T0", "rate", "status", "lam", "shadow", "eyu")}
    for i in range(steps):
        t = i * nmpc.config.Ts
        x0 = plant.local_state()
        x0[P_T] = T
        eyu = ey_upper(t) if ey_upper is not None else None
        sol = nmpc.solve(x0, float(lam[i]), ey_upper=eyu)
        if shadow is not None:
            log["shadow"].append(shadow.solve(x0, float(lam[i]), ey_upper=eyu).torque)
        log["t"].append(t)
        log["e_y"].append(x0[P_EY])
        log["T"].append(sol.torque)
        log["T0"].append(sol.torque_start)
        log["rate"].append(sol.torque_rate)
        log["status"].append(sol.status)
        log["lam"].append(lam[i])
        log["eyu"].append(np.nan if eyu is None else eyu[0])
        plant.advance(sol.torque_start, sol.torque, float(lam[i]))
        T = sol.torque
    return {k: np.asarray(v, dtype=float) for k, v in log.items()}


@pytest.mark.parametrize("lam", [3.0, 8.0, 12.0])
def test_closed_loop_converges_and_respects_hard_bounds(rti, exec_plant, lam):
    log = closed_loop(rti, exec_plant, lam, steps=130)
    cfg = rti.config
    assert (log["status"] == 0).all()
    assert np.abs(log["T"]).max() <= lam + TOL
    assert np.abs(log["rate"]).max() <= cfg.torque_rate_max + TOL
    # the commanded torque sequence itself moves within the rate bound from period to period
    assert np.abs(np.diff(np.r_[0.0, log["T"]])).max() <= cfg.torque_rate_max * cfg.Ts + TOL
    after = log["t"] >= 5.0
    assert np.abs(log["e_y"][after]).max() < 0.05
    assert log["e_y"][0] == pytest.approx(1.0)


def _golden_run(rti: SharedSteeringNMPC, plant: ModelPlant, converged: SharedSteeringNMPC) -> dict:
    return closed_loop(rti, plant, 8.0, steps=60, shadow=converged)


def test_rti_matches_converged_and_golden(rti, plant):
    converged = SharedSteeringNMPC(CORRECTIVE_NMPC, solver="converged")
    log = _golden_run(rti, plant, converged)
    assert np.abs(log["T"] - log["shadow"]).max() <= 0.1
    gold = np.load(GOLDEN)
    np.testing.assert_allclose(log["T"], gold["T"], atol=float(gold["atol_T"]), rtol=0)
    np.testing.assert_allclose(log["e_y"], gold["e_y"], atol=float(gold["atol_ey"]), rtol=0)
    np.testing.assert_allclose(log["shadow"], gold["T_converged"], atol=float(gold["atol_T_converged"]),
                               rtol=0)


def evasive_window(cfg: NmpcConfig, start: float = 1.0, end: float = 3.0):
    """e_ymax(k) = −1.25 m for the stages whose time t + k·Ts lies in [start, end], else 1.5 m (eq. 20)."""
    k = np.arange(cfg.N + 1) * cfg.Ts

    def bounds(t: float) -> np.ndarray:
        tk = t + k
        return np.where((tk >= start) & (tk <= end), -1.25, 1.5)

    return bounds


def test_evasive_window_moves_right_and_back(rti_evasive, exec_plant):
    cfg = rti_evasive.config
    log = closed_loop(rti_evasive, exec_plant, 12.0, steps=160, e_y0=0.0, vx=105 / 3.6,
                      ey_upper=evasive_window(cfg))
    assert (log["status"] == 0).all()
    assert log["e_y"].min() <= -1.0                          # moved right by at least 1 m
    assert np.abs(log["e_y"][log["t"] >= 7.0]).max() < 0.1     # came back to the lane centre
    assert np.abs(log["T"]).max() <= 12.0 + TOL
    assert np.abs(log["rate"]).max() <= cfg.torque_rate_max + TOL
    inside = log["eyu"] < 0
    overshoot = float(np.max(log["e_y"][inside] - log["eyu"][inside]))
    print(f"evasive soft-bound overshoot: {overshoot:.3f} m")   # reported (pytest -s); soft bound
    assert overshoot < 1.0


def test_warm_started_qp_equals_cold_qp(rti_evasive, plant):
    """Along the evasive loop (the active set changes as the window passes) the QP warm-started from the
    previous working set has the cold-start solution and satisfies stationarity z + Mᵀλ = 0 (LDP form)."""
    cfg, d, L = rti_evasive.config, rti_evasive._daqp, rti_evasive._L
    window = evasive_window(cfg)
    rti_evasive.reset()
    plant.reset(0.0, 105 / 3.6)
    T = 0.0
    for i in range(90):
        x0 = plant.local_state()
        x0[P_T] = T
        sol = rti_evasive.solve(x0, 12.0, ey_upper=window(i * cfg.Ts))
        assert sol.ok
        z_warm, lam, sense = d.x.copy(), d.lam.copy(), d.sense.copy()
        assert np.abs(z_warm + lam[:L.nv] + rti_evasive._M.T @ lam[L.nv:]).max() < 1e-8
        d.cold_set()
        assert d()[0] == 1
        np.testing.assert_allclose(d.x, z_warm, atol=1e-9, rtol=0)
        d.sense[:] = sense
        plant.advance(sol.torque_start, sol.torque, 12.0)
        T = sol.torque


@settings(max_examples=25, deadline=None)
@given(e_y=st.floats(0.1, 1.5), lam_lo=st.floats(1.0, 11.0), dlam=st.floats(0.5, 6.0),
       sign=st.sampled_from([-1.0, 1.0]))
def test_higher_authority_gives_larger_torque(rti, e_y, lam_lo, dlam, sign):
    lam_hi = min(lam_lo + dlam, 12.0)
    x0 = np.zeros(NX)
    x0[[P_Y, P_EY]] = sign * e_y
    x0[P_VX] = 25.0
    torques = []
    for lam in (lam_lo, lam_hi):
        rti.reset()
        sol = rti.solve(x0, lam)
        assert sol.ok
        torques.append(sol.torque)
    assert -sign * torques[0] > 0                                # steers back towards the centre
    assert abs(torques[1]) >= abs(torques[0]) - 1e-9


@pytest.mark.parametrize("rho", [1 / 300, -1 / 300])
def test_curved_road_reference_from_curvature(rti, plant, rho):
    """A curve starting at t = 0 (R = 300 m, 90 km/h): with the curvature profile the car follows the lane;
    told nothing about the curve it ends far off the centre."""
    N = rti.config.N

    def run(curvature: np.ndarray | None) -> np.ndarray:
        rti.reset()
        plant.reset(0.0, 25.0)
        T, ey = 0.0, []
        for _ in range(100):
            x0 = plant.local_state()
            x0[P_T] = T
            sol = rti.solve(x0, 8.0, curvature=curvature)
            assert sol.ok
            plant.advance(sol.torque_start, sol.torque, 8.0, curvature=rho)
            T = sol.torque
            ey.append(plant.state[P_EY])
        return np.asarray(ey)

    ey = run(np.full(N + 1, rho))
    assert np.abs(ey).max() < 0.25 and abs(ey[-1]) < 0.03
    assert plant.state[P_R] == pytest.approx(rho * 25.0, rel=0.05)
    assert np.abs(run(None)[-1]) > 0.5


def test_nan_state_gives_flagged_fallback(rti):
    rti.reset()
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    x0[P_EY] = x0[P_Y] = 0.5
    good = rti.solve(x0, 8.0)
    failures = rti.failures
    bad = x0.copy()
    bad[P_EY] = np.nan
    bad[P_T] = good.torque
    sol = rti.solve(bad, 8.0)
    assert sol.status == 1 and not sol.ok
    assert np.isfinite(sol.torque) and np.isfinite(sol.predicted).all()
    assert abs(sol.torque - good.torque) <= rti.config.torque_rate_max * rti.config.Ts + TOL
    assert rti.failures == failures + 1
    nan_torque = x0.copy()
    nan_torque[P_T] = np.nan                                      # even T unknown: uses the last command
    assert np.isfinite(rti.solve(nan_torque, np.nan).torque)


def test_inconsistent_corridor_is_flagged(rti):
    rti.reset()
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    N = rti.config.N
    sol = rti.solve(x0, 8.0, ey_upper=np.full(N + 1, -1.0), ey_lower=np.full(N + 1, 1.0))
    assert sol.status == 1 and np.isfinite(sol.torque)


def test_repeated_qp_failure_ramps_torque_to_zero(rti):
    cfg = rti.config
    rti.reset()
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    x0[P_T] = 9.0
    old = rti._daqp.settings.iter_limit
    rti._daqp.settings.iter_limit = 0                            # every QP now ends with EXIT_ITERLIMIT
    try:
        statuses, torques, T = [], [], 9.0
        for _ in range(cfg.fallback_ramp_after + 4):
            x0[P_T] = T
            sol = rti.solve(x0, 12.0)
            statuses.append(sol.status)
            assert abs(sol.torque - T) <= cfg.torque_rate_max * cfg.Ts + TOL
            T = sol.torque
            torques.append(T)
    finally:
        rti._daqp.settings.iter_limit = old
    K = cfg.fallback_ramp_after
    assert statuses[:K] == [1] * K and set(statuses[K:]) == {2}
    assert torques[-1] == 0.0
    rti.reset()
    assert rti.solve(x0, 12.0).ok                                # recovers once the QP solves again


def test_authority_drop_12_to_3(rti, exec_plant):
    """λ drops 12 -> 3 N·m while the torque commanded under λ = 12 is 10 N·m (and the error asks for more):
    the torque falls at the rate limit along the bound max(λ, |T0| − Ṫmax·Ts), then stays ≤ λ."""
    cfg = rti.config
    steps = 40
    lam = np.full(steps, 3.0)
    log = closed_loop(rti, exec_plant, lam, steps=steps, e_y0=-1.0, T0=10.0)
    assert (log["status"] == 0).all()
    dmax = cfg.torque_rate_max * cfg.Ts
    for i in range(1, steps):
        bound = max(log["lam"][i], abs(log["T0"][i]) - dmax)
        assert abs(log["T"][i]) <= bound + TOL
        assert abs(log["T"][i] - log["T0"][i]) <= dmax + TOL
    # 10 -> 3 N·m at 5 N·m per period: within the bound after 2 periods, and exactly on the bound on the way
    assert log["T"][0] == pytest.approx(10.0 - dmax, abs=1e-9)
    assert np.abs(log["T"][1:]).max() <= 3.0 + TOL


def test_compiled_and_uncompiled_agree(rti, plant):
    if rti.backend != "compiled":
        pytest.skip("no compiled backend on this machine")
    casadi = SharedSteeringNMPC(CORRECTIVE_NMPC, backend="casadi")
    log = closed_loop(rti, plant, 8.0, steps=30, shadow=casadi)
    assert np.abs(log["T"] - log["shadow"]).max() < 1e-8


def test_cache_hit_and_missing_cache(rti, tmp_path, monkeypatch):
    if rti.backend != "compiled":
        pytest.skip("no compiled backend on this machine")
    args = (rti.config, rti.vehicle, rti.steering)
    hit = load_kernel(*args, build=False)
    assert not isinstance(hit, str) and Path(hit.lib._name).exists()
    monkeypatch.setenv("SHAREDENV_CACHE", str(tmp_path))
    assert load_kernel(*args, build=False) == NO_COMPILER
    monkeypatch.setattr("shutil.which", lambda name: None)          # an empty cache and no compiler
    with pytest.raises(ValueError):
        SharedSteeringNMPC(rti.config, backend="compiled")
    with pytest.warns(RuntimeWarning, match="no gcc on PATH"):
        assert SharedSteeringNMPC(rti.config, backend="auto").backend == "casadi"


def test_zero_authority_releases_the_wheel(rti):
    """λ = 0 (manual): the torque bound max(0, |T0| − k·Ṫmax·Ts) ramps the torque to 0 at the rate limit."""
    cfg = rti.config
    rti.reset()
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    x0[[P_Y, P_EY]] = -0.5
    T, torques = 7.0, []
    for _ in range(4):
        x0[P_T] = T
        sol = rti.solve(x0, 0.0)
        assert sol.ok
        T = sol.torque
        torques.append(T)
    np.testing.assert_allclose(torques, [2.0, 0.0, 0.0, 0.0], atol=1e-6)
    assert cfg.torque_rate_max * cfg.Ts == pytest.approx(5.0)


def test_pickle_round_trip_keeps_the_warm_start(rti):
    import pickle

    rti.reset()
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    x0[[P_Y, P_EY]] = 0.8
    first = rti.solve(x0, 8.0)
    clone = pickle.loads(pickle.dumps(rti))
    x0[P_T] = first.torque
    a, b = rti.solve(x0, 8.0), clone.solve(x0, 8.0)
    assert clone.backend == rti.backend
    assert a.torque == b.torque and np.array_equal(a.predicted, b.predicted)


def test_wrong_shapes_and_names_raise(rti):
    with pytest.raises(ValueError):
        SharedSteeringNMPC(CORRECTIVE_NMPC, solver="sqp")
    with pytest.raises(ValueError):
        SharedSteeringNMPC(CORRECTIVE_NMPC, backend="gpu")
    with pytest.raises(ValueError):
        rti.solve(np.zeros(NX - 1), 8.0)
    with pytest.raises(ValueError):
        rti.solve(np.zeros(NX), 8.0, ey_upper=np.zeros(rti.config.N))
    with pytest.raises(ValueError):
        rti.solve(np.zeros(NX), 8.0, curvature=np.zeros((rti.config.N + 1, 1)))


def test_solution_fields(rti):
    rti.reset()
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    x0[P_EY] = x0[P_Y] = 0.3
    sol = rti.solve(x0, 5.0)
    N = rti.config.N
    assert sol.predicted.shape == (N + 1, NX)
    np.testing.assert_allclose(sol.predicted[0], x0)
    assert sol.predicted[1, P_T] == pytest.approx(sol.torque)
    assert sol.torque == pytest.approx(sol.torque_start + rti.config.Ts * sol.torque_rate)
    assert sol.iterations == 1 and sol.solve_ms > 0 and sol.status == 0


def _regenerate_golden() -> None:
    rti = SharedSteeringNMPC(CORRECTIVE_NMPC, backend="auto")
    converged = SharedSteeringNMPC(CORRECTIVE_NMPC, solver="converged")
    log = _golden_run(rti, ModelPlant(), converged)
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez(GOLDEN, T=log["T"], e_y=log["e_y"], T_converged=log["shadow"], atol_T=1e-6, atol_ey=1e-7,
             atol_T_converged=1e-4)
    print(f"wrote {GOLDEN}: max |T_rti - T_converged| = {np.abs(log['T'] - log['shadow']).max():.3e} N·m")


if __name__ == "__main__":
    if "--regenerate-golden" in sys.argv:
        _regenerate_golden()


# ------------------------------------------------------------------------------------------- conversions

def test_lane_local_state_places_the_plant_state_in_the_nmpc_frame():
    x = lane_local_state(0.4, -0.02, 25.0, 0.1, 0.05, 0.3, -0.2, 2.5)
    assert x.shape == (NX,)
    assert x[0] == 0.0 and x[P_Y] == x[P_EY] == 0.4 and x[P_PSI] == x[P_EPSI] == -0.02
    assert (x[P_VX], x[P_VY], x[P_R], x[P_THETA], x[P_OMEGA], x[P_T]) == (25.0, 0.1, 0.05, 0.3, -0.2, 2.5)


def test_execution_bound_keeps_a_rate_limited_ramp_down_and_is_lambda_otherwise():
    nmpc = SharedSteeringNMPC(CORRECTIVE_NMPC, backend="auto")
    x0 = lane_local_state(0.5, 0.0, 25.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    sol = nmpc.solve(x0, 8.0)
    assert sol.ok and sol.execution_bound == max(8.0, abs(sol.torque_start), abs(sol.torque))
    assert sol.execution_bound == 8.0          # |T| ≤ λ: the bound is λ
    x0[P_T] = 12.0                              # authority drops below the current torque
    sol = nmpc.solve(x0, 3.0)
    assert sol.execution_bound == 12.0 and abs(sol.torque) <= 12.0
    assert sol.torque >= 12.0 - CORRECTIVE_NMPC.torque_rate_max * CORRECTIVE_NMPC.Ts - 1e-9
    x0[P_T] = float("nan")                      # a fallback carries its bound too
    bad = nmpc.solve(x0, 3.0)
    assert bad.status in (1, 2) and math.isfinite(bad.execution_bound) and bad.execution_bound >= 3.0


def _random_problem(rng: np.random.Generator, cfg: NmpcConfig) -> tuple:
    x0 = np.zeros(NX)
    x0[P_VX] = rng.uniform(15.0, 30.0)
    x0[P_EY] = rng.normal(0.0, 1.0)
    x0[P_EPSI] = rng.normal(0.0, 0.05)
    x0[P_T] = rng.normal(0.0, 3.0)
    upper = np.full(cfg.N + 1, cfg.ey_max) if rng.random() < 0.7 else np.full(cfg.N + 1, rng.uniform(-1.5, 0.5))
    bad = rng.random() < 0.05                                 # now and then an input the solve must refuse
    if bad:
        x0[P_R] = math.nan
    return x0, float(rng.uniform(0.0, 14.0)), upper, None, rng.normal(0.0, 2e-3, cfg.N + 1)


def _same_solution(a, b) -> bool:
    return (a.torque == b.torque and a.torque_start == b.torque_start and a.torque_rate == b.torque_rate
            and a.status == b.status and a.iterations == b.iterations and a.execution_bound == b.execution_bound
            and np.array_equal(a.predicted, b.predicted, equal_nan=True))


@pytest.mark.parametrize("cfg", [CORRECTIVE_NMPC, EVASIVE_NMPC], ids=["corrective", "evasive"])
def test_one_call_c_solve_and_batch_equal_the_python_path_bit_for_bit(cfg):
    """The fused C entry (the default compiled path) and the batched entry reproduce the step-by-step Python
    path exactly: solutions, warm starts, fallbacks and QP iteration counts over a closed sequence of problems."""
    fused, stepwise = SharedSteeringNMPC(cfg), SharedSteeringNMPC(cfg)
    if fused._fused is None:
        pytest.skip("no compiled backend or no bit-compatible BLAS: the Python path is the only one")
    stepwise._fused = None
    batch = [SharedSteeringNMPC(cfg) for _ in range(3)]
    singles = [SharedSteeringNMPC(cfg) for _ in range(3)]
    rng = np.random.default_rng(42)
    for _ in range(60):
        prob = _random_problem(rng, cfg)
        a, b = fused.solve(*prob), stepwise.solve(*prob)
        assert _same_solution(a, b)
        assert np.array_equal(fused._ubar, stepwise._ubar) and fused.failures == stepwise.failures
        assert fused.last_qp_iterations == stepwise.last_qp_iterations
        probs = [_random_problem(rng, cfg) for _ in batch]
        many = solve_many(batch, probs)
        for c, s, p, m in zip(singles, batch, probs, many, strict=True):
            assert _same_solution(c.solve(*p), m) and np.array_equal(c._ubar, s._ubar)
    assert fused.failures > 0                 # the refused inputs took the fallback in both paths


@pytest.mark.parametrize("cfg", [CORRECTIVE_NMPC, EVASIVE_NMPC], ids=["corrective", "evasive"])
def test_qp_build_output_is_only_read_by_daqp_and_its_constant_part_holds(cfg):
    """The QP build leaves the output's constant entries to the library's init entry (written once per buffer):
    sound because DAQP never writes the buffer it is given (it copies M before scaling it). Over a sequence of
    solves, DAQP leaves every bit of the output as it was, and a buffer solved on many times gives the same bits
    as a fresh one."""
    solver = SharedSteeringNMPC(cfg)
    if solver.backend != "compiled":
        pytest.skip("no compiled backend on this machine")
    kernel, L = solver._cfun, solver._L
    rng = np.random.default_rng(7)
    solved: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(40):
        solver._pack(*_random_problem(rng, cfg))
        solver._p[L.p_u] = rng.normal(0.0, 2.0, cfg.N)
        if kernel() != 0:
            continue
        before = kernel.out.copy()
        solver._daqp()
        assert np.array_equal(kernel.out.view(np.int64), before.view(np.int64))
        solved.append((kernel.inp.copy(), before))
    assert len(solved) > 30
    p, out = solved[-1]
    fresh = type(kernel)(kernel.path, L).answer(p)
    assert fresh is not None and np.array_equal(fresh.view(np.int64), out.view(np.int64))


def test_controllers_in_several_threads_give_the_sequential_solutions():
    """Controllers of one compiled library share its static work arrays; solved from four Python threads at
    once they give exactly the solutions of solving the same sequences one controller after another (the
    library keeps the GIL during a call, so the threads cannot overwrite each other's work)."""
    import threading

    cfg = CORRECTIVE_NMPC
    rng = np.random.default_rng(11)
    problems = [[_random_problem(rng, cfg) for _ in range(150)] for _ in range(4)]
    want = []
    for seq in problems:
        c = SharedSteeringNMPC(cfg)
        want.append([c.solve(*prob) for prob in seq])
    got: list[list] = [[] for _ in problems]
    barrier = threading.Barrier(len(problems))

    def run(k: int) -> None:
        c = SharedSteeringNMPC(cfg)
        barrier.wait()
        got[k] = [c.solve(*prob) for prob in problems[k]]

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(problems))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for w, g in zip(want, got, strict=True):
        assert len(g) == len(w) and all(_same_solution(a, b) for a, b in zip(w, g, strict=True))


def test_one_call_c_solve_reports_qp_failures(rti):
    """A QP that never converges (iteration limit 0) fails inside the C entry: the fallback follows, counted."""
    if rti._fused is None:
        pytest.skip("no fused C solve")
    x0 = np.zeros(NX)
    x0[P_VX] = 25.0
    rti.reset()
    failures = rti.failures
    old = rti._daqp.settings.iter_limit
    rti._daqp.settings.iter_limit = 0
    try:
        sol = rti.solve(x0, 8.0)
    finally:
        rti._daqp.settings.iter_limit = old
    assert sol.status == 1 and rti.failures == failures + 1 and rti._fused.result[0] == 3.0
    rti.reset()


def _ldp_results(solver: SharedSteeringNMPC, out: np.ndarray, sense: np.ndarray, settings) -> list[tuple]:
    """One QP (the kernel output ``out`` with working set ``sense``) solved by libdaqp.so's ``daqp_quadprog``
    and by the kernel library's transcription, each on its own copies: (exit flag, iterations, soft slack, bits
    of x and λ if solved, whether the input stayed unchanged)."""
    import ctypes

    from sharedenv.control.nmpc.daqp import _DaqpProblem, _DaqpResult

    L = solver._L
    got = []
    for fn in (solver._daqp._fn, solver._cfun.lib.sharedenv_nmpc_ldp):
        buf, sen = out.copy(), sense.astype(np.int32).copy()
        x, lam = np.full(L.nv, -7.0), np.full(L.m, -7.0)
        base, item = buf.ctypes.data, buf.itemsize
        qp = _DaqpProblem(L.nv, L.m, L.nv, None, None, base + L.o_M.start * item, base + L.o_bu.start * item,
                          base + L.o_bl.start * item, sen.ctypes.data)
        res = _DaqpResult()
        res.x, res.lam, res.iter, res.exitflag, res.soft_slack = x.ctypes.data, lam.ctypes.data, -99, -99, -1.0
        fn.argtypes = [ctypes.c_void_p] * 3
        fn(ctypes.byref(res), ctypes.byref(qp), ctypes.byref(settings))
        solved = res.exitflag in (1, 2)         # else DAQP leaves x, λ and the slack as its malloc gave them
        got.append((res.exitflag, res.iter, res.soft_slack if solved else None,
                    x.view(np.int64).tolist() if solved else None, lam.view(np.int64).tolist() if solved else None,
                    np.array_equal(buf.view(np.int64), out.view(np.int64))))
    return got


@pytest.mark.parametrize("cfg", [CORRECTIVE_NMPC, EVASIVE_NMPC, dataclasses.replace(CORRECTIVE_NMPC, N=13)],
                         ids=["corrective", "evasive", "horizon-13"])
def test_compiled_ldp_solver_returns_daqps_bits(cfg):
    """The kernel library's QP solver transcribes DAQP v0.5.0 (sharedenv/control/nmpc/ldp.py): on the QPs of
    random problems, with perturbed bounds, working sets and settings, zero rows, equal and crossing bounds and
    non-finite entries, it returns libdaqp.so's exit flag, iteration count, x and λ bit for bit, and neither
    writes the QP it is given."""
    import copy

    solver = SharedSteeringNMPC(cfg)
    if solver.backend != "compiled":
        pytest.skip("no compiled backend on this machine")
    kernel, L = solver._cfun, solver._L
    rng = np.random.default_rng(2024)
    flags: set[int] = set()
    iterations: set[int] = set()
    cases = 0
    while cases < 400:
        solver._pack(*_random_problem(rng, cfg))
        solver._p[L.p_u] = rng.normal(0.0, 1.0, cfg.N)
        if kernel() != 0:
            continue
        out = kernel.out.copy()
        sense = solver._daqp.sense.copy()
        settings = copy.copy(solver._daqp.settings)
        kind = cases % 8
        general = np.arange(L.nv, L.m)
        if kind == 1:                                   # tightened bounds: several iterations, some infeasible
            out[L.o_bu][general] -= np.abs(rng.normal(0.0, 0.5, general.size)) * (rng.random(general.size) < 0.3)
            out[L.o_bl][general] += np.abs(rng.normal(0.0, 0.5, general.size)) * (rng.random(general.size) < 0.3)
        elif kind == 2:                                 # a random working set, general rows included
            sense[:] = 0
            pick = rng.choice(L.m, size=int(rng.integers(1, 40)), replace=False)
            sense[pick] = rng.choice([1, 3], size=pick.size)
        elif kind == 3:                                 # equal (active, immutable) and crossing bounds
            i = int(rng.choice(general))
            out[L.o_bl][i] = out[L.o_bu][i] = 0.5 * (out[L.o_bl][i] + out[L.o_bu][i]) if rng.random() < 0.7 else 0.0
            if rng.random() < 0.3:
                out[L.o_bl][i] = out[L.o_bu][i] + 1.0
        elif kind == 4:                                 # a zero row (ignored) and a non-finite entry (dense)
            m = out[L.o_M].reshape(-1, L.nv)
            m[int(rng.integers(0, m.shape[0]))] = 0.0
            if rng.random() < 0.5:
                m[int(rng.integers(0, m.shape[0])), int(rng.integers(0, cfg.N))] = rng.choice([np.inf, np.nan])
        elif kind == 5:                                 # other settings
            settings.primal_tol = float(rng.choice([1e-9, 1e-6, 1e-3]))
            settings.iter_limit = int(rng.choice([1, 2, 3, 1000]))
            settings.pivot_tol = float(rng.choice([1e-6, 1e-2, 2.0]))
            settings.zero_tol = float(rng.choice([1e-11, 1e-4]))
            settings.cycle_tol = int(rng.choice([0, 10]))
        elif kind == 6:                                 # every slack active, then none
            sense[:] = 0 if rng.random() < 0.5 else sense
        a, b = _ldp_results(solver, out, sense, settings)
        assert a == b, f"case {cases} (kind {kind}): flag/iter {a[:2]} vs {b[:2]}"
        assert a[5], "the solver wrote its input"
        flags.add(a[0])
        iterations.add(a[1])
        cases += 1
    assert {1, -1, -4, -6} <= flags and max(iterations) >= 5


def test_hot_path_solution_equals_the_dataclass_and_stays_frozen():
    from sharedenv.control.nmpc.solver import NmpcSolution, _solution

    pred = np.arange(6.0)
    values = (1.5, -0.25, 3.0, pred, 0, 1, 0.125, True, 4.0)
    fast, slow = _solution(*values), NmpcSolution(*values)
    assert fast == slow and repr(fast) == repr(slow) and fast.predicted is pred
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.torque = 0.0  # type: ignore[misc]


def test_packed_problem_holds_each_default_or_given_vector_whatever_came_before(rti):
    """``_pack`` writes a default stage vector only when the packed vector does not hold it already: over any
    sequence of given and omitted vectors, the packed vector holds what a fresh controller's would."""
    rng = np.random.default_rng(5)
    cfg, L = rti.config, rti._L
    defaults = (np.full(cfg.N + 1, cfg.ey_max), np.full(cfg.N + 1, cfg.ey_min), np.zeros(cfg.N + 1))
    x0 = np.zeros(NX)
    x0[P_VX] = 20.0
    for _ in range(60):
        args = [rng.uniform(0.5, 2.0, cfg.N + 1) if rng.random() < 0.5 else None,
                rng.uniform(-2.0, -0.5, cfg.N + 1) if rng.random() < 0.5 else None,
                rng.normal(0.0, 1e-3, cfg.N + 1) if rng.random() < 0.5 else None]
        rti._pack(x0, 5.0, *args)
        for sl, vector, default in zip((L.p_eyu, L.p_eyl, L.p_rho), args, defaults, strict=True):
            assert np.array_equal(rti._p[sl], default if vector is None else vector)
        assert np.array_equal(rti._p[L.p_x0], x0) and rti._p[L.p_lam] == 5.0
    rti.reset()
