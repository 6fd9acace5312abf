"""The evasive rules (paper eq. 20-21): λ and the per-stage lateral bound e_ymax(k) from predicted distances.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from sharedenv.control.arbitration.base import _INF, ArbitrationContext, ArbitrationDecision, _const, _const_decision
from sharedenv.validation import ConfigError, check_fields, check_range, ranged

__all__ = ["RulesConfig", "RulesArbitration", "rules_bounds", "stage_distances"]


@dataclasses.dataclass(frozen=True)
class RulesConfig:
    """The evasive rules, paper eq. (20)-(21)."""

    distance_threshold: float = ranged(50.0, 0.0, None, low_open=True)
    """d threshold of eq. (20)-(21) [m]: risk when d(k) < this."""
    ey_upper_safe: float = 1.5
    """e_ymax(k) when d(k) ≥ threshold [m] (eq. 20)."""
    ey_upper_risk: float = -1.25
    """e_ymax(k) when d(k) < threshold [m] (eq. 20)."""
    ey_lower: float = -1.5
    """Lower e_y bound for every stage [m]."""
    authority_safe: float = ranged(3.0, 0.0, 50.0)
    """λ when min_k d(k) ≥ threshold [N·m] (eq. 21)."""
    authority_risk: float = ranged(12.0, 0.0, 50.0)
    """λ when min_k d(k) < threshold [N·m] (eq. 21; above UN R79's ≈ 9.5 N·m override effort)."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("ey_upper_safe", "ey_upper_risk", "ey_lower"):
            check_range(self, name, -10.0, 10.0)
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
        if ctx.ego_prediction is None or not ctx.others_prediction:
            return _const_decision(c.authority_safe, c.ey_lower, c.ey_upper_safe, "assist", h)
        d = stage_distances(ctx.ego_prediction, ctx.others_prediction)
        risk = d < c.distance_threshold  # eq. (20): e_ymax(k) = safe if d(k) ≥ threshold
        if not risk.any():  # eq. (21): min d ≥ threshold
            return _const_decision(c.authority_safe, c.ey_lower, c.ey_upper_safe, "assist", h)
        upper = np.where(risk, c.ey_upper_risk, c.ey_upper_safe)
        return ArbitrationDecision(c.authority_risk, _const(c.ey_lower, h), upper, "evade")
