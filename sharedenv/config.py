"""Configuration: typed, frozen dataclasses with SI units and the paper's defaults.

Every parameter of the suite lives in one of these dataclasses. Values are validated in ``__post_init__``;
an invalid value raises :class:`ConfigError` naming the field, the value and the allowed range. Variants are
made with :func:`dataclasses.replace` (validated again) or loaded from TOML with :func:`load_toml` /
:func:`from_mapping`, which reject unknown keys and name the file and the key.

Paper: Marcano et al., "Validation of critical maneuvers based on shared control", Tables 1-2.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from sharedenv.files import load_toml as read_toml
from sharedenv.validation import ConfigError, check_fields, check_range, one_of, positive, ranged

__all__ = [
    "USE_CASES",
    "ACTION_MODES",
    "ENV_VERSION",
    "ENV_IDS",
    "ARBITRATION_ENV_IDS",
    "ConfigError",
    "VehicleParams",
    "SteeringParams",
    "EpsParams",
    "PidGains",
    "ArmParams",
    "RateParams",
    "DriverInputParams",
    "NmpcConfig",
    "CORRECTIVE_NMPC",
    "EVASIVE_NMPC",
    "NMPC_PRESETS",
    "PlantConfig",
    "from_mapping",
    "load_toml",
    "to_mapping",
]


USE_CASES: tuple[str, ...] = ("corrective", "evasive")
"""The paper's two maneuvers (Sec. V): corrective (overtaking in fog) and evasive (motorcycle invasion)."""

ACTION_MODES: tuple[str, ...] = ("torque", "angle", "torque+pedal", "angle+pedal")
"""The driver's action: a steering-wheel torque or an intended wheel angle for the arm model, optionally with a
second, longitudinal component, the pedal ("+pedal": 0 = the ACC drives) (README, Action)."""

ENV_VERSION = "v1"
"""Version suffix of the registered env ids; bumped whenever episodes change on purpose."""

ENV_IDS: dict[str, str] = {"corrective": f"sharedenv/Corrective-{ENV_VERSION}",
                           "evasive": f"sharedenv/Evasive-{ENV_VERSION}"}
"""Use case -> registered Gymnasium id."""

ARBITRATION_ENV_IDS: dict[str, str] = {"corrective": "sharedenv/CorrectiveArbitration-v0",
                                       "evasive": "sharedenv/EvasiveArbitration-v0"}
"""Use case -> registered id of the learned-arbitration env (the agent is the tactical level)."""


@dataclasses.dataclass(frozen=True)
class VehicleParams:
    """Single-track vehicle and steering-column parameters (paper Table 2, eq. 1-12).

    The allowed ranges are the physically plausible ones for road vehicles from small cars to vans (README,
    "Plant parameter ranges"): outside them the 1 kHz plant is not a model of any vehicle and may diverge.
    """

    m: float = ranged(1650.0, 500.0, 5000.0)
    """Vehicle mass [kg]."""
    Iz: float = ranged(3234.0, 200.0, 15000.0)
    """Yaw moment of inertia about the centre of gravity [kg·m²]."""
    lf: float = ranged(1.40, 0.5, 3.0)
    """Distance centre of gravity -> front axle [m]."""
    lr: float = ranged(1.65, 0.5, 3.0)
    """Distance centre of gravity -> rear axle [m]."""
    Cf: float = ranged(94e3, 1e4, 5e5)
    """Front axle cornering stiffness [N/rad]."""
    Cr: float = ranged(118e3, 1e4, 5e5)
    """Rear axle cornering stiffness [N/rad]."""
    kr: float = ranged(8.77, 5.0, 30.0)
    """Steering ratio: road-wheel angle δ = θ / kr for steering-wheel angle θ [-]."""
    J: float = ranged(0.1, 0.005, 2.0)
    """Steering column + wheel inertia [kg·m²] (eq. 10)."""
    b: float = ranged(0.65, 0.0, 20.0)
    """Nominal steering column damping [N·m·s/rad]; with authority λ it becomes b_λ = b·sqrt((λ+1)/2)."""
    length: float = ranged(4.6, 2.0, 12.0)
    """Body length for collision checks [m]."""
    width: float = ranged(1.85, 1.0, 3.0)
    """Body width for collision checks [m]."""
    tyre: str = one_of("linear", ("linear", "fiala"))
    """Tyre model of the plant: "linear" (paper eq. 11-12) or "fiala" (saturating, uses ``mu``)."""
    mu: float = ranged(1.0, 0.05, 2.0)
    """Tyre-road friction coefficient for the "fiala" tyre [-] (ignored by the linear tyre)."""
    vx_min: float = ranged(1.0, 0.1, 5.0)
    """Low-speed guard: slip angles use max(v_x, vx_min) so v_x -> 0 never divides by zero [m/s]."""

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def wheelbase(self) -> float:
        """L = lf + lr [m]."""
        return self.lf + self.lr

    @property
    def understeer_gradient(self) -> float:
        """K = (m / L)·(lr / Cf − lf / Cr) [s²/m] (linear bicycle; yaw gain r/δ = v / (L + K·v²))."""
        return self.m / self.wheelbase * (self.lr / self.Cf - self.lf / self.Cr)


@dataclasses.dataclass(frozen=True)
class SteeringParams:
    """Self-aligning torque model of the steering column (reflected to the steering wheel)."""

    pneumatic_trail: float = ranged(0.04, 0.0, 0.2)
    """Pneumatic trail t_p [m] (3-6 cm typical)."""
    mechanical_trail: float = ranged(0.015, 0.0, 0.2)
    """Mechanical (caster) trail t_m [m] (1-2 cm typical)."""
    sat_efficiency: float = ranged(0.1, 0.0, 1.0)
    """Fraction of the aligning moment that reaches the wheel through the rack and column friction [-]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class EpsParams:
    """Column-type EPS motor (Parmar & Hung, IEEE TIE 2004 orders of magnitude)."""

    kt: float = ranged(0.0345, 1e-3, 1.0)
    """Motor torque constant [N·m/A] (equal to the back-EMF constant k_e [V·s/rad])."""
    R: float = ranged(0.035, 1e-3, 10.0)
    """Winding resistance [Ω]."""
    L: float = ranged(90.6e-6, 1e-6, 1e-2)
    """Winding inductance [H] (electrical time constant L/R ≈ 2.6 ms)."""
    gear: float = ranged(18.0, 1.0, 100.0)
    """Worm gear ratio motor -> column [-]."""
    i_max: float = ranged(100.0, 1.0, 500.0)
    """Current limit [A] (≈ 62 N·m at the column with the defaults)."""
    u_max: float = ranged(12.0, 1.0, 100.0)
    """Supply voltage limit [V]."""

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def column_torque_max(self) -> float:
        """Largest motor torque at the column, gear·kt·i_max [N·m]."""
        return self.gear * self.kt * self.i_max


@dataclasses.dataclass(frozen=True)
class PidGains:
    """1 kHz PID torque loop: voltage command from the column-torque error (Tustin, filtered D, clamping)."""

    kp: float = ranged(0.0183, 0.0, None)
    """Proportional gain [V/(N·m)]: ω_c·τ_e·R/(gear·k_t) for a 20 Hz first-order closed loop."""
    ki: float = ranged(7.07, 0.0, None)
    """Integral gain [V/(N·m·s)]: K_p·R/L, the PI zero cancels the electrical pole at R/L."""
    kd: float = ranged(0.0, 0.0, None)
    """Derivative gain [V·s/(N·m)] (0: with the back-EMF feed-forward the current plant is first order)."""
    d_filter: float = ranged(0.005, 1e-4, 1.0)
    """Derivative low-pass time constant [s]."""
    emf_feedforward: float = ranged(1.0, 0.0, 1.5)
    """Back-EMF compensation u_ff = c·k_e·gear·ω added to the PID voltage, as fraction c of the model's [-]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class ArmParams:
    """Driver arm impedance for the "angle" action mode: T_d = K_arm·(θ* − θ) − B_arm·ω (Abbink et al. 2012)."""

    K_arm: float = ranged(10.0, 0.0, 200.0)
    """Arm stiffness [N·m/rad] (5-15 relaxed, 30-60 co-contracted)."""
    B_arm: float = ranged(1.0, 0.0, 20.0)
    """Arm damping [N·m·s/rad] (0.5-2)."""
    torque_max: float = positive(15.0)
    """Largest torque a driver's arms apply [N·m]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class RateParams:
    """Multi-rate loop: physics (execution + plant) period and control (tactical + operational) period."""

    physics_dt: float = ranged(0.001, 1e-5, 0.01)
    """Physics / PID period [s] (1 kHz)."""
    control_dt: float = ranged(0.05, 1e-3, 1.0)
    """Control period of arbitration and NMPC, one env step [s] (20 Hz)."""

    def __post_init__(self) -> None:
        check_fields(self)
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(
                f"RateParams.control_dt = {self.control_dt!r} must be an integer multiple of "
                f"physics_dt = {self.physics_dt!r} (ratio {ratio:.6g}); allowed: control_dt = n·physics_dt, n ≥ 1"
            )

    @property
    def substeps(self) -> int:
        """Physics substeps per control period [-]."""
        return int(round(self.control_dt / self.physics_dt))


@dataclasses.dataclass(frozen=True)
class DriverInputParams:
    """Scaling of the env action a ∈ [-1, 1]: driver torque or intended steering-wheel angle, and the pedal."""

    torque_max: float = positive(10.0)
    """Driver torque for a = ±1 in "torque" action mode [N·m] (+ turns left)."""
    angle_max: float = positive(1.5)
    """Intended steering-wheel angle for a = ±1 in "angle" action mode [rad] (+ turns left)."""
    pedal_accel_max: float = ranged(3.0, 0.0, 10.0, low_open=True)
    """Acceleration the accelerator demands at pedal p = +1 in the "+pedal" modes [m/s²] (a passenger car's full
    throttle at 70-100 km/h is ≈2-3 m/s²)."""
    pedal_decel_max: float = ranged(8.0, 0.0, 12.0, low_open=True)
    """Deceleration of the brake at pedal p = −1 in the "+pedal" modes [m/s²] (≈0.8 g, full braking on dry
    asphalt)."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class NmpcConfig:
    """NMPC problem, paper eq. (13)-(19) and Table 1. Weights are the paper's W; bounds its C."""

    name: str = "corrective"
    """Preset name (for logs and cache keys)."""
    N: int = 30
    """Prediction horizon [stages]."""
    Ts: float = ranged(0.05, 1e-3, 1.0)
    """Prediction step [s]."""
    w_X: float = 50.0
    """Weight on the longitudinal position error to the lane-centre reference [1/m²]."""
    w_Y: float = 50.0
    """Weight on the lateral position error to the lane-centre reference [1/m²]."""
    w_Psi: float = 50.0
    """Weight on the heading error [1/rad²]."""
    w_r: float = 350.0
    """Weight on the yaw rate [s²/rad²]."""
    w_T: float = 0.15
    """Weight on the torque T_mpc [1/(N·m)²]."""
    w_dT: float = 0.25
    """Weight on the torque rate Ṫ_mpc [s²/(N·m)²]."""
    r_max: float = positive(0.4)
    """Yaw-rate bound |ψ̇| ≤ r_max [rad/s]."""
    torque_rate_max: float = positive(100.0)
    """Torque-rate bound |Ṫ_mpc| ≤ torque_rate_max [N·m/s] (hard)."""
    ey_min: float = ranged(-1.5, -10.0, 10.0)
    """Lower lateral-error bound [m] (soft)."""
    ey_max: float = ranged(5.0, -10.0, 10.0)
    """Default upper lateral-error bound [m] (soft); the evasive arbitration sets it per stage (eq. 20)."""
    slack_l1: float = positive(1e3)
    """L1 penalty on the e_y bound slack [1/m]."""
    slack_l2: float = positive(1e3)
    """L2 penalty on the e_y bound slack [1/m²]."""
    authority_max: float = positive(12.0)
    """Largest authority λ the controller accepts [N·m]."""
    slack_r_l1: float = positive(1e3)
    """L1 penalty on the yaw-rate bound slack [s/rad] (|ψ̇| ≤ r_max is soft so the problem stays feasible)."""
    slack_r_l2: float = positive(1e3)
    """L2 penalty on the yaw-rate bound slack [s²/rad²]."""
    authority_min: float = positive(0.5)
    """Smallest λ used in the rate cost w_dT·(Ṫ/λ)² (λ → 0 must not divide by zero) [N·m]; the torque bound
    uses the true λ."""
    rk4_steps: int = 1
    """RK4 substeps per prediction step Ts in the prediction model [-]."""
    fallback_ramp_after: int = 3
    """After this many consecutive solver failures the fallback ramps the torque to 0 at the rate limit."""
    qp_primal_tol: float = positive(1e-9)
    """DAQP primal feasibility tolerance [-] (the default 1e-6 lets warm/cold QP answers differ visibly)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.N, int) or isinstance(self.N, bool) or not 2 <= self.N <= 200:
            raise ConfigError(f"NmpcConfig.N = {self.N!r}; allowed an integer in [2, 200]")
        for name in ("w_X", "w_Y", "w_Psi", "w_r", "w_T", "w_dT"):
            check_range(self, name, 0.0, None)
        for name in ("rk4_steps", "fallback_ramp_after"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 100:
                raise ConfigError(f"NmpcConfig.{name} = {value!r}; allowed an integer in [1, 100]")
        if self.ey_min >= self.ey_max:
            raise ConfigError(f"NmpcConfig.ey_min = {self.ey_min!r} must be below ey_max = {self.ey_max!r}")


CORRECTIVE_NMPC = NmpcConfig()
"""Table 1, corrective use case."""

EVASIVE_NMPC = NmpcConfig(
    name="evasive", w_X=40.0, w_Y=40.0, w_Psi=40.0, w_r=300.0, w_T=0.2, w_dT=0.2,
    torque_rate_max=400.0, ey_max=1.5,
)
"""Table 1, evasive use case (e_ymax(k) per stage from eq. 20)."""

NMPC_PRESETS: dict[str, NmpcConfig] = {"corrective": CORRECTIVE_NMPC, "evasive": EVASIVE_NMPC}


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """Everything the 1 kHz execution level + plant needs."""

    vehicle: VehicleParams = dataclasses.field(default_factory=VehicleParams)
    steering: SteeringParams = dataclasses.field(default_factory=SteeringParams)
    eps: EpsParams = dataclasses.field(default_factory=EpsParams)
    pid: PidGains = dataclasses.field(default_factory=PidGains)
    arm: ArmParams = dataclasses.field(default_factory=ArmParams)
    rates: RateParams = dataclasses.field(default_factory=RateParams)


# ----------------------------------------------------------------------------------------------- TOML loading

T = TypeVar("T")


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp``; int -> float is allowed, nothing else is converted."""
    origin = typing.get_origin(tp)
    if _is_dataclass_type(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table for {tp.__name__}, got {type(value).__name__} {value!r}")
        return from_mapping(tp, value, where=where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        if isinstance(value, int) and abs(value) > 2**53:
            raise ConfigError(f"{where} = {value!r}: an integer this large has no exact float value")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where} = {value!r}: expected {tp}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} = {value!r}: expected an array")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where} = {value!r}: expected an array of {len(args)} entries")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} = {value!r}: expected a table")
        return dict(value)
    return value


@functools.cache
def _fields_of(cls: type) -> tuple[dict[str, Any], frozenset[str]]:
    """The dataclass's resolved field types and its init field names (resolving the annotations compiles each
    one, and a scenario load asks for them about a dozen times)."""
    return typing.get_type_hints(cls), frozenset(f.name for f in dataclasses.fields(cls) if f.init)


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str | None = None) -> T:
    """Build the dataclass ``cls`` from a (nested) mapping, rejecting unknown keys.

    Args:
        cls: a (frozen) dataclass type; nested dataclass fields take nested tables.
        data: the values; missing keys keep their defaults.
        where: a prefix for error messages (e.g. the file name).

    Raises:
        ConfigError: an unknown key, a wrong type or an out-of-range value, naming ``where`` and the key.
    """
    prefix = where or cls.__name__  # type: ignore[attr-defined]
    hints, names = _fields_of(cls)  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{prefix}: unknown key {unknown[0]!r}; allowed keys: {sorted(names)}")
    kwargs = {key: _coerce(value, hints[key], f"{prefix}.{key}") for key, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}: {exc}") from None


def as_config(cls: type[T], value: Any, name: str) -> T:
    """A keyword argument that takes a config: None (the defaults), an instance of ``cls`` or a table of its
    fields (validated by :func:`from_mapping`); anything else raises :class:`ConfigError` naming ``name``."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return from_mapping(cls, value, where=name)
    raise ConfigError(f"{name} = {value!r}: expected a {cls.__name__} or a table of its fields")  # type: ignore[attr-defined]


def load_toml(cls: type[T], path: str | Path, overrides: Mapping[str, Any] | None = None) -> T:
    """Load ``cls`` from a TOML file (optionally merged with nested ``overrides``), naming the file on errors."""
    data = read_toml(path)
    if overrides:
        data = merge_mappings(data, overrides)
    return from_mapping(cls, data, where=str(path))


def merge_mappings(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Recursively merge ``overrides`` into a copy of ``base`` (tables merge, other values replace)."""
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_mappings(out[key], value)
        else:
            out[key] = value
    return out


def to_mapping(obj: Any) -> dict[str, Any]:
    """A dataclass as a nested dict of plain values (tuples become lists), for TOML/JSON output."""
    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v
    return plain(obj)  # type: ignore[no-any-return]
