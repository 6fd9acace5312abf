"""Learned arbitration envs: the agent is the automation's tactical level; the driver is part of the env.

``sharedenv/CorrectiveArbitration-v0`` and ``sharedenv/EvasiveArbitration-v0`` wrap the shared-control env
(:class:`~sharedenv.envs.shared_control.SharedControlEnv`, whose ``step`` runs unchanged) with a
:class:`~sharedenv.control.arbitration.learned.LearnedArbitration` as its arbitration. Every 50 ms the agent's
normalised action becomes λ (evasive: and the upper lateral bound e_ymax) through the same hard limits the
learned arbitration obeys in a study (:class:`~sharedenv.control.arbitration.learned.LearnedLimits`); the
driver of each episode is drawn from a population with the env's seed (a :class:`DriverSource`; the registered
envs use :class:`sharedenv.drivers.arbitration.PopulationDrivers`), then drives the car as in a study.

Observation: the learned arbitration's features (``LearnedArbitration.observe``): what the automation senses
(its sensor range, not the driver's visibility), the driver torque, its previous commands and the NMPC's
prediction summary. Reward: :class:`ArbitrationReward`, from the KPIs (``sharedenv.kpi``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sharedenv.config import USE_CASES, from_mapping, load_toml
from sharedenv.control.arbitration.base import ArbitrationContext
from sharedenv.control.arbitration.learned import (
    FEATURE_CLIP,
    FEATURES,
    LearnedArbitration,
    LearnedLimits,
    action_size,
    default_limits,
)
from sharedenv.envs.seeding import seed_env
from sharedenv.envs.shared_control import CorrectiveEnv, EvasiveEnv, SharedControlEnv
from sharedenv.envs.spaces import SeededBox
from sharedenv.episode_log import EpisodeLog
from sharedenv.kpi import KpiConfig, episode_kpis
from sharedenv.validation import check_range

__all__ = ["ARBITRATION_ENV_VERSION", "ArbitrationReward", "DriverSource", "ArbitrationEnv", "load_reward"]

ARBITRATION_ENV_VERSION = "v0"
"""Version suffix of the registered arbitration env ids."""

_ENVS: dict[str, type[SharedControlEnv]] = {"corrective": CorrectiveEnv, "evasive": EvasiveEnv}


@dataclasses.dataclass(frozen=True)
class ArbitrationReward:
    """The tactical level's reward, from the KPIs (``sharedenv.kpi``; thresholds from :class:`KpiConfig`).

    Per 50 ms step (rates [1/s] times dt):
        − w_ttc_margin·max(0, 1 − TTC/ttc_margin)          TTC margin (TTC = inf: 0)
        − w_deviation·[e_y < −off-road threshold or body off the pavement]
        − w_conflict·[driver and motor torque opposite, both > conflict_torque]
        − w_effort·(T_d / 10 N·m)²                          driver effort (its mean is the squared RMS KPI)
        − w_authority·λ/λ_max                               authority used
    At the episode end, from the episode's events (overlapping counts, Tables 3-4):
        − w_crash·max(crashes, crashed) − w_near_miss·near misses − w_off_road·off-roads
    """

    w_crash: float = 50.0
    """Per crash (an event's, or any crash / road departure of the episode) [-]."""
    w_near_miss: float = 10.0
    """Per near-miss event [-]."""
    w_off_road: float = 5.0
    """Per off-road event (lateral deviation above the use case's threshold) [-]."""
    w_ttc_margin: float = 1.0
    """Rate of the TTC-margin penalty [1/s]."""
    ttc_margin: float = 3.0
    """TTC below which the margin penalty grows linearly [s]."""
    w_deviation: float = 0.5
    """Rate of the penalty while beyond the off-road threshold or off the pavement [1/s]."""
    w_conflict: float = 0.2
    """Rate of the driver-automation conflict penalty [1/s]."""
    w_effort: float = 0.2
    """Rate of the squared normalised driver torque [1/s]."""
    w_authority: float = 0.05
    """Rate of the normalised authority λ/λ_max [1/s]."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_range(self, f.name, 0.0, 1e4)
        check_range(self, "ttc_margin", 0.0, 60.0, low_open=True)


def load_reward(reward: ArbitrationReward | Mapping[str, Any] | str | Path | None) -> ArbitrationReward:
    """An :class:`ArbitrationReward` from itself, a mapping of weights, a TOML path, or None (defaults)."""
    if reward is None:
        return ArbitrationReward()
    if isinstance(reward, ArbitrationReward):
        return reward
    if isinstance(reward, Mapping):
        return from_mapping(ArbitrationReward, reward, where="ArbitrationReward")
    return load_toml(ArbitrationReward, reward)


class _Predictor(Protocol):
    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]: ...


class DriverSource(Protocol):
    """Where the env's drivers come from (e.g. a population)."""

    @property
    def names(self) -> tuple[str, ...]:
        """The drivers' names (the env draws an index per episode)."""
        ...

    def start(self, index: int, env: SharedControlEnv, seed: int, exposure: int) -> tuple[np.ndarray, _Predictor]:
        """Reset ``env`` for driver ``index`` with ``seed``; return its first observation and the driver."""
        ...

    def finish(self, driver: _Predictor, log: EpisodeLog) -> None:
        """Annotate the finished episode's log (e.g. the driver's tactical events, which the KPIs read)."""
        ...


class ArbitrationEnv(gym.Env[np.ndarray, np.ndarray]):
    """The tactical level as a Gymnasium env (module docstring).

    Args:
        use_case: "corrective" or "evasive".
        drivers: the population (:class:`DriverSource`).
        action_mode: the drivers' action mode in the inner env (default "angle+pedal", as in studies).
        scenario: the inner env's scenario (name, path, overrides or ScenarioConfig).
        reward: :class:`ArbitrationReward`, a mapping of its weights or a TOML path.
        limits: :class:`LearnedLimits` (default: the use case's).
        kpi: KPI thresholds of the reward and of ``info["kpis"]``.
        max_exposure: the driver's prior exposure is drawn uniformly from 0..max_exposure per episode (a
            study's repeated exposure gives episode k exposure k).
        nmpc_backend: the inner env's NMPC backend.

    ``reset(seed=s)`` draws the driver, its exposure and the inner episode's seed from the env's RNG;
    ``info["driver"]``, ``info["inner_seed"]`` name them. ``context`` is the
    :class:`~sharedenv.control.arbitration.base.ArbitrationContext` the current observation was computed from
    (what a hand-written variant would decide from at the next step, e.g. a teacher's label). The action space
    is ``Box(-1, 1, (n,))``, n = 1 (corrective: λ) or 2 (evasive: λ, e_ymax); out-of-range values are clipped by
    the limits.
    """

    metadata = {"render_modes": []}

    def __init__(self, use_case: str, drivers: DriverSource, action_mode: str = "angle+pedal",
                 scenario: Any = None, reward: ArbitrationReward | Mapping[str, Any] | str | Path | None = None,
                 limits: LearnedLimits | None = None, kpi: KpiConfig | None = None, max_exposure: int = 7,
                 nmpc_backend: str = "auto") -> None:
        if use_case not in USE_CASES:
            raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")
        if not drivers.names:
            raise ValueError("ArbitrationEnv: the driver source has no drivers")
        if isinstance(max_exposure, bool) or not isinstance(max_exposure, int) or not 0 <= max_exposure <= 1000:
            raise ValueError(f"max_exposure = {max_exposure!r}; allowed an integer in [0, 1000]")
        self.use_case = use_case
        self.drivers = drivers
        self.max_exposure = max_exposure
        self.reward_config = load_reward(reward)
        self.kpi_config = kpi if kpi is not None else KpiConfig()
        self.limits = limits if limits is not None else default_limits(use_case)
        self.arbitration = LearnedArbitration(use_case, None, self.limits, name="agent")
        self.env = _ENVS[use_case](arbitration=self.arbitration, action_mode=action_mode, scenario=scenario,
                                   kpi=self.kpi_config, nmpc_backend=nmpc_backend)
        self.action_space: spaces.Box = SeededBox(-1.0, 1.0, shape=(action_size(self.limits),), dtype=np.float32)
        self.observation_space = SeededBox(-FEATURE_CLIP, FEATURE_CLIP, shape=(len(FEATURES),), dtype=np.float32)
        self._driver: _Predictor | None = None
        self._driver_obs: np.ndarray | None = None
        self.context: ArbitrationContext | None = None
        self._dt = self.env.plant_config.rates.control_dt

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset()
        seed_env(self, seed)    # Gymnasium's seeding: the same generator, without numpy's seeding machinery
        if options:
            raise ValueError(f"reset: unknown option(s) {sorted(options)}; this env takes none")
        if seed is not None:
            self.action_space.seed(seed)
            self.observation_space.seed(seed)
        rng = self.np_random
        index = int(rng.integers(len(self.drivers.names)))
        exposure = int(rng.integers(self.max_exposure + 1))
        inner_seed = int(rng.integers(2**31 - 1))
        self._driver_obs, self._driver = self.drivers.start(index, self.env, inner_seed, exposure)
        self._return = 0.0
        info = {"driver": self.drivers.names[index], "inner_seed": inner_seed, "exposure": exposure}
        self._info0 = info
        return self._observation(), dict(info)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._driver is None or self._driver_obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        n = action_size(self.limits)
        if a.shape != (n,) or not np.isfinite(a).all():
            raise ValueError(f"action {action!r}: expected {n} finite number(s)")
        self.arbitration.command(a)
        driver_action, _ = self._driver.predict(self._driver_obs, deterministic=True)
        self._driver_obs, _, terminated, truncated, info = self.env.step(driver_action)
        reward, terms = self._step_reward(info)
        out = {**self._info0, "authority": info["authority"], "ey_upper": self.arbitration.ey_upper,
               "torque_driver": info["torque_driver"], "torque_motor": info["torque_motor"], "e_y": info["e_y"],
               "ttc": info["ttc"], "mode": info["mode"], "crashed": info["crashed"]}
        if terminated or truncated:
            log = self.env.episode_log
            self.drivers.finish(self._driver, log)
            kpis = episode_kpis(log, self.use_case, self.kpi_config).as_dict()
            end = self._end_reward(kpis)
            terms["events"] = end
            reward += end
            self._driver = None
            out["kpis"] = {"r": self._return + reward, "l": len(log), **kpis}
        self._return += reward
        out["reward_terms"] = terms
        obs = self._observation() if self._driver is not None else self._last_obs
        return obs, reward, bool(terminated), bool(truncated), out

    def _observation(self) -> np.ndarray:
        self.context = self.env.arbitration_context()
        self._last_obs = self.arbitration.observe(self.context).astype(np.float32)
        return self._last_obs

    def _step_reward(self, info: Mapping[str, Any]) -> tuple[float, dict[str, float]]:
        rc, kc, dt = self.reward_config, self.kpi_config, self._dt
        ttc = float(info["ttc"])
        margin = max(0.0, 1.0 - ttc / rc.ttc_margin) if math.isfinite(ttc) else 0.0
        td, tm = float(info["torque_driver"]), float(info["torque_motor"])
        conflict = td * tm < 0.0 and abs(td) > kc.conflict_torque and abs(tm) > kc.conflict_torque
        beyond = -float(info["e_y"]) > kc.off_road_threshold(self.use_case) or bool(info["off_road"])
        terms = {
            "ttc_margin": -rc.w_ttc_margin * margin * dt,
            "deviation": -rc.w_deviation * float(beyond) * dt,
            "conflict": -rc.w_conflict * float(conflict) * dt,
            "effort": -rc.w_effort * (td / 10.0) ** 2 * dt,
            "authority": -rc.w_authority * float(info["authority"]) / self.limits.authority_max * dt,
        }
        return float(sum(terms.values())), terms

    def _end_reward(self, kpis: Mapping[str, Any]) -> float:
        rc = self.reward_config
        c = kpis["counts"]
        crashes = max(int(c["crashes"]), int(bool(kpis["crashed"]) or bool(kpis["road_departure"])))
        return -(rc.w_crash * crashes + rc.w_near_miss * int(c["near_misses"]) + rc.w_off_road * int(c["off_roads"]))

    def close(self) -> None:
        self.env.close()
