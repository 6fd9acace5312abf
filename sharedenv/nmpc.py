"""Shared-steering NMPC (operational level), paper eq. (13)-(19), Tables 1-2.

Prediction model (NX = 11 states, x = [X, Y, Ψ, v_x, v_y, ψ̇, e_y, e_Ψ, θ, ω, T]):

* single-track vehicle eq. (1)-(6), (11)-(12) from :func:`sharedenv.vehicle.rhs_terms` (the one source of
  the vehicle equations, also behind ``bicycle_rhs``; ``rhs_terms`` also returns F_yf), a_x = 0, δ = θ/k_r;
* road errors eq. (7)-(8): ė_y = v_x·sin e_Ψ + v_y·cos e_Ψ, ė_Ψ = ψ̇ − ρ_k·v_x with the lane curvature ρ_k of
  stage k (runtime parameter);
* steering column eq. (9)-(10): θ̇ = ω, J·ω̇ = T − b_λ·ω − T_sat, b_λ = b·sqrt((λ+1)/2), and
  T_sat = sat_efficiency·(t_p + t_m)·F_yf / k_r (the plant's self-aligning torque, sharedenv.steering);
* the torque T_mpc is a state, the input is its rate u = Ṫ [N·m/s], piecewise constant per stage. This is the
  paper's Ṫ_mpc = λ·ΔT_mpc with ΔT_mpc = u/λ: the rate cost is w_dT·(u/λ)² (eq. 15), so a higher authority
  makes torque moves cheaper (stiffer controller), and |u| ≤ torque_rate_max is the hard bound (19).

Discretisation: RK4 with ``rk4_steps`` steps per Ts. Optimal control problem (stages k = 1..N; the k = 0 terms
of eq. (14)-(15) are constants because x(0) is fixed, so the sums are shifted by one stage):

    min  Σ_k w_X(X_k−X_r,k)² + w_Y(Y_k−Y_r,k)² + w_Ψ(Ψ_k−Ψ_r,k)² + w_r(ψ̇_k−ρ_k v_x0)² + w_T·T_k²      (14)
         + Σ_{k=0}^{N-1} w_dT·(u_k/λ)²                                                                  (15)
         + Σ_k l1_e·s_k + l2_e·s_k² + l1_r·σ_k + l2_r·σ_k²                                   (soft bounds)
    s.t. |u_k| ≤ torque_rate_max (hard), |T_k| ≤ T̄_k (hard), s_k, σ_k ≥ 0,
         ey_lower_k − s_k ≤ e_y,k ≤ ey_upper_k + s_k,  |ψ̇_k| ≤ r_max + σ_k                       (17)-(19)

The reference x_r is the lane centre sampled along the horizon: arc length s_k = v_x0·k·Ts, heading
Ψ_r = ∫ρ ds, (X_r, Y_r) = ∫(cos Ψ_r, sin Ψ_r) ds (trapezoid / midpoint rule on the curvature profile),
yaw-rate reference ρ_k·v_x0. In the lane-local frame (origin on the lane centre at the ego's arc length)
X_r,0 = Y_r,0 = Ψ_r,0 = 0.

Abrupt authority drops: the per-stage torque bound is T̄_k = max(λ, |T_0| − k·Ṫ_max·Ts). If λ falls below the
current torque (e.g. 12 → 3 N·m) the bound follows λ from above at exactly the rate limit, so the QP stays
feasible and the commanded torque honours the rate bound while it moves to |T| ≤ λ as fast as allowed; once
|T| ≤ λ the bound is λ. (The execution level additionally saturates its reference at ±λ.) λ above
``authority_max`` is clipped; the rate cost uses max(λ, ``authority_min``), so λ = 0 ("manual") is valid and
ramps the torque to 0 at the rate limit.

Solver "rti": one Gauss-Newton SQP iteration per solve (real-time iteration) in single-shooting form, i.e. exact
condensing of the multiple-shooting QP with zero gaps: the states are eliminated, the dense QP has the N rate
moves and 2N slacks as variables. It is passed to DAQP in least-distance form: with H_uu = RᵀR, z_u = R·Δu +
R⁻ᵀg and z_s = √(2·l2)·s + l1/√(2·l2), the objective is ½|z|² and the rows are M = [R⁻¹ (rate bounds); G_e R⁻¹ ±
slack (e_y, soft); G_r R⁻¹ ± slack (ψ̇, soft); G_T R⁻¹ (torque, hard)] (6N rows, 3N simple bounds). Warm start:
the previous rate plan shifted by one stage (last move repeated) and DAQP's previous working set unshifted (cold
retries on failure). Backends: "compiled" — the QP build is CasADi-generated C of the model linearisation plus a
hand-written dense kernel (sharedenv/_nmpc_codegen.py), compiled with gcc, cached in $SHAREDENV_CACHE or
~/.cache/sharedenv keyed by a hash of the C sources, called through ctypes on preallocated buffers; "casadi" —
the same QP build as one CasADi MX Function evaluated by CasADi's virtual machine (no compiler needed; also the
reference the tests compare the kernel with); "auto" — compiled if the cache holds it or gcc can build it, else
"casadi". Both call DAQP's C API (libdaqp.so of the casadi wheel) through ctypes. Solver "converged": the same
problem as a multiple-shooting NLP solved by IPOPT to tol 1e-10 (verification), warm-started with the shifted
plan.

Fallback (never raises for numeric trouble): on a non-finite input, an inconsistent corridor
(ey_lower > ey_upper), a QP/NLP failure status or a non-finite / out-of-bound answer, the solve returns the
previous rate plan shifted by one stage, clipped to the hard bounds (status 1); after ``fallback_ramp_after``
consecutive failures it ramps the torque to 0 at the rate limit (status 2). ``failures`` counts every
fallback. Wrong shapes, unknown solver or backend names raise ValueError.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sharedenv._nmpc_codegen import KERNEL_NAME, kernel_source
from sharedenv.config import CORRECTIVE_NMPC, NmpcConfig, SteeringParams, VehicleParams
from sharedenv.vehicle import rhs_terms

__all__ = [
    "NX",
    "IX", "IY", "IPSI", "IVX", "IVY", "IR", "IEY", "IEPSI", "ITHETA", "IOMEGA", "IT",
    "NmpcSolution",
    "SharedSteeringNMPC",
    "ModelPlant",
    "continuous_model",
    "cache_dir",
]

NX = 11
"""Prediction state size: [X, Y, Psi, vx, vy, r, e_y, e_psi, theta, omega, T]."""
IX, IY, IPSI, IVX, IVY, IR, IEY, IEPSI, ITHETA, IOMEGA, IT = range(NX)

DAQP_INF = 1e30
"""DAQP's infinity (bounds at or beyond it are ignored)."""
_BOUND_TOL = 1e-6
_SOLVERS = ("rti", "converged")
_VEHICLE = VehicleParams()
_STEERING = SteeringParams()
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


# ----------------------------------------------------------------------------------------------- the model

def _self_aligning_torque(f_yf: Any, steering: SteeringParams, vehicle: VehicleParams) -> Any:
    """T_sat at the steering wheel [N·m]; same formula as sharedenv.steering.self_aligning_torque.

    M_z = (t_p + t_m)·F_yf at the kingpin, a fraction sat_efficiency reaches the wheel through k_r.
    """
    try:  # the plant's helper, when it exists and accepts CasADi symbols
        from sharedenv.steering import self_aligning_torque

        value = self_aligning_torque(f_yf, steering, vehicle)
        if isinstance(value, (ca.SX, ca.MX, ca.DM)):
            return value
    except Exception:  # noqa: BLE001 - missing module or a numba/float-only implementation
        pass
    trail = steering.pneumatic_trail + steering.mechanical_trail
    return steering.sat_efficiency * trail * f_yf / vehicle.kr


def continuous_model(vehicle: VehicleParams = _VEHICLE, steering: SteeringParams = _STEERING) -> ca.Function:
    """CasADi Function f(x, u, rho, lam) -> dx/dt of the 11-state prediction model (module docstring)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u")
    rho = ca.SX.sym("rho")
    lam = ca.SX.sym("lam")
    delta = x[ITHETA] / vehicle.kr
    d_x, d_y, d_psi, d_vx, d_vy, d_r, f_yf = rhs_terms(
        x[IPSI], x[IVX], x[IVY], x[IR], delta, 0.0, vehicle.m, vehicle.Iz, vehicle.lf, vehicle.lr,
        vehicle.Cf, vehicle.Cr, vehicle.vx_min, ca.sin, ca.cos, ca.fmax)
    t_sat = _self_aligning_torque(f_yf, steering, vehicle)
    b_lam = vehicle.b * ca.sqrt((ca.fmax(lam, 0.0) + 1.0) / 2.0)              # variable damping
    d_ey = x[IVX] * ca.sin(x[IEPSI]) + x[IVY] * ca.cos(x[IEPSI])             # (7)
    d_epsi = x[IR] - rho * x[IVX]                                           # (8)
    d_theta = x[IOMEGA]                                                     # (9)
    d_omega = (x[IT] - b_lam * x[IOMEGA] - t_sat) / vehicle.J               # (10)
    rhs = ca.vertcat(d_x, d_y, d_psi, d_vx, d_vy, d_r, d_ey, d_epsi, d_theta, d_omega, u)
    return ca.Function("nmpc_rhs", [x, u, rho, lam], [rhs], ["x", "u", "rho", "lam"], ["xdot"])


def _rk4(f: ca.Function, h: float, steps: int) -> ca.Function:
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u")
    rho = ca.SX.sym("rho")
    lam = ca.SX.sym("lam")
    dt = h / steps
    xk = x
    for _ in range(steps):
        k1 = f(xk, u, rho, lam)
        k2 = f(xk + dt / 2 * k1, u, rho, lam)
        k3 = f(xk + dt / 2 * k2, u, rho, lam)
        k4 = f(xk + dt * k3, u, rho, lam)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("nmpc_rk4", [x, u, rho, lam], [xk])


class _Layout:
    """Index layout of the packed parameter vector and the packed QP-build output."""

    def __init__(self, N: int) -> None:
        self.N = N
        self.nv = 3 * N                      # [u_0..u_{N-1}, s_1..s_N, sigma_1..sigma_N]
        self.mA = 6 * N                      # du bounds, e_y lower, e_y upper, r lower, r upper, T
        self.m = self.nv + self.mA
        (self.p_x0, self.p_u, lam, self.p_rho, self.p_eyu, self.p_eyl), self.np = _slices(
            NX, N, 1, N + 1, N + 1, N + 1)
        self.p_lam: int = lam.start
        (self.o_M, self.o_bu, self.o_bl, self.o_Rinv, self.o_c, self.o_x, self.o_G), self.nout = _slices(
            self.nv * self.mA, self.m, self.m, N * N, N, (N + 1) * NX, N * NX * N)


def _slices(*sizes: int) -> tuple[list[slice], int]:
    """Consecutive slices of the given sizes and the total size."""
    out, o = [], 0
    for n in sizes:
        out.append(slice(o, o + n))
        o += n
    return out, o


def _reference(x0: Any, rho: Any, cfg: NmpcConfig) -> tuple[list[Any], list[Any], list[Any], list[Any]]:
    """Lane-centre reference (X_r, Y_r, Ψ_r, ψ̇_r) for stages 0..N from the curvature profile and v_x0."""
    ds = x0[IVX] * cfg.Ts
    X, Y, P = [0.0], [0.0], [0.0]
    for k in range(cfg.N):
        p_next = P[k] + 0.5 * (rho[k] + rho[k + 1]) * ds
        mid = 0.5 * (P[k] + p_next)
        X.append(X[k] + ds * ca.cos(mid))
        Y.append(Y[k] + ds * ca.sin(mid))
        P.append(p_next)
    R = [rho[k] * x0[IVX] for k in range(cfg.N + 1)]
    return X, Y, P, R


def _torque_bound(x0: Any, lam: Any, cfg: NmpcConfig, k: int) -> Any:
    """T̄_k = max(λ, |T_0| − k·Ṫ_max·Ts): follows an authority drop at the rate limit (module docstring)."""
    return ca.fmax(lam, ca.fabs(x0[IT]) - k * cfg.torque_rate_max * cfg.Ts)


def _tracked(cfg: NmpcConfig) -> tuple[list[int], list[float]]:
    return [IX, IY, IPSI, IR, IT], [cfg.w_X, cfg.w_Y, cfg.w_Psi, cfg.w_r, cfg.w_T]


def _chol_inv(n: int) -> ca.Function:
    """SX Function H (n×n SPD) -> R^-1, R the upper Cholesky factor (H = R'R), fully unrolled."""
    H = ca.SX.sym("H", n, n)
    R: list[list[Any]] = [[0.0] * n for _ in range(n)]
    for j in range(n):
        R[j][j] = ca.sqrt(H[j, j] - sum((R[k][j] ** 2 for k in range(j)), ca.SX(0)))
        for i in range(j + 1, n):
            R[j][i] = (H[j, i] - sum((R[k][j] * R[k][i] for k in range(j)), ca.SX(0))) / R[j][j]
    Ri: list[list[Any]] = [[0.0] * n for _ in range(n)]
    for i in range(n):
        Ri[i][i] = 1.0 / R[i][i]
        for j in range(i + 1, n):
            Ri[i][j] = -sum((Ri[i][k] * R[k][j] for k in range(i, j)), ca.SX(0)) / R[j][j]
    out = ca.SX(n, n)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = Ri[i][j]
    return ca.Function("nmpc_chol_inv", [H], [out])


def _build_qp_function(cfg: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams) -> ca.Function:
    """MX Function p -> packed dense QP (H, f, A row-major, bupper, blower), rollout and sensitivities."""
    L = _Layout(cfg.N)
    N, nv = cfg.N, L.nv
    lin = _lin_function(cfg, vehicle, steering, dense=False)
    p = ca.MX.sym("p", L.np)
    x0 = p[L.p_x0]
    ubar = p[L.p_u]
    lam = p[L.p_lam]
    rho = p[L.p_rho]
    eyu = p[L.p_eyu]
    eyl = p[L.p_eyl]
    lam_c = ca.fmax(lam, cfg.authority_min)
    x = x0
    G = ca.MX(NX, N)                               # structurally zero: the products below keep the
    #                                                 lower block-triangular sparsity (stage k uses moves < k)
    xs_all = [x0]
    G_all = []
    for k in range(N):
        x, A, B = lin(x, ubar[k], rho[k], lam)
        e_k = ca.DM(ca.Sparsity.triplet(1, N, [0], [k]), 1.0)
        G = ca.mtimes(A, G) + ca.mtimes(B, e_k)
        xs_all.append(x)
        G_all.append(G)
    Xbar = ca.horzcat(*xs_all)                      # NX x (N+1)
    Gst = ca.vertcat(*G_all)                        # (N*NX) x N, stage k+1 block = rows k*NX..
    Xr, Yr, Pr, Rr = _reference(x0, rho, cfg)
    idx, w = _tracked(cfg)
    refs = {IX: Xr, IY: Yr, IPSI: Pr, IR: Rr}
    S_rows, r0, wv = [], [], []
    for k in range(1, N + 1):
        for i, wi in zip(idx, w, strict=True):
            S_rows.append(Gst[(k - 1) * NX + i, :])
            ref = refs[i][k] if i in refs else 0.0
            r0.append(Xbar[i, k] - ref)
            wv.append(wi)
    S = ca.vertcat(*S_rows)
    r0v = ca.vertcat(*r0)
    W = ca.DM(wv)
    wdt = cfg.w_dT / lam_c**2
    Huu = 2.0 * (ca.mtimes(S.T, S * ca.repmat(W, 1, N)) + wdt * ca.MX.eye(N))
    gu = 2.0 * (ca.mtimes(S.T, W * r0v) + wdt * ubar)
    # Least-distance form: Huu = R'R, z_u = R du + R^-T gu, so du = R^-1 z_u - c_u with c_u = R^-1 R^-T gu;
    # slacks s = (z_s - v_s) / r_s with r_s = sqrt(2 l2), v_s = l1 / r_s. Objective 1/2 |z|^2.
    Rinv = _chol_inv(N)(Huu)
    c_u = ca.mtimes(Rinv, ca.mtimes(Rinv.T, gu))
    r_s, r_r = math.sqrt(2.0 * cfg.slack_l2), math.sqrt(2.0 * cfg.slack_r_l2)
    v_s, v_r = cfg.slack_l1 / r_s, cfg.slack_r_l1 / r_r
    sel = lambda i: ca.vertcat(*[Gst[(k - 1) * NX + i, :] for k in range(1, N + 1)])  # noqa: E731
    Ge, Gr, GT = sel(IEY), sel(IR), sel(IT)
    ebar = Xbar[IEY, 1:].T - ca.mtimes(Ge, c_u)    # affine parts at z = 0 (du = -c_u) ...
    rbar = Xbar[IR, 1:].T - ca.mtimes(Gr, c_u)
    Tbar = Xbar[IT, 1:].T - ca.mtimes(GT, c_u)
    ebar_l, ebar_u = ebar - v_s / r_s, ebar + v_s / r_s   # ... with the slack offsets
    rbar_l, rbar_u = rbar - v_r / r_r, rbar + v_r / r_r
    GeR, GrR, GTR = ca.mtimes(Ge, Rinv), ca.mtimes(Gr, Rinv), ca.mtimes(GT, Rinv)
    Z = ca.DM(N, N)
    I_N = ca.DM.eye(N)
    M = ca.blockcat([[Rinv, Z, Z], [GeR, I_N / r_s, Z], [GeR, -I_N / r_s, Z], [GrR, Z, I_N / r_r],
                     [GrR, Z, -I_N / r_r], [GTR, Z, Z]])
    inf = DAQP_INF * ca.DM.ones(N)
    rmax = cfg.r_max * ca.DM.ones(N)
    Tb = ca.vertcat(*[_torque_bound(x0, lam, cfg, k) for k in range(1, N + 1)])
    du_max = cfg.torque_rate_max - ubar
    du_min = -cfg.torque_rate_max - ubar
    bu = ca.vertcat(inf, inf, inf,
                    du_max + c_u, inf, eyu[1:] - ebar_u, inf, rmax - rbar_u, Tb - Tbar)
    bl = ca.vertcat(-inf, v_s * ca.DM.ones(N), v_r * ca.DM.ones(N),
                    du_min + c_u, eyl[1:] - ebar_l, -inf, -rmax - rbar_l, -inf, -Tb - Tbar)
    out = ca.vertcat(ca.vec(M.T), bu, bl, ca.vec(Rinv.T), c_u, ca.vec(Xbar), ca.vec(Gst))
    assert out.shape[0] == L.nout and M.shape == (L.mA, nv)
    return ca.Function("sharedenv_nmpc_qp", [p], [ca.densify(out)], ["p"], ["out"])


# ---------------------------------------------------------------------------------------------- compiled code

def cache_dir() -> Path:
    """Directory of compiled artefacts: $SHAREDENV_CACHE or ~/.cache/sharedenv."""
    env = os.environ.get("SHAREDENV_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "sharedenv"


_CFLAGS = ["-O3", "-fPIC", "-shared"]


def _lin_function(cfg: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams,
                  dense: bool) -> ca.Function:
    """(x_k, u_k, ρ_k, λ) -> (x_{k+1}, A_k, B_k) of the RK4 prediction model (A, B densified if ``dense``)."""
    step = _rk4(continuous_model(vehicle, steering), cfg.Ts, cfg.rk4_steps)
    xs, us, rs, ls = ca.SX.sym("x", NX), ca.SX.sym("u"), ca.SX.sym("rho"), ca.SX.sym("lam")
    xn = step(xs, us, rs, ls)
    A, B = ca.jacobian(xn, xs), ca.jacobian(xn, us)
    if dense:
        A, B = ca.densify(A), ca.densify(B)
    return ca.Function("nmpc_lin", [xs, us, rs, ls], [xn, A, B])


def _compiled_library(cfg: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams,
                      build: bool) -> Path | None:
    """Shared library of the compiled QP build (cached by a hash of its C sources); None if unavailable.

    The sources are CasADi's generated C of the dense ``nmpc_lin`` plus the kernel of
    :mod:`sharedenv._nmpc_codegen`. The library is compiled into a temporary file and renamed into place
    (atomic), so concurrent processes never load a partial file.
    """
    lin = _lin_function(cfg, vehicle, steering, dense=True)
    idx = dict(IX=IX, IY=IY, IPSI=IPSI, IVX=IVX, IR=IR, IEY=IEY, IT=IT)
    kernel = kernel_source(cfg, (lin.sz_arg(), lin.sz_res(), lin.sz_iw(), lin.sz_w()), idx, NX, DAQP_INF)
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("nmpc_lin.c", {"with_header": False})
        cg.add(lin)
        cg.generate(tmp + os.sep)
        lin_c = Path(tmp) / "nmpc_lin.c"
        kernel_c = Path(tmp) / "nmpc_kernel.c"
        kernel_c.write_text(kernel)
        digest = hashlib.sha256(lin_c.read_bytes() + kernel.encode() + " ".join(_CFLAGS).encode()
                                + str(ca.CasadiMeta.version()).encode()).hexdigest()[:16]
        target = cache_dir() / f"sharedenv_nmpc_{digest}.so"
        if target.exists():
            return target
        if not build or shutil.which("gcc") is None:
            return None
        tmp_so = target.parent / f".{target.name}.{os.getpid()}.tmp"
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run(["gcc", *_CFLAGS, "-o", str(tmp_so), str(kernel_c), str(lin_c), "-lm"],
                           check=True, capture_output=True, timeout=600)
            os.replace(tmp_so, target)
        except (OSError, subprocess.SubprocessError):
            tmp_so.unlink(missing_ok=True)
            return None
        return target


class _CKernel:
    """The compiled QP build called through ctypes on preallocated input / output buffers."""

    def __init__(self, lib_path: Path, L: _Layout) -> None:
        self.lib = ctypes.CDLL(str(lib_path))
        self.inp = np.zeros(L.np)
        self.out = np.zeros(L.nout)
        fn = getattr(self.lib, KERNEL_NAME)
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = ctypes.c_int
        self._fn = fn
        self._args = (self.inp.ctypes.data, self.out.ctypes.data)

    def __call__(self) -> int:
        return int(self._fn(*self._args))


class _DaqpProblem(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int), ("m", ctypes.c_int), ("ms", ctypes.c_int),
                ("H", ctypes.c_void_p), ("f", ctypes.c_void_p), ("A", ctypes.c_void_p),
                ("bupper", ctypes.c_void_p), ("blower", ctypes.c_void_p), ("sense", ctypes.c_void_p)]


class _DaqpSettings(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in ("primal_tol", "dual_tol", "zero_tol", "pivot_tol",
                                                    "progress_tol")]
    _fields_ += [("cycle_tol", ctypes.c_int), ("iter_limit", ctypes.c_int)]
    _fields_ += [(name, ctypes.c_double) for name in ("fval_bound", "eps_prox", "eta_prox", "rho_soft",
                                                     "rel_subopt", "abs_subopt")]


class _DaqpResult(ctypes.Structure):
    _fields_ = [("x", ctypes.c_void_p), ("lam", ctypes.c_void_p), ("fval", ctypes.c_double),
                ("soft_slack", ctypes.c_double), ("exitflag", ctypes.c_int), ("iter", ctypes.c_int),
                ("nodes", ctypes.c_int), ("solve_time", ctypes.c_double), ("setup_time", ctypes.c_double)]


class _DaqpC:
    """DAQP's C API (libdaqp.so from the casadi wheel) on numpy views of the QP-build output."""

    def __init__(self, L: _Layout, out: np.ndarray, primal_tol: float) -> None:
        lib_path = Path(ca.__file__).parent / "libdaqp.so"
        self.lib = ctypes.CDLL(str(lib_path))
        self.x = np.zeros(L.nv)
        self.lam = np.zeros(L.m)
        self.sense = np.zeros(L.m, dtype=np.int32)
        self._slacks = slice(L.N, L.nv)
        base = out.ctypes.data
        item = out.itemsize
        # H = f = NULL: DAQP takes the problem as a least-distance problem min 1/2 |z|^2, A = M
        self.qp = _DaqpProblem(L.nv, L.m, L.nv, None, None, base + L.o_M.start * item,
                               base + L.o_bu.start * item, base + L.o_bl.start * item, self.sense.ctypes.data)
        self.settings = _DaqpSettings()
        self.lib.daqp_default_settings.argtypes = [ctypes.c_void_p]
        self.lib.daqp_default_settings(ctypes.byref(self.settings))
        self.settings.primal_tol = primal_tol
        self.res = _DaqpResult()
        self.res.x = self.x.ctypes.data
        self.res.lam = self.lam.ctypes.data
        self.lib.daqp_quadprog.argtypes = [ctypes.c_void_p] * 3
        self.lib.daqp_quadprog.restype = None
        self._fn = self.lib.daqp_quadprog
        self._args = (ctypes.byref(self.res), ctypes.byref(self.qp), ctypes.byref(self.settings))
        self.cold_set()

    def cold_set(self) -> None:
        """Initial working set for a cold start: every slack at its lower bound 0 (ACTIVE | LOWER)."""
        self.sense[:] = 0
        self.sense[self._slacks] = 3

    def __call__(self) -> tuple[int, int]:
        """Solve warm from the previous working set (unshifted); on failure re-solve from the cold set."""
        self._fn(*self._args)
        flag, iters = self.res.exitflag, self.res.iter
        if flag not in (1, 2):
            self.cold_set()
            self._fn(*self._args)
            flag, iters = self.res.exitflag, iters + self.res.iter
            if flag not in (1, 2):
                self.sense[:] = 0
                self._fn(*self._args)
                flag, iters = self.res.exitflag, iters + self.res.iter
        return flag, iters


# --------------------------------------------------------------------------------------------- the controller

class SharedSteeringNMPC:
    """NMPC of the assistive steering torque (module docstring: model, problem, solver, fallback).

    Args:
        config: problem (Table 1 presets CORRECTIVE_NMPC / EVASIVE_NMPC).
        vehicle: Table 2 parameters of the prediction model.
        steering: self-aligning torque model.
        solver: "rti" (one SQP iteration per solve) or "converged" (IPOPT to convergence).
        backend: "auto", "compiled" (generated C + DAQP C API; builds with gcc if not cached) or "casadi"
            (uncompiled). Ignored by solver="converged".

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
        self.failures = 0
        self.last_qp_iterations = 0
        self._consecutive = 0
        self._last_pred: np.ndarray | None = None
        self._last_torque = 0.0
        self.backend = "casadi"
        if solver == "rti":
            lib = None
            if backend in ("auto", "compiled"):
                lib = _compiled_library(config, vehicle, steering, build=True)
                if lib is None and backend == "compiled":
                    raise ValueError("SharedSteeringNMPC: backend='compiled' but the QP code cannot be built "
                                     "(no gcc?) and is not cached; use backend='casadi'")
            if lib is not None:
                self.backend = "compiled"
                self._cfun = _CKernel(lib, L)
                self._out = self._cfun.out
            else:
                self._fun = _build_qp_function(config, vehicle, steering)
                self._out = np.zeros(L.nout)
            self._daqp = _DaqpC(L, self._out, config.qp_primal_tol)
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
        refs = {IX: Xr, IY: Yr, IPSI: Pr, IR: Rr}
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
            g += [x[IEY] + s[k] - eyl[k + 1], x[IEY] - s[k] - eyu[k + 1], x[IR] + sig[k], x[IR] - sig[k],
                  x[IT] - tb, x[IT] + tb]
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
        """One NMPC step from the lane-local state ``x0`` (contract in /work/contracts.md).

        Raises:
            ValueError: a wrong shape of ``x0`` (NX,) or of the (N+1,) stage vectors. Numeric trouble never
                raises: it returns a fallback solution (status 1 or 2).
        """
        t0 = time.perf_counter()
        L, p = self._L, self._p
        xa = np.asarray(x0, dtype=np.float64)
        if xa.shape != (NX,):
            raise ValueError(f"SharedSteeringNMPC.solve: x0 must have shape ({NX},), got {xa.shape}")
        eyu = self._vector(ey_upper, self._eyu_default, "ey_upper")
        eyl = self._vector(ey_lower, self._eyl_default, "ey_lower")
        rho = self._vector(curvature, self._rho_default, "curvature")
        lam = min(float(authority), self.config.authority_max)      # λ above authority_max is clipped
        p[L.p_x0] = xa
        p[L.p_u] = self._ubar
        p[L.p_lam] = lam
        p[L.p_rho] = rho
        p[L.p_eyu] = eyu
        p[L.p_eyl] = eyl
        if not (np.isfinite(p).all() and 0.0 <= lam and (eyl <= eyu).all()):
            return self._fallback(xa, lam, t0)
        try:
            sol = self._solve_rti(xa, lam) if self.solver == "rti" else self._solve_converged(xa, lam)
        except Exception:  # noqa: BLE001 — a solver/kernel exception must never escape env.step: fall back
            sol = None
        if sol is None:
            return self._fallback(xa, lam, t0)
        u_new, pred, iters = sol
        T0 = float(xa[IT])
        rate = float(u_new[0])
        torque = T0 + self.config.Ts * rate
        self._ubar[:-1] = u_new[1:]
        self._ubar[-1] = u_new[-1]
        self._consecutive = 0
        self._last_pred = pred
        self._last_torque = torque
        return NmpcSolution(torque, T0, rate, pred, 0, iters, (time.perf_counter() - t0) * 1e3, True)

    def _checked(self, u_new: np.ndarray, T0: float, lam: float) -> bool:
        """True if the answer is finite and its first move honours both hard bounds (to _BOUND_TOL).

        The first move is then clipped exactly onto the bounds (removes the QP's tolerance-level violations).
        """
        cfg = self.config
        r0 = u_new[0]
        if not math.isfinite(r0) or not np.isfinite(u_new).all():
            return False
        tb = max(lam, abs(T0) - cfg.torque_rate_max * cfg.Ts)
        if abs(r0) > cfg.torque_rate_max + _BOUND_TOL or abs(T0 + cfg.Ts * r0) > tb + _BOUND_TOL:
            return False
        r0 = min(max(r0, -cfg.torque_rate_max), cfg.torque_rate_max)
        r0 = min(max(r0, (-tb - T0) / cfg.Ts), (tb - T0) / cfg.Ts)
        u_new[0] = r0
        return True

    def _solve_rti(self, xa: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        N = self.config.N
        if self.backend == "compiled":
            self._cfun.inp[:] = self._p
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
        if not self._checked(u_new, float(xa[IT]), lam):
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
        if not self._checked(u_new, float(xa[IT]), lam):
            return None
        w0[N:3 * N] = np.r_[w[N + 1:2 * N], w[2 * N - 1], w[2 * N + 1:3 * N], w[3 * N - 1]]
        pred = np.vstack([xa, w[3 * N:].reshape(N, NX)])
        return u_new, pred, int(stats.get("iter_count", 0))

    def _fallback(self, xa: np.ndarray, lam: float, t0: float) -> NmpcSolution:
        """Shifted previous plan clipped to the hard bounds (status 1); ramp to 0 after K failures (2)."""
        cfg = self.config
        self.failures += 1
        self._consecutive += 1
        T0 = float(xa[IT]) if math.isfinite(xa[IT]) else self._last_torque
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
        pred[:, IT] = np.clip(pred[:, IT], -tb, tb)
        self._last_pred = pred
        self._last_torque = torque
        return NmpcSolution(torque, T0, rate, pred, status, 0, (time.perf_counter() - t0) * 1e3, False)


def _restore(config: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams, solver: str, backend: str,
             warm: dict[str, Any]) -> SharedSteeringNMPC:
    """Unpickle a :class:`SharedSteeringNMPC` (see ``__reduce__``)."""
    obj = SharedSteeringNMPC(config, vehicle, steering, solver=solver, backend=backend)
    sense, w0 = warm.pop("_sense"), warm.pop("_w0")
    for name, value in warm.items():
        setattr(obj, name, value)
    if sense is not None:
        obj._daqp.sense[:] = sense
    if w0 is not None:
        obj._w0[:] = w0
    return obj


# ----------------------------------------------------------------------------------------------- test plant

class ModelPlant:
    """The prediction model integrated with RK4 at ``dt`` (1 ms), for tests and benchmarks.

    The torque state ramps linearly from the start to the end torque over one control period (as the
    execution level's PID reference does); ``state`` holds the 11 model states (e_y, e_Ψ w.r.t. the lane).
    """

    def __init__(self, vehicle: VehicleParams = _VEHICLE, steering: SteeringParams = _STEERING,
                 control_dt: float = 0.05, dt: float = 1e-3) -> None:
        n = int(round(control_dt / dt))
        if abs(n * dt - control_dt) > 1e-12 or n < 1:
            raise ValueError(f"ModelPlant: control_dt = {control_dt} must be an integer multiple of "
                             f"dt = {dt}")
        self.control_dt = control_dt
        step = _rk4(continuous_model(vehicle, steering), dt, 1)
        x = ca.SX.sym("x", NX)
        u, rho, lam = ca.SX.sym("u"), ca.SX.sym("rho"), ca.SX.sym("lam")
        step_p = ca.Function("plant_step", [x, ca.vertcat(u, rho, lam)], [step(x, u, rho, lam)])
        self._period = step_p.mapaccum("plant_period", n)
        self._n = n
        self.state = np.zeros(NX)

    def reset(self, e_y: float, vx: float, e_psi: float = 0.0) -> np.ndarray:
        """Start on a straight lane-local frame at lateral offset ``e_y`` [m] and speed ``vx`` [m/s]."""
        self.state = np.zeros(NX)
        self.state[[IY, IEY]] = e_y
        self.state[[IPSI, IEPSI]] = e_psi
        self.state[IVX] = vx
        return self.state.copy()

    def advance(self, torque_start: float, torque_end: float, authority: float,
                curvature: float = 0.0) -> None:
        """One control period with the torque ramping from ``torque_start`` to ``torque_end`` [N·m]."""
        self.state[IT] = torque_start
        rate = (torque_end - torque_start) / self.control_dt
        par = np.tile(np.array([[rate], [curvature], [authority]]), (1, self._n))
        self.state = np.asarray(self._period(self.state, par))[:, -1].copy()
        self.state[IT] = torque_end

    def local_state(self) -> np.ndarray:
        """x0 for the NMPC: lane-local frame at the ego (X = 0, Y = e_y, Ψ = e_Ψ)."""
        x = self.state.copy()
        x[IX] = 0.0
        x[IY] = x[IEY]
        x[IPSI] = x[IEPSI]
        return x
