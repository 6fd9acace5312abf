"""The shared-steering NMPC controller: one solve per control period, warm starts, fallbacks (see the package).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from sharedenv.config import CORRECTIVE_NMPC, NmpcConfig, SteeringParams, VehicleParams
from sharedenv.control.nmpc.codegen import NO_COMPILER, _FusedRti, cache_dir, load_kernel, numpy_dgemv, solve_batch
from sharedenv.control.nmpc.daqp import _DaqpC
from sharedenv.control.nmpc.model import (
    _STEERING,
    _VEHICLE,
    NX,
    P_EY,
    P_PSI,
    P_R,
    P_T,
    P_X,
    P_Y,
    _reference,
    _rk4,
    continuous_model,
)
from sharedenv.control.nmpc.qp import BOUND_TOL, _build_qp_function, _Layout, _torque_bound, _tracked

__all__ = ["NmpcSolution", "SharedSteeringNMPC", "solve_many"]

_SOLVERS = ("rti", "converged")
_BACKENDS = ("auto", "compiled", "casadi")


@dataclasses.dataclass(frozen=True)
class NmpcSolution:
    """Result of one NMPC solve."""

    torque: float
    """T_mpc at the end of the first stage: the reference for the next control period [N·m]."""
    torque_start: float
    """T_mpc at the start of the first stage (= x0's T) [N·m]."""
    torque_rate: float
    """Ṫ over the first stage [N·m/s]."""
    predicted: np.ndarray
    """(N+1, NX) predicted states in the lane-local frame."""
    status: int
    """0 ok, 1 fallback: shifted previous plan, 2 fallback: ramp the torque to zero."""
    iterations: int
    """SQP iterations (1 for RTI) or IPOPT iterations."""
    solve_ms: float
    """Wall time of the solve call, Python glue included [ms]."""
    ok: bool
    """True when status == 0."""
    execution_bound: float
    """Saturation of the execution level's torque reference over this period, max(λ, |T_start|, |T_end|)
    [N·m]: |T| ≤ λ except during a rate-limited ramp-down after an authority drop, which it never cuts."""


_new = object.__new__
_clock = time.perf_counter


def _solution(torque: float, torque_start: float, torque_rate: float, predicted: np.ndarray, status: int,
              iterations: int, solve_ms: float, ok: bool, execution_bound: float) -> NmpcSolution:
    """``NmpcSolution(...)`` of the hot path: the same frozen object, its fields written into its ``__dict__``
    directly (the generated ``__init__`` pays an ``object.__setattr__`` per field, ≈ 0.9 µs more; tested equal)."""
    sol = _new(NmpcSolution)
    d = sol.__dict__
    d["torque"] = torque
    d["torque_start"] = torque_start
    d["torque_rate"] = torque_rate
    d["predicted"] = predicted
    d["status"] = status
    d["iterations"] = iterations
    d["solve_ms"] = solve_ms
    d["ok"] = ok
    d["execution_bound"] = execution_bound
    return sol


# --------------------------------------------------------------------------------------------- the controller

class SharedSteeringNMPC:
    """NMPC of the assistive steering torque (module docstring: model, problem, solver, fallback).

    Args:
        config: problem (Table 1 presets CORRECTIVE_NMPC / EVASIVE_NMPC).
        vehicle: Table 2 parameters of the prediction model.
        steering: self-aligning torque model.
        solver: "rti" (one SQP iteration per solve) or "converged" (IPOPT to convergence).
        backend: "auto", "compiled" (generated C + DAQP C API; builds with gcc if not cached) or "casadi"
            (uncompiled). Ignored by solver="converged". "auto" falls back to "casadi" when there is no compiler
            (silently) or the code cache cannot be trusted or used (``RuntimeWarning`` naming the reason; rules
            in :mod:`sharedenv.control.nmpc.codegen`).

    Raises:
        ValueError: unknown solver or backend; "compiled" requested but no compiled code can be had.
    """

    def __init__(self, config: NmpcConfig = CORRECTIVE_NMPC, vehicle: VehicleParams = _VEHICLE,
                 steering: SteeringParams = _STEERING, solver: str = "rti", backend: str = "auto") -> None:
        if solver not in _SOLVERS:
            raise ValueError(f"SharedSteeringNMPC: solver = {solver!r}; allowed one of {_SOLVERS}")
        if backend not in _BACKENDS:
            raise ValueError(f"SharedSteeringNMPC: backend = {backend!r}; allowed one of {_BACKENDS}")
        self.config = config
        self.vehicle = vehicle
        self.steering = steering
        self.solver = solver
        self._L = L = _Layout(config.N)
        self._p = np.zeros(L.np)
        self._ubar = np.zeros(config.N)
        self._eyu_default = np.full(config.N + 1, config.ey_max)
        self._eyl_default = np.full(config.N + 1, config.ey_min)
        self._rho_default = np.zeros(config.N + 1)
        self._held = 0      # defaults already in the packed vector (bit mask, see _pack): only _pack writes them
        self.failures = 0
        self.last_qp_iterations = 0
        self._consecutive = 0
        self._last_pred: np.ndarray | None = None
        self._last_torque = 0.0
        self.backend = "casadi"
        self._fused: _FusedRti | None = None
        self._lib: Any = None
        if solver == "rti":
            kernel = load_kernel(config, vehicle, steering) if backend != "casadi" else None
            if isinstance(kernel, str):
                if backend == "compiled":
                    raise ValueError(f"SharedSteeringNMPC: backend='compiled' but {kernel}; use backend='casadi'")
                why = (f"cannot be built (no gcc on PATH) and is not cached in {cache_dir()}" if kernel == NO_COMPILER
                       else f"cannot be used ({kernel})")
                warnings.warn(f"sharedenv: the compiled NMPC {why}: using the CasADi backend, about 10x slower per "
                              "env step. Install a C compiler (gcc) or fix the cache for the fast path, or pass "
                              "nmpc_backend='casadi' to choose the slow one explicitly.", RuntimeWarning,
                              stacklevel=2)
                kernel = None
            if kernel is not None:
                self.backend = "compiled"
                self._cfun = kernel
                self._out = self._cfun.out
                self._p = self._cfun.inp            # packed in place: the kernel reads it
            else:
                self._fun = _build_qp_function(config, vehicle, steering)
                self._out = np.zeros(L.nout)
            self._daqp = _DaqpC(L, self._out, config.qp_primal_tol)
            gemv = numpy_dgemv() if kernel is not None else None
            if kernel is not None and gemv is not None:
                self._lib = kernel.path
                self._fused = _FusedRti(self._cfun, self._daqp, self._ubar, L, gemv)
            out = self._out
            self._M = out[L.o_M].reshape(L.mA, L.nv)
            self._Rinv = out[L.o_Rinv].reshape(config.N, config.N)
            self._c = out[L.o_c]
            self._bu = out[L.o_bu]
            self._bl = out[L.o_bl]
            self._xbar = out[L.o_x].reshape(config.N + 1, NX)
            self._G = out[L.o_G].reshape(config.N, config.N * NX).T
        else:
            self._build_nlp()

    # ------------------------------------------------------------------ converged NLP
    def _build_nlp(self) -> None:
        """The same problem as a multiple-shooting NLP: w = [u (N), s (N), σ (N), x_1..x_N (N·NX)]."""
        cfg, L, N = self.config, self._L, self.config.N
        step = _rk4(continuous_model(self.vehicle, self.steering), cfg.Ts, cfg.rk4_steps)
        w = ca.SX.sym("w", L.nv + N * NX)
        p = ca.SX.sym("p", L.np)
        u, s, sig = w[:N], w[N:2 * N], w[2 * N:3 * N]
        X = ca.reshape(w[3 * N:], NX, N)
        x0, lam, rho = p[L.p_x0], p[L.p_lam], p[L.p_rho]
        eyu, eyl = p[L.p_eyu], p[L.p_eyl]
        Xr, Yr, Pr, Rr = _reference(x0, rho, cfg)
        refs = {P_X: Xr, P_Y: Yr, P_PSI: Pr, P_R: Rr}
        idx, wt = _tracked(cfg)
        lam_c = ca.fmax(lam, cfg.authority_min)
        J: Any = 0.0
        g, lbg, ubg = [], [], []
        x_prev, sim = x0, [x0]
        for k in range(N):
            x = X[:, k]
            g.append(x - step(x_prev, u[k], rho[k], lam))                # dynamics (13)
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            sim.append(step(sim[-1], u[k], rho[k], lam))
            J += cfg.w_dT * (u[k] / lam_c) ** 2
            for i, wi in zip(idx, wt, strict=True):
                J += wi * (x[i] - (refs[i][k + 1] if i in refs else 0.0)) ** 2
            J += cfg.slack_l1 * s[k] + cfg.slack_l2 * s[k] ** 2
            J += cfg.slack_r_l1 * sig[k] + cfg.slack_r_l2 * sig[k] ** 2
            tb = _torque_bound(x0, lam, cfg, k + 1)
            g += [x[P_EY] + s[k] - eyl[k + 1], x[P_EY] - s[k] - eyu[k + 1], x[P_R] + sig[k], x[P_R] - sig[k],
                  x[P_T] - tb, x[P_T] + tb]
            lbg += [0.0, -ca.inf, -cfg.r_max, -ca.inf, -ca.inf, 0.0]
            ubg += [ca.inf, 0.0, ca.inf, cfg.r_max, 0.0, ca.inf]
            x_prev = x
        self._nlp = ca.nlpsol("nmpc_nlp", "ipopt", {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)},
                              {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10,
                                                              "acceptable_tol": 1e-8}})
        self._simulate = ca.Function("nmpc_simulate", [w, p], [ca.vec(ca.horzcat(*sim[1:]))])
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._lbw = np.r_[np.full(N, -cfg.torque_rate_max), np.zeros(2 * N), np.full(N * NX, -np.inf)]
        self._ubw = np.r_[np.full(N, cfg.torque_rate_max), np.full(2 * N + N * NX, np.inf)]
        self._w0 = np.zeros(L.nv + N * NX)

    # ------------------------------------------------------------------ pickling
    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle as the constructor arguments plus the warm start (ctypes handles are rebuilt on load)."""
        warm = {"_ubar": self._ubar.copy(), "_consecutive": self._consecutive, "failures": self.failures,
                "_last_pred": self._last_pred, "_last_torque": self._last_torque,
                "_sense": self._daqp.sense.copy() if self.solver == "rti" else None,
                "_w0": self._w0.copy() if self.solver == "converged" else None}
        backend = self.backend if self.solver == "rti" else "auto"
        return (_restore, (self.config, self.vehicle, self.steering, self.solver, backend, warm))

    # ------------------------------------------------------------------ API
    def reset(self) -> None:
        """Forget the warm start and the failure streak (``failures`` is kept; it counts the whole life)."""
        self._ubar[:] = 0.0
        self._consecutive = 0
        self._last_pred = None
        self._last_torque = 0.0
        if self.solver == "converged":
            self._w0[:] = 0.0
        else:
            self._daqp.cold_set()

    def _vector(self, value: np.ndarray | None, default: np.ndarray, name: str) -> np.ndarray:
        if value is None:
            return default
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != default.shape:
            raise ValueError(f"SharedSteeringNMPC.solve: {name} must have shape {default.shape}, "
                             f"got {arr.shape}")
        return arr

    def solve(self, x0: np.ndarray, authority: float, ey_upper: np.ndarray | None = None,
              ey_lower: np.ndarray | None = None, curvature: np.ndarray | None = None) -> NmpcSolution:
        """One NMPC step from the lane-local state ``x0`` (:func:`sharedenv.control.nmpc.model.lane_local_state`).

        Raises:
            ValueError: a wrong shape of ``x0`` (NX,) or of the (N+1,) stage vectors. Numeric trouble never
                raises: it returns a fallback solution (status 1 or 2).
        """
        t0 = _clock()
        xa, lam = self._pack(x0, authority, ey_upper, ey_lower, curvature)
        fused = self._fused
        if fused is not None and fused.kernel is self._cfun and fused.daqp is self._daqp:   # see _fused_job
            fused.solve(fused.address)
            return self._fused_solution(fused, xa, lam, t0)
        return self._solve_stepwise(xa, lam, t0)

    def _pack(self, x0: np.ndarray, authority: float, ey_upper: np.ndarray | None, ey_lower: np.ndarray | None,
              curvature: np.ndarray | None) -> tuple[np.ndarray, float]:
        """Check the shapes and write the problem into the packed parameter vector (the warm start apart)."""
        L, p = self._L, self._p
        xa = np.asarray(x0, dtype=np.float64)
        if xa.shape != (NX,):
            raise ValueError(f"SharedSteeringNMPC.solve: x0 must have shape ({NX},), got {xa.shape}")
        eyu = None if ey_upper is None else self._vector(ey_upper, self._eyu_default, "ey_upper")
        eyl = None if ey_lower is None else self._vector(ey_lower, self._eyl_default, "ey_lower")
        rho = None if curvature is None else self._vector(curvature, self._rho_default, "curvature")
        lam = min(float(authority), self.config.authority_max)      # λ above authority_max is clipped
        p[L.p_x0] = xa
        p[L.p_lam] = lam
        held = self._held               # the stage vectors p holds as defaults: 1 curvature, 2 upper, 4 lower
        if rho is not None:
            p[L.p_rho] = rho
        elif not held & 1:
            p[L.p_rho] = self._rho_default
        if eyu is not None:
            p[L.p_eyu] = eyu
        elif not held & 2:
            p[L.p_eyu] = self._eyu_default
        if eyl is not None:
            p[L.p_eyl] = eyl
        elif not held & 4:
            p[L.p_eyl] = self._eyl_default
        self._held = (rho is None) | (eyu is None) << 1 | (eyl is None) << 2
        return xa, lam

    def _fused_job(self) -> _FusedRti | None:
        """The one-call C solve, unless a test has swapped the QP build or the QP solver for another object."""
        fused = self._fused
        if fused is None or fused.kernel is not self._cfun or fused.daqp is not self._daqp:
            return None
        return fused

    def _fused_solution(self, fused: _FusedRti, xa: np.ndarray, lam: float, t0: float, share: int = 1
                        ) -> NmpcSolution:
        """The NmpcSolution of a finished C solve (or the fallback it asks for); the solve time is the time since
        ``t0`` divided by ``share`` (the number of solves of one batched call)."""
        code, torque, rate, T0, iters = fused.result.tolist()
        if code == 0.0 or code >= 3.0:        # the QP solver ran
            self.last_qp_iterations = int(iters)
        if code != 0.0:
            return self._fallback(xa, lam, t0)
        solve_ms = (_clock() - t0) * 1e3 / share
        pred = fused.pred.copy()
        self._consecutive = 0
        self._last_pred = pred
        self._last_torque = torque
        return _solution(torque, T0, rate, pred, 0, 1, solve_ms, True, max(lam, abs(T0), abs(torque)))

    def _solve_stepwise(self, xa: np.ndarray, lam: float, t0: float) -> NmpcSolution:
        """The solve step by step from Python (the uncompiled backend, IPOPT, and tests that swap parts)."""
        L, p = self._L, self._p
        p[L.p_u] = self._ubar
        if not (np.isfinite(p).all() and 0.0 <= lam and (p[L.p_eyl] <= p[L.p_eyu]).all()):
            return self._fallback(xa, lam, t0)
        try:
            sol = self._solve_rti(xa, lam) if self.solver == "rti" else self._solve_converged(xa, lam)
        except Exception:  # noqa: BLE001 — a solver/kernel exception must never escape env.step: fall back
            sol = None
        if sol is None:
            return self._fallback(xa, lam, t0)
        u_new, pred, iters = sol
        T0 = float(xa[P_T])
        rate = float(u_new[0])
        torque = T0 + self.config.Ts * rate
        self._ubar[:-1] = u_new[1:]
        self._ubar[-1] = u_new[-1]
        self._consecutive = 0
        self._last_pred = pred
        self._last_torque = torque
        return NmpcSolution(torque, T0, rate, pred, 0, iters, (time.perf_counter() - t0) * 1e3, True,
                            max(lam, abs(T0), abs(torque)))

    def _checked(self, u_new: np.ndarray, T0: float, lam: float) -> bool:
        """True if the answer is finite and its first move honours both hard bounds (to BOUND_TOL).

        The first move is then clipped exactly onto the bounds (removes the QP's tolerance-level violations).
        """
        cfg = self.config
        r0 = u_new[0]
        if not math.isfinite(r0) or not np.isfinite(u_new).all():
            return False
        tb = max(lam, abs(T0) - cfg.torque_rate_max * cfg.Ts)
        if abs(r0) > cfg.torque_rate_max + BOUND_TOL or abs(T0 + cfg.Ts * r0) > tb + BOUND_TOL:
            return False
        r0 = min(max(r0, -cfg.torque_rate_max), cfg.torque_rate_max)
        r0 = min(max(r0, (-tb - T0) / cfg.Ts), (tb - T0) / cfg.Ts)
        u_new[0] = r0
        return True

    def _solve_rti(self, xa: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        N = self.config.N
        if self.backend == "compiled":
            if self._cfun() != 0:
                return None
        else:
            self._out[:] = self._fun(self._p).full().ravel()
        flag, self.last_qp_iterations = self._daqp()
        if flag not in (1, 2):
            return None
        z = self._daqp.x
        du = self._Rinv @ z[:N] - self._c
        u_new = self._ubar + du
        if not self._checked(u_new, float(xa[P_T]), lam):
            return None
        pred = self._xbar.copy()
        pred[1:] += (self._G @ du).reshape(N, NX)
        return u_new, pred, 1

    def _solve_converged(self, xa: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        N = self.config.N
        w0 = self._w0
        w0[:N] = self._ubar
        w0[3 * N:] = self._simulate(w0, self._p).full().ravel()     # states: rollout of the shifted plan
        try:
            sol = self._nlp(x0=w0, p=self._p, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        except RuntimeError:
            return None
        stats = self._nlp.stats()
        if not stats.get("success", False):
            return None
        w = sol["x"].full().ravel()
        u_new = w[:N].copy()
        if not self._checked(u_new, float(xa[P_T]), lam):
            return None
        w0[N:3 * N] = np.r_[w[N + 1:2 * N], w[2 * N - 1], w[2 * N + 1:3 * N], w[3 * N - 1]]
        pred = np.vstack([xa, w[3 * N:].reshape(N, NX)])
        return u_new, pred, int(stats.get("iter_count", 0))

    def _fallback(self, xa: np.ndarray, lam: float, t0: float) -> NmpcSolution:
        """Shifted previous plan clipped to the hard bounds (status 1); ramp to 0 after K failures (2)."""
        cfg = self.config
        self.failures += 1
        self._consecutive += 1
        T0 = float(xa[P_T]) if math.isfinite(xa[P_T]) else self._last_torque
        lam_b = lam if math.isfinite(lam) and lam >= 0.0 else 0.0
        tb = max(lam_b, abs(T0) - cfg.torque_rate_max * cfg.Ts)
        dmax = cfg.torque_rate_max * cfg.Ts
        if self._consecutive > cfg.fallback_ramp_after:
            status = 2
            torque = T0 - math.copysign(min(abs(T0), dmax), T0)
            self._ubar[:] = 0.0
        else:
            status = 1
            rate = float(self._ubar[0]) if math.isfinite(self._ubar[0]) else 0.0
            torque = T0 + cfg.Ts * min(max(rate, -cfg.torque_rate_max), cfg.torque_rate_max)
            torque = min(max(torque, -tb), tb)
            self._ubar[:-1] = self._ubar[1:]
        rate = (torque - T0) / cfg.Ts
        if self._last_pred is not None:
            pred = np.vstack([self._last_pred[1:], self._last_pred[-1:]])
        else:
            pred = np.tile(np.nan_to_num(xa), (cfg.N + 1, 1))
        pred[:, P_T] = np.clip(pred[:, P_T], -tb, tb)
        self._last_pred = pred
        self._last_torque = torque
        return NmpcSolution(torque, T0, rate, pred, status, 0, (time.perf_counter() - t0) * 1e3, False,
                            max(lam_b, abs(T0), abs(torque)))


def _restore(config: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams, solver: str, backend: str,
             warm: dict[str, Any]) -> SharedSteeringNMPC:
    """Unpickle a :class:`SharedSteeringNMPC` (see ``__reduce__``)."""
    obj = SharedSteeringNMPC(config, vehicle, steering, solver=solver, backend=backend)
    sense, w0 = warm.pop("_sense"), warm.pop("_w0")
    obj._ubar[:] = warm.pop("_ubar")             # in place: the compiled solve points into it
    for name, value in warm.items():
        setattr(obj, name, value)
    if sense is not None:
        obj._daqp.sense[:] = sense
    if w0 is not None:
        obj._w0[:] = w0
    return obj


def solve_many(controllers: Sequence[SharedSteeringNMPC],
               problems: Sequence[tuple[np.ndarray, float, np.ndarray | None, np.ndarray | None,
                                        np.ndarray | None]]) -> list[NmpcSolution]:
    """One solve per controller, ``problems[i]`` = ``solve``'s arguments (x0, authority, ey_upper, ey_lower,
    curvature) for ``controllers[i]``; the same solutions, bit for bit, as calling ``solve`` on each.

    Controllers of one compiled library (the same problem configuration) solve in ONE C call
    (``sharedenv_nmpc_solve_batch``); their ``solve_ms`` is the call's wall time divided by their number.
    Any other mix solves one by one.
    """
    t0 = time.perf_counter()
    packed = [c._pack(*prob) for c, prob in zip(controllers, problems, strict=True)]
    jobs = [c._fused_job() for c in controllers]
    lib = controllers[0]._lib if controllers else None
    if lib is None or any(j is None or c._lib != lib for j, c in zip(jobs, controllers, strict=True)):
        return [c.solve(*prob) for c, prob in zip(controllers, problems, strict=True)]
    fused = [j for j in jobs if j is not None]
    solve_batch(fused)
    n = len(fused)
    return [c._fused_solution(j, xa, lam, t0, n) for c, j, (xa, lam) in zip(controllers, fused, packed, strict=True)]
