"""A learned tactical level: a small MLP maps what the automation senses to λ (and, evasive, the lateral bound).

The policy's commands pass through :class:`LearnedLimits` before they reach the NMPC, so a learned arbitration
can never command more than the hand-written variants may:

- authority λ ∈ [0, ``authority_max``]: 8 N·m in the corrective use case (the fuzzy system's output universe,
  :class:`~sharedenv.control.arbitration.fuzzy.FuzzyConfig`), 12 N·m in the evasive one (eq. 21's risk value,
  :class:`~sharedenv.control.arbitration.rules.RulesConfig`, which is also the NMPC's ``authority_max``);
- rate |Δλ| ≤ ``authority_rate_max``·Ts per 50 ms period, by default the NMPC's torque-rate bound (eq. 19,
  100 N·m/s): λ bounds the torque, so it moves no faster than the torque may. This limit is part of the
  learned condition only (the rules of eq. 21 jump 3 → 12 N·m); set it to ``inf`` to switch it off;
- lateral bounds: lower e_y bound fixed (Table 1: −1.5 m); corrective upper bound fixed (Table 1: 5 m); evasive
  upper bound e_ymax ∈ [−1.25, 1.5] m, the two values of eq. (20), set by the policy at the stages eq. (20) marks
  as at risk (predicted distance d(k) to another road user below 50 m) and 1.5 m at the others. So the NMPC's
  feasibility rules hold by construction: finite bounds, ey_lower < ey_upper at every stage, 0 ≤ λ ≤ λ_max.

The action a ∈ [−1, 1]ⁿ (n = 1 corrective, 2 evasive; clipped) maps linearly: λ* = (a₀ + 1)/2·λ_max, then the
rate limit from the previous λ; e_ymax = lo + (a₁ + 1)/2·(hi − lo) at the stages at risk. a = (1, −1) is the
evasive rules' decision under risk (eq. 20-21), which the policy may or may not learn.

Observation (:data:`FEATURES`, each divided by its scale and clipped to ±``FEATURE_CLIP``): e_y, ė_y, the DTC to
the oncoming car within the automation's sensor range (capped; ``DTC_CAP`` when none), whether one is sensed,
its closing speed, the driver torque, the previous λ and e_ymax, the NMPC's predicted ego e_y at the end of the
horizon and its max / min over the horizon, and — from the predicted trajectories of other road users (the
motorcycle) — the smallest stage distance d(k) of eq. (20) (capped), the time of that stage and the lateral
offset of the other road user at it. Nothing of the driver's own perception (visibility, fog) enters.

:class:`LearnedArbitration` serves both ways: in a study it runs its :class:`MlpPolicy` every period; inside
:class:`sharedenv.envs.arbitration_env.ArbitrationEnv` an RL agent supplies the action (``command``) instead.
The network is evaluated in numpy (float64), deterministic in every process; storing and loading it (a torch
``state_dict`` read with ``weights_only=True`` beside a JSON description) is :mod:`sharedenv.control.learned_io`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sharedenv.config import USE_CASES, NmpcConfig, RateParams
from sharedenv.control.arbitration.base import ArbitrationContext, ArbitrationDecision, _const
from sharedenv.control.arbitration.fuzzy import FuzzyConfig
from sharedenv.control.arbitration.rules import RulesConfig, stage_distances
from sharedenv.validation import ConfigError, check_fields, check_range, positive, ranged

__all__ = ["FEATURES", "FEATURE_SCALES", "FEATURE_CLIP", "DTC_CAP", "DISTANCE_CAP", "LearnedLimits",
           "default_limits", "action_size", "MlpPolicy", "LearnedArbitration"]

FEATURES: tuple[str, ...] = (
    "e_y", "e_y_rate", "dtc_oncoming", "oncoming_sensed", "rel_speed_oncoming", "torque_driver", "authority_prev",
    "ey_upper_prev", "pred_e_y_end", "pred_e_y_max", "pred_e_y_min", "other_distance_min", "other_time_min",
    "other_lateral_min",
)
"""Names of the observation features, in order."""

FEATURE_SCALES: tuple[float, ...] = (3.5, 1.0, 400.0, 1.0, 50.0, 10.0, 12.0, 5.0, 3.5, 3.5, 3.5, 200.0, 1.5, 3.5)
"""Scale of each feature (its SI unit: m, m/s, m, -, m/s, N·m, N·m, m, m, m, m, m, s, m); the policy sees
value / scale."""

FEATURE_CLIP = 5.0
"""Scaled features are clipped to ±this [-]."""
DTC_CAP = 400.0
"""DTC to the oncoming car when none is sensed, and its cap [m] (beyond every sensor range of the scenarios)."""
DISTANCE_CAP = 200.0
"""Cap of the predicted stage distance d(k) to other road users; also its value when none is predicted [m]."""


@dataclasses.dataclass(frozen=True)
class LearnedLimits:
    """The hard limits a learned arbitration's commands are mapped into (module docstring)."""

    authority_max: float = ranged(8.0, 0.0, 50.0, low_open=True)
    """Largest λ [N·m]."""
    authority_rate_max: float = NmpcConfig().torque_rate_max
    """Largest |dλ/dt| [N·m/s] (> 0; inf: no rate limit)."""
    ey_lower: float = ranged(FuzzyConfig().ey_lower, -10.0, 10.0)
    """Lower e_y bound of every stage [m]."""
    ey_upper_min: float = ranged(FuzzyConfig().ey_upper, -10.0, 10.0)
    """Lowest upper e_y bound the policy may set [m]."""
    ey_upper_max: float = ranged(FuzzyConfig().ey_upper, -10.0, 10.0)
    """Highest upper e_y bound [m] (= ey_upper_min: a fixed bound, no bound action)."""
    dt: float = positive(RateParams().control_dt)
    """Control period [s]."""
    distance_threshold: float = positive(RulesConfig().distance_threshold)
    """The policy's upper bound applies at the stages with d(k) below this [m] (eq. 20); 1.5 m elsewhere."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.authority_rate_max != math.inf:
            check_range(self, "authority_rate_max", 0.0, None, low_open=True)
        if not self.ey_lower < self.ey_upper_min <= self.ey_upper_max:
            raise ConfigError(f"LearnedLimits: need ey_lower < ey_upper_min ≤ ey_upper_max, got "
                              f"{self.ey_lower!r}, {self.ey_upper_min!r}, {self.ey_upper_max!r} [m]")

    @property
    def bound_action(self) -> bool:
        """Whether the policy also sets the upper bound (a second action component)."""
        return self.ey_upper_max > self.ey_upper_min

    def apply(self, action: Sequence[float] | np.ndarray, authority_prev: float) -> tuple[float, float]:
        """(λ [N·m], e_ymax [m]) for a normalised action (clipped to [−1, 1]; NaN → ValueError)."""
        a = [float(v) for v in action]
        if len(a) != 1 + self.bound_action or not all(math.isfinite(v) for v in a):
            raise ValueError(f"learned arbitration action {action!r}: expected {1 + self.bound_action} finite "
                             "number(s) in [-1, 1]")
        a = [min(max(v, -1.0), 1.0) for v in a]
        target = 0.5 * (a[0] + 1.0) * self.authority_max
        step = self.authority_rate_max * self.dt
        lam = min(max(target, authority_prev - step), authority_prev + step)
        lam = min(max(lam, 0.0), self.authority_max)
        upper = self.ey_upper_max
        if self.bound_action:
            upper = self.ey_upper_min + 0.5 * (a[1] + 1.0) * (self.ey_upper_max - self.ey_upper_min)
        return lam, upper

    def action_of(self, decision: ArbitrationDecision) -> np.ndarray:
        """The normalised action whose targets are a decision's λ and lowest upper bound: the inverse of
        :meth:`apply`'s linear mapping (before the rate limit), a₀ = 2λ/λ_max − 1 and, with a bound action,
        a₁ = 2(e_ymax − lo)/(hi − lo) − 1, clipped to [−1, 1]. E.g. a hand-written variant's decision as a
        label for behaviour cloning (the rules' decision under risk, λ = 12 N·m and e_ymax = −1.25 m at the risk
        stages, is (1, −1); without risk, 3 N·m and 1.5 m everywhere, (−0.5, 1))."""
        a = [2.0 * float(decision.authority) / self.authority_max - 1.0]
        if self.bound_action:
            low = float(np.min(decision.ey_upper))
            a.append(2.0 * (low - self.ey_upper_min) / (self.ey_upper_max - self.ey_upper_min) - 1.0)
        return np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)


def default_limits(use_case: str) -> LearnedLimits:
    """The limits of a use case: the hand-written variant's λ range and bounds (module docstring)."""
    if use_case == "corrective":
        f = FuzzyConfig()
        return LearnedLimits(f.authority_max, ey_lower=f.ey_lower, ey_upper_min=f.ey_upper, ey_upper_max=f.ey_upper)
    if use_case == "evasive":
        r = RulesConfig()
        return LearnedLimits(r.authority_risk, ey_lower=r.ey_lower, ey_upper_min=r.ey_upper_risk,
                             ey_upper_max=r.ey_upper_safe)
    raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")


def action_size(limits: LearnedLimits) -> int:
    """Components of the normalised action: 1 (λ) or 2 (λ, e_ymax)."""
    return 2 if limits.bound_action else 1


class MlpPolicy:
    """The actor of an SB3 ``MlpPolicy`` (tanh hidden layers, linear output = the Gaussian's mean) in numpy."""

    def __init__(self, layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        if not layers:
            raise ValueError("MlpPolicy: expected at least the output layer")
        self.layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in layers]
        for i, (w, b) in enumerate(self.layers):
            if w.ndim != 2 or b.shape != (w.shape[0],) or not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise ValueError(f"MlpPolicy layer {i}: expected a finite (out, in) weight and (out,) bias")
            if i and w.shape[1] != self.layers[i - 1][0].shape[0]:
                raise ValueError(f"MlpPolicy layer {i}: input size {w.shape[1]} does not match the previous "
                                 f"layer's output {self.layers[i - 1][0].shape[0]}")

    @property
    def sizes(self) -> tuple[int, ...]:
        """(inputs, hidden widths..., outputs)."""
        return (self.layers[0][0].shape[1],) + tuple(w.shape[0] for w, _ in self.layers)

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any]) -> MlpPolicy:
        """From SB3's ``policy.state_dict()`` (keys ``mlp_extractor.policy_net.<i>.weight|bias``, ``action_net.*``)."""
        hidden = sorted({int(k.split(".")[2]) for k in state if k.startswith("mlp_extractor.policy_net.")})
        try:
            layers = [(_array(state[f"mlp_extractor.policy_net.{i}.weight"]),
                       _array(state[f"mlp_extractor.policy_net.{i}.bias"])) for i in hidden]
            layers.append((_array(state["action_net.weight"]), _array(state["action_net.bias"])))
        except KeyError as exc:
            raise ValueError(f"not an SB3 MlpPolicy state_dict: missing {exc}") from None
        return cls(layers)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for w, b in self.layers[:-1]:
            x = np.tanh(w @ x + b)
        w, b = self.layers[-1]
        out: np.ndarray = w @ x + b
        return out


def _array(value: Any) -> np.ndarray:
    return np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value, dtype=np.float64)


class LearnedArbitration:
    """The learned tactical level (module docstring): ``policy`` decides, or an external ``command``.

    State: the previous λ and e_ymax (the rate limit and two features), cleared by ``reset``.
    """

    uses_predictions = True
    """Reads the predicted trajectories of other road users."""
    uses_ego_prediction = True
    """Asks the env for the NMPC's ego prediction even without other predicted road users."""

    def __init__(self, use_case: str, policy: MlpPolicy | None = None, limits: LearnedLimits | None = None,
                 name: str = "learned") -> None:
        self.use_case = use_case
        self.limits = limits if limits is not None else default_limits(use_case)
        self.policy = policy
        self.name = name
        if policy is not None and policy.sizes[0] != len(FEATURES):
            raise ValueError(f"LearnedArbitration {name!r}: the policy takes {policy.sizes[0]} inputs, the "
                             f"observation has {len(FEATURES)}")
        if policy is not None and policy.sizes[-1] != action_size(self.limits):
            raise ValueError(f"LearnedArbitration {name!r}: the policy has {policy.sizes[-1]} outputs, the "
                             f"{use_case} limits need {action_size(self.limits)}")
        self._command: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        self.authority = 0.0
        self.ey_upper = self.limits.ey_upper_max
        self._command = None

    def command(self, action: Any) -> None:
        """Set the normalised action of the next ``decide`` (an RL agent in the loop instead of ``policy``)."""
        self._command = np.asarray(action, dtype=np.float64).reshape(-1)

    def observe(self, ctx: ArbitrationContext) -> np.ndarray:
        """The scaled feature vector (:data:`FEATURES`) of a context, float64."""
        ego = ctx.ego_prediction
        if ego is None:
            ey_end = ey_max = ey_min = ctx.e_y
        else:
            ey_end, ey_max, ey_min = float(ego[-1, 1]), float(ego[:, 1].max()), float(ego[:, 1].min())
        dist, t_min, lateral = DISTANCE_CAP, FEATURE_SCALES[12], 0.0
        if ego is not None and ctx.others_prediction:
            d = stage_distances(ego, ctx.others_prediction)
            k = int(np.argmin(d))
            if d[k] < DISTANCE_CAP:
                dist, t_min = float(d[k]), k * self.limits.dt
                nearest = min(ctx.others_prediction, key=lambda o: float(np.hypot(*(o[k] - ego[k]))))
                lateral = float(nearest[k, 1] - ego[k, 1])
        sensed = math.isfinite(ctx.dtc_oncoming)
        raw = (ctx.e_y, ctx.e_y_rate, min(ctx.dtc_oncoming, DTC_CAP), float(sensed), ctx.rel_speed_oncoming,
               ctx.torque_driver, self.authority, self.ey_upper, ey_end, ey_max, ey_min, dist, t_min, lateral)
        x = np.asarray(raw, dtype=np.float64) / np.asarray(FEATURE_SCALES)
        return np.clip(x, -FEATURE_CLIP, FEATURE_CLIP)

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        if self._command is not None:
            action, self._command = self._command, None
        elif self.policy is not None:
            action = self.policy(self.observe(ctx))
        else:
            raise RuntimeError(f"LearnedArbitration {self.name!r}: no policy and no command for this period")
        lim = self.limits
        lam, upper = lim.apply(action, self.authority)
        self.authority, self.ey_upper = lam, upper
        h = ctx.horizon
        upper_k = _const(lim.ey_upper_max, h)
        if lim.bound_action and upper < lim.ey_upper_max and ctx.ego_prediction is not None \
                and ctx.others_prediction:
            risk = stage_distances(ctx.ego_prediction, ctx.others_prediction) < lim.distance_threshold
            if risk.any():
                upper_k = np.where(risk, upper, lim.ey_upper_max)
        return ArbitrationDecision(lam, _const(lim.ey_lower, h), upper_k, self._mode(lam, upper_k))

    def _mode(self, lam: float, upper: np.ndarray) -> str:
        if self.limits.bound_action:
            return "evade" if float(upper.min()) < 0.0 else "assist"
        f = FuzzyConfig()
        return "manual" if lam <= f.manual_below else ("intervene" if lam >= f.intervene_above else "assist")
