"""Shared-steering NMPC (operational level), paper eq. (13)-(19), Tables 1-2.

Modules: ``model`` (prediction model, state indices ``P_*``, lane-local state), ``qp`` (the condensed QP as a
CasADi function), ``kernel`` + ``ldp`` + ``codegen`` (the compiled backend; ``ldp`` is its QP solver, DAQP's method
transcribed), ``daqp`` (the QP solver's C API, libdaqp.so), ``solver`` (the controller).

Prediction model (NX = 11 states, x = [X, Y, Ψ, v_x, v_y, ψ̇, e_y, e_Ψ, θ, ω, T]):

* single-track vehicle eq. (1)-(6), (11)-(12) from :func:`sharedenv.physics.vehicle.rhs_terms` (the one source of
  the vehicle equations, also behind ``bicycle_rhs``; ``rhs_terms`` also returns F_yf), a_x = 0, δ = θ/k_r;
* road errors eq. (7)-(8): ė_y = v_x·sin e_Ψ + v_y·cos e_Ψ, ė_Ψ = ψ̇ − ρ_k·v_x with the lane curvature ρ_k of
  stage k (runtime parameter);
* steering column eq. (9)-(10): θ̇ = ω, J·ω̇ = T − b_λ·ω − T_sat, b_λ = b·sqrt((λ+1)/2), and
  T_sat = sat_efficiency·(t_p + t_m)·F_yf / k_r (the plant's self-aligning torque, sharedenv.physics.steering);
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
condensing of the multiple-shooting QP with zero gaps: the states are eliminated, the dense QP has the N rate moves
and 2N slacks as variables. It is passed to DAQP in least-distance form: with H_uu = RᵀR, z_u = R·Δu + R⁻ᵀg and z_s
= √(2·l2)·s + l1/√(2·l2), the objective is ½|z|² and the rows are M = [R⁻¹ (rate bounds); G_e R⁻¹ ± slack (e_y,
soft); G_r R⁻¹ ± slack (ψ̇, soft); G_T R⁻¹ (torque, hard)] (6N rows, 3N simple bounds). Warm start: the previous
rate plan shifted by one stage (last move repeated) and DAQP's previous working set unshifted (cold retries on
failure). Backends: "compiled" — the QP build is CasADi-generated C of the model linearisation plus a hand-written
dense kernel (sharedenv/control/nmpc/kernel.py), compiled with gcc, cached in $SHAREDENV_CACHE or ~/.cache/sharedenv
keyed by a hash of the C sources, verified before it is loaded (owner, permissions, SHA-256 manifest, self-test QP:
:mod:`sharedenv.control.nmpc.codegen`), called through ctypes on preallocated buffers; "casadi" — the same QP build
as one CasADi MX Function evaluated by CasADi's virtual machine (no compiler needed; also the reference the tests
compare the kernel with); "auto" — compiled if the cache holds it or gcc can build it, else "casadi" (with a
``RuntimeWarning`` when the cache cannot be trusted or used). The uncompiled path calls DAQP's C API (libdaqp.so of
the casadi wheel) through ctypes; the compiled one solves in its library with the transcription of DAQP's method in
:mod:`sharedenv.control.nmpc.ldp`, which returns libdaqp.so's bits (tested). Solver "converged": the same problem as
a multiple-shooting NLP solved by IPOPT to tol 1e-10 (verification), warm-started with the shifted plan.

Fallback (never raises for numeric trouble): on a non-finite input, an inconsistent corridor
(ey_lower > ey_upper), a QP/NLP failure status or a non-finite / out-of-bound answer, the solve returns the
previous rate plan shifted by one stage, clipped to the hard bounds (status 1); after ``fallback_ramp_after``
consecutive failures it ramps the torque to 0 at the rate limit (status 2). ``failures`` counts every
fallback. Wrong shapes, unknown solver or backend names raise ValueError.
"""

from __future__ import annotations

from sharedenv.control.nmpc.codegen import cache_dir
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
    P_X,
    P_Y,
    continuous_model,
    lane_local_state,
)
from sharedenv.control.nmpc.solver import NmpcSolution, SharedSteeringNMPC

__all__ = [
    "NX", "P_X", "P_Y", "P_PSI", "P_VX", "P_VY", "P_R", "P_EY", "P_EPSI", "P_THETA", "P_OMEGA", "P_T",
    "NmpcSolution", "SharedSteeringNMPC", "continuous_model", "lane_local_state", "cache_dir",
]
