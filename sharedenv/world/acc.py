"""The ego's adaptive cruise control: a constant-time-gap law and its set-speed rule (what the car does when the
driver does not intervene longitudinally).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from sharedenv.validation import check_fields, one_of, ranged

__all__ = ["AccParams", "Acc", "acc_acceleration", "acc_trajectory"]

@dataclasses.dataclass(frozen=True)
class AccParams:
    """Constant-time-gap ACC (see :func:`acc_acceleration`)."""

    set_speed: float = ranged(25.0, 0.0, 60.0)
    """ACC set speed = speed limit of the ego [m/s]."""
    time_gap: float = ranged(1.8, 0.1, 10.0)
    """Desired time gap to the lead vehicle [s]."""
    standstill_gap: float = ranged(5.0, 0.0, 50.0)
    """Desired bumper gap at standstill [m]."""
    k_gap: float = ranged(0.15, 0.0, 10.0, low_open=True)
    """Gain on the gap error (gap − desired gap) [1/s²]."""
    k_rel: float = ranged(0.6, 0.0, 10.0)
    """Gain on the relative speed (v_lead − v_ego) [1/s]."""
    k_speed: float = ranged(0.4, 0.0, 10.0, low_open=True)
    """Gain on the speed error (v_set − v_ego) in cruise mode [1/s]."""
    a_min: float = ranged(-4.0, -10.0, 0.0, high_open=True)
    """Largest deceleration (most negative acceleration) [m/s²]."""
    a_max: float = ranged(1.5, 0.0, 10.0, low_open=True)
    """Largest acceleration [m/s²]."""
    overtake_speed: float = ranged(0.0, 0.0, 60.0)
    """Set speed while the ego's centre is in the left lane during an overtake [m/s] — the driver's
    kick-down that overrides the ACC to pass (0 = off: the ACC keeps ``set_speed``)."""
    overtake_a_max: float = ranged(2.5, 0.0, 10.0, low_open=True)
    """Largest acceleration while overtaking [m/s²]."""
    kickdown: str = one_of("auto", ("auto", "lane", "off"))
    """Who kicks down to pass: "lane" — the ACC, while the ego's centre is in the left lane (set speed
    ``overtake_speed``: a kick-down emulated for drivers without a pedal, which an abort does not cancel until the
    car is back near its lane); "off" — nobody (the ACC keeps ``set_speed``); "auto" — "lane" in the 1-D action
    modes, "off" in the "+pedal" modes, where the driver's own pedal kicks down and an abort releases it. The
    same rule in every condition."""

    def __post_init__(self) -> None:
        check_fields(self)


def acc_acceleration(v_ego: float, v_set: float, gap: float, v_lead: float, params: AccParams) -> float:
    """Constant-time-gap ACC: longitudinal acceleration command a_x [m/s²].

    a_cruise = k_speed·(v_set − v_ego);  a_follow = k_gap·(gap − (standstill_gap + time_gap·v_ego))
    + k_rel·(v_lead − v_ego);  a_x = clip(min(a_cruise, a_follow), a_min, a_max). With no lead (gap = inf)
    only a_cruise acts. Equilibrium behind a lead at v_lead < v_set: v_ego = v_lead, gap = s0 + T·v_lead.

    Args:
        v_ego: ego speed [m/s]; v_set: set speed [m/s]; gap: bumper gap to the lead [m] (inf: none);
        v_lead: lead speed [m/s]; params: gains and bounds.
    """
    a = params.k_speed * (v_set - v_ego)
    if gap != math.inf:
        a_follow = (params.k_gap * (gap - params.standstill_gap - params.time_gap * v_ego)
                    + params.k_rel * (v_lead - v_ego))
        if a_follow < a:
            a = a_follow
    return params.a_max if a > params.a_max else (params.a_min if a < params.a_min else a)



def acc_trajectory(params: AccParams, s0: float, v0: float, lead: tuple[float, float, float] | None, n: int,
                   dt: float) -> np.ndarray:
    """Arc length [m] at times 0, dt, ... (n samples) of a car driven by :func:`acc_acceleration` at its set
    speed, behind a lead at constant speed or none; speed integrated with the trapezoid rule, floored at 0.

    Args:
        params: the ACC; s0, v0: initial arc length [m] and speed [m/s]; lead: (arc length at t = 0 [m], speed
            [m/s], half the sum of both lengths [m]) or None; n: samples; dt: step [s].

    The loop (~800 steps per corrective reset) runs compiled (:func:`_acc_trajectory_kernel`): the law of
    :func:`acc_acceleration` written out with the same IEEE operations in the same order, so the result is
    bit-identical (tests/world/test_sampling.py compares them).
    """
    lead_s0, v_lead, half = lead if lead is not None else (0.0, 0.0, 0.0)
    return _acc_trajectory_kernel(float(s0), float(v0), lead is not None, float(lead_s0), float(v_lead),
                                  float(half), int(n), float(dt), float(params.set_speed), float(params.k_speed),
                                  float(params.k_gap), float(params.k_rel), float(params.standstill_gap),
                                  float(params.time_gap), float(params.a_max), float(params.a_min))


@njit(cache=True)
def _acc_trajectory_kernel(s0: float, v0: float, has_lead: bool, lead_s0: float, v_lead: float, half: float,
                           n: int, dt: float, v_set: float, k_speed: float, k_gap: float, k_rel: float,
                           s_gap: float, t_gap: float, a_max: float, a_min: float) -> np.ndarray:
    """The loop of :func:`acc_trajectory` (no fast-math: every operation rounds as in Python)."""
    out = np.empty(n)
    s, v = s0, v0
    for k in range(n):
        out[k] = s
        a = k_speed * (v_set - v)
        if has_lead:
            gap = lead_s0 + v_lead * float(k) * dt - s - half
            a_follow = k_gap * (gap - s_gap - t_gap * v) + k_rel * (v_lead - v)
            if a_follow < a:
                a = a_follow
        a = a_max if a > a_max else (a_min if a < a_min else a)
        v_new = v + a * dt
        v_new = v_new if v_new > 0.0 else 0.0
        s += 0.5 * (v + v_new) * dt
        v = v_new
    return out


class Acc:
    """The ego's ACC in one scenario: :func:`acc_acceleration` with its set-speed rule, and the driver's pedal.

    Cruise: the episode's set speed with the scenario's gains. Kick-down ("lane", see ``AccParams.kickdown``):
    while the ego's centre is in the left lane (``e_y`` > lane width / 2) and ``overtake_speed`` > 0, the set
    speed becomes ``overtake_speed`` and the acceleration limit ``overtake_a_max``. Pedal p ("+pedal" modes):
    0 = no intervention, the ACC drives; p > 0 the accelerator overrides it upward, a = max(a_ACC,
    p·pedal_accel_max); p < 0 the brake overrides it, a = p·pedal_decel_max.

    Args:
        params: the scenario's ACC.
        pedal_mode: whether the driver has the pedal (the "+pedal" action modes; decides kickdown "auto").
        pedal_accel_max, pedal_decel_max: the pedal's scale [m/s²] (DriverInputParams).
    """

    def __init__(self, params: AccParams, pedal_mode: bool = False, pedal_accel_max: float = 3.0,
                 pedal_decel_max: float = 8.0) -> None:
        self.params = params
        self._overtake = dataclasses.replace(params, a_max=params.overtake_a_max)
        self.kickdown_lane = params.kickdown == "lane" or (params.kickdown == "auto" and not pedal_mode)
        self._accel_max, self._decel_max = pedal_accel_max, pedal_decel_max

    def acceleration(self, v_ego: float, cruise_speed: float, gap: float, v_lead: float, e_y: float,
                     lane_width: float, pedal: float = 0.0) -> float:
        """a_x [m/s²] for ego speed ``v_ego`` [m/s], the episode's set speed ``cruise_speed`` [m/s], the lead's
        ``gap`` [m] (inf: none) and speed ``v_lead`` [m/s], at lateral offset ``e_y`` [m], with the driver's
        ``pedal`` ∈ [-1, 1]."""
        p = self.params
        if self.kickdown_lane and p.overtake_speed > 0.0 and e_y > 0.5 * lane_width:
            a = acc_acceleration(v_ego, p.overtake_speed, gap, v_lead, self._overtake)
        else:
            a = acc_acceleration(v_ego, cruise_speed, gap, v_lead, p)
        if pedal > 0.0:
            return max(a, pedal * self._accel_max)
        if pedal < 0.0:
            return pedal * self._decel_max
        return a
