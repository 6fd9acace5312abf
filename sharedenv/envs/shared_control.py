"""The Gymnasium environments: ``sharedenv/Corrective-v1`` and ``sharedenv/Evasive-v1``.

This is the only module that subclasses :class:`gymnasium.Env`. It orchestrates, it holds no physics: one
``step`` runs the tactical level (``sharedenv.control.arbitration``), the operational level
(``sharedenv.control.nmpc``), the 1 kHz execution level + plant (``sharedenv.physics.steering``) and the world
(``sharedenv.world``), then builds the driver's observation (``sharedenv.observation``), the reward, the info
dict and one row of the episode log (``sharedenv.episode_log``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np

from sharedenv import observation as ob
from sharedenv.config import (
    ACTION_MODES,
    ENV_VERSION,
    NMPC_PRESETS,
    ArmParams,
    ConfigError,
    DriverInputParams,
    NmpcConfig,
    PlantConfig,
    as_config,
    to_mapping,
)
from sharedenv.control.arbitration import make_arbitration
from sharedenv.control.arbitration.base import (
    Arbitration,
    ArbitrationContext,
    ArbitrationDecision,
    checked_decision,
)
from sharedenv.control.nmpc.model import lane_local_state
from sharedenv.control.nmpc.solver import NmpcSolution, SharedSteeringNMPC
from sharedenv.envs.seeding import seed_env
from sharedenv.envs.spaces import SeededBox
from sharedenv.episode_log import MODE_CODES, EpisodeLog
from sharedenv.kpi import KpiConfig, episode_kpis
from sharedenv.physics.steering import IOMEGA, IPSI, IR, ITHETA, IVX, IVY, IX, IY, ExecutionLoop
from sharedenv.validation import check_range
from sharedenv.world.acc import Acc
from sharedenv.world.sampling import sample_episode
from sharedenv.world.scenario import ScenarioConfig, load_scenario
from sharedenv.world.world import World

__all__ = ["ENV_VERSION", "INFO_KEYS", "RewardConfig", "SharedControlEnv", "CorrectiveEnv", "EvasiveEnv"]

INFO_KEYS: tuple[str, ...] = (
    "authority", "torque_mpc", "torque_motor", "torque_driver", "steering_angle", "e_y", "ttc", "dtc", "mode",
    "nmpc_status", "nmpc_ms", "crashed", "road_departure", "off_road",
)
"""The info keys present after every reset and step (public contract; units in the README)."""

_TWO_PI = 2.0 * math.pi
_DIVERGED = 1e6
"""Largest Euclidean norm of the plant state (positions [m], speeds [m/s], angles [rad], ...) still called
healthy; decided as a squared norm (one dot product: NaN or inf fail the comparison too)."""
_DIVERGED_SQ = _DIVERGED * _DIVERGED
_HEALTHY_NORM = _DIVERGED * (1.0 - 1e-9)
"""A norm by math.hypot (error under 1 ulp) below this proves the dot product (relative rounding ≈ 1e-15 for 13
squares) below ``_DIVERGED_SQ``: the cheaper pre-test passes healthy states, the dot product decides every other
one, so the outcome is the dot product's in every case."""
_MODE_VALUES = {mode: float(code) for mode, code in MODE_CODES.items()}
"""The log's ``mode`` column value of each mode label."""


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """The driver's goal, summed per step (each term is also in ``info["reward_terms"]``).

    r = w_progress·Δs / (v_set·dt) − w_lane·d_lane² − w_effort·(T_d / T_max)² − w_offroad·off_road
        + w_overtake·[overtake completed this step] − w_crash·[crash or road departure]
    with d_lane the distance of the ego centre to the nearest lane centre [m].
    """

    w_progress: float = 0.1
    """Weight of the progress term (1 = driving at the ACC set speed) [-]."""
    w_lane: float = 0.05
    """Weight of the squared distance to the nearest lane centre [1/m²]."""
    w_effort: float = 0.01
    """Weight of the squared normalised driver torque [-]."""
    w_offroad: float = 0.5
    """Penalty per step with part of the body outside the paved lanes [-]."""
    w_overtake: float = 5.0
    """Bonus when an overtake is completed (back in the right lane ahead of the truck) [-]."""
    w_crash: float = 20.0
    """Penalty on a crash or a road departure (the episode terminates) [-]."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_range(self, f.name, 0.0, 1e4)


def _e_y_rate(vx: float, vy: float, e_psi: float) -> float:
    """ė_y = v_x·sin e_ψ + v_y·cos e_ψ [m/s], eq. (7)."""
    return vx * math.sin(e_psi) + vy * math.cos(e_psi)


def _validated_action(action: Any, n: int) -> list[float]:
    """The ``n`` action components (1: steering; 2: steering, pedal); ValueError for NaN/inf, a wrong shape
    (``(n,)``, or ``(1, n)`` for the pedal modes) or a non-numeric dtype."""
    if type(action) is np.ndarray and action.shape == (n,) and action.dtype.kind == "f":
        values = action.tolist()
    else:
        arr = np.asarray(action)
        if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
            raise ValueError(f"action {action!r}: expected a float array of shape ({n},), got dtype {arr.dtype}")
        batch_of_one = n > 1 and arr.ndim == 2 and arr.shape[0] == 1
        if arr.size != n or (arr.ndim > 1 and not batch_of_one):
            what = " (steering, pedal)" if n == 2 else ""
            raise ValueError(f"action {action!r}: expected shape ({n},){what}, got shape {arr.shape}")
        values = [float(v) for v in arr.reshape(-1)]
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"action = {tuple(values) if n > 1 else values[0]!r}: expected finite numbers in [-1, 1]")
    return values


class SharedControlEnv(gym.Env[np.ndarray, np.ndarray]):
    """Haptic shared steering: a driver (the agent) and an automation steer the same car.

    ## Description
    The agent is the *driver*: every 50 ms it commands a steering-wheel torque or an intended wheel angle. The
    automation runs inside ``step``: the arbitration sets the haptic authority λ (and, evasive, the NMPC's
    per-stage lateral bounds, eq. 20-21), the NMPC computes the steering torque reference T_mpc (eq. 13-19), and
    a 1 kHz PID loop drives the EPS motor into the steering column of a nonlinear single-track vehicle
    (eq. 1-12). ACC controls the speed. Paper: Marcano et al., "Validation of critical maneuvers based on
    shared control".

    ## Action Space
    ``Box(-1, 1, (1,), float32)``. "torque" mode: driver torque a·10 N·m (+ left). "angle" mode: intended
    steering-wheel angle a·1.5 rad for the driver's arm impedance T_d = K_arm(θ* − θ) − B_arm·ω (1 kHz).
    "torque+pedal" / "angle+pedal": ``Box(-1, 1, (2,), float32)``, the same steering plus the longitudinal pedal p
    (0: the ACC drives; > 0 accelerator, max(a_ACC, p·3 m/s²); < 0 brake, p·8 m/s²; ``info["pedal"]``).
    Out-of-range actions are clipped to [-1, 1] and flagged (``info["action_clipped"]``); NaN/inf or a wrong
    shape raise ValueError and leave the env unchanged.

    ## Observation Space
    28 float32: the driver's perception, see :mod:`sharedenv.observation` (ego lane position, heading, yaw
    rate, speed, wheel angle and rate, torque felt, curvature ahead, visibility, 3 vehicle slots within the
    visibility distance).

    ## Rewards
    :class:`RewardConfig` (progress, lane keeping, effort, off-road, overtake bonus, crash penalty).

    ## Starting State
    Ego on the right-lane centre at the scenario's speed; traffic and event timing sampled from the seed.

    ## Episode End
    terminated: crash or road departure. truncated: the scenario's duration is reached.

    ## Arguments
    ``arbitration`` (variant name or object; default ``fuzzy`` / ``rules``), ``action_mode`` ("torque" |
    "angle"), ``scenario`` (name, path, mapping of overrides or ScenarioConfig), ``render_mode``,
    ``plant`` (PlantConfig), ``nmpc`` (NmpcConfig or preset name), ``nmpc_solver`` ("rti" | "converged"),
    ``nmpc_backend`` ("auto" | "compiled" | "casadi"), ``reward`` (RewardConfig or mapping), ``kpi``
    (KpiConfig), ``driver_input`` (DriverInputParams), ``measure_time`` (bool, default False: wall-clock solve
    times are not reproducible, so ``info["nmpc_ms"]`` and the log's ``nmpc_ms`` are 0.0 unless this is True;
    studies turn it on and keep the figures out of kpis.json).

    ## Version History
    - v0: initial release.
    - v1: "+pedal" action modes; the ACC's kick-down rule ``acc.kickdown`` (default "auto"); the corridor switch
      ``automation.corridor``; oncoming meetings alongside the truck (``oncoming.alongside_share``) in the
      default corrective schedule.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    CORRIDOR_MARGIN: ClassVar[float] = 0.3
    """Lateral clearance kept to a vehicle being passed by the NMPC's lower e_y bound [m]."""
    use_case: ClassVar[str] = "corrective"
    default_arbitration: ClassVar[str] = "fuzzy"

    def __init__(self, arbitration: str | Arbitration | None = None, action_mode: str = "angle",
                 scenario: str | Mapping[str, Any] | ScenarioConfig | None = None,
                 render_mode: str | None = None, *, plant: PlantConfig | None = None,
                 nmpc: NmpcConfig | str | None = None, nmpc_solver: str = "rti", nmpc_backend: str = "auto",
                 reward: RewardConfig | Mapping[str, Any] | None = None, kpi: KpiConfig | None = None,
                 driver_input: DriverInputParams | None = None, measure_time: bool = False) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode = {action_mode!r}; allowed one of {ACTION_MODES}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}; allowed one of {self.metadata['render_modes']}"
                             " or None")
        self.action_mode = action_mode
        self.render_mode = render_mode
        if not isinstance(measure_time, bool):
            raise ConfigError(f"measure_time = {measure_time!r}: expected True or False")
        self.measure_time = measure_time
        if isinstance(scenario, Mapping):
            self.scenario_config = load_scenario(self.use_case, overrides=scenario)
        else:
            self.scenario_config = load_scenario(scenario if scenario is not None else self.use_case)
        if self.scenario_config.use_case != self.use_case:
            raise ConfigError(f"scenario {self.scenario_config.name!r} is a {self.scenario_config.use_case!r} "
                              f"scenario; this env ({type(self).__name__}) needs use_case {self.use_case!r}")
        self.plant_config = as_config(PlantConfig, plant, "plant")
        self._base_arm = self.plant_config.arm
        if isinstance(nmpc, str):
            if nmpc not in NMPC_PRESETS:
                raise ValueError(f"nmpc = {nmpc!r}; allowed one of {sorted(NMPC_PRESETS)} or an NmpcConfig")
            nmpc = NMPC_PRESETS[nmpc]
        self.nmpc_config = as_config(NmpcConfig, nmpc if nmpc is not None else NMPC_PRESETS[self.use_case], "nmpc")
        if abs(self.nmpc_config.Ts - self.plant_config.rates.control_dt) > 1e-12:
            raise ConfigError(f"NmpcConfig.Ts = {self.nmpc_config.Ts} must equal RateParams.control_dt = "
                              f"{self.plant_config.rates.control_dt} (one NMPC solve per env step)")
        self.reward_config = as_config(RewardConfig, reward, "reward")
        self.kpi_config = as_config(KpiConfig, kpi, "kpi")
        self.driver_input = as_config(DriverInputParams, driver_input, "driver_input")
        # action a ∈ [-1, 1] -> the execution level's driver input: torque [N·m] (mode 0) or angle θ* [rad] (1);
        # the "+pedal" modes add the longitudinal pedal (ACC override, sharedenv.world.acc.Acc)
        self._pedal_mode = action_mode.endswith("+pedal")
        steer_mode = action_mode.removesuffix("+pedal")
        self._input_mode = 0 if steer_mode == "torque" else 1
        self._input_scale = (self.driver_input.torque_max if steer_mode == "torque"
                             else self.driver_input.angle_max)
        self.acc = Acc(self.scenario_config.acc, pedal_mode=self._pedal_mode,
                       pedal_accel_max=self.driver_input.pedal_accel_max,
                       pedal_decel_max=self.driver_input.pedal_decel_max)
        self._corridor = self.scenario_config.automation.corridor
        self.arbitration_spec = arbitration if arbitration is not None else self.default_arbitration
        self.arbitration = make_arbitration(self.arbitration_spec, self.use_case, self.nmpc_config.N)
        self._uses_predictions = bool(getattr(self.arbitration, "uses_predictions", True))
        self._user_arbitration = not isinstance(self.arbitration_spec, str)   # its decisions are validated
        self._uses_ego_prediction = bool(getattr(self.arbitration, "uses_ego_prediction", False))
        self._constant_decision = bool(getattr(self.arbitration, "constant_decision", False))
        self._decision: ArbitrationDecision | None = None    # the episode's decision of a constant_decision
        self.arbitration_name = (self.arbitration_spec if isinstance(self.arbitration_spec, str)
                                 else type(self.arbitration_spec).__name__)
        self.nmpc = SharedSteeringNMPC(self.nmpc_config, self.plant_config.vehicle, self.plant_config.steering,
                                       solver=nmpc_solver, backend=nmpc_backend)
        self.plant = ExecutionLoop(self.plant_config)
        self.action_space = SeededBox(-1.0, 1.0, shape=(2 if self._pedal_mode else 1,), dtype=np.float32)
        low, high = ob.observation_bounds()
        self.observation_space = SeededBox(low, high, dtype=np.float32)
        # the ego part is clamped here, the vehicle slots by the world (World.perception)
        self._ego_bounds = (low[:ob.N_EGO].astype(np.float64), high[:ob.N_EGO].astype(np.float64))
        self._slot_bounds = (low[ob.N_EGO:].astype(np.float64).reshape(ob.N_VEHICLE_SLOTS, ob.SLOT_SIZE),
                             high[ob.N_EGO:].astype(np.float64).reshape(ob.N_VEHICLE_SLOTS, ob.SLOT_SIZE))
        self._dt = self.plant_config.rates.control_dt
        n = self._horizon = self.nmpc_config.N
        self._authority_max = self.nmpc_config.authority_max
        self._stage_times = np.arange(n + 1) * self._dt
        self._renderer: Any = None
        self._upper_cache: tuple[Any, float] = (None, 0.0)
        self.world: World | None = None
        self._arm_meta: tuple[ArmParams, dict[str, Any]] | None = None
        self.episode_log = EpisodeLog()
        self._started = False
        self._stage_curvature: np.ndarray | None = None

    # ------------------------------------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` fixes the sampled event, the spaces' RNGs and so the whole episode.

        ``options={"driver_arm": ArmParams(...)}`` sets the driver's arm impedance (the "angle" action mode's
        K_arm, B_arm, torque limit) for this episode, e.g. per driver of a population (without it: the
        constructor's). The arm and the NMPC backend are recorded in the log's meta.
        """
        if isinstance(seed, bool):      # Gymnasium would take True as seed 1
            raise ValueError(f"reset: seed = {seed!r}: expected an integer ≥ 0 or None")
        super().reset()
        seed_env(self, seed)    # Gymnasium's seeding: the same generator, without numpy's seeding machinery
        options = dict(options or {})
        arm = options.pop("driver_arm", None)
        if options:
            raise ValueError(f"reset: unknown option(s) {sorted(options)}; allowed: 'driver_arm' (ArmParams)")
        if arm is not None and not isinstance(arm, ArmParams):
            raise TypeError(f"reset option driver_arm = {arm!r}: expected sharedenv.config.ArmParams")
        arm = arm if arm is not None else self._base_arm      # an option applies to this episode only
        if arm is not self.plant_config.arm and arm != self.plant_config.arm:
            self.plant_config = dataclasses.replace(self.plant_config, arm=arm)
            self.plant = ExecutionLoop(self.plant_config)
        if seed is not None:
            self.action_space.seed(seed)
            self.observation_space.seed(seed)
        cfg = self.scenario_config
        veh = self.plant_config.vehicle
        self.episode_spec = spec = sample_episode(cfg, self.np_random, ego_length=veh.length)
        if self.world is None:
            self.world = World(cfg, spec, ego_length=veh.length, ego_width=veh.width,
                               perception_bounds=self._slot_bounds)
        else:
            self.world.reset(spec)
        road = self.world.road
        x, y, heading = road.to_world(spec.ego_s0, 0.0)
        self.plant.reset(x, y, heading, spec.ego_speed0)
        self.nmpc.reset()
        self.arbitration.reset()
        self._t = 0.0
        self._s, self._e_y, self._e_psi = spec.ego_s0, 0.0, 0.0
        self._torque_mpc = 0.0
        self._torque_motor = 0.0
        self._torque_driver = 0.0
        self._authority, self._mode = 0.0, "assist"
        self._prediction: np.ndarray | None = None
        self._overtaking = False
        self._return = 0.0
        self.episode_log = EpisodeLog(meta={
            "env": f"sharedenv/{type(self).__name__.removesuffix('Env')}-{ENV_VERSION}",
            "use_case": self.use_case, "scenario": cfg.name, "arbitration": self.arbitration_name,
            "action_mode": self.action_mode, "seed": seed, "spec": spec.to_dict(),
            "driver_arm": self._arm_mapping(), "nmpc_backend": self.nmpc.backend,
        })
        # per-episode constants of the step (the same expressions the step evaluated each time)
        self._t_last = spec.duration - 1e-9
        pieces = road.pieces
        self._one_curvature = one = pieces[0][2] if len(pieces) == 1 else None   # a one-piece road: its curvature
        stages = self._stage_curvature       # and then the NMPC stages' (the values of road.curvature_profile),
        if one is None:                      # read-only, built again only for another value (its sign of zero too)
            self._stage_curvature = None
        elif stages is None or stages[0] != one or math.copysign(1.0, stages[0]) != math.copysign(1.0, one):
            self._stage_curvature = np.full(self._horizon + 1, one)
            self._stage_curvature.flags.writeable = False
        self._visibility = spec.visibility
        self._set_speed = spec.acc_set_speed
        self._progress_scale = spec.acc_set_speed * self._dt
        self._effort_scale = self.plant_config.arm.torque_max
        self._started = True
        st = self.plant.state.tolist()
        if self._constant_decision:
            self._decision = self._checked(self.arbitration.decide(self._context(0.0, 0.0, st[IVX])))
        info = self._info(self._mode, -1, 0.0, False, st)
        if self.render_mode == "human":
            self.render()
        return self._observation(st), info

    def _arm_mapping(self) -> dict[str, Any]:
        """The episode's arm impedance for the log meta (a fresh dict; converted once per arm)."""
        arm = self.plant_config.arm
        cached = self._arm_meta
        if cached is None or cached[0] is not arm:
            cached = self._arm_meta = (arm, to_mapping(arm))
        return dict(cached[1])

    # ------------------------------------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance 50 ms: arbitration → NMPC → 50 × 1 ms of PID + EPS + column + vehicle → traffic."""
        begin = self._step_begin(action)
        problem = begin[-1]
        op = self._operational(begin, self.nmpc.solve(*problem) if problem is not None else None)
        return self._step_end(begin, op, self.plant.advance(*self._plant_inputs(begin, op)))

    # The phases of one step, also called by sharedenv.envs.vector (which solves the NMPC problems and advances
    # the plants of all its envs in one call each, between the phases): begin (action, tactical level, the NMPC
    # problem or None), operational (the solution applied), plant inputs, end (world, reward, info, log).
    def _step_begin(self, action: Any) -> tuple[Any, ...]:
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._pedal_mode:
            a, pedal = _validated_action(action, 2)
            clipped = a < -1.0 or a > 1.0 or pedal < -1.0 or pedal > 1.0
            pedal = min(max(pedal, -1.0), 1.0)
        else:
            (a,) = _validated_action(action, 1)
            clipped = a < -1.0 or a > 1.0
            pedal = 0.0
        if clipped:
            a = min(max(a, -1.0), 1.0)
        world = self.world
        assert world is not None
        st = self.plant.state.tolist()
        vx, vy = st[IVX], st[IVY]
        e_y, e_psi = self._e_y, self._e_psi

        # tactical level
        decision = self._decision
        if decision is None:
            decision = self._checked(self.arbitration.decide(self._context(e_y, _e_y_rate(vx, vy, e_psi), vx)))
        lam = decision.authority            # a float ≥ 0 (ArbitrationDecision converts and checks it)
        if self._authority_max < lam:       # min(λ, λ_max): a user λ above the max is clipped
            lam = self._authority_max

        # operational level (skipped when there is nothing to command)
        t_start = self._torque_mpc
        problem = None
        if lam > 0.0 or t_start != 0.0:
            x0 = lane_local_state(e_y, e_psi, vx, vy, st[IR], st[ITHETA], st[IOMEGA], t_start)
            curvature = self._stage_curvature
            if curvature is None:
                curvature = world.road.curvature_profile(self._s + vx * self._stage_times)
            problem = (x0, lam, decision.ey_upper, self._corridor_lower(decision.ey_lower, vx), curvature)
        return a, pedal, clipped, decision, lam, t_start, vx, problem

    def _operational(self, begin: tuple[Any, ...], sol: NmpcSolution | None) -> tuple[float, int, float, float]:
        """(T_end, NMPC status, solve time [ms], execution bound) of the step's solution (None: no solve)."""
        if sol is None:
            self._prediction = None
            return 0.0, -1, 0.0, begin[4]
        self._prediction = sol.predicted
        return sol.torque, sol.status, sol.solve_ms if self.measure_time else 0.0, sol.execution_bound

    def _plant_inputs(self, begin: tuple[Any, ...], op: tuple[float, int, float, float]
                      ) -> tuple[float, float, float, float, int, float]:
        """The arguments of :meth:`ExecutionLoop.advance` for this step."""
        a, pedal, _, _, _, t_start, vx, _ = begin
        world = self.world
        assert world is not None
        # the ACC to the world's lead (lateral-overlap rule), its kick-down rule and the driver's pedal (0 in the 1-D
        # modes): sharedenv.world.acc.Acc
        ax = self.acc.acceleration(vx, self._set_speed, world.lead_gap, world.lead_speed, self._e_y,
                                   world.road.lane_width, pedal)
        return t_start, op[0], op[3], a * self._input_scale, self._input_mode, ax

    def _step_end(self, begin: tuple[Any, ...], op: tuple[float, int, float, float],
                  plant_out: tuple[float, float, float]) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a, pedal, clipped, decision, lam, t_start, _, _ = begin
        t_end, status, solve_ms, _ = op
        tm, td, _tsat = plant_out
        mode = decision.mode
        state = self.plant.state
        st = state.tolist()
        if not (math.hypot(*st) < _HEALTHY_NORM or state.dot(state) < _DIVERGED_SQ):   # NaN, inf or divergence
            return self._numerical_failure(mode, status, solve_ms, clipped)
        world = self.world
        assert world is not None
        dt = self._dt
        self._torque_mpc, self._torque_motor, self._torque_driver = t_end, tm, td
        self._authority, self._mode = lam, mode

        # world
        s, l, lane_heading = world.road.to_road(st[IX], st[IY])
        e_psi_new = (st[IPSI] - lane_heading + math.pi) % _TWO_PI - math.pi
        world.step(dt, s, l, st[IVX], e_psi_new)
        ds = s - self._s
        self._s, self._e_y, self._e_psi = s, l, e_psi_new
        self._t += dt

        terminated = world.crashed or world.road_departure      # bools
        truncated = (not terminated) and self._t >= self._t_last
        reward, terms = self._reward(ds, td, terminated)
        self._return += reward
        info = self._info(mode, status, solve_ms, clipped, st)
        info["reward_terms"] = terms
        info["pedal"] = pedal
        self._log_row(a, pedal, reward, lam, decision, t_start, t_end, status, solve_ms, st)
        if terminated or truncated:
            info["kpis"] = self.episode_summary()
            self._started = False
        if self.render_mode == "human":
            self.render()
        return self._observation(st), reward, terminated, truncated, info

    def _numerical_failure(self, mode: str, status: int, solve_ms: float,
                           clipped: bool) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """End the episode on a non-finite or diverged plant state: its own terminal status, never a crash.

        The step's state is discarded (the observation, info values and log stop at the last finite step);
        ``info["numerical_failure"]`` and the log's ``meta["numerical_failure"]`` carry the message, and the
        episode's KPIs say ``diverged=True`` with ``crashed=False``.
        """
        message = (f"numerical failure at t = {self._t + self._dt:.3f} s: the plant state is not finite or its norm "
                   f"exceeds {_DIVERGED:g} (plant parameters outside their physical range?)")
        self.episode_log.meta["numerical_failure"] = message
        st = self.plant.state.tolist()
        info = self._info(mode, status, solve_ms, clipped, st)
        info.update(reward_terms={}, pedal=0.0, numerical_failure=message, kpis=self.episode_summary())
        self._started = False
        return self._observation(st), 0.0, True, False, info

    # ------------------------------------------------------------------------------------------------ parts
    def arbitration_context(self) -> ArbitrationContext:
        """The context the arbitration reads at the next ``step``: what the automation senses now."""
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before arbitration_context()")
        st = self.plant.state.tolist()
        vx = st[IVX]
        return self._context(self._e_y, _e_y_rate(vx, st[IVY], self._e_psi), vx)

    def _context(self, e_y: float, e_y_rate: float, vx: float) -> ArbitrationContext:
        world = self.world
        assert world is not None
        dtc_onc, rel = world.sensed_oncoming()
        n = self._horizon
        moto = world.motorcycle_prediction(n, self._dt) if self._uses_predictions else None
        others = (moto,) if moto is not None else ()
        pred = None     # only rules that compare predictions need the ego's (skip the work otherwise)
        if others or self._uses_ego_prediction:
            pred = np.empty((n + 1, 2))
            if self._prediction is not None:
                pred[:, 0] = self._s + self._prediction[:, 0]
                pred[:, 1] = self._prediction[:, 6]
            else:     # no NMPC plan this step: constant-velocity prediction
                pred[:, 0] = self._s + vx * self._stage_times
                pred[:, 1] = e_y + e_y_rate * self._stage_times
        return ArbitrationContext.of_floats(self._t, e_y, e_y_rate, dtc_onc, rel, self._torque_driver, pred, others, n)

    def _checked(self, decision: ArbitrationDecision) -> ArbitrationDecision:
        """A user arbitration's decision validated (sharedenv.control.arbitration.base.checked_decision)."""
        return checked_decision(decision, self._horizon) if self._user_arbitration else decision

    def _corridor_lower(self, ey_lower: np.ndarray, vx: float) -> np.ndarray:
        """Raise the NMPC's lower e_y bound at the stages where the ego, already clear of the truck's lane, is
        predicted alongside it: the lane-centre reference must never steer the car into a vehicle it is passing.
        A safety layer of the operational level (beyond the paper), switched by ``AutomationConfig.corridor``.
        It shapes the NMPC's solution, so it acts only while the automation acts (λ > 0 or a torque still
        ramping down): in practice a part of the shared-control condition, not of the manual baseline."""
        world = self.world
        assert world is not None
        truck = world.truck
        if truck is None or not self._corridor:
            return ey_lower
        veh = self.plant_config.vehicle
        floor = truck.l + 0.5 * (truck.width + veh.width) + self.CORRIDOR_MARGIN
        if self._e_y < floor - self.CORRIDOR_MARGIN:      # behind it / in its lane: following, not passing
            return ey_lower
        ts = self._stage_times
        ego_s = self._s + (self._prediction[:, 0] if self._prediction is not None else vx * ts)
        overlap = np.abs(ego_s - (truck.s + truck.v_s * ts)) < 0.5 * (veh.length + truck.length) + 2.0
        if not overlap.any():
            return ey_lower
        out = np.array(ey_lower, dtype=np.float64)
        out[overlap] = np.maximum(out[overlap], floor)
        return out

    def _observation(self, st: list[float]) -> np.ndarray:
        """The observation (sharedenv.observation) clamped to the observation space; ``st`` = the plant state."""
        world = self.world
        assert world is not None
        one = self._one_curvature
        if one is None:
            road, s = world.road, self._s
            near, far = road.curvature(s + ob.NEAR_PREVIEW), road.curvature(s + ob.FAR_PREVIEW)
        else:
            near = far = one
        low, high = self._ego_bounds        # the perceived vehicles come clamped by the world
        return ob.assemble(self._e_y, self._e_psi, st[IR], st[IVX], st[ITHETA], st[IOMEGA], self._torque_motor, near,
                           far, self._visibility, world.perception_flat, low, high)

    def _reward(self, ds: float, torque_driver: float, terminated: bool) -> tuple[float, dict[str, float]]:
        world = self.world
        assert world is not None
        rc = self.reward_config
        lw = world.road.lane_width
        e_y = self._e_y
        d_right, d_left = abs(e_y), abs(e_y - lw)
        d_lane = d_left if d_left < d_right else d_right      # min(d_right, d_left)
        completed = 0.0
        if e_y > 0.5 * lw:
            self._overtaking = True
        elif self._overtaking and world.truck is not None and self._s > world.truck.s:
            self._overtaking = False
            completed = 1.0
        elif self._overtaking and e_y < 0.25 * lw:
            self._overtaking = False     # aborted: back behind the truck
        terms = {
            "progress": rc.w_progress * ds / self._progress_scale,
            "lane": -rc.w_lane * d_lane * d_lane,
            "effort": -rc.w_effort * (torque_driver / self._effort_scale) ** 2,
            "off_road": -rc.w_offroad * (1.0 if world.off_road else 0.0),
            "overtake": rc.w_overtake * completed,
            "crash": -rc.w_crash * (1.0 if terminated else 0.0),
        }
        return sum(terms.values()), terms         # a float: every term is one

    def _info(self, mode: str, status: int, solve_ms: float, clipped: bool, st: list[float]) -> dict[str, Any]:
        """The info keys of every reset and step (``st`` = the plant state); the world's flags are bools."""
        world = self.world
        assert world is not None
        return {
            "authority": self._authority, "torque_mpc": self._torque_mpc, "torque_motor": self._torque_motor,
            "torque_driver": self._torque_driver, "steering_angle": st[ITHETA], "e_y": self._e_y,
            "ttc": world.ttc, "dtc": world.dtc, "mode": mode, "nmpc_status": status, "nmpc_ms": solve_ms,
            "crashed": world.crashed, "road_departure": world.road_departure, "off_road": world.off_road,
            "action_clipped": clipped, "t": self._t,
        }

    def _log_row(self, a: float, pedal: float, reward: float, lam: float, decision: ArbitrationDecision,
                 t_start: float, t_end: float, status: int, solve_ms: float, st: list[float]) -> None:
        w = self.world
        assert w is not None
        upper, upper_min = self._upper_cache       # min(upper) cached while the arbitration returns the same
        if decision.ey_upper is not upper:          # (shared, read-only) bound array
            upper = decision.ey_upper
            self._upper_cache = (upper, upper_min := float(upper.min()))
        # LOG_COLUMNS order: the ego's part, World.LOG_FIELDS, then the driver's action (steering, pedal) and the reward
        self.episode_log.append_values((
            self._t, self._s, self._e_y, self._e_psi, st[IVX], st[IVY], st[IR], st[ITHETA], st[IOMEGA], lam, t_end,
            (t_end - t_start) / self._dt, self._torque_motor, self._torque_driver, _MODE_VALUES[decision.mode],
            upper_min, float(status), solve_ms, *w.log_values(), a, pedal, reward))

    def episode_summary(self) -> dict[str, Any]:
        """The episode's KPIs (sharedenv.kpi) plus ``r`` (return) and ``l`` (length); ``info["kpis"]`` at the end."""
        kpis = episode_kpis(self.episode_log, self.use_case, self.kpi_config).as_dict()
        return {"r": self._return, "l": len(self.episode_log), **kpis}

    # ------------------------------------------------------------------------------------------------ render
    def render(self) -> np.ndarray | None:
        """Draw the scene with overlays (λ, torques, TTC/DTC, mode, visibility); "rgb_array" returns HxWx3."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self.world is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        from sharedenv.envs.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.world.road, self.render_mode)
        return self._renderer.render(*self.view_state())

    def view_state(self) -> tuple[World, tuple[float, float, float], dict[str, Any]]:
        """What a view draws: the world, the ego's pose (x [m], y [m], heading [rad]) and the overlay values
        (authority, torques [N·m], TTC [s], DTC [m], mode, speed [m/s], visibility [m], t [s])."""
        if self.world is None:
            raise gym.error.ResetNeeded("call reset() before view_state()")
        st = self.plant.state
        overlay = {
            "authority": self._authority, "torque_mpc": self._torque_mpc,
            "torque_motor": self._torque_motor, "torque_driver": self._torque_driver,
            "ttc": self.world.ttc, "dtc": self.world.dtc, "mode": self._mode,
            "speed": float(st[IVX]), "visibility": self.episode_spec.visibility, "t": self._t,
        }
        return self.world, (float(st[IX]), float(st[IY]), float(st[IPSI])), overlay

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------------------------------ pickle
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None      # a pygame window does not pickle; it is reopened on the next render
        return state


class CorrectiveEnv(SharedControlEnv):
    """Corrective maneuver (paper Sec. IV.A): overtaking a slow truck in fog while oncoming cars appear.

    Default arbitration ``fuzzy`` (three inputs e_y, ė_y, DTC to the oncoming car; λ ≤ 8 N·m); NMPC preset
    ``corrective`` (Table 1). See :class:`SharedControlEnv` for spaces, reward and episode end.
    """

    use_case = "corrective"
    default_arbitration = "fuzzy"


class EvasiveEnv(SharedControlEnv):
    """Evasive maneuver (paper Sec. IV.B): a motorcycle from the oncoming lane invades the ego lane.

    Default arbitration ``rules`` (eq. 20-21: e_ymax(k) and λ ∈ {3, 12} N·m from the predicted distance to
    the motorcycle); NMPC preset ``evasive`` (Table 1). See :class:`SharedControlEnv`.
    """

    use_case = "evasive"
    default_arbitration = "rules"

