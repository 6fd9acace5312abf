"""Execution level and plant at 1 kHz: PID torque loop, EPS motor, steering column, driver arm, vehicle.

One control period (``RateParams.substeps`` × ``physics_dt``, by default 50 × 1 ms) is integrated in ONE
numba-compiled call, :meth:`ExecutionLoop.advance`. Each substep of length h:

1. **Reference** (paper Sec. II-III): the NMPC torque ramps linearly from ``torque_ref_start`` to
   ``torque_ref_end`` over the period (substep k uses the value at t = (k+1)·h) and is saturated to
   ``±min(λ, gear·k_t·i_max)``: |T_mpc| ≤ λ (eq. 17-19).
2. **PID** (1 kHz, voltage out): e = T_ref − T_meas with T_meas = gear·k_t·i (the motor torque at the column);
   u = K_p·e + I + D + c·k_e·gear·ω (back-EMF feed-forward, c = ``emf_feedforward``). Integrator by Tustin,
   I += K_i·h·(e + e_prev)/2; derivative on the measurement with a first-order low-pass of time constant
   ``d_filter`` (Tustin), so a reference step gives no derivative kick. Anti-windup by clamping: I is frozen
   while the voltage is at ±u_max or the current at ±i_max and e pushes further into the limit; |I| ≤ u_max.
   u is clipped to ±u_max.
3. **EPS motor** (column type, Parmar & Hung 2004): L·di/dt = u − R·i − k_e·ω_m with ω_m = gear·ω and
   k_e = k_t, integrated exactly over h with u and ω held (a first-order lag, τ_e = L/R ≈ 2.6 ms); |i| ≤ i_max.
   The motor inertia is lumped into the column inertia J. The column receives T_motor = gear·k_t·ī, ī the mean
   current over the substep.
4. **Column** (eq. 9-10): θ̇ = ω, J·ω̇ = T_motor + T_driver − b_λ·ω − T_sat with b_λ = b·sqrt((λ+1)/2) and the
   self-aligning torque T_sat = η·(t_p + t_m)·F_yf / k_r (:func:`self_aligning_torque`). δ = θ / k_r.
   The paper's eq. (10) has T_mpc where this has the realised motor torque plus the driver torque.
5. **Driver**: input_mode 0: T_driver = driver_input [N·m]; input_mode 1: driver_input is the intended
   steering-wheel angle θ* [rad] and the arm impedance T_d = clip(K_arm·(θ* − θ) − B_arm·ω, ±torque_max)
   (Abbink et al. 2012) is evaluated inside the integrator.
6. **Vehicle** (eq. 1-6, 11-12): the single-track model of :mod:`sharedenv.physics.vehicle`, integrated together with
   the column by classical RK4 at h (motor torque held over the substep). ``VehicleParams.tyre == "fiala"``
   switches to the saturating Fiala tyre. Braking never reverses the car: v_x is kept ≥ 0.

Single source of the vehicle equations: the compiled loop jit-compiles :func:`sharedenv.physics.vehicle.rhs_terms`
itself (its helper ``_derivatives`` and :func:`sharedenv.physics.vehicle.fiala_force` likewise); nothing is re-typed
here. The numba cache key of the kernel includes a hash of ``vehicle.py``'s source, so editing the vehicle
model never reuses a stale compiled loop.

Tuned torque loop (``PidGains`` defaults): PI with its zero on the electrical pole (K_i/K_p = R/L) and full
back-EMF feed-forward, so the closed loop is first order with ω_c = K_p·gear·k_t/L ≈ 2π·20 Hz. Measured with
:func:`step_response` (25 m/s, driver holding the wheel: input_mode 1, θ* = 0, λ = 12 N·m, 0 -> 3 N·m step):
rise time (10-90 %) 17 ms, overshoot 0.0 %, 2 % settling 30 ms; -3 dB bandwidth ≈ 21 Hz (gain 0.82 at 15 Hz,
0.58 at 30 Hz). Hands-off (input_mode 0) gives the same response: the feed-forward decouples the column motion.
tests/test_steering.py asserts 8 ms ≤ rise ≤ 25 ms, overshoot ≤ 5 %, settling ≤ 60 ms, and a -3 dB bandwidth
between 15 and 30 Hz.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import math
import types
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit

from sharedenv.config import PlantConfig, RateParams, SteeringParams, VehicleParams
from sharedenv.physics import vehicle as _vehicle

__all__ = [
    "IX", "IY", "IPSI", "IVX", "IVY", "IR", "ITHETA", "IOMEGA", "ICURRENT", "IINTEGRAL", "IDERIV",
    "IERROR", "IMEAS", "NSTATE",
    "ExecutionLoop",
    "ExecutionLoopBatch",
    "damping",
    "self_aligning_torque",
    "simulate_vehicle",
    "compiled_vehicle_rhs",
    "step_response",
    "response_metrics",
]

# ------------------------------------------------------------------------------------------ state layout
IX, IY, IPSI, IVX, IVY, IR = 0, 1, 2, 3, 4, 5
"""Vehicle state [X, Y, Ψ, v_x, v_y, ψ̇] in the order of :func:`sharedenv.physics.vehicle.bicycle_rhs`."""
ITHETA = 6
"""Steering-wheel angle θ [rad] (+ left); road-wheel angle δ = θ / k_r."""
IOMEGA = 7
"""Steering-wheel rate ω = θ̇ [rad/s]."""
ICURRENT = 8
"""EPS motor current i [A]; the motor torque at the column is gear·k_t·i [N·m]."""
IINTEGRAL = 9
"""PID integrator I [V]."""
IDERIV = 10
"""PID filtered derivative term D [V]."""
IERROR = 11
"""Torque error of the previous substep e_prev [N·m] (Tustin integrator)."""
IMEAS = 12
"""Measured torque of the previous substep [N·m] (derivative on measurement)."""
NSTATE = 13
"""Length of :attr:`ExecutionLoop.state`."""

# ------------------------------------------------------------------------------ packed parameter layout
# The first nine entries are sharedenv.physics.vehicle.params_tuple: (m, Iz, lf, lr, Cf, Cr, vx_min, mu, fiala).
_P_M, _P_IZ, _P_LF, _P_LR, _P_CF, _P_CR, _P_VXMIN, _P_MU, _P_FIALA = range(9)
_P_KR, _P_J, _P_B, _P_SAT = 9, 10, 11, 12
_P_KT, _P_R, _P_L, _P_GEAR, _P_IMAX, _P_UMAX = 13, 14, 15, 16, 17, 18
_P_KP, _P_KI, _P_KD, _P_DTAU, _P_EMF = 19, 20, 21, 22, 23
_P_KARM, _P_BARM, _P_TARM = 24, 25, 26
_P_H, _P_N, _P_INV_KR, _P_INV_J = 27, 28, 29, 30
_NP = 31

_DEFAULT_CONFIG = PlantConfig()
_DEFAULT_VEHICLE = VehicleParams()

_NX = 8  # continuous states integrated by RK4: X, Y, Psi, vx, vy, r, theta, omega


def damping(b: float, authority: float) -> float:
    """Authority-dependent column damping b_λ = b·sqrt((λ + 1) / 2) [N·m·s/rad] (paper Sec. III).

    Args:
        b: nominal damping [N·m·s/rad].
        authority: haptic authority λ [N·m] (≥ 0).
    """
    return b * math.sqrt((authority + 1.0) / 2.0)


def self_aligning_torque(f_yf: float, steering: SteeringParams, vehicle: VehicleParams) -> float:
    """Self-aligning torque at the steering wheel [N·m] from the front lateral force F_yf [N].

    The tyre's aligning moment M_z = (t_p + t_m)·F_yf (pneumatic + mechanical trail, Hsu, Laws & Gerdes 2010)
    is reflected to the wheel through the steering ratio k_r and scaled by the rack/column efficiency η:
    T_sat = η·(t_p + t_m)·F_yf / k_r. It has the sign of F_yf, i.e. it returns the wheel towards straight
    ahead (it is subtracted in eq. 10).
    """
    trail = steering.pneumatic_trail + steering.mechanical_trail
    return steering.sat_efficiency * trail * f_yf / vehicle.kr


def _pack(config: PlantConfig) -> np.ndarray:
    """All parameters of the compiled loop as one float64 array (layout: the ``_P_*`` constants)."""
    v, s, e, g, a, rates = config.vehicle, config.steering, config.eps, config.pid, config.arm, config.rates
    p = np.zeros(_NP, dtype=np.float64)
    p[:9] = _vehicle.params_tuple(v)
    p[_P_KR], p[_P_J], p[_P_B] = v.kr, v.J, v.b
    p[_P_SAT] = self_aligning_torque(1.0, s, v)
    p[_P_KT], p[_P_R], p[_P_L], p[_P_GEAR], p[_P_IMAX], p[_P_UMAX] = e.kt, e.R, e.L, e.gear, e.i_max, e.u_max
    p[_P_KP], p[_P_KI], p[_P_KD], p[_P_DTAU], p[_P_EMF] = g.kp, g.ki, g.kd, g.d_filter, g.emf_feedforward
    p[_P_KARM], p[_P_BARM], p[_P_TARM] = a.K_arm, a.B_arm, a.torque_max
    p[_P_H], p[_P_N] = rates.physics_dt, rates.substeps
    p[_P_INV_KR], p[_P_INV_J] = 1.0 / v.kr, 1.0 / v.J  # multiplications keep divisions off the RK4 chain
    return p


def _tyre_arg(v: VehicleParams) -> tuple[float, float] | None:
    """None for the linear tyre, else the Fiala friction limits (μ·F_zf, μ·F_zr) [N] (static axle loads, as
    in :func:`sharedenv.physics.vehicle.bicycle_rhs`). numba compiles one kernel per case: ``is None`` is resolved at
    compile time, so the linear loop carries no tyre branch."""
    if v.tyre != "fiala":
        return None
    weight = v.mu * v.m * _vehicle.GRAVITY
    return (weight * v.lr / v.wheelbase, weight * v.lf / v.wheelbase)


# ----------------------------------------------------------------------------- compiled vehicle equations
def _rebind(fn: Callable[..., Any], **globals_: Any) -> Callable[..., Any]:
    """``fn`` with some of its module globals replaced (same code object, so the same source)."""
    namespace = dict(fn.__globals__)
    namespace.update(globals_)
    return types.FunctionType(fn.__code__, namespace, fn.__name__, fn.__defaults__, fn.__closure__)


@njit(inline="always")
def _sin(x: float) -> float:
    return math.sin(x)


@njit(inline="always")
def _cos(x: float) -> float:
    return math.cos(x)


@njit(inline="always")
def _fmax(a: float, b: float) -> float:
    return max(a, b)


# numba-IR inlining (inline="always") lets LLVM fold the repeated sin/cos calls of the shared source (2.3x faster
# than plain calls through the function arguments).
_derivatives_jit = njit(inline="always")(_vehicle._derivatives)
_rhs_terms_jit = njit(inline="always")(_rebind(_vehicle.rhs_terms, _derivatives=_derivatives_jit))
_fiala_jit = njit(inline="always")(_vehicle.fiala_force)
_VEHICLE_SOURCE_KEY = hashlib.sha256(inspect.getsource(_vehicle).encode()).hexdigest()


@njit(inline="always")
def _vehicle_terms(psi, vx, vy, r, delta, ax, p, tyre):  # type: ignore[no-untyped-def]
    """(Ẋ, Ẏ, Ψ̇, v̇_x, v̇_y, ψ̈, F_yf) from sharedenv.physics.vehicle (eq. 1-6, 11-12); ``tyre`` from _tyre_arg."""
    if tyre is None:
        return _rhs_terms_jit(psi, vx, vy, r, delta, ax, p[_P_M], p[_P_IZ], p[_P_LF], p[_P_LR], p[_P_CF],
                              p[_P_CR], p[_P_VXMIN], _sin, _cos, _fmax)
    vxs = max(vx, p[_P_VXMIN])
    f_yf = _fiala_jit(delta - (vy + p[_P_LF] * r) / vxs, p[_P_CF], tyre[0])
    f_yr = _fiala_jit(-(vy - p[_P_LR] * r) / vxs, p[_P_CR], tyre[1])
    return _derivatives_jit(psi, vx, vy, r, delta, ax, p[_P_M], p[_P_IZ], p[_P_LF], p[_P_LR], f_yf, f_yr,
                            _sin, _cos)


@njit(inline="always")
def _plant_rhs(x, t_motor, mode, drv, ax, hold, b_lam, p, tyre):  # type: ignore[no-untyped-def]
    """(d/dt of the 8 continuous states, T_driver, T_sat) for x = (X, Y, Ψ, v_x, v_y, ψ̇, θ, ω)."""
    theta, omega = x[6], x[7]
    d = _vehicle_terms(x[2], x[3], x[4], x[5], theta * p[_P_INV_KR], ax, p, tyre)
    t_sat = p[_P_SAT] * d[6]
    if mode == 1:  # arm impedance around the intended angle θ* = drv
        t_drv = min(max(p[_P_KARM] * (drv - theta) - p[_P_BARM] * omega, -p[_P_TARM]), p[_P_TARM])
    else:
        t_drv = drv
    if hold:
        d_theta, d_omega = 0.0, 0.0
    else:
        d_theta = omega                                                    # (9)
        d_omega = (t_motor + t_drv - b_lam * omega - t_sat) / p[_P_J]      # (10)
    return (d[0], d[1], d[2], d[3], d[4], d[5], d_theta, d_omega), t_drv, t_sat


@njit(inline="always")
def _axpy(x, c, k):  # type: ignore[no-untyped-def]
    """x + c·k for 8-tuples."""
    return (x[0] + c * k[0], x[1] + c * k[1], x[2] + c * k[2], x[3] + c * k[3],
            x[4] + c * k[4], x[5] + c * k[5], x[6] + c * k[6], x[7] + c * k[7])


@njit(inline="always")
def _rk4_step(x, h, t_motor, mode, drv, ax, hold, b_lam, p, tyre):  # type: ignore[no-untyped-def]
    """One classical RK4 step of the 8 continuous states (motor torque held); returns the new state and the
    RK4-weighted means of (T_driver, T_sat) over the step."""
    k1, td1, ts1 = _plant_rhs(x, t_motor, mode, drv, ax, hold, b_lam, p, tyre)
    k2, td2, ts2 = _plant_rhs(_axpy(x, 0.5 * h, k1), t_motor, mode, drv, ax, hold, b_lam, p, tyre)
    k3, td3, ts3 = _plant_rhs(_axpy(x, 0.5 * h, k2), t_motor, mode, drv, ax, hold, b_lam, p, tyre)
    k4, td4, ts4 = _plant_rhs(_axpy(x, h, k3), t_motor, mode, drv, ax, hold, b_lam, p, tyre)
    c = h / 6.0
    y = _axpy(_axpy(_axpy(_axpy(x, c, k1), 2.0 * c, k2), 2.0 * c, k3), c, k4)
    if y[3] < 0.0:  # braking stops the car; it does not reverse it
        y = (y[0], y[1], y[2], 0.0, y[4], y[5], y[6], y[7])
    return y, (td1 + 2.0 * td2 + 2.0 * td3 + td4) / 6.0, (ts1 + 2.0 * ts2 + 2.0 * ts3 + ts4) / 6.0


@njit(inline="always")
def _advance_period(s, p, tyre, ref0, ref1, authority, drv, mode, ax):  # type: ignore[no-untyped-def]
    """All substeps of one control period (see the module docstring); mutates ``s``; returns the means of
    (T_motor, T_driver, T_sat) over the period."""
    n = int(p[_P_N])
    h = p[_P_H]
    gear_kt = p[_P_GEAR] * p[_P_KT]
    i_max, u_max, inv_res = p[_P_IMAX], p[_P_UMAX], 1.0 / p[_P_R]
    lam = max(authority, 0.0)
    t_lim = min(lam, gear_kt * i_max)
    b_lam = p[_P_B] * math.sqrt((lam + 1.0) / 2.0)
    tau_e = p[_P_L] * inv_res
    decay = math.exp(-h / tau_e)
    mean_fac = tau_e / h * (1.0 - decay)   # mean of the exponential over the substep
    kp, ki, emf = p[_P_KP], p[_P_KI], p[_P_EMF]
    d_pole = (2.0 * p[_P_DTAU] - h) / (2.0 * p[_P_DTAU] + h)
    d_gain = 2.0 * p[_P_KD] / (2.0 * p[_P_DTAU] + h)
    d_ref = (ref1 - ref0) / n
    x = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7])
    cur, integ, dterm, e_prev, meas_prev = s[ICURRENT], s[IINTEGRAL], s[IDERIV], s[IERROR], s[IMEAS]
    sum_tm = 0.0
    sum_td = 0.0
    sum_ts = 0.0
    for step in range(n):
        ref = min(max(ref0 + d_ref * (step + 1), -t_lim), t_lim)
        meas = gear_kt * cur
        e = ref - meas
        dterm = d_pole * dterm - d_gain * (meas - meas_prev)
        u_ff = emf * gear_kt * x[7]          # back-EMF feed-forward k_e·gear·ω
        integ_new = integ + 0.5 * ki * h * (e + e_prev)
        u_raw = kp * e + integ_new + dterm + u_ff
        pushes_up = e > 0.0 and (u_raw > u_max or cur >= i_max)
        pushes_down = e < 0.0 and (u_raw < -u_max or cur <= -i_max)
        if not (pushes_up or pushes_down):
            integ = min(max(integ_new, -u_max), u_max)
        u = min(max(kp * e + integ + dterm + u_ff, -u_max), u_max)
        # L di/dt = u - R i - k_e gear ω, exact over h with u and ω held; k_e = k_t.
        i_ss = (u - gear_kt * x[7]) * inv_res
        t_motor = gear_kt * min(max(i_ss + (cur - i_ss) * mean_fac, -i_max), i_max)
        cur = min(max(i_ss + (cur - i_ss) * decay, -i_max), i_max)
        x, td, ts = _rk4_step(x, h, t_motor, mode, drv, ax, False, b_lam, p, tyre)
        sum_tm += t_motor
        sum_td += td
        sum_ts += ts
        e_prev = e
        meas_prev = meas
    for j in range(_NX):
        s[j] = x[j]
    s[ICURRENT], s[IINTEGRAL], s[IDERIV], s[IERROR], s[IMEAS] = cur, integ, dterm, e_prev, meas_prev
    return sum_tm / n, sum_td / n, sum_ts / n


def _build_kernels(source_key: str) -> tuple[Callable[..., Any], ...]:
    """The cached entry points. Their only closure variable is ``source_key`` (a hash of vehicle.py): numba
    puts closure contents into its cache key, so an edited vehicle model recompiles instead of loading a
    stale kernel (numba does not track changes in called functions of other files).
    ``error_model="numpy"`` drops the per-division zero checks (−15 % time); no divisor can be zero here
    (v_x is guarded by vx_min, the parameters are validated positive)."""

    @njit(cache=True, error_model="numpy")
    def vehicle_terms(psi, vx, vy, r, delta, ax, p, tyre):  # type: ignore[no-untyped-def]
        if len(source_key) == 0:  # never true: it makes source_key part of the cache key
            delta = math.nan
        return _vehicle_terms(psi, vx, vy, r, delta, ax, p, tyre)

    @njit(cache=True, error_model="numpy")
    def advance(s, p, tyre, ref0, ref1, authority, drv, mode, ax):  # type: ignore[no-untyped-def]
        """All substeps of one control period (see the module docstring); mutates ``s``."""
        if len(source_key) == 0:  # never true: it makes source_key part of the cache key
            ax = math.nan
        return _advance_period(s, p, tyre, ref0, ref1, authority, drv, mode, ax)

    @njit(cache=True, error_model="numpy")
    def advance_rows(states, params, tyre, rows, inputs, out):  # type: ignore[no-untyped-def]
        """``advance`` of ``states[rows[k]]`` with ``params[rows[k]]`` and the inputs ``inputs[k]`` = (ref0, ref1,
        authority, drv, mode, ax), results into ``out[k]``: many loops in one call, the same code per loop."""
        if len(source_key) == 0:  # never true: it makes source_key part of the cache key
            out[:] = math.nan
        for k in range(rows.shape[0]):
            u = inputs[k]
            i = rows[k]
            tm, td, ts = _advance_period(states[i], params[i], tyre, u[0], u[1], u[2], u[3], int(u[4]), u[5])
            out[k, 0] = tm
            out[k, 1] = td
            out[k, 2] = ts

    @njit(cache=True, error_model="numpy")
    def simulate(x0, delta, ax, h, steps, p, tyre):  # type: ignore[no-untyped-def]
        """Vehicle alone with the column held at θ = δ·k_r: trajectory (steps + 1, 6)."""
        if len(source_key) == 0:  # never true: it makes source_key part of the cache key
            ax = math.nan
        x = (x0[0], x0[1], x0[2], x0[3], x0[4], x0[5], delta * p[_P_KR], 0.0)
        out = np.empty((steps + 1, 6))
        for step in range(steps + 1):
            if step > 0:
                x, _, _ = _rk4_step(x, h, 0.0, 0, 0.0, ax, True, 0.0, p, tyre)
            for j in range(6):
                out[step, j] = x[j]
        return out

    return vehicle_terms, advance, advance_rows, simulate


_vehicle_terms_kernel, _advance_kernel, _advance_rows_kernel, _simulate_kernel = _build_kernels(_VEHICLE_SOURCE_KEY)


def compiled_vehicle_rhs(x: np.ndarray, delta: float, ax: float, params: VehicleParams) -> np.ndarray:
    """The compiled loop's vehicle derivative (shape (6,)), for checking it against ``bicycle_rhs``."""
    xa = np.asarray(x, dtype=np.float64)
    p = _pack(PlantConfig(vehicle=params))
    terms = _vehicle_terms_kernel(xa[2], xa[3], xa[4], xa[5], float(delta), float(ax), p, _tyre_arg(params))
    return np.array(terms[:6], dtype=np.float64)


def simulate_vehicle(x0: np.ndarray, delta: float, ax: float, dt: float, steps: int,
                     params: VehicleParams = _DEFAULT_VEHICLE) -> np.ndarray:
    """Integrate the vehicle alone (steering held at δ) with the loop's RK4 step.

    Args:
        x0: initial state [X, Y, Ψ, v_x, v_y, ψ̇].
        delta: constant road-wheel angle δ [rad] (+ left).
        ax: constant longitudinal acceleration command [m/s²].
        dt: step [s].
        steps: number of steps.
        params: vehicle parameters.

    Returns:
        The trajectory, shape (steps + 1, 6), row 0 = ``x0``.
    """
    x = np.asarray(x0, dtype=np.float64)
    if x.shape != (6,):
        raise ValueError(f"simulate_vehicle: x0 must have shape (6,), got {x.shape}")
    return _simulate_kernel(x.copy(), float(delta), float(ax), float(dt), int(steps),  # type: ignore[no-any-return]
                            _pack(PlantConfig(vehicle=params)), _tyre_arg(params))


# ------------------------------------------------------------------------------------------- the loop
class ExecutionLoop:
    """The 1 kHz execution level + plant of one ego vehicle (see the module docstring).

    ``state`` is one float64 array of length :data:`NSTATE` indexed by the exported constants; together with
    ``config`` it is the whole object (pickle/deepcopy restore both; results are deterministic bit for bit).
    """

    def __init__(self, config: PlantConfig = _DEFAULT_CONFIG) -> None:
        self.config = config
        self._p = _pack(config)
        self._tyre = _tyre_arg(config.vehicle)
        self.state = np.zeros(NSTATE, dtype=np.float64)

    def reset(self, X: float, Y: float, Psi: float, vx: float) -> None:
        """Place the vehicle at (X, Y) [m] with heading Ψ [rad] and speed v_x [m/s]; zero steering, lateral
        speed, yaw rate, motor current and PID memory."""
        self.state[:] = 0.0
        self.state[IX], self.state[IY], self.state[IPSI], self.state[IVX] = X, Y, Psi, vx

    def advance(self, torque_ref_start: float, torque_ref_end: float, authority: float,
                driver_input: float, input_mode: int, ax: float) -> tuple[float, float, float]:
        """Integrate one control period (``RateParams.substeps`` substeps) in one compiled call.

        Args:
            torque_ref_start: NMPC torque reference at the start of the period [N·m] (+ steers left).
            torque_ref_end: NMPC torque reference at the end of the period [N·m]; linear ramp in between.
            authority: haptic authority λ [N·m]: reference saturation ±λ and damping b_λ.
            driver_input: driver torque [N·m] (input_mode 0) or intended steering-wheel angle θ* [rad]
                (input_mode 1, arm impedance).
            input_mode: 0 torque, 1 angle.
            ax: longitudinal acceleration command, constant over the period [m/s²].

        Returns:
            (torque_motor_mean, torque_driver_mean, torque_sat_mean) over the period [N·m].
        """
        if input_mode != 0 and input_mode != 1:
            raise ValueError(f"ExecutionLoop.advance: input_mode = {input_mode!r}; allowed 0 (torque) or 1 (angle)")
        return _advance_kernel(self.state, self._p, self._tyre, float(torque_ref_start),  # type: ignore[no-any-return]
                               float(torque_ref_end), float(authority), float(driver_input),
                               int(input_mode), float(ax))

    @property
    def torque_motor(self) -> float:
        """Motor torque at the column at the end of the last substep, gear·k_t·i [N·m]."""
        return float(self.config.eps.gear * self.config.eps.kt * self.state[ICURRENT])

    @property
    def steering_angle(self) -> float:
        """Steering-wheel angle θ [rad] (+ left)."""
        return float(self.state[ITHETA])

    @property
    def steering_rate(self) -> float:
        """Steering-wheel rate ω [rad/s]."""
        return float(self.state[IOMEGA])

    @property
    def road_wheel_angle(self) -> float:
        """Road-wheel angle δ = θ / k_r [rad]."""
        return float(self.state[ITHETA] / self.config.vehicle.kr)

    def __getstate__(self) -> dict[str, Any]:
        return {"config": self.config, "state": self.state.copy()}

    def __setstate__(self, data: dict[str, Any]) -> None:
        self.config = data["config"]
        self._p = _pack(self.config)
        self._tyre = _tyre_arg(self.config.vehicle)
        self.state = np.array(data["state"], dtype=np.float64)


class ExecutionLoopBatch:
    """Many :class:`ExecutionLoop` objects advanced in ONE compiled call (a vector env's plants).

    Loop i's ``state`` becomes a view of row i of one (n, NSTATE) array (:meth:`bind`; bind again after a loop
    object is replaced). :meth:`advance` runs the same compiled period as :meth:`ExecutionLoop.advance` for each
    selected loop, so the results are the same bit for bit. All loops share one vehicle tyre model.
    """

    def __init__(self, loops: list[ExecutionLoop]) -> None:
        if not loops:
            raise ValueError("ExecutionLoopBatch: needs at least one loop")
        self._tyre = loops[0]._tyre
        self.states = np.zeros((len(loops), NSTATE))
        self.params = np.zeros((len(loops), _NP))
        self.loops = list(loops)
        for i, loop in enumerate(loops):
            self.bind(i, loop)

    def bind(self, i: int, loop: ExecutionLoop) -> None:
        """Make ``loop`` the batch's loop i (its state continues as a view of row i)."""
        if loop._tyre != self._tyre:
            raise ValueError("ExecutionLoopBatch: all loops need the same tyre model")
        self.states[i] = loop.state
        self.params[i] = loop._p
        loop.state = self.states[i]
        self.loops[i] = loop

    def advance(self, rows: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Advance the loops ``rows`` (int64) by one control period; ``inputs[k]`` = the arguments of
        :meth:`ExecutionLoop.advance` for loop ``rows[k]`` (input_mode as a float 0.0 / 1.0).

        Returns:
            (len(rows), 3): (torque_motor_mean, torque_driver_mean, torque_sat_mean) per loop [N·m].
        """
        modes = inputs[:, 4]
        if not np.all((modes == 0.0) | (modes == 1.0)):
            raise ValueError(f"ExecutionLoopBatch.advance: input_mode values {np.unique(modes)}; allowed 0 or 1")
        out = np.empty((rows.shape[0], 3))
        _advance_rows_kernel(self.states, self.params, self._tyre, rows, inputs, out)
        return out


# --------------------------------------------------------------------------------- torque-loop analysis
def step_response(config: PlantConfig = _DEFAULT_CONFIG, step: float = 3.0, duration: float = 0.2,
                  vx: float = 25.0, authority: float = 12.0, input_mode: int = 1,
                  driver_input: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Motor torque after a reference step 0 -> ``step`` [N·m] at t = 0, sampled every physics period.

    Runs the real loop with a control period of one physics period (so every substep is observed).
    Default condition: 25 m/s straight, driver holding the wheel (input_mode 1, θ* = 0).

    Returns:
        (t [s], measured motor torque gear·k_t·i [N·m]), both of length duration / physics_dt + 1.
    """
    dt = config.rates.physics_dt
    loop = ExecutionLoop(dataclasses.replace(config, rates=RateParams(physics_dt=dt, control_dt=dt)))
    loop.reset(0.0, 0.0, 0.0, vx)
    n = int(round(duration / dt))
    torque = np.empty(n + 1)
    torque[0] = loop.torque_motor
    for k in range(n):
        loop.advance(step, step, authority, driver_input, input_mode, 0.0)
        torque[k + 1] = loop.torque_motor
    return np.arange(n + 1) * dt, torque


def response_metrics(t: np.ndarray, y: np.ndarray, target: float, band: float = 0.02) -> dict[str, float]:
    """Rise time (10-90 %) [s], overshoot [fraction of ``target``] and settling time into ±``band`` [s]."""
    rel = np.asarray(y, dtype=np.float64) / target
    t10 = t[np.argmax(rel >= 0.1)]
    t90 = t[np.argmax(rel >= 0.9)]
    outside = np.nonzero(np.abs(rel - 1.0) > band)[0]
    settle = t[outside[-1] + 1] if outside.size and outside[-1] + 1 < len(t) else (t[0] if not outside.size
                                                                                   else math.inf)
    return {"rise_time": float(t90 - t10), "overshoot": float(max(rel.max() - 1.0, 0.0)),
            "settling_time": float(settle)}
