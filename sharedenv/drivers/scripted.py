"""A scripted driver model: two-point visual preview steering plus a tactical layer (overtake, abort, evade).

Operational layer (every 50 ms step) — Salvucci & Gray (2004), *A two-point visual control model of steering*,
Perception 33:1233-1248, in the velocity form of the authors' simulator code:

    Δθ_plan = g·(k_f·Δθ_far + k_n·Δθ_near + k_I·sat(θ_near, 0.04 rad)·Δt)

θ_near / θ_far are the visual angles (vehicle frame, + left) to the planned path at the near point (10 m
ahead) and the far point (v·T_far ahead, at least 20 m, at most the visibility distance: in fog the far point
comes closer). The planned path is the right-lane centre shifted by the lateral plan y_ref(t) (a quintic
lane-change profile y0 + W·(10τ³ − 15τ⁴ + 6τ⁵), τ = (t − t0)/T), previewed at t + d/v; the angles are taken in
the lane frame. The road's curvature enters as a feedforward from the driver's internal model of the car,
θ_ff = ff_gain·k_r·(L + K·v²)·κ_near (the linear-bicycle steady-state steering for the curvature 10 m ahead):
the observation samples the curvature only at 10 m and 30 m, and a far-point angle that jumps when a curve
appears at 30 m made the far-point term overshoot. A proprioceptive integrator turns the planned wheel angle
into the intended angle θ* that the arm needs against the self-aligning torque (see ``_hold``). The steering
loop sees the observation ``visual_delay`` late; the tactical layer sees it at once and delays its decisions
by the reaction time instead.

Tactical layer (a small state machine on the observation's vehicle slots; vehicles beyond the visibility are
absent from the observation, so fog limits what the driver can react to):

- keep: follow the right-lane centre. A slow lead vehicle in the ego lane within ``overtake_distance`` whose
  speed is below min(``desired_speed``, speed cap) − ``speed_margin`` starts an overtake when the oncoming lane
  is accepted as clear. Two rules (passing gap acceptance, Farah, Bekhor, Polus & Toledo 2009, Transportmetrica
  5(3):159-172; Farah & Toledo 2010, Transp. Res. F 13(6):355-364; Toledo & Farah 2011, Transp. Res. Rec. 2260): a
  *visible* oncoming vehicle is accepted if the time to meet it is at least the driver's critical gap
  (``critical_gap``, drawn per episode around the driver's value); with *no* oncoming vehicle in sight, the
  sight-limited apparent gap (visibility / closing speed of an unseen vehicle at ``desired_speed``) must be at
  least ``gap_acceptance`` — in fog this rule, not the critical gap, decides, and it stands for the study's
  instruction to overtake (the paper's drivers were asked to), not for a published passing gap.
- overtake: lane change to the left lane (+3.5 m) over ``lane_change_duration``; pass; return once the lead is
  ``return_gap`` behind. If an oncoming vehicle is perceived while the lead is not yet passed and the time to
  meet it is shorter than the time needed to complete the overtake plus ``safety_margin``, the driver decides
  to abort; the decision takes effect one reaction time later (perception-reaction time, Green 2000,
  Transportation Human Factors 2(3):195-216, drawn per event), then, before the critical position, the plan
  returns to the right lane over ``abort_duration`` (an "abort"); beyond it the driver completes the pass
  ("complete").
- evade: a vehicle ahead whose lateral motion brings it into the ego's path (lane invasion) makes the driver
  steer away to the event's evasion offset over ``evade_duration``, after the surprise reaction time
  (reaction_time × ``surprise_factor``: Green 2000, ≈1.5 s for a surprise against ≈1.25 s for an unexpected but
  common event, both including the movement onset); it returns when the threat is behind.

Prior exposure (``ScriptedDriver(exposure=n)``, :func:`drive_episode`): the number of lane invasions the driver
has met before this episode. Green (2000), Transportation Human Factors 2(3):195-216, sorts perception-brake
times by expectation: ≈0.70-0.75 s fully expected, ≈1.25 s unexpected but common, ≈1.5 s surprise. A first
invasion (exposure 0, the default) is a surprise; once the driver has met one, a further invasion is an event
it knows can happen but not when: "unexpected but common". So with exposure ≥ 1 the evasion's decision delay is
reaction_time itself (1.25 s less the ≈0.25 s movement onset, the category reaction_time is derived from), i.e.
``surprise_factor`` is not applied; nothing else changes (the per-event draws are the same, so an episode with
exposure ≥ 1 differs from its first-exposure twin only in the evasion's timing). Drivers do not become "fully
expected" ones: the invasion's time and place stay unknown. A study sets the exposure to the event index k
(``StudyConfig.repeated_exposure``), the same in every condition.

Longitudinal layer (the "+pedal" action modes; in the 1-D modes it is computed but not sent): the pedal p ∈ [-1, 1]
is the driver's acceleration intent beside the steering, 0 meaning "no intervention: the ACC drives". Passing
follows the passing-sight-distance models (Glennon 1988, TRR 1195; Hassan, Easa & Abd El Halim 1996, Transp. Res. A
30(6):453-467; AASHTO Green Book 2004, passing sight distance): the driver kicks down to ``passing_speed_gain``
above the lead vehicle's speed at ``kickdown_accel``; an abort before the *critical position* (where dropping back
takes longer than completing) cancels the kick-down and brakes at ``abort_decel`` until the car is behind the lead
again; beyond it the driver completes the pass at full kick-down. An evasion brakes at ``evade_decel`` (drivers
facing an obstacle mostly brake, often while steering: Adams 1994, UMTRI-94-19). Speed choice depends on visibility:
the driver's speed cap is ``sight_speed_factor`` × the speed whose stopping sight distance v·t_r + v²/(2·a) (t_r =
reaction_time, a = 3.4 m/s², AASHTO 2011 §3.2.2) equals the visibility; drivers adapt to fog less than the sight
distance requires (Broughton, Switzer & Scott 2007, Accid. Anal. Prev. 39:106-116), so the factor is ≥ 1. The cap
bounds the passing target speed, makes a lead worth passing only if it is slower than the cap by ``speed_margin``,
and brakes gently when the car is faster than the cap.

Neuromuscular layer: the arm's effective stiffness K_d rises above the relaxed K_arm with the conflict torque
(felt automation torque opposing the driver's correction), scaled by the driver's resistance 1 − c (a compliant
driver gives way, a resistant one braces: the two responses to haptic feedback of Abbink, Mulder & Boer 2012),
and with the perceived risk r ∈ [0, 1] (time to meet a visible threat below ``RISK_HORIZON``):
K_d → K_arm·(1 + stiffness_torque_gain·(1 − c)·|T_conflict| + stiffness_risk_gain·r), at most
``stiffness_max``, rising with time constant ``STIFFEN_TIME`` and relaxing with ``RELAX_TIME``. Stiffness
that grows linearly with the joint torque: Tee, Burdet, Chew & Milner (2004), Biol. Cybern. 90:368-375;
co-contraction that lowers the arm's admittance in haptic shared control: Abbink & Mulder
(2009); Abbink, Mulder & Boer (2012), Cogn. Tech. Work 14:19-28 (relaxed 5-15 N·m/rad, co-contracted
30-60 N·m/rad at the wheel). The arm pushes with K_d toward its target angle: in "torque" mode
T = K_d·(θ_target − θ) − B_arm·ω; in "angle" mode the intended angle sent to the env's arm (stiffness K_arm)
is θ* = θ + (K_d/K_arm)·(θ_target − θ), which gives the same torque at the 20 Hz update.

Compliance c ∈ [0, 1] (the driver's reaction to wheel torque; Abbink, Mulder & Boer 2012, "haptic shared
control: smoothly shifting control authority?"): when the felt automation torque opposes the driver's own
correction, the intended angle drifts (time constant ``yield_time``) toward the actual wheel angle by the
fraction c·g(|T|), g rising linearly from 0 at ``torque_deadband`` to 1 at ``yield_torque`` (compliance as a
function of the felt torque) — a compliant driver relaxes and lets the automation steer, a resistant driver
(c = 0) holds its plan.

Variability (all seeded by ``reset(seed)``, so the same seed gives the same episode): a steering remnant, first
order low-pass filtered white noise of standard deviation ``remnant_std`` and time constant ``remnant_time`` added
to the planned wheel angle (the remnant of McRuer-type crossover models of manual control: McRuer & Jex 1967,
IEEE Trans. HFE 8(3):231-249); per-event reaction times (lognormal around the driver's own, σ_ln
``reaction_time_event_sd``), evasion sizes (normal around ``evade_offset``, sd ``evade_offset_sd``) and a
per-episode critical passing gap (lognormal around ``critical_gap``, σ_ln ``critical_gap_event_sd``: the
"inconsistent driver" of gap acceptance, Daganzo 1981, Transp. Res. B 15(1):1-15).

Action: "angle" mode θ*/angle_max; "torque" mode the driver's own arm torque, clipped to its
``arm.torque_max``, over DriverInputParams.torque_max (the env's arm model does the same in "angle" mode); in
the "+pedal" modes a second component, the pedal p.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any

import numpy as np

from sharedenv.config import (
    ArmParams,
    ConfigError,
    DriverInputParams,
    VehicleParams,
)
from sharedenv.drivers.base import BaseDriver, steering_mode
from sharedenv.observation import (
    CURVATURE_NEAR,
    E_PSI,
    E_Y,
    N_EGO,
    N_VEHICLE_SLOTS,
    SLOT_SIZE,
    SPEED,
    STEERING_ANGLE,
    STEERING_RATE,
    TORQUE_FELT,
    VISIBILITY,
)
from sharedenv.validation import check_fields, check_name, check_range, positive, ranged

__all__ = ["DriverParams", "ScriptedDriver", "drive_episode", "start_episode", "driver_events", "LANE_WIDTH", "quintic",
           "sight_speed", "RISK_HORIZON"]

LANE_WIDTH = 3.5
"""Lane width of the two-way road [m]; the left (oncoming) lane centre is at e_y = +LANE_WIDTH."""
_EGO_LENGTH = 4.6
"""Ego body length assumed by the driver's judgements [m] (VehicleParams.length)."""
_EGO_WIDTH = 1.85
"""Ego body width assumed by the driver's judgements [m] (VehicleParams.width)."""
_NEAR_SAT = 0.04
"""Saturation of the near-point integral term [rad] (Salvucci & Gray's code)."""
SIGHT_DECEL = 3.4
"""Deceleration of the stopping-sight-distance rule [m/s²] (AASHTO Green Book 2011, §3.2.2)."""
RISK_HORIZON = 4.0
"""Time to meet a visible threat below which the driver perceives risk, r = 1 − t/RISK_HORIZON [s]
(time-to-collision values below ≈4 s are judged critical: van der Horst & Hogema 1993, Proc. ICTCT; Hirst &
Graham 1997, Ergonomics and Safety of Intelligent Driver Interfaces, 203-219)."""
STIFFEN_TIME = 0.15
"""Time constant of the co-contraction's rise [s] (assumption: a voluntary co-contraction within ≈0.1-0.2 s)."""
RELAX_TIME = 0.6
"""Time constant of the relaxation back to the relaxed stiffness [s] (assumption)."""
_SPEED_GAIN = 0.5
"""Gain of the driver's speed control with the pedal [1/s] (assumption)."""
_DROPBACK_HEADWAY = 0.5
"""Time gap behind the lead at which an aborting driver stops braking [s] (assumption)."""
_CAP_BRAKE = 1.0
"""Largest deceleration the driver brakes with to respect its visibility speed cap [m/s²] (assumption)."""


def sight_speed(visibility: float, reaction_time: float, decel: float = SIGHT_DECEL) -> float:
    """The speed whose stopping sight distance v·t_r + v²/(2·a) equals ``visibility`` [m/s] (AASHTO 2011)."""
    a2 = 2.0 * decel
    return a2 * (-reaction_time + math.sqrt(reaction_time * reaction_time + 2.0 * max(visibility, 0.0) / decel)) / 2.0


@dataclasses.dataclass(frozen=True)
class DriverParams:
    """Parameters of one scripted driver (units and sources per field; defaults = a median driver without
    variability: remnant and per-event spreads are 0, so DriverParams() drives deterministically)."""

    name: str = "median"
    """Label of the driver (e.g. "D1")."""
    reaction_time: float = ranged(1.0, 0.1, 3.0)
    """Perception-decision time of tactical decisions (abort) [s]; an evasion takes reaction_time ×
    surprise_factor. Green (2000), Transportation Human Factors 2(3):195-216: perception-brake times ≈0.70-0.75
    s fully expected, ≈1.25 s unexpected but common, ≈1.5 s surprise; those include the onset of the movement
    (≈0.2-0.3 s), which the model produces itself (its steering needs that long to deflect measurably), so the
    decision delay is ≈0.25 s shorter. Population: lognormal, median 1.0 s, σ_ln 0.25, clipped [0.6, 2.0] s."""
    surprise_factor: float = ranged(1.25, 0.5, 3.0)
    """Ratio of the surprise decision time (evasion of a lane invasion) to reaction_time [-] (Green 2000:
    ≈1.5 s against ≈1.25 s, minus the movement onset: 1.25 s / 1.0 s). Applied at a first exposure only
    (``ScriptedDriver.exposure`` 0); a driver who has met an invasion before reacts in reaction_time
    ("unexpected but common")."""
    reaction_time_event_sd: float = ranged(0.0, 0.0, 1.0)
    """σ_ln of the per-event lognormal factor on the reaction time [-] (within-driver variability; population
    0.15, an assumption of the order of the spreads around Green's condition means)."""
    visual_delay: float = ranged(0.1, 0.0, 0.5)
    """Delay of the visual steering loop [s] (0.1-0.25 s: cybernetic driver models, e.g. τ = 0.12 s in the
    Sentouh/Saleh line of shared-steering driver models)."""
    k_far: float = 16.0
    """Far-point gain k_f [-] (Salvucci & Gray 2004, Perception 33:1233-1248)."""
    k_near: float = 4.0
    """Near-point gain k_n [-] (Salvucci & Gray 2004)."""
    k_int: float = 3.0
    """Near-point integral gain k_I [1/s] (Salvucci & Gray 2004)."""
    steer_gain: float = ranged(0.2, 0.0, 5.0, low_open=True)
    """Overall steering factor g [-] mapping the model's output to steering-wheel angle (their code scales all
    gains by 0.85 and a per-driver factor); tuned for this vehicle's steering ratio k_r = 8.77."""
    near_distance: float = ranged(10.0, 2.0, 30.0)
    """Near-point distance [m] (Salvucci & Gray 2004)."""
    far_time: float = ranged(4.0, 1.0, 10.0)
    """Far-point preview time T_far: far point at v·T_far ahead, ≥ 20 m, ≤ visibility [s]."""
    lane_change_duration: float = ranged(4.6, 1.0, 12.0)
    """Duration T of a voluntary lane change [s] (Toledo & Zohar 2007, TRR 1999:71-79: passenger cars, mean
    ≈4.6 s; Lee, Olsen & Wierwille 2004, DOT HS 809 702: naturalistic mean 6.3 s, sd 2.0 s)."""
    abort_duration: float = ranged(2.5, 0.5, 12.0)
    """Duration of the return to the right lane when aborting an overtake [s] (assumption: a hurried lane
    change, about half a voluntary one)."""
    evade_offset: float = ranged(-1.5, -3.0, 0.0)
    """Mean lateral target of an evasion, from the right-lane centre, + left [m] (population: normal, mean
    −1.3 m, sd 0.3 m, clipped [−2.2, −0.7]; assumption: the evasion toward the paved shoulder, 1 m wide,
    clears an invader by a lateral margin of the order of 1 m)."""
    evade_offset_sd: float = ranged(0.0, 0.0, 2.0)
    """Standard deviation of the per-event evasion target around evade_offset [m] (population 0.2 m)."""
    evade_duration: float = ranged(1.5, 0.3, 6.0)
    """Duration of the evasive lateral shift [s] (assumption: emergency lane-change times ≈ 1-2 s; Finnegan &
    Green 1990, UMTRI-90-34: ≈1.5 s to execute a lane change)."""
    desired_speed: float = ranged(25.0, 1.0, 60.0)
    """Speed the driver wants to drive [m/s] (90 km/h, the paper's corrective scenario)."""
    speed_margin: float = ranged(2.0, 0.0, 20.0)
    """A lead vehicle slower than the wanted speed − speed_margin is worth overtaking [m/s]."""
    overtake_delay: float = ranged(0.0, 0.0, 600.0)
    """Earliest time after the episode start at which the driver considers overtaking [s] (its intention; a
    study can set it to the scenario's overtake cue)."""
    overtake_distance: float = ranged(60.0, 5.0, 300.0)
    """Largest distance to the lead vehicle at which the driver starts an overtake [m]."""
    gap_acceptance: float = ranged(1.6, 0.0, 30.0)
    """Sight-limited apparent gap accepted when *no* oncoming vehicle is visible [s] (visibility / closing
    speed of an unseen vehicle at desired_speed). Not a published passing gap: in fog every such gap is far
    below the clear-weather critical gaps, and the paper's drivers, asked to overtake, did start overtakes in
    fog; the population samples 1-3 s (most drivers attempt, some refuse in the densest fog)."""
    critical_gap: float = ranged(0.0, 0.0, 60.0)
    """Critical passing gap against a *visible* oncoming vehicle: the time to meet it must be at least this
    [s]; 0 disables the rule (the pre-existing behaviour). Population: lognormal, median 10 s, σ_ln 0.25,
    clipped [6, 18] s — the order of the critical gaps of the passing literature (Farah et al. 2009; Toledo &
    Farah 2011; Llorca & Farah 2016, TRR 2556:29-38: simulator critical gaps lower than field ones)."""
    critical_gap_event_sd: float = ranged(0.0, 0.0, 1.0)
    """σ_ln of the per-episode lognormal factor on critical_gap [-] (the inconsistent-driver model of gap
    acceptance, Daganzo 1981; population 0.15)."""
    safety_margin: float = ranged(1.0, 0.0, 10.0)
    """Abort when the time to meet an oncoming vehicle is below the time to complete the overtake + this
    [s]."""
    return_gap: float = ranged(8.0, 0.0, 50.0)
    """Longitudinal gap ahead of the overtaken vehicle before returning to the right lane [m]."""
    retry_delay: float = ranged(3.0, 0.0, 60.0)
    """Time after an aborted or finished overtake before the driver considers another one [s]."""
    passing_speed_gain: float = ranged(8.0, 0.0, 30.0)
    """Passing target speed = lead speed + this [m/s] ("+pedal" modes). AASHTO (2004, passing sight
    distance) assumes 15 km/h (4.2 m/s); observed differences are larger (Llorca & García 2011: video
    observations of passing on Spanish two-lane roads). Population: normal, mean 7 m/s, sd 1.5, clipped [4.2, 11]."""
    kickdown_accel: float = ranged(2.0, 0.0, 10.0)
    """Largest acceleration the driver demands while passing [m/s²] (population uniform [1.2, 2.5];
    assumption: full-throttle passing accelerations of passenger cars at 70-100 km/h)."""
    abort_decel: float = ranged(2.5, 0.0, 10.0)
    """Deceleration with which an aborting driver drops back behind the lead [m/s²] (population uniform
    [1.5, 3.5]; assumption of the order of the passing-sight-distance models' abort, Glennon 1988)."""
    evade_decel: float = ranged(3.0, 0.0, 10.0)
    """Deceleration braked during an evasion [m/s²] (population uniform [0, 6]; Adams 1994: most drivers
    brake when an obstacle appears)."""
    sight_speed_factor: float = ranged(1.3, 0.5, 5.0)
    """Speed cap = this × the stopping-sight-distance speed for the visibility [-] (≥ 1: drivers slow down in
    fog less than the sight distance requires, Broughton et al. 2007; population lognormal median 1.3, σ_ln
    0.1, clipped [1.0, 1.7])."""
    compliance: float = ranged(0.5, 0.0, 1.0)
    """Compliance c ∈ [0, 1]: 1 gives way to opposing wheel torque, 0 holds the own plan [-] (population
    Beta(2, 2): assumption)."""
    yield_time: float = positive(0.5)
    """Time constant of the intended angle's drift toward the wheel angle when yielding [s]."""
    yield_tolerance: float = positive(1.0)
    """Lateral distance from the driver's own plan at which it stops yielding (compliance fades to 0) [m]."""
    torque_deadband: float = ranged(0.5, 0.0, 10.0)
    """Felt automation torque below which the driver does not react to it [N·m]."""
    yield_torque: float = 0.5
    """Felt opposing torque at which the driver yields by its full compliance [N·m]; between torque_deadband
    and yield_torque the yielding rises linearly (= torque_deadband: a step, the pre-existing behaviour;
    population uniform [2, 6] N·m, of the order of the guidance torques of haptic shared control, Abbink et al.
    2012)."""
    ff_gain: float = ranged(1.0, 0.0, 2.0)
    """Accuracy of the driver's internal model of the car's steady-state steering k_r·(L + K·v²)·κ used as a
    curvature feedforward (1 = exact) [-]."""
    hold_time: float = positive(0.3)
    """Time constant of the proprioceptive loop that makes the wheel reach the planned angle [s]."""
    hold_torque: float = ranged(4.0, 0.0, 50.0)
    """Largest arm torque the proprioceptive loop adds to reach the planned angle [N·m] (it holds the wheel
    against the self-aligning torque, ≈1-3 N·m in lane keeping; population lognormal median 3 N·m, σ_ln 0.3,
    clipped [1.5, 6]: steering torques of normal driving are a few N·m, Pick & Cole's measurements of driver
    steering torque and arm muscle activity, Vehicle System Dynamics 2006-2008; the spread is an assumption)."""
    stiffness_torque_gain: float = ranged(0.0, 0.0, 10.0)
    """Relative stiffness increase per N·m of conflict torque [1/(N·m)] (stiffness linear in torque: Tee et
    al. 2004; population uniform [0.3, 0.8]: 5 N·m of conflict makes a relaxed arm 2.5-5× stiffer, toward the
    co-contracted 30-60 N·m/rad of Abbink et al. 2012)."""
    stiffness_risk_gain: float = ranged(0.0, 0.0, 10.0)
    """Relative stiffness increase at full perceived risk [-] (population uniform [0.5, 1.5]; assumption:
    drivers brace in a threatening situation, Abbink & Mulder 2009)."""
    stiffness_max: float = ranged(60.0, 0.0, 200.0)
    """Largest effective arm stiffness [N·m/rad] (co-contracted arms 30-60 N·m/rad, Abbink et al. 2012;
    population uniform [30, 60])."""
    remnant_std: float = ranged(0.0, 0.0, 0.5)
    """Standard deviation of the steering remnant added to the planned wheel angle [rad] (low-pass filtered
    white noise; the one parameter calibrated on a human statistic, the SDLP of Verster & Roth 2011: the
    population's value is chosen so that the straight-road SDLP falls in the published range, and every other
    statistic of the validation report is an independent check)."""
    remnant_time: float = positive(0.5)
    """Time constant of the remnant's first-order low-pass filter [s] (remnant bandwidth ≈ 0.3 Hz, below the
    crossover frequency of lane keeping, ≈ 0.5-1 Hz: McRuer et al. 1977, Human Factors 19(4):381-397)."""
    noise_std: float = ranged(0.0, 0.0, 0.5)
    """Standard deviation of white steering noise added to the intended angle each step [rad] (0: none; only
    in non-deterministic predictions)."""
    arm: ArmParams = dataclasses.field(default_factory=ArmParams)
    """The driver's relaxed arm impedance (env arm model in "angle" mode; the driver's own PD in "torque"
    mode)."""

    def __post_init__(self) -> None:
        check_fields(self)
        check_name(self, "name")
        if not isinstance(self.arm, ArmParams):
            raise ConfigError(f"DriverParams.arm = {self.arm!r}: expected ArmParams")
        for name in ("k_far", "k_near", "k_int"):
            check_range(self, name, 0.0, 100.0)
        check_range(self, "yield_torque", self.torque_deadband, 50.0)

    def reaction_steps(self, dt: float = 0.05) -> int:
        """The (median) reaction time in control steps, round(reaction_time / dt)."""
        return int(round(self.reaction_time / dt))


def quintic(tau: float) -> float:
    """Minimum-jerk lane-change shape 10τ³ − 15τ⁴ + 6τ⁵ for τ clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


@dataclasses.dataclass(frozen=True)
class _Plan:
    """Lateral plan y_ref(t): from y0 at t0 to y1 at t0 + duration (quintic) [m, s]."""

    t0: float
    y0: float
    y1: float
    duration: float

    def __call__(self, t: float) -> float:
        return self.y0 + (self.y1 - self.y0) * quintic((t - self.t0) / self.duration)


class ScriptedDriver(BaseDriver):
    """The two-point preview driver with overtaking, abort, evasion, compliance, arm stiffness, speed control
    and seeded variability (see the module docstring).

    Args:
        params: the driver's parameters.
        action_mode: "angle" | "torque" (steering only) or "angle+pedal" | "torque+pedal" (steering and the
            longitudinal pedal).
        dt: control period [s] (the env's RateParams.control_dt).
        driver_input: the env's action scaling (incl. the pedal's).
        overtake: whether the driver wants to overtake slow lead vehicles at all.
        vehicle: the driver's internal model of the car (for the curvature feedforward).
        exposure: lane invasions the driver has met before this episode [-] (module docstring, "Prior
            exposure"): 0 a surprise (reaction_time × surprise_factor), ≥ 1 "unexpected but common"
            (reaction_time; Green 2000).

    Attributes:
        phase: "keep" | "overtake" | "return" | "abort" | "evade".
        events: (step, name) of tactical events: "overtake", "perceive_unsafe", "abort", "complete",
            "return", "perceive_invasion", "evade", "end_evade" (step = index of the observation, 0 after
            reset).
        stiffness: the arm's current effective stiffness K_d [N·m/rad].
        risk: the perceived risk r ∈ [0, 1] of the last step.
        pedal: the last longitudinal pedal p ∈ [-1, 1] (also computed in the 1-D modes).
        gap_log: (step, apparent gap [s], visible, accepted) of each overtake decision taken against a lead
            worth passing.
    """

    def __init__(self, params: DriverParams | None = None, action_mode: str = "angle", dt: float = 0.05,
                 driver_input: DriverInputParams | None = None, overtake: bool = True,
                 vehicle: VehicleParams | None = None, exposure: int = 0) -> None:
        super().__init__(action_mode)
        if isinstance(exposure, bool) or not isinstance(exposure, (int, np.integer)) or exposure < 0:
            raise ConfigError(f"ScriptedDriver.exposure: {exposure!r}; allowed an integer ≥ 0")
        self.exposure = int(exposure)
        self.vehicle = vehicle or VehicleParams()
        self.params = params or DriverParams()
        self.dt = float(dt)
        self.driver_input = driver_input or DriverInputParams()
        self.overtake_enabled = overtake
        self._steer_mode = steering_mode(action_mode)
        self._delay_steps = int(round(self.params.visual_delay / self.dt))
        self._remnant_a = math.exp(-self.dt / self.params.remnant_time)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, seed: int | None = None) -> None:
        """Forget the episode: plan back to the right lane, no pending decision, generators re-seeded.

        The white noise (``noise_std``) and the model's variability (remnant, per-event draws) use separate
        generators derived from ``seed``, so that each part is reproducible on its own.
        """
        p = self.params
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        remnant_seq, event_seq = np.random.SeedSequence(seed).spawn(2)
        self._rng_remnant = np.random.default_rng(remnant_seq)
        self._rng_event = np.random.default_rng(event_seq)
        self.step_index = 0
        self.phase = "keep"
        self.events: list[tuple[int, str]] = []
        self.gap_log: list[tuple[int, float, bool, bool]] = []
        self._plan = _Plan(0.0, 0.0, 0.0, 1.0)
        self._pending: tuple[int, str] | None = None
        self._next_overtake_step = 0
        self._theta_fb: float | None = None
        self._prev_angles = (0.0, 0.0)
        self._x = 0.0
        self._yield = 0.0
        self._remnant = 0.0
        self._buffer: deque[list[float]] = deque(maxlen=self._delay_steps + 1)
        self.stiffness = p.arm.K_arm
        self.risk = 0.0
        self.pedal = 0.0
        self._long = "acc"          # longitudinal mode: acc | kickdown | dropback | brake | cap
        self._committed = False
        self._evade_target = p.evade_offset
        factor = math.exp(p.critical_gap_event_sd * float(self._rng_event.standard_normal())) if (
            p.critical_gap_event_sd > 0.0) else 1.0
        self._critical_gap = p.critical_gap * factor

    @property
    def lateral_target(self) -> float:
        """The lateral plan y_ref at the current time, from the right-lane centre, + left [m]."""
        return self._plan(self.step_index * self.dt)

    # ------------------------------------------------------------------ policy
    def act(self, obs: np.ndarray, deterministic: bool) -> float | tuple[float, float]:
        o = obs.tolist()        # plain floats (the same values): cheaper arithmetic than numpy scalars
        seen = _present(o)
        t = self.step_index * self.dt
        self._tactical(o, seen, t)
        self._buffer.append(o)
        theta_plan = self._steer(self._buffer[0], t)
        p = self.params
        if p.remnant_std > 0.0:
            a = self._remnant_a
            self._remnant = a * self._remnant + math.sqrt(1.0 - a * a) * p.remnant_std * float(
                self._rng_remnant.standard_normal())
            theta_plan += self._remnant
        theta = o[STEERING_ANGLE]
        self._update_stiffness(o, seen, theta_plan)
        theta_target = theta_plan + self._hold(o, theta_plan)
        if p.noise_std > 0.0 and not deterministic:
            theta_target += float(self._rng.normal(0.0, p.noise_std))
        self.pedal = self._pedal(o, seen)
        self.step_index += 1
        arm = p.arm
        if self._steer_mode == "angle":
            theta_star = theta_target
            if self.stiffness != arm.K_arm and arm.K_arm > 0.0:
                theta_star = theta + (self.stiffness / arm.K_arm) * (theta_target - theta)
            steer = theta_star / self.driver_input.angle_max
        else:
            torque = self.stiffness * (theta_target - theta) - arm.B_arm * o[STEERING_RATE]
            torque = min(max(torque, -arm.torque_max), arm.torque_max)
            steer = torque / self.driver_input.torque_max
        if self.action_dim == 2:
            return steer, self.pedal
        return steer

    def _steer(self, obs: list[float], t: float) -> float:
        """Planned wheel angle θ_plan = curvature feedforward + two-point preview feedback [rad]."""
        p = self.params
        v = max(obs[SPEED], 1.0)
        d_near = p.near_distance
        d_far = max(min(p.far_time * v, obs[VISIBILITY]), 20.0, 1.5 * d_near)
        e_y, e_psi = obs[E_Y], obs[E_PSI]
        # lane-frame angles to the planned path (the curve is handled by the feedforward below)
        th_near = math.atan2(self._plan(t + d_near / v) - e_y, d_near) - e_psi
        th_far = math.atan2(self._plan(t + d_far / v) - e_y, d_far) - e_psi
        veh = self.vehicle
        feedforward = p.ff_gain * veh.kr * (veh.wheelbase + veh.understeer_gradient * v * v) * obs[
            CURVATURE_NEAR]
        if self._theta_fb is None:  # first step: start from the wheel's current angle, no jump
            self._theta_fb = obs[STEERING_ANGLE] - feedforward
            self._prev_angles = (th_near, th_far)
        pn, pf = self._prev_angles
        sat = min(max(th_near, -_NEAR_SAT), _NEAR_SAT)
        delta = p.steer_gain * (p.k_far * (th_far - pf) + p.k_near * (th_near - pn) + p.k_int * sat * self.dt)
        limit = self.driver_input.angle_max
        self._theta_fb = min(max(self._theta_fb + delta, -limit), limit)
        self._prev_angles = (th_near, th_far)
        return min(max(feedforward + self._theta_fb, -limit), limit)

    def _update_stiffness(self, obs: list[float], seen: list[list[float]], theta_plan: float) -> None:
        """Co-contraction: K_d → K_arm·(1 + g_T·(1 − c)·|T_conflict| + g_r·r) ≤ stiffness_max (module
        docstring)."""
        p = self.params
        k0 = p.arm.K_arm
        if p.stiffness_torque_gain == 0.0 and p.stiffness_risk_gain == 0.0:
            self.risk = self._perceived_risk(obs, seen) if self.phase != "keep" else 0.0
            return
        felt = obs[TORQUE_FELT]
        error = theta_plan - obs[STEERING_ANGLE]
        conflict = abs(felt) if felt * error < 0.0 else 0.0
        self.risk = self._perceived_risk(obs, seen)
        resist = 1.0 - p.compliance       # a compliant driver gives way instead of bracing against the torque
        target = k0 * (1.0 + p.stiffness_torque_gain * resist * conflict + p.stiffness_risk_gain * self.risk)
        target = min(max(target, k0), max(p.stiffness_max, k0))
        tau = STIFFEN_TIME if target > self.stiffness else RELAX_TIME
        self.stiffness += (target - self.stiffness) * min(self.dt / tau, 1.0)

    def _perceived_risk(self, obs: list[float], seen: list[list[float]]) -> float:
        """r = 1 − t_meet/RISK_HORIZON for the most imminent visible threat (clipped to [0, 1]): an oncoming
        vehicle while the ego is out of its lane, or an invader of the ego's path."""
        v = obs[SPEED]
        e_y = obs[E_Y]
        t_min = math.inf
        if e_y > 0.5 * LANE_WIDTH - _EGO_WIDTH / 2:
            for row in _oncoming(seen, v):
                t_min = min(t_min, row[1] / max(-row[3], 1.0))
        threat = _invader(seen, v, e_y)
        if threat is not None:
            t_min = min(t_min, max(threat[1], 0.0) / max(-threat[3], 1.0))
        return min(max(1.0 - t_min / RISK_HORIZON, 0.0), 1.0) if t_min < math.inf else 0.0

    def _hold(self, obs: list[float], theta_plan: float) -> float:
        """Offset of the arm's target angle from the planned wheel angle θ_plan [rad].

        Two parts: a proprioceptive integrator x that makes the arm push until the wheel is where the driver
        wants it (ẋ = (θ_plan − θ)/hold_time, it compensates the self-aligning torque and the arm's spring,
        at most hold_torque / K_d), and the compliance drift y toward the wheel angle while the felt automation
        torque opposes the driver's correction (y → c_eff·(θ − θ_plan) with time constant yield_time, x frozen
        by the fraction c_eff; c_eff = compliance × the felt-torque ramp × the off-plan fade).
        """
        p = self.params
        theta = obs[STEERING_ANGLE]
        felt = obs[TORQUE_FELT]
        error = theta_plan - theta
        opposing = abs(felt) > p.torque_deadband and felt * error < 0.0
        c = 0.0
        if opposing:
            off_plan = abs(obs[E_Y] - self.lateral_target)
            span = p.yield_torque - p.torque_deadband
            ramp = 1.0 if span <= 0.0 else min((abs(felt) - p.torque_deadband) / span, 1.0)
            c = p.compliance * ramp * max(0.0, 1.0 - off_plan / p.yield_tolerance)
        x_max = min(p.hold_torque, p.arm.torque_max) / max(self.stiffness, 1e-6)
        self._x = min(max(self._x + (1.0 - c) * error * self.dt / p.hold_time, -x_max), x_max)
        target = -c * error
        self._yield += (target - self._yield) * min(self.dt / p.yield_time, 1.0)
        return self._x + self._yield

    # ------------------------------------------------------------------ longitudinal layer
    def speed_cap(self, visibility: float) -> float:
        """The driver's speed cap for a visibility [m/s]: sight_speed_factor × the stopping-sight-distance
        speed (reaction_time, SIGHT_DECEL)."""
        p = self.params
        return p.sight_speed_factor * sight_speed(visibility, p.reaction_time)

    def _pedal(self, obs: list[float], seen: list[list[float]]) -> float:
        """The pedal p ∈ [-1, 1] for this step (0: the ACC drives), from the longitudinal mode."""
        p = self.params
        di = self.driver_input
        v = obs[SPEED]
        lead = _lead(seen, v)
        mode = self._long
        if mode == "kickdown":
            v_lead = v + lead[3] if lead is not None else v
            v_target = v_lead + p.passing_speed_gain
            if not self._committed:
                v_target = min(v_target, max(self.speed_cap(obs[VISIBILITY]), v_lead + 1.0))
            a = p.kickdown_accel if self._committed else min(max(_SPEED_GAIN * (v_target - v), 0.0),
                                                              p.kickdown_accel)
            return min(a / di.pedal_accel_max, 1.0)
        if mode == "dropback":
            # brake until back in the lane (the ACC then follows the lead) or behind it, not faster, with a
            # time gap of at least _DROPBACK_HEADWAY
            settled = lead is None or (lead[1] - 0.5 * (lead[5] + _EGO_LENGTH) >= _DROPBACK_HEADWAY * (v + lead[3])
                                       and lead[3] >= 0.0)
            if settled or obs[E_Y] < 0.5:
                self._long = "acc"
                return 0.0
            return -min(p.abort_decel / di.pedal_decel_max, 1.0)
        if mode == "brake":
            return -min(p.evade_decel / di.pedal_decel_max, 1.0)
        cap = self.speed_cap(obs[VISIBILITY])
        if mode == "cap":
            if v < cap + 0.3:
                self._long = "acc"
                return 0.0
            return -min(min(_SPEED_GAIN * (v - cap), _CAP_BRAKE) / di.pedal_decel_max, 1.0)
        if v > cap + 1.0 and self.phase == "keep":
            self._long = "cap"
        return 0.0

    # ------------------------------------------------------------------ tactical layer
    def _tactical(self, obs: list[float], seen: list[list[float]], t: float) -> None:
        p = self.params
        k = self.step_index
        if self._pending is not None and k >= self._pending[0]:
            kind = self._pending[1]
            self._pending = None
            self._execute(kind, t, obs, seen)
        v = obs[SPEED]
        e_y = obs[E_Y]
        slots = seen
        lead = _lead(slots, v)
        if self.phase == "keep" and self._pending is None:
            threat = _invader(slots, v, e_y)
            if threat is not None:
                self._decide("evade", "perceive_invasion")
                return
            wanted = min(p.desired_speed, self.speed_cap(obs[VISIBILITY]))
            if (self.overtake_enabled and k >= self._next_overtake_step and t >= p.overtake_delay
                    and lead is not None
                    and 0.0 < lead[1] <= p.overtake_distance
                    and v + lead[3] < wanted - p.speed_margin
                    and abs(e_y) < 0.5 and self._gap_accepted(obs, slots, v)):
                self.phase = "overtake"
                self._long = "kickdown"
                self._committed = False
                self._plan = _Plan(t, self._plan(t), LANE_WIDTH, p.lane_change_duration)
                self.events.append((k, "overtake"))
        elif self.phase == "overtake":
            if lead is None or lead[1] < -(lead[5] / 2 + _EGO_LENGTH / 2 + p.return_gap):  # passed
                self.phase = "return"
                self._long = "acc"
                self._plan = _Plan(t, self._plan(t), 0.0, p.lane_change_duration)
                self.events.append((k, "return"))
            elif self._pending is None and not self._committed and self._overtake_unsafe(slots, v, lead):
                self._decide("abort", "perceive_unsafe")
        elif self.phase in ("return", "abort"):
            if t >= self._plan.t0 + self._plan.duration:
                self.phase = "keep"
        elif self.phase == "evade" and self._pending is None:
            if _invader(slots, v, e_y, margin=1.0) is None:
                self._plan = _Plan(t, self._plan(t), 0.0, p.abort_duration)
                self.phase = "return"
                self._long = "acc"
                self.events.append((k, "end_evade"))

    def _decide(self, kind: str, perceived: str) -> None:
        """Perceive now, act after this event's reaction time (an internal delay of the decision)."""
        p = self.params
        rt = p.reaction_time * (self.evade_factor if kind == "evade" else 1.0)
        if p.reaction_time_event_sd > 0.0:
            rt *= math.exp(p.reaction_time_event_sd * float(self._rng_event.standard_normal()))
        self.events.append((self.step_index, perceived))
        self._pending = (self.step_index + int(round(rt / self.dt)), kind)

    @property
    def evade_factor(self) -> float:
        """Ratio of the evasion's decision delay to reaction_time [-]: surprise_factor at a first exposure,
        1 ("unexpected but common", Green 2000) once the driver has met an invasion before."""
        return self.params.surprise_factor if self.exposure == 0 else 1.0

    def _execute(self, kind: str, t: float, obs: list[float], seen: list[list[float]]) -> None:
        p = self.params
        if kind == "abort":
            if self.phase != "overtake":     # passed meanwhile: nothing to abort
                return
            v = obs[SPEED]
            lead = _lead(seen, v)
            if lead is not None and self._completion_faster(v, lead):
                self._committed = True          # beyond the critical position: complete the pass
                self.events.append((self.step_index, "complete"))
                return
            self.events.append((self.step_index, kind))
            self.phase = "abort"
            self._long = "dropback"
            self._plan = _Plan(t, self._plan(t), 0.0, p.abort_duration)
            wait = int(round((p.abort_duration + p.retry_delay) / self.dt))
            self._next_overtake_step = self.step_index + wait
        else:  # evade
            self.events.append((self.step_index, kind))
            self.phase = "evade"
            self._long = "brake" if p.evade_decel > 0.0 else "acc"
            target = p.evade_offset
            if p.evade_offset_sd > 0.0:
                target += p.evade_offset_sd * float(self._rng_event.standard_normal())
            self._evade_target = min(max(target, -3.0), -0.3)
            self._plan = _Plan(t, self._plan(t), self._evade_target, p.evade_duration)

    def _completion_faster(self, v: float, lead: list[float]) -> bool:
        """The critical position (Glennon 1988): True if completing the pass at full kick-down takes less time
        than dropping back behind the lead at abort_decel (lateral times equal, so only the longitudinal
        parts are compared). Only in the "+pedal" modes, where the driver controls the speed."""
        if self.action_dim != 2:
            return False
        p = self.params
        dv = max(-lead[3], 0.0)                          # ego faster than the lead by dv
        half = 0.5 * (lead[5] + _EGO_LENGTH)
        r = -lead[1]                                     # ego centre ahead of the lead's centre [m]
        r_back, r_pass = -(half + 2.0), half + p.return_gap
        a_b, a_f = max(p.abort_decel, 0.1), max(p.kickdown_accel, 0.1)
        # relative motion r(t) = r + dv·t − a_b·t²/2 (braking) or r + dv·t + a_f·t²/2 (kick-down)
        if r + dv * dv / (2.0 * a_b) <= r_back:
            t_back = 0.0                                 # can fall in behind it at once
        else:
            t_back = (dv + math.sqrt(dv * dv + 2.0 * a_b * (r - r_back))) / a_b
        t_pass = 0.0 if r >= r_pass else (-dv + math.sqrt(dv * dv + 2.0 * a_f * (r_pass - r))) / a_f
        return t_pass < t_back

    def _gap_accepted(self, obs: list[float], slots: list[list[float]], v: float) -> bool:
        """Passing gap acceptance (module docstring): against a visible oncoming vehicle the critical gap,
        with none in sight the sight-limited rule. Logged in ``gap_log``."""
        p = self.params
        visible = _oncoming(slots, v)
        if visible:
            gap = min(row[1] / max(-row[3], 1.0) for row in visible)
            accepted = gap >= max(self._critical_gap, p.gap_acceptance)
        else:
            gap = obs[VISIBILITY] / max(v + p.desired_speed, 1.0)
            accepted = gap >= p.gap_acceptance
        if not self.gap_log or self.gap_log[-1][2] != bool(visible) or accepted or (
                self.step_index - self.gap_log[-1][0]) * self.dt >= 1.0:
            self.gap_log.append((self.step_index, float(gap), bool(visible), bool(accepted)))
        return accepted

    def _overtake_unsafe(self, slots: list[list[float]], v: float, lead: list[float]) -> bool:
        """Time to meet the nearest visible oncoming vehicle < time to complete the overtake + safety
        margin."""
        p = self.params
        oncoming = _oncoming(slots, v)
        if not oncoming:
            return False
        t_meet = min(row[1] / max(-row[3], 1.0) for row in oncoming)
        to_pass = lead[1] + lead[5] / 2 + _EGO_LENGTH / 2 + p.return_gap
        t_complete = to_pass / max(-lead[3], 1.0) + p.lane_change_duration
        return t_meet < t_complete + p.safety_margin


# ---------------------------------------------------------------------- perception helpers (observation only)
# ``seen``: the present vehicle slots of one observation (:func:`_present`), each [present, ds, l, dv, vl, length].
_SLOT_STARTS = range(N_EGO, N_EGO + N_VEHICLE_SLOTS * SLOT_SIZE, SLOT_SIZE)


def _present(obs: list[float]) -> list[list[float]]:
    """The vehicle slots of the observation ``obs`` (as plain floats) whose presence flag is set."""
    return [row for row in (obs[i:i + SLOT_SIZE] for i in _SLOT_STARTS) if row[0] > 0.5]


def _lead(seen: list[list[float]], v: float) -> list[float] | None:
    """Nearest same-direction vehicle in the right lane (ahead or being passed), or None."""
    rows = [r for r in seen if r[3] > -v and abs(r[2]) < LANE_WIDTH / 2 and r[1] > -60.0]
    return min(rows, key=lambda r: r[1] if r[1] >= 0 else 1e3 - r[1]) if rows else None


def _oncoming(seen: list[list[float]], v: float) -> list[list[float]]:
    """Visible vehicles ahead that drive against the ego's direction."""
    return [r for r in seen if r[3] < -v - 1.0 and r[1] > 0.0]


def _invader(seen: list[list[float]], v: float, e_y: float, margin: float = 0.3) -> list[float] | None:
    """A vehicle ahead whose lateral position when the ego reaches it would overlap the ego's path.

    Only oncoming vehicles count (like the invading motorcycle); an oncoming vehicle keeping to its own lane
    is not an invader, one drifting toward the ego's lateral position is.
    """
    for r in seen:
        ds, lat, dv, vl, length = r[1], r[2], r[3], r[4], r[5]
        if ds <= -(length / 2 + _EGO_LENGTH / 2):
            continue
        closing = max(-dv, 0.1)
        t_meet = max(ds, 0.0) / closing
        l_meet = lat + vl * min(t_meet, 3.0)
        half = _EGO_WIDTH / 2 + 0.5 + margin  # ego half width + a motorcycle / car half width guess + margin
        moving_in = (lat - e_y) * vl < 0.0 or abs(lat - e_y) < half
        if moving_in and abs(l_meet - e_y) < half and dv < -v - 1.0:
            return r
    return None

def start_episode(env: Any, params: DriverParams, seed: int, exposure: int = 0) -> tuple[np.ndarray, ScriptedDriver]:
    """Reset ``env`` (a sharedenv env) for a scripted driver and return (first observation, reset driver).

    The driver gets its own arm impedance (``reset`` option ``driver_arm``), the scenario's overtake cue
    (``overtake_delay = EpisodeSpec.overtake_time``) and overtakes only when the scenario has a truck.
    """
    obs, _ = env.reset(seed=seed, options={"driver_arm": params.arm})
    base = env.unwrapped
    spec = base.episode_spec
    agent = ScriptedDriver(dataclasses.replace(params, overtake_delay=spec.overtake_time),
                           action_mode=base.action_mode, dt=base.plant_config.rates.control_dt,
                           driver_input=base.driver_input, overtake=spec.truck_enabled, exposure=exposure)
    agent.reset(seed)
    return obs, agent


def driver_events(agent: ScriptedDriver) -> list[list[Any]]:
    """The driver's tactical events as ``[t, name]`` pairs (t = step index × dt [s]), for ``log.meta``."""
    return [[round(k * agent.dt, 9), name] for k, name in agent.events]


def drive_episode(env: Any, params: DriverParams, seed: int, exposure: int = 0) -> tuple[Any, ScriptedDriver]:
    """Drive one episode of ``env`` (a sharedenv env) with a scripted driver; return (episode log, driver).

    The driver gets its own arm impedance (``reset`` option ``driver_arm``) and the scenario's overtake cue
    (``overtake_delay = EpisodeSpec.overtake_time``), and overtakes only when the scenario has a truck. The
    driver's tactical events are in ``driver.events``. ``exposure``: lane invasions met before this episode
    (:class:`ScriptedDriver`; 0, a surprise, for the driver validation; a study's event index k with
    ``StudyConfig.repeated_exposure``). Used by the studies and the driver validation alike.
    """
    obs, agent = start_episode(env, params, seed, exposure)
    base = env.unwrapped
    done = False
    while not done:
        action, _ = agent.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return base.episode_log, agent
