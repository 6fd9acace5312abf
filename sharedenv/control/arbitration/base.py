"""The arbitration contract (tactical level, paper Sec. IV): what an arbitration reads and what it decides.

Every control period (50 ms) the env builds an :class:`ArbitrationContext` and calls ``decide``; the returned
:class:`ArbitrationDecision` carries the authority λ [N·m] (the NMPC's torque bound |T_mpc| ≤ λ and stiffness
Ṫ_mpc = λ·ΔT_mpc, Sec. III), per-stage lateral-error bounds for the N+1 NMPC stages and a mode label for logs.
Any object with ``reset()`` and ``decide(ctx)`` is an arbitration (the :class:`Arbitration` protocol).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sharedenv.config import USE_CASES

__all__ = ["MODES", "DEFAULT_BOUNDS", "ArbitrationContext", "ArbitrationDecision", "Arbitration"]

MODES: tuple[str, ...] = ("assist", "intervene", "manual", "evade")
"""Mode labels of a decision (the codes of :data:`sharedenv.episode_log.MODE_CODES`)."""


DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {"corrective": (-1.5, 5.0), "evasive": (-1.5, 1.5)}
"""Default (e_y lower, e_y upper) bounds [m] per use case, Table 1 (evasive upper: eq. 20 without risk)."""

_INF = math.inf


# ---------------------------------------------------------------------------------------- context / decision


def _finite_array(value: Any, name: str, horizon: int) -> np.ndarray:
    arr = value if type(value) is np.ndarray and value.dtype == np.float64 else np.asarray(value, np.float64)
    if arr.shape != (horizon + 1, 2):
        raise ValueError(f"ArbitrationContext.{name}: expected shape ({horizon + 1}, 2) "
                         f"(N+1 stages of (s, l)), got {arr.shape}")
    # a finite sum proves all entries finite (cheap); otherwise check element-wise (the sum may overflow)
    if not math.isfinite(arr.sum()) and not np.isfinite(arr).all():
        raise ValueError(f"ArbitrationContext.{name} contains NaN or inf")
    return arr


@dataclasses.dataclass(frozen=True)
class ArbitrationContext:
    """What the tactical level sees each control period. Validated: NaN / inf → ValueError naming the field.

    ``dtc_oncoming`` may be +inf ("no vehicle sensed"); every other scalar must be finite.
    """

    t: float
    """Time since the episode start [s]."""
    e_y: float
    """Lateral error to the right-lane centre, + left [m]."""
    e_y_rate: float
    """Its rate ė_y, + moving left [m/s]."""
    dtc_oncoming: float
    """Distance to collision to the oncoming vehicle in the left lane [m]; +inf if none sensed."""
    rel_speed_oncoming: float
    """Closing speed to that vehicle [m/s] (finite; 0 if none sensed)."""
    torque_driver: float
    """Driver torque on the steering wheel, + left [N·m]."""
    ego_prediction: np.ndarray | None = None
    """(N+1, 2) predicted ego (s, l) road coordinates [m] from the last NMPC solve; None before the first."""
    others_prediction: tuple[np.ndarray, ...] = ()
    """Each (N+1, 2): predicted (s, l) of a sensed road user (e.g. the motorcycle) [m]."""
    horizon: int = 30
    """NMPC horizon N [stages]; bounds have N+1 entries."""

    def __post_init__(self) -> None:
        t, ey, rate, rel, td, dtc = (self.t, self.e_y, self.e_y_rate, self.rel_speed_oncoming,
                                     self.torque_driver, self.dtc_oncoming)
        fast = (type(t) is float and type(ey) is float and type(rate) is float and type(rel) is float
                and type(td) is float and type(dtc) is float and math.isfinite(t + ey + rate + rel + td)
                and dtc == dtc and dtc != -_INF)
        for name in () if fast else ("t", "e_y", "e_y_rate", "rel_speed_oncoming", "torque_driver",
                                     "dtc_oncoming"):
            v = getattr(self, name)
            if type(v) is not float:
                if isinstance(v, bool) or not isinstance(v, numbers.Real):
                    raise ValueError(f"ArbitrationContext.{name} = {v!r}: expected a real number")
                v = float(v)
                object.__setattr__(self, name, v)
            if not math.isfinite(v) and not (name == "dtc_oncoming" and v == _INF):
                raise ValueError(f"ArbitrationContext.{name} = {v!r}: expected a finite number"
                                 + (" or +inf (none sensed)" if name == "dtc_oncoming" else ""))
        h = self.horizon
        if isinstance(h, bool) or not isinstance(h, int) or h < 1:
            raise ValueError(f"ArbitrationContext.horizon = {h!r}: expected an integer ≥ 1")
        if self.ego_prediction is not None:
            ego = _finite_array(self.ego_prediction, "ego_prediction", h)
            object.__setattr__(self, "ego_prediction", ego)
        if self.others_prediction:
            others = tuple(_finite_array(o, f"others_prediction[{i}]", h)
                           for i, o in enumerate(self.others_prediction))
            object.__setattr__(self, "others_prediction", others)

    @classmethod
    def of_floats(cls, t: float, e_y: float, e_y_rate: float, dtc_oncoming: float, rel_speed_oncoming: float,
                  torque_driver: float, ego_prediction: np.ndarray | None, others_prediction: tuple[np.ndarray, ...],
                  horizon: int) -> ArbitrationContext:
        """The context the constructor builds, for the env's fast path: scalars that are Python floats passing the
        constructor's checks (finite; ``dtc_oncoming`` may be +inf), predictions that are finite float64 arrays of
        shape (horizon+1, 2) in a tuple and an int horizon ≥ 1 skip the per-field checks; anything else goes
        through the constructor (its conversions and errors)."""
        if (type(t) is float and type(e_y) is float and type(e_y_rate) is float
                and type(rel_speed_oncoming) is float and type(torque_driver) is float
                and type(dtc_oncoming) is float and type(horizon) is int and horizon >= 1
                and math.isfinite(t + e_y + e_y_rate + rel_speed_oncoming + torque_driver)
                and dtc_oncoming == dtc_oncoming and dtc_oncoming != -_INF and type(others_prediction) is tuple
                and (ego_prediction is None or _plain_prediction(ego_prediction, horizon))
                and all(_plain_prediction(o, horizon) for o in others_prediction)):
            ctx = object.__new__(cls)
            object.__setattr__(ctx, "__dict__", {
                "t": t, "e_y": e_y, "e_y_rate": e_y_rate, "dtc_oncoming": dtc_oncoming,
                "rel_speed_oncoming": rel_speed_oncoming, "torque_driver": torque_driver,
                "ego_prediction": ego_prediction, "others_prediction": others_prediction, "horizon": horizon})
            return ctx
        return cls(t, e_y, e_y_rate, dtc_oncoming, rel_speed_oncoming, torque_driver, ego_prediction,
                   others_prediction, horizon)


def _plain_prediction(value: Any, horizon: int) -> bool:
    """True if ``value`` is what :func:`_finite_array` returns unchanged: a float64 array of shape (horizon+1, 2)
    with a finite sum (so every entry finite; a sum that overflows leaves the element-wise check to it)."""
    return (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (horizon + 1, 2)
            and math.isfinite(value.sum()))


@dataclasses.dataclass(frozen=True)
class ArbitrationDecision:
    """The tactical level's output for one control period. Bound arrays may be shared read-only arrays."""

    authority: float
    """Haptic authority λ: NMPC torque bound |T_mpc| ≤ λ [N·m]."""
    ey_lower: np.ndarray
    """(N+1,) lower e_y bound per NMPC stage [m]."""
    ey_upper: np.ndarray
    """(N+1,) upper e_y bound per NMPC stage [m]."""
    mode: str
    """One of :data:`MODES`."""

    def __post_init__(self) -> None:
        a = self.authority
        if not (type(a) is float and 0.0 <= a < _INF):      # fast path: a finite float ≥ 0 (NaN fails it)
            if isinstance(a, bool) or not isinstance(a, numbers.Real) or not 0.0 <= float(a) < _INF:
                raise ValueError(f"ArbitrationDecision.authority = {a!r}: expected a finite number ≥ 0 [N·m]")
            object.__setattr__(self, "authority", float(a))
        if self.mode not in MODES:
            raise ValueError(f"ArbitrationDecision.mode = {self.mode!r}; allowed one of {MODES}")


def checked_decision(decision: Any, horizon: int) -> ArbitrationDecision:
    """A user arbitration's decision validated whatever its type (an :class:`ArbitrationDecision` or any object
    with its attributes): authority and mode as in :class:`ArbitrationDecision`, bounds numeric arrays of shape
    (horizon+1,) without NaN.

    Raises:
        ValueError: naming the attribute, the value and what is allowed.
    """
    try:
        fields = (decision.authority, decision.ey_lower, decision.ey_upper, decision.mode)
    except AttributeError as exc:
        raise ValueError(f"arbitration decision {decision!r} lacks an attribute ({exc}); expected an "
                         f"ArbitrationDecision(authority, ey_lower, ey_upper, mode)") from None
    authority, lower, upper, mode = fields
    bounds = []
    for name, value in (("ey_lower", lower), ("ey_upper", upper)):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"ArbitrationDecision.{name} = {value!r}: expected numbers [m]") from None
        if arr.shape != (horizon + 1,) or np.isnan(arr).any():
            got = f"{value!r}" if arr.ndim == 0 else f"shape {arr.shape}" + (" with NaN" if np.isnan(arr).any() else "")
            raise ValueError(f"ArbitrationDecision.{name}: expected {horizon + 1} numbers (one per NMPC stage) "
                             f"without NaN [m], got {got}")
        bounds.append(arr)
    if not isinstance(mode, str):
        raise ValueError(f"ArbitrationDecision.mode = {mode!r}; allowed one of {MODES}")
    return ArbitrationDecision(authority, bounds[0], bounds[1], mode)


@runtime_checkable
class Arbitration(Protocol):
    """What the env calls: ``reset()`` at episode start, ``decide(ctx)`` every control period.

    An implementation may set a class attribute ``uses_predictions = False`` when it never reads
    ``ctx.ego_prediction`` / ``ctx.others_prediction``; the env then skips building them (absent: True). With
    ``uses_ego_prediction = True`` the env builds ``ctx.ego_prediction`` even when no other road user is
    predicted (absent: False). With ``constant_decision = True`` (the decision is the same for every context and
    ``decide`` keeps no state) the env decides once per episode, at reset, instead of every period (absent: False).
    """

    def reset(self) -> None: ...

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision: ...


_BOUNDS_CACHE: dict[tuple[float, int], np.ndarray] = {}


def _const(value: float, horizon: int) -> np.ndarray:
    """A cached read-only (horizon+1,) array filled with ``value`` (cheap constant bounds)."""
    key = (value, horizon)
    arr = _BOUNDS_CACHE.get(key)
    if arr is None:
        arr = np.full(horizon + 1, value, dtype=np.float64)
        arr.flags.writeable = False
        _BOUNDS_CACHE[key] = arr
    return arr


_DECISION_CACHE: dict[tuple[float, float, float, float, str, int], ArbitrationDecision] = {}


def _const_decision(authority: float, lower: float, upper: float, mode: str, horizon: int) -> ArbitrationDecision:
    """A cached decision with the constant bounds of :func:`_const`: one shared (frozen) object per distinct
    decision, so an arbitration that repeats itself builds nothing per period (the key tells 0.0 from -0.0)."""
    key = (authority, math.copysign(1.0, authority), lower, upper, mode, horizon)
    decision = _DECISION_CACHE.get(key)
    if decision is None:
        decision = _DECISION_CACHE[key] = ArbitrationDecision(authority, _const(lower, horizon),
                                                              _const(upper, horizon), mode)
    return decision


def _use_case_bounds(use_case: str) -> tuple[float, float]:
    if use_case not in DEFAULT_BOUNDS:
        raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")
    return DEFAULT_BOUNDS[use_case]
