"""Tactical level: arbitration of the haptic authority λ and the NMPC's lateral bounds (paper Sec. IV).

Every control period (50 ms) the env builds an :class:`ArbitrationContext` and calls ``decide``; the returned
:class:`ArbitrationDecision` carries the authority λ [N·m] (the NMPC's torque bound |T_mpc| ≤ λ and stiffness
Ṫ_mpc = λ·ΔT_mpc, Sec. III), per-stage lateral-error bounds for the N+1 NMPC stages and a mode label for logs.

Variants (select by name with :func:`make_arbitration`):

- ``"manual"`` — :class:`ManualArbitration`: λ = 0, mode "manual" (no steering support; evasive baseline).
- ``"baseline"`` — :class:`BaselineArbitration`: the paper's corrective baseline, lane centring with a
  moderate constant λ that yields (λ = 0, mode "manual") when the driver initiates an overtake and resumes
  once the car is back in the right lane; never raises λ (no corrective support).
- ``"fixed"`` / ``"fixed:4"`` — :class:`FixedAuthority`: constant λ, mode "assist".
- ``"fuzzy"`` / ``"fuzzy:mamdani"`` — :class:`FuzzyArbitration`: the corrective fuzzy inference system
  (Sec. IV.A, Figs. 5-6), three inputs (e_y, ė_y, DTC to the oncoming vehicle), one output λ ≤ 8 N·m.
- ``"rules"`` — :class:`RulesArbitration`: the evasive rules, eq. (20)-(21).
- any object with ``reset()`` and ``decide(ctx)`` (the :class:`Arbitration` protocol).

Pure and deterministic: numpy only, no gymnasium / highway-env import; only :class:`BaselineArbitration` keeps
state (its yield flag, cleared by ``reset``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sharedenv.config import ConfigError, _check_range, from_mapping

__all__ = [
    "MODES",
    "USE_CASES",
    "DEFAULT_BOUNDS",
    "ArbitrationContext",
    "ArbitrationDecision",
    "Arbitration",
    "FuzzyConfig",
    "RulesConfig",
    "BaselineConfig",
    "ManualArbitration",
    "FixedAuthority",
    "BaselineArbitration",
    "FuzzyArbitration",
    "RulesArbitration",
    "fuzzy_authority",
    "fuzzy_config_from_mapping",
    "rules_bounds",
    "stage_distances",
    "make_arbitration",
    "VARIANTS",
]

MODES: tuple[str, ...] = ("assist", "intervene", "manual", "evade")
"""Mode labels of a decision (the codes of :data:`sharedenv.episode_log.MODE_CODES`)."""

USE_CASES: tuple[str, ...] = ("corrective", "evasive")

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


@runtime_checkable
class Arbitration(Protocol):
    """What the env calls: ``reset()`` at episode start, ``decide(ctx)`` every control period.

    An implementation may set a class attribute ``uses_predictions = False`` when it never reads
    ``ctx.ego_prediction`` / ``ctx.others_prediction``; the env then skips building them (absent: True).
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


def _use_case_bounds(use_case: str) -> tuple[float, float]:
    if use_case not in DEFAULT_BOUNDS:
        raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")
    return DEFAULT_BOUNDS[use_case]


# -------------------------------------------------------------------------------------------- simple variants


class ManualArbitration:
    """No steering support: λ = 0 N·m, mode "manual", the use case's default bounds (Table 1)."""

    uses_predictions = False
    """Whether ``decide`` reads the predicted trajectories of the context."""

    def __init__(self, use_case: str = "corrective") -> None:
        self.ey_lower_value, self.ey_upper_value = _use_case_bounds(use_case)

    def reset(self) -> None:
        """Stateless."""

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        return ArbitrationDecision(0.0, _const(self.ey_lower_value, ctx.horizon),
                                   _const(self.ey_upper_value, ctx.horizon), "manual")


class FixedAuthority:
    """Constant authority λ = ``authority`` [N·m], mode "assist", the use case's default bounds (Table 1)."""

    uses_predictions = False
    """Whether ``decide`` reads the predicted trajectories of the context."""

    def __init__(self, authority: float = 4.0, use_case: str = "corrective") -> None:
        a = float(authority)
        if not math.isfinite(a) or a < 0.0:
            raise ValueError(f"FixedAuthority.authority = {authority!r}: expected a finite number ≥ 0 [N·m]")
        self.authority = a
        self.ey_lower_value, self.ey_upper_value = _use_case_bounds(use_case)

    def reset(self) -> None:
        """Stateless."""

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        return ArbitrationDecision(self.authority, _const(self.ey_lower_value, ctx.horizon),
                                   _const(self.ey_upper_value, ctx.horizon), "assist")


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """The paper's corrective baseline: lane centring that yields when the driver initiates an overtake."""

    authority: float = 3.0
    """Lane-centring authority λ while assisting [N·m]."""
    torque_on: float = 1.5
    """Yield when the driver torque to the left reaches this [N·m]."""
    rate_on: float = 0.3
    """... or when ė_y (to the left) reaches this [m/s] (the fuzzy Stay/DriftAway boundary)."""
    ey_on: float = 0.75
    """... or when e_y (to the left) reaches this [m] (where the fuzzy Edge label starts)."""
    ey_resume: float = 0.5
    """Resume lane centring once e_y ≤ this and no yield condition holds [m] (hysteresis: < ey_on)."""

    def __post_init__(self) -> None:
        _check_range(self, "authority", 0.0, 50.0)
        _check_range(self, "torque_on", 0.0, None, low_open=True)
        _check_range(self, "rate_on", 0.0, None, low_open=True)
        _check_range(self, "ey_on", 0.0, 10.0, low_open=True)
        _check_range(self, "ey_resume", -10.0, 10.0)
        if self.ey_resume >= self.ey_on:
            raise ConfigError(f"BaselineConfig.ey_resume = {self.ey_resume!r} must be below "
                              f"ey_on = {self.ey_on!r}")


class BaselineArbitration:
    """The paper's corrective baseline (ACC + lane centring, no corrective support).

    Assists with the constant ``config.authority`` (mode "assist"). It yields — λ = 0, mode "manual" — as
    soon as the driver initiates an overtake: driver torque ≥ ``torque_on`` or ė_y ≥ ``rate_on`` or
    e_y ≥ ``ey_on`` (all to the left). It stays yielded until the car is back in the right lane:
    e_y ≤ ``ey_resume`` and none of the initiation conditions holds. It never raises λ above the assist
    value, whatever the oncoming traffic.
    State: the yield flag (``reset`` clears it); bounds: the use case's defaults (Table 1).
    """

    uses_predictions = False
    """Whether ``decide`` reads the predicted trajectories of the context."""

    def __init__(self, config: BaselineConfig = BaselineConfig(), use_case: str = "corrective") -> None:
        self.config = config
        self.ey_lower_value, self.ey_upper_value = _use_case_bounds(use_case)
        self.yielding = False

    def reset(self) -> None:
        self.yielding = False

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        c = self.config
        initiating = ctx.torque_driver >= c.torque_on or ctx.e_y_rate >= c.rate_on or ctx.e_y >= c.ey_on
        if initiating:
            self.yielding = True
        elif self.yielding and ctx.e_y <= c.ey_resume:
            self.yielding = False
        lo, hi = _const(self.ey_lower_value, ctx.horizon), _const(self.ey_upper_value, ctx.horizon)
        if self.yielding:
            return ArbitrationDecision(0.0, lo, hi, "manual")
        return ArbitrationDecision(c.authority, lo, hi, "assist")


# ----------------------------------------------------------------------------------------- fuzzy (corrective)

Trap = tuple[float, ...]
"""A trapezoid (a, b, c, d); variable-length in the annotation so from_mapping accepts TOML arrays."""


@dataclasses.dataclass(frozen=True)
class FuzzyConfig:
    """The corrective fuzzy inference system (paper Sec. IV.A, Figs. 5-6) as data.

    Input membership functions are trapezoids (a, b, c, d): 0 below a, rising to 1 at b, 1 up to c, falling
    to 0 at d; a triangle has b = c; shoulders use a = b = -inf or c = d = inf. Labels are ordered as in the
    paper: e_y (Right, Edge, Left), ė_y (DriftAway, Stay, Return), DTC (Far, Near), λ (Low, Medium, High).
    ``rules`` lists (e_y label, ė_y label, DTC label, λ label) — all 18 combinations by default (README).

    ``method = "sugeno"`` (default): zero-order Sugeno, min t-norm, λ = Σ wᵢ zᵢ / Σ wᵢ over the rules with
    the ``out_singletons`` zᵢ; reaches the full range [Low, High] singletons. ``method = "mamdani"``: min
    implication, max aggregation of the ``out_mf`` triangles, discrete centroid on ``grid_points`` equally
    spaced points of [0, ``authority_max``] (the same rule as simpful's Mamdani with that many subdivisions);
    its output stays within the centroids of the extreme sets (≈ 1-7 N·m with the defaults).
    """

    method: str = "sugeno"
    """Inference: "sugeno" (singletons, weighted average) or "mamdani" (min/max, centroid on a grid)."""
    ey_labels: tuple[str, ...] = ("Right", "Edge", "Left")
    """Vehicle-position labels (input 1)."""
    ey_mf: tuple[Trap, ...] = ((-_INF, -_INF, 0.5, 1.25), (0.75, 1.75, 1.75, 2.75), (2.25, 3.0, _INF, _INF))
    """Trapezoids over e_y [m] (right-lane centre 0, lane line 1.75, left-lane centre 3.5)."""
    rate_labels: tuple[str, ...] = ("DriftAway", "Stay", "Return")
    """Driver-intention labels (input 2)."""
    rate_mf: tuple[Trap, ...] = ((0.0, 0.3, _INF, _INF), (-0.3, 0.0, 0.0, 0.3), (-_INF, -_INF, -0.3, 0.0))
    """Trapezoids over ė_y [m/s] (+ away from the right lane, to the left; Euro NCAP LDW: 0.2-0.5 m/s)."""
    dtc_labels: tuple[str, ...] = ("Far", "Near")
    """Maneuver-risk labels (input 3)."""
    dtc_mf: tuple[Trap, ...] = ((100.0, 200.0, _INF, _INF), (-_INF, -_INF, 100.0, 200.0))
    """Trapezoids over the DTC to the oncoming vehicle [m] (+inf: none sensed → Far). Scaled to the closing
    speed of the corrective scenario (≈ 45 m/s, 90 km/h each way): Near below 100 m (≈ 2.2 s to impact) and
    Far beyond 200 m (≈ 4.4 s), so authority rises while an aborted overtake (≈ 2-3 s back to the right lane)
    can still be completed, and within the automation's sensor range (250-350 m) — earlier than the driver
    sees in fog. The paper's Fig. 5 gives labels, not breakpoints; 50/100 m left ≈ 1-2 s, too late."""
    out_labels: tuple[str, ...] = ("Low", "Medium", "High")
    """Authority labels (output)."""
    out_singletons: tuple[float, ...] = (0.5, 4.0, 8.0)
    """Sugeno output values per label [N·m]."""
    out_mf: tuple[Trap, ...] = ((0.0, 0.0, 0.0, 3.0), (2.0, 4.0, 4.0, 6.0), (5.0, 8.0, 8.0, 8.0))
    """Mamdani output sets per label over [0, authority_max] [N·m] (a = b or c = d: vertical edge)."""
    rules: tuple[tuple[str, ...], ...] = (
        ("Right", "DriftAway", "Far", "Low"), ("Right", "Stay", "Far", "Medium"),
        ("Right", "Return", "Far", "Medium"),
        ("Edge", "DriftAway", "Far", "Low"), ("Edge", "Stay", "Far", "Low"), ("Edge", "Return", "Far", "Low"),
        ("Left", "DriftAway", "Far", "Low"), ("Left", "Stay", "Far", "Low"), ("Left", "Return", "Far", "Low"),
        ("Right", "DriftAway", "Near", "High"), ("Right", "Stay", "Near", "Medium"),
        ("Right", "Return", "Near", "Medium"),
        ("Edge", "DriftAway", "Near", "High"), ("Edge", "Stay", "Near", "High"),
        ("Edge", "Return", "Near", "Medium"),
        ("Left", "DriftAway", "Near", "High"), ("Left", "Stay", "Near", "High"),
        ("Left", "Return", "Near", "High"),
    )
    """IF e_y is A AND ė_y is B AND DTC is C THEN λ is D (min t-norm)."""
    authority_max: float = 8.0
    """Upper end of the output universe [N·m] (the paper's 8 N·m for this use case)."""
    grid_points: int = 161
    """Mamdani centroid grid size over [0, authority_max] (ignored by Sugeno)."""
    no_rule_authority: float = 0.0
    """λ when no rule fires (only possible with input sets that leave gaps) [N·m]."""
    manual_below: float = 2.0
    """Mode "manual" when λ ≤ this [N·m] (the driver overtakes safely: Low)."""
    intervene_above: float = 6.0
    """Mode "intervene" when λ ≥ this [N·m] (High: unsafe overtake); otherwise "assist" [N·m]."""
    ey_lower: float = -1.5
    """Lower e_y bound for every stage [m] (Table 1, corrective)."""
    ey_upper: float = 5.0
    """Upper e_y bound for every stage [m] (Table 1, corrective)."""

    def __post_init__(self) -> None:
        name = type(self).__name__
        if self.method not in ("sugeno", "mamdani"):
            raise ConfigError(f"{name}.method = {self.method!r}; allowed one of ('sugeno', 'mamdani')")
        for labels, mfs, lname, mname in ((self.ey_labels, self.ey_mf, "ey_labels", "ey_mf"),
                                          (self.rate_labels, self.rate_mf, "rate_labels", "rate_mf"),
                                          (self.dtc_labels, self.dtc_mf, "dtc_labels", "dtc_mf")):
            if len(labels) < 1 or len(set(labels)) != len(labels):
                raise ConfigError(f"{name}.{lname} = {labels!r}: expected distinct labels")
            if len(mfs) != len(labels):
                raise ConfigError(f"{name}.{mname}: {len(mfs)} sets for {len(labels)} labels {labels!r}")
            for i, mf in enumerate(mfs):
                _check_trap(mf, f"{name}.{mname}[{i}]")
        _check_range(self, "authority_max", 0.0, 50.0, low_open=True)
        if len(set(self.out_labels)) != len(self.out_labels) or not self.out_labels:
            raise ConfigError(f"{name}.out_labels = {self.out_labels!r}: expected distinct labels")
        if len(self.out_singletons) != len(self.out_labels) or len(self.out_mf) != len(self.out_labels):
            raise ConfigError(f"{name}: out_singletons / out_mf need one entry per label {self.out_labels!r}")
        for i, z in enumerate(self.out_singletons):
            if not (math.isfinite(z) and 0.0 <= z <= self.authority_max):
                raise ConfigError(f"{name}.out_singletons[{i}] = {z!r} is out of range; "
                                  f"allowed [0, authority_max = {self.authority_max}]")
        for i, mf in enumerate(self.out_mf):
            if len(mf) != 4 or not all(math.isfinite(v) and 0.0 <= v <= self.authority_max for v in mf) \
                    or not mf[0] <= mf[1] <= mf[2] <= mf[3] or mf[0] == mf[3]:
                raise ConfigError(f"{name}.out_mf[{i}] = {mf!r}: expected a ≤ b ≤ c ≤ d within "
                                  f"[0, authority_max = {self.authority_max}] with a < d")
        if isinstance(self.grid_points, bool) or not isinstance(self.grid_points, int) \
                or not 11 <= self.grid_points <= 100_001:
            raise ConfigError(f"{name}.grid_points = {self.grid_points!r}; "
                              "allowed an integer in [11, 100001]")
        seen = set()
        for i, rule in enumerate(self.rules):
            if len(rule) != 4:
                raise ConfigError(f"{name}.rules[{i}] = {rule!r}: expected (e_y, ė_y, DTC, λ) labels")
            for label, allowed, what in zip(rule, (self.ey_labels, self.rate_labels, self.dtc_labels,
                                                   self.out_labels), ("e_y", "ė_y", "DTC", "λ"), strict=True):
                if label not in allowed:
                    raise ConfigError(f"{name}.rules[{i}] = {rule!r}: unknown {what} label {label!r}; "
                                      f"allowed {allowed!r}")
            if rule[:3] in seen:
                raise ConfigError(f"{name}.rules[{i}] = {rule!r}: duplicate antecedent {rule[:3]!r}")
            seen.add(rule[:3])
        if not self.rules:
            raise ConfigError(f"{name}.rules: expected at least one rule")
        _check_range(self, "no_rule_authority", 0.0, self.authority_max)
        _check_range(self, "manual_below", 0.0, None)
        _check_range(self, "intervene_above", 0.0, None)
        if self.manual_below >= self.intervene_above:
            raise ConfigError(f"{name}.manual_below = {self.manual_below!r} must be below "
                              f"intervene_above = {self.intervene_above!r}")
        _check_range(self, "ey_lower", -10.0, 10.0)
        _check_range(self, "ey_upper", -10.0, 10.0)
        if self.ey_lower >= self.ey_upper:
            raise ConfigError(f"{name}.ey_lower = {self.ey_lower!r} must be below "
                              f"ey_upper = {self.ey_upper!r}")

    def output_range(self) -> tuple[float, float]:
        """The smallest and largest λ the configured inference can return [N·m]."""
        if self.method == "sugeno":
            zs = [self.out_singletons[self.out_labels.index(r[3])] for r in self.rules]
        else:
            grid = np.linspace(0.0, self.authority_max, self.grid_points)
            zs = []
            for mf in self.out_mf:
                mu = _trap_numpy(grid, mf)
                zs.append(float((mu * grid).sum() / mu.sum()) if mu.sum() > 0 else self.no_rule_authority)
        return min(min(zs), self.no_rule_authority), max(max(zs), self.no_rule_authority)


def _check_trap(mf: tuple[float, ...], where: str) -> None:
    ok = len(mf) == 4 and not any(math.isnan(v) for v in mf)
    if ok:
        a, b, c, d = mf
        ok = (a <= b <= c <= d and (a == -_INF) == (b == -_INF) and (c == _INF) == (d == _INF)
              and (a == -_INF or a < b) and (d == _INF or c < d) and b != _INF and c != -_INF)
    if not ok:
        raise ConfigError(f"{where} = {mf!r}: expected a trapezoid (a, b, c, d) with a < b ≤ c < d "
                          "(a = b = -inf / c = d = inf for shoulders)")


def _trap_coeffs(mf: Trap) -> tuple[float, float, float, float]:
    """(k_rise, c_rise, k_fall, c_fall) so that μ(x) = clip(min(k_r·x + c_r, c_f − k_f·x), 0, 1)."""
    a, b, c, d = mf
    kr, cr = (0.0, 1.0) if a == -_INF else (1.0 / (b - a), -a / (b - a))
    kf, cf = (0.0, 1.0) if d == _INF else (1.0 / (d - c), d / (d - c))
    return kr, cr, kf, cf


def _trap_numpy(x: np.ndarray, mf: Trap) -> np.ndarray:
    """Output-set membership on the grid; a = b or c = d mean a vertical edge (value 1 at the edge)."""
    a, b, c, d = mf
    mu = np.ones_like(x)
    if b > a:
        mu = np.minimum(mu, (x - a) / (b - a))
    else:
        mu = np.where(x < a, 0.0, mu)
    if d > c:
        mu = np.minimum(mu, (d - x) / (d - c))
    else:
        mu = np.where(x > d, 0.0, mu)
    return np.clip(mu, 0.0, 1.0)


def fuzzy_config_from_mapping(data: Mapping[str, Any], where: str | None = None) -> FuzzyConfig:
    """A :class:`FuzzyConfig` from a (TOML) mapping; unknown keys / invalid values raise ConfigError."""
    return from_mapping(FuzzyConfig, data, where=where)


class _FuzzyEngine:
    """Precompiled inference of one :class:`FuzzyConfig` (scalar pure-Python path + batched numpy path).

    Both paths evaluate the same IEEE operations in the same order: batched results equal scalar ones bitwise.
    """

    def __init__(self, cfg: FuzzyConfig) -> None:
        self.cfg = cfg
        self.ey_c = [_trap_coeffs(m) for m in cfg.ey_mf]
        self.rate_c = [_trap_coeffs(m) for m in cfg.rate_mf]
        self.dtc_c = [_trap_coeffs(m) for m in cfg.dtc_mf]
        self.rules = [(cfg.ey_labels.index(r[0]), cfg.rate_labels.index(r[1]), cfg.dtc_labels.index(r[2]),
                       cfg.out_labels.index(r[3])) for r in cfg.rules]
        self.z = [float(cfg.out_singletons[r[3]]) for r in self.rules]
        self.n_out = len(cfg.out_labels)
        self.mamdani = cfg.method == "mamdani"
        self.grid = np.linspace(0.0, cfg.authority_max, cfg.grid_points)
        self.out_grid = np.stack([_trap_numpy(self.grid, m) for m in cfg.out_mf])  # (n_out, G)
        self.fallback = float(cfg.no_rule_authority)
        self.ey_s = [(i, *c) for i, c in enumerate(self.ey_c)]
        self.rate_s = [(i, *c) for i, c in enumerate(self.rate_c)]
        self.dtc_s = [(i, *c) for i, c in enumerate(self.dtc_c)]
        # table[i][j][k] = (singleton, output label) or None; both paths visit rules in (i, j, k) order
        self.table: list[list[list[tuple[float, int] | None]]] = [
            [[None] * len(cfg.dtc_labels) for _ in cfg.rate_labels] for _ in cfg.ey_labels]
        for n, (i, j, k, o) in enumerate(self.rules):
            self.table[i][j][k] = (self.z[n], o)
        order = sorted(range(len(self.rules)), key=lambda n: self.rules[n][:3])
        self.rules = [self.rules[n] for n in order]
        self.z = [self.z[n] for n in order]

    # -- scalar path -----------------------------------------------------------------------------------------
    @staticmethod
    def _active(x: float, coeffs: list[tuple[int, float, float, float, float]]) -> list[tuple[int, float]]:
        """(label index, μ) of the labels with μ(x) > 0 (same operations as :meth:`_mus_np`)."""
        out = []
        for idx, kr, cr, kf, cf in coeffs:
            m = kr * x + cr
            f = cf - kf * x
            if f < m:
                m = f
            if m > 0.0:
                out.append((idx, m if m < 1.0 else 1.0))
        return out

    def scalar(self, e_y: float, e_y_rate: float, dtc: float) -> float:
        """λ for one input; only the rules whose three antecedents are > 0 are visited (≤ 8 of 18)."""
        if dtc == _INF:
            dtc = 1e300  # +inf = none sensed; a huge finite value keeps k·x + c finite (0·inf would be NaN)
        aey = self._active(e_y, self.ey_s)
        arate = self._active(e_y_rate, self.rate_s)
        adtc = self._active(dtc, self.dtc_s)
        table = self.table
        if self.mamdani:
            alpha = [0.0] * self.n_out
            for i, a in aey:
                row = table[i]
                for j, b in arate:
                    m = a if a < b else b
                    cell = row[j]
                    for k, c in adtc:
                        rule = cell[k]
                        if rule is not None:
                            w = m if m < c else c
                            if w > alpha[rule[1]]:
                                alpha[rule[1]] = w
            return float(self._centroid(np.array([alpha]))[0])
        # Sugeno: Σ w·z / Σ w, summed in (e_y, ė_y, DTC) label order like the batched path (whose extra zero
        # terms are exact no-ops), hence bitwise-equal results.
        num = 0.0
        den = 0.0
        for i, a in aey:
            row = table[i]
            for j, b in arate:
                m = a if a < b else b
                cell = row[j]
                for k, c in adtc:
                    rule = cell[k]
                    if rule is not None:
                        w = m if m < c else c
                        num += w * rule[0]
                        den += w
        return num / den if den > 0.0 else self.fallback

    # -- batched path ----------------------------------------------------------------------------------------
    @staticmethod
    def _mus_np(x: np.ndarray, coeffs: list[tuple[float, float, float, float]]) -> list[np.ndarray]:
        out = []
        for kr, cr, kf, cf in coeffs:
            m = np.minimum(np.minimum(kr * x + cr, cf - kf * x), 1.0)
            out.append(np.maximum(m, 0.0))
        return out

    def batch(self, e_y: np.ndarray, e_y_rate: np.ndarray, dtc: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            return self._batch(e_y, e_y_rate, np.where(dtc == _INF, 1e300, dtc))

    def _batch(self, e_y: np.ndarray, e_y_rate: np.ndarray, dtc: np.ndarray) -> np.ndarray:
        mey = self._mus_np(e_y, self.ey_c)
        mrate = self._mus_np(e_y_rate, self.rate_c)
        mdtc = self._mus_np(dtc, self.dtc_c)
        if self.mamdani:
            alpha = np.zeros((e_y.shape[0], self.n_out))
            for i, j, k, o in self.rules:
                w = np.minimum(np.minimum(mey[i], mrate[j]), mdtc[k])
                alpha[:, o] = np.maximum(alpha[:, o], w)
            return self._centroid(alpha)
        num = np.zeros(e_y.shape)
        den = np.zeros(e_y.shape)
        for (i, j, k, _), z in zip(self.rules, self.z, strict=True):
            w = np.minimum(np.minimum(mey[i], mrate[j]), mdtc[k])
            num = num + w * z
            den = den + w
        safe = np.where(den > 0.0, den, 1.0)
        return np.where(den > 0.0, num / safe, self.fallback)

    def _centroid(self, alpha: np.ndarray) -> np.ndarray:
        """Mamdani: μ(g) = max_o min(α_o, μ_o(g)); λ = Σ μ·g / Σ μ on the grid, row by row."""
        mu = np.minimum(alpha[:, :, None], self.out_grid[None, :, :]).max(axis=1)  # (B, G)
        num = (mu * self.grid).sum(axis=1)
        den = mu.sum(axis=1)
        safe = np.where(den > 0.0, den, 1.0)
        return np.where(den > 0.0, num / safe, self.fallback)


def _check_batch_input(name: str, x: Any, allow_inf: bool = False) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(x, dtype=np.float64))
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D batch, got shape {arr.shape}")
    bad = np.isnan(arr) | (arr == -_INF) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        idx = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}[{idx}] = {arr[idx]!r}: expected a finite number"
                         + (" or +inf (none sensed)" if allow_inf else ""))
    return arr


_ENGINES: dict[FuzzyConfig, _FuzzyEngine] = {}


def _engine(cfg: FuzzyConfig) -> _FuzzyEngine:
    eng = _ENGINES.get(cfg)
    if eng is None:
        eng = _ENGINES[cfg] = _FuzzyEngine(cfg)
    return eng


def fuzzy_authority(e_y: Any, e_y_rate: Any, dtc: Any, config: FuzzyConfig = FuzzyConfig()) -> np.ndarray:
    """The fuzzy λ [N·m] over a batch (arrays broadcast to one 1-D shape); NaN → ValueError naming it."""
    ey, rate, d = np.broadcast_arrays(_check_batch_input("e_y", e_y),
                                      _check_batch_input("e_y_rate", e_y_rate),
                                      _check_batch_input("dtc_oncoming", dtc, allow_inf=True))
    return _engine(config).batch(ey, rate, d)


class FuzzyArbitration:
    """The paper's corrective arbitration: fuzzy inference of λ from e_y, ė_y and the DTC (Sec. IV.A).

    Sequence (Fig. 4): assistance with Medium λ in the right lane (1); an overtake attempt with the oncoming
    vehicle Near raises λ to High, mode "intervene" (2); with the oncoming lane clear (Far) λ drops to Low,
    mode "manual", so the driver overtakes without fighting the wheel (3); back in the right lane, Medium
    again (4).
    Bounds are constant (``config.ey_lower``, ``config.ey_upper``; Table 1 corrective [-1.5, 5] m). Stateless.
    Inputs are the paper's three only: driver torque, closing speed and predictions are not used.
    """

    uses_predictions = False
    """Whether ``decide`` reads the predicted trajectories of the context."""

    def __init__(self, config: FuzzyConfig = FuzzyConfig()) -> None:
        self.config = config
        self._engine = _engine(config)

    def reset(self) -> None:
        """Stateless."""

    def authority(self, e_y: float, e_y_rate: float, dtc: float) -> float:
        """λ for one set of (already validated) inputs [N·m]."""
        return self._engine.scalar(e_y, e_y_rate, dtc)

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        lam = self._engine.scalar(ctx.e_y, ctx.e_y_rate, ctx.dtc_oncoming)
        c = self.config
        mode = "intervene" if lam >= c.intervene_above else ("manual" if lam <= c.manual_below else "assist")
        h = ctx.horizon
        return ArbitrationDecision(lam, _const(c.ey_lower, h), _const(c.ey_upper, h), mode)

    def decide_batch(self, e_y: Any, e_y_rate: Any, dtc: Any) -> tuple[np.ndarray, np.ndarray]:
        """Batched λ [N·m] and mode labels (str array) for arrays of inputs; equals ``decide`` elementwise."""
        lam = fuzzy_authority(e_y, e_y_rate, dtc, self.config)
        c = self.config
        modes = np.where(lam >= c.intervene_above, "intervene",
                         np.where(lam <= c.manual_below, "manual", "assist"))
        return lam, modes


# ------------------------------------------------------------------------------------------- rules (evasive)


@dataclasses.dataclass(frozen=True)
class RulesConfig:
    """The evasive rules, paper eq. (20)-(21)."""

    distance_threshold: float = 50.0
    """d threshold of eq. (20)-(21) [m]: risk when d(k) < this."""
    ey_upper_safe: float = 1.5
    """e_ymax(k) when d(k) ≥ threshold [m] (eq. 20)."""
    ey_upper_risk: float = -1.25
    """e_ymax(k) when d(k) < threshold [m] (eq. 20)."""
    ey_lower: float = -1.5
    """Lower e_y bound for every stage [m]."""
    authority_safe: float = 3.0
    """λ when min_k d(k) ≥ threshold [N·m] (eq. 21)."""
    authority_risk: float = 12.0
    """λ when min_k d(k) < threshold [N·m] (eq. 21; above UN R79's ≈ 9.5 N·m override effort)."""

    def __post_init__(self) -> None:
        _check_range(self, "distance_threshold", 0.0, None, low_open=True)
        for name in ("ey_upper_safe", "ey_upper_risk", "ey_lower"):
            _check_range(self, name, -10.0, 10.0)
        _check_range(self, "authority_safe", 0.0, 50.0)
        _check_range(self, "authority_risk", 0.0, 50.0)
        for name in ("ey_upper_safe", "ey_upper_risk"):
            if getattr(self, name) <= self.ey_lower:
                raise ConfigError(f"RulesConfig.{name} = {getattr(self, name)!r} must be above "
                                  f"ey_lower = {self.ey_lower!r}")


def stage_distances(ego: np.ndarray, others: tuple[np.ndarray, ...] | list[np.ndarray]) -> np.ndarray:
    """d(k): Euclidean (s, l) distance between the ego and the nearest other road user at each stage k [m].

    Args:
        ego: (N+1, 2) predicted ego (s, l).
        others: each (N+1, 2); empty → all +inf.
    """
    if not others:
        return np.full(ego.shape[0], _INF)
    diff = others[0] - ego
    d: np.ndarray = np.hypot(diff[:, 0], diff[:, 1])
    for o in others[1:]:
        diff = o - ego
        d = np.minimum(d, np.hypot(diff[:, 0], diff[:, 1]))
    return d


def rules_bounds(d: Any, config: RulesConfig = RulesConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (20)-(21) over stage distances ``d`` of shape (N+1,) or (B, N+1).

    Returns:
        (authority λ [N·m] with shape d.shape[:-1], ey_lower, ey_upper with the shape of d [m]).
    """
    d = np.asarray(d, dtype=np.float64)
    if np.isnan(d).any():
        raise ValueError("rules_bounds: d contains NaN")
    risk = d < config.distance_threshold
    upper = np.where(risk, config.ey_upper_risk, config.ey_upper_safe)
    lower = np.full(d.shape, config.ey_lower)
    lam = np.where(risk.any(axis=-1), config.authority_risk, config.authority_safe)
    return lam, lower, upper


class RulesArbitration:
    """The paper's evasive arbitration, eq. (20)-(21), with d(k) from the NMPC's predicted ego trajectory.

    d(k) = distance between the predicted ego (s, l) and the nearest predicted other road user (the
    motorcycle) at stage k (:func:`stage_distances`); e_ymax(k) = 1.5 m if d(k) ≥ 50 m else −1.25 m; lower
    bound −1.5 m; λ = 3 N·m if min d ≥ 50 m else 12 N·m (mode "evade", otherwise "assist"). No predicted road
    user, or no ego prediction yet (before the first NMPC solve), means no risk: assistance (λ = 3 N·m, bounds
    [−1.5, 1.5] m), so the system returns to assistance as soon as the risk is gone. Stateless.
    """

    uses_predictions = True
    """Whether ``decide`` reads the predicted trajectories of the context."""

    def __init__(self, config: RulesConfig = RulesConfig()) -> None:
        self.config = config

    def reset(self) -> None:
        """Stateless."""

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        c = self.config
        h = ctx.horizon
        lower = _const(c.ey_lower, h)
        if ctx.ego_prediction is None or not ctx.others_prediction:
            return ArbitrationDecision(c.authority_safe, lower, _const(c.ey_upper_safe, h), "assist")
        d = stage_distances(ctx.ego_prediction, ctx.others_prediction)
        risk = d < c.distance_threshold  # eq. (20): e_ymax(k) = safe if d(k) ≥ threshold
        if not risk.any():  # eq. (21): min d ≥ threshold
            return ArbitrationDecision(c.authority_safe, lower, _const(c.ey_upper_safe, h), "assist")
        upper = np.where(risk, c.ey_upper_risk, c.ey_upper_safe)
        return ArbitrationDecision(c.authority_risk, lower, upper, "evade")


# --------------------------------------------------------------------------------------------------- factory

VARIANTS: tuple[str, ...] = ("manual", "baseline", "fixed", "fuzzy", "rules")


def make_arbitration(spec: str | Arbitration, use_case: str, horizon: int = 30) -> Arbitration:
    """Build an arbitration from a name or validate a user object.

    Args:
        spec: "manual", "baseline", "fixed" (λ = 4 N·m) or "fixed:<λ>", "fuzzy" or "fuzzy:mamdani",
            "rules", or an object with callable ``reset()`` and ``decide(ctx)`` (returned as is).
        use_case: "corrective" or "evasive": the default bounds of manual / fixed / baseline (Table 1).
        horizon: NMPC horizon N (checked; contexts carry it for the bound arrays).

    Raises:
        TypeError: ``spec`` is neither a string nor an object implementing :class:`Arbitration`.
        ValueError: unknown name, bad parameter, unknown use case or horizon.
    """
    _use_case_bounds(use_case)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon = {horizon!r}: expected an integer ≥ 1")
    if not isinstance(spec, str):
        reset, decide = getattr(spec, "reset", None), getattr(spec, "decide", None)
        if not (callable(reset) and callable(decide)):
            raise TypeError(f"arbitration {spec!r} ({type(spec).__name__}) does not implement the "
                            "Arbitration protocol: it needs callable reset() and "
                            "decide(ctx: ArbitrationContext) -> "
                            f"ArbitrationDecision; or pass a name, one of {VARIANTS}")
        return spec
    name, _, arg = spec.strip().partition(":")
    name = name.strip().lower()
    arg = arg.strip()
    if name == "fixed":
        if not arg:
            return FixedAuthority(use_case=use_case)
        try:
            value = float(arg)
        except ValueError:
            raise ValueError(f"arbitration {spec!r}: 'fixed:<λ>' needs a number [N·m], "
                             f"got {arg!r}") from None
        return FixedAuthority(value, use_case=use_case)
    if name == "fuzzy":
        if arg not in ("", "sugeno", "mamdani"):
            raise ValueError(f"arbitration {spec!r}: method {arg!r}; "
                             "allowed 'fuzzy', 'fuzzy:sugeno', 'fuzzy:mamdani'")
        return FuzzyArbitration(FuzzyConfig(method=arg or "sugeno"))
    if arg:
        raise ValueError(f"arbitration {spec!r}: {name!r} takes no parameter")
    if name == "manual":
        return ManualArbitration(use_case)
    if name == "baseline":
        return BaselineArbitration(use_case=use_case)
    if name == "rules":
        return RulesArbitration()
    raise ValueError(f"unknown arbitration {spec!r}; allowed one of {VARIANTS} "
                     "(or 'fixed:<λ>', 'fuzzy:mamdani') or an object implementing the Arbitration protocol")
