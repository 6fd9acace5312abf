"""Arbitrations without inference: manual driving, a constant authority and the paper's corrective baseline.
"""

from __future__ import annotations

import dataclasses
import math

from sharedenv.control.arbitration.base import (
    ArbitrationContext,
    ArbitrationDecision,
    _const_decision,
    _use_case_bounds,
)
from sharedenv.validation import ConfigError, check_fields, ranged

__all__ = ["BaselineConfig", "ManualArbitration", "FixedAuthority", "BaselineArbitration"]


class ManualArbitration:
    """No steering support: λ = 0 N·m, mode "manual", the use case's default bounds (Table 1)."""

    uses_predictions = False
    """Whether ``decide`` reads the predicted trajectories of the context."""
    constant_decision = True
    """``decide`` returns the same decision for every context of a horizon and keeps no state."""

    def __init__(self, use_case: str = "corrective") -> None:
        self.ey_lower_value, self.ey_upper_value = _use_case_bounds(use_case)

    def reset(self) -> None:
        """Stateless."""

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        return _const_decision(0.0, self.ey_lower_value, self.ey_upper_value, "manual", ctx.horizon)


class FixedAuthority:
    """Constant authority λ = ``authority`` [N·m], mode "assist", the use case's default bounds (Table 1)."""

    uses_predictions = False
    """Whether ``decide`` reads the predicted trajectories of the context."""
    constant_decision = True
    """``decide`` returns the same decision for every context of a horizon and keeps no state."""

    def __init__(self, authority: float = 4.0, use_case: str = "corrective") -> None:
        a = float(authority)
        if not math.isfinite(a) or a < 0.0:
            raise ValueError(f"FixedAuthority.authority = {authority!r}: expected a finite number ≥ 0 [N·m]")
        self.authority = a
        self.ey_lower_value, self.ey_upper_value = _use_case_bounds(use_case)

    def reset(self) -> None:
        """Stateless."""

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        return _const_decision(self.authority, self.ey_lower_value, self.ey_upper_value, "assist", ctx.horizon)


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """The paper's corrective baseline: lane centring that yields when the driver initiates an overtake."""

    authority: float = ranged(3.0, 0.0, 50.0)
    """Lane-centring authority λ while assisting [N·m]."""
    torque_on: float = ranged(1.5, 0.0, None, low_open=True)
    """Yield when the driver torque to the left reaches this [N·m]."""
    rate_on: float = ranged(0.3, 0.0, None, low_open=True)
    """... or when ė_y (to the left) reaches this [m/s] (the fuzzy Stay/DriftAway boundary)."""
    ey_on: float = ranged(0.75, 0.0, 10.0, low_open=True)
    """... or when e_y (to the left) reaches this [m] (where the fuzzy Edge label starts)."""
    ey_resume: float = ranged(0.5, -10.0, 10.0)
    """Resume lane centring once e_y ≤ this and no yield condition holds [m] (hysteresis: < ey_on)."""

    def __post_init__(self) -> None:
        check_fields(self)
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
        if self.yielding:
            return _const_decision(0.0, self.ey_lower_value, self.ey_upper_value, "manual", ctx.horizon)
        return _const_decision(c.authority, self.ey_lower_value, self.ey_upper_value, "assist", ctx.horizon)
