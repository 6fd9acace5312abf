"""The condensed QP of one real-time iteration (eq. 14-19), built as a CasADi function (the reference backend).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca

from sharedenv.config import NmpcConfig, SteeringParams, VehicleParams
from sharedenv.control.nmpc.model import NX, P_EY, P_PSI, P_R, P_T, P_X, P_Y, _lin_function, _reference

DAQP_INF = 1e30
"""DAQP's infinity (bounds at or beyond it are ignored)."""
BOUND_TOL = 1e-6
"""Tolerance on the hard bounds of a solution's first move before it is clipped onto them [N·m/s, N·m]."""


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


def _torque_bound(x0: Any, lam: Any, cfg: NmpcConfig, k: int) -> Any:
    """T̄_k = max(λ, |T_0| − k·Ṫ_max·Ts): follows an authority drop at the rate limit (module docstring)."""
    return ca.fmax(lam, ca.fabs(x0[P_T]) - k * cfg.torque_rate_max * cfg.Ts)


def _tracked(cfg: NmpcConfig) -> tuple[list[int], list[float]]:
    return [P_X, P_Y, P_PSI, P_R, P_T], [cfg.w_X, cfg.w_Y, cfg.w_Psi, cfg.w_r, cfg.w_T]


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
    refs = {P_X: Xr, P_Y: Yr, P_PSI: Pr, P_R: Rr}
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
    Ge, Gr, GT = sel(P_EY), sel(P_R), sel(P_T)
    ebar = Xbar[P_EY, 1:].T - ca.mtimes(Ge, c_u)    # affine parts at z = 0 (du = -c_u) ...
    rbar = Xbar[P_R, 1:].T - ca.mtimes(Gr, c_u)
    Tbar = Xbar[P_T, 1:].T - ca.mtimes(GT, c_u)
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
