"""Training RL surrogate drivers: stable-baselines3 policies (PPO, SAC); the command is ``sharedenv train``.

The surrogate is the env's agent, i.e. the *driver*. Its reward is the env's documented driver reward
(:class:`sharedenv.envs.shared_control.RewardConfig`: progress, lane keeping, effort, off-road, overtake bonus, crash
penalty); it perceives the observation late by its reaction time (:class:`~sharedenv.drivers.wrappers.
ReactionDelay`; the wheel angle, wheel rate and felt torque at once unless ``delay_proprioception``) and through
fixed scales (:class:`~sharedenv.drivers.wrappers.ScaledObservation`). The natural
training condition is ``arbitration = "manual"`` (λ = 0: the surrogate must steer by itself); any other
arbitration variant trains a driver used to that automation.

Hyperparameters are data (``agents/training/<use_case>-<algo>.toml``, loaded and validated as
:class:`TrainConfig`; an unknown key or out-of-range value raises ConfigError naming the file and the key);
command-line options override the file. Runs are reproducible: with ``n_envs = 1`` two runs with one seed give
bit-identical parameters (``torch.manual_seed`` through SB3's ``set_random_seed``, deterministic torch
algorithms, one torch thread, seeded envs). ``n_envs > 1`` steps the envs in parallel processes (SB3's
SubprocVecEnv); the rollout order then differs from ``n_envs = 1``, each run is still reproducible.

The saved zip is an ordinary SB3 model file plus one member ``sharedenv.json`` (the algorithm, use case,
scenario, arbitration, action mode, reaction time and observation scales, the command and the training time),
which :class:`sharedenv.drivers.surrogate.SurrogateDriver` reads to drive exactly as in training.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import zipfile
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sharedenv.config import (
    ACTION_MODES,
    ENV_IDS,
    USE_CASES,
    ConfigError,
    from_mapping,
    load_toml,
)
from sharedenv.drivers.imitation import ADAM_FOREACH, ImitationParams, LeanPolicy, pretrain, progress_bar
from sharedenv.drivers.scripted import DriverParams
from sharedenv.drivers.wrappers import OBS_SCALE, PROPRIOCEPTIVE, ReactionDelay, ScaledObservation
from sharedenv.envs.shared_control import RewardConfig
from sharedenv.validation import check_fields, one_of, positive, ranged
from sharedenv.world.scenario import ScenarioConfig, load_scenario

__all__ = [
    "ALGOS", "USE_CASES", "METADATA_NAME", "PpoParams", "SacParams", "TrainConfig", "TrainResult",
    "config_path", "load_config", "make_env", "build_model", "evaluate", "train",
]

ALGOS = ("ppo", "sac")
METADATA_NAME = "sharedenv.json"
"""The zip member holding the surrogate's metadata."""


@dataclasses.dataclass(frozen=True)
class PpoParams:
    """PPO hyperparameters (Schulman et al. 2017; SB3 names)."""

    learning_rate: float = ranged(3e-4, 0.0, 1.0, low_open=True)
    """Adam step size [-]."""
    n_steps: int = ranged(1024, 2, 1_000_000)
    """Rollout length per env between updates [steps]."""
    batch_size: int = ranged(64, 2, 1_000_000)
    """Minibatch size [samples]."""
    n_epochs: int = ranged(10, 1, 1000)
    """Passes over each rollout [-]."""
    gamma: float = ranged(0.99, 0.0, 1.0)
    """Discount factor per 50 ms step [-]."""
    gae_lambda: float = ranged(0.95, 0.0, 1.0)
    """GAE λ [-]."""
    clip_range: float = ranged(0.2, 0.0, 1.0, low_open=True)
    """PPO ratio clip [-]."""
    ent_coef: float = ranged(0.0, 0.0, 1.0)
    """Entropy bonus weight [-]."""
    vf_coef: float = ranged(0.5, 0.0, 10.0)
    """Value loss weight [-]."""
    max_grad_norm: float = positive(0.5)
    """Gradient norm clip [-]."""
    log_std_init: float = ranged(-1.0, -10.0, 2.0)
    """Initial log standard deviation of the Gaussian policy (normalised action) [-]."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and of the value MLP [-]."""

    def __post_init__(self) -> None:
        check_fields(self)
        _check_net_arch(self)


@dataclasses.dataclass(frozen=True)
class SacParams:
    """SAC hyperparameters (Haarnoja et al. 2018; SB3 names; entropy coefficient tuned automatically)."""

    learning_rate: float = ranged(3e-4, 0.0, 1.0, low_open=True)
    """Adam step size [-]."""
    buffer_size: int = ranged(200_000, 1, 10_000_000)
    """Replay buffer capacity [transitions]."""
    learning_starts: int = ranged(1000, 0, 10_000_000)
    """Random-action transitions before the first update [steps]."""
    batch_size: int = ranged(256, 1, 1_000_000)
    """Minibatch size [samples]."""
    tau: float = ranged(0.005, 0.0, 1.0, low_open=True)
    """Target network Polyak coefficient [-]."""
    gamma: float = ranged(0.99, 0.0, 1.0)
    """Discount factor per 50 ms step [-]."""
    train_freq: int = ranged(1, 1, 100_000)
    """Env steps between updates [steps]."""
    gradient_steps: int = ranged(1, 1, 1000)
    """Gradient steps per update [-]."""
    ent_coef_init: float = ranged(0.1, 0.0, 10.0, low_open=True)
    """Initial entropy coefficient of the automatic tuning (SB3 ``ent_coef = "auto_<x>"``) [-]."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the actor and of each critic [-]."""

    def __post_init__(self) -> None:
        check_fields(self)
        _check_net_arch(self)


def _check_net_arch(obj: PpoParams | SacParams) -> None:
    arch = obj.net_arch
    if not arch or any(isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= 4096 for w in arch):
        raise ConfigError(f"{type(obj).__name__}.net_arch = {arch!r}: expected 1+ layer widths in [1, 4096]")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run of a surrogate driver (file: ``agents/training/<use_case>-<algo>.toml``)."""

    use_case: str = one_of("corrective", USE_CASES)
    """"corrective" (sharedenv/Corrective-v1) or "evasive" (sharedenv/Evasive-v1)."""
    algo: str = one_of("ppo", ALGOS)
    """"ppo" or "sac"."""
    scenario: str = ""
    """Shipped scenario name or TOML path ("" = the use case's default scenario)."""
    scenario_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Nested scenario overrides (e.g. ``{duration = 20.0}``), validated by the scenario loader."""
    reward: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Overrides of the env's driver reward weights (``sharedenv.envs.shared_control.RewardConfig``
    fields, e.g. ``{w_offroad = 0.1}``);
    empty = the env's defaults."""
    arbitration: str = "manual"
    """Arbitration variant during training ("manual" = λ = 0, the surrogate steers alone)."""
    action_mode: str = one_of("angle", ACTION_MODES)
    """"angle" (intended wheel angle through the arm model) or "torque"; "angle+pedal" / "torque+pedal" add the
    longitudinal pedal (a 2-D action)."""
    reaction_time: float = ranged(0.2, 0.0, 3.0)
    """Perception delay of the observation [s] (rounded to 50 ms steps)."""
    delay_proprioception: bool = False
    """Delay the wheel angle, wheel rate and felt torque by the reaction time too (True), or feel them at once
    (False: :data:`sharedenv.drivers.wrappers.PROPRIOCEPTIVE`, the scripted drivers' arm loop does the same)."""
    timesteps: int = ranged(100_000, 0, 100_000_000)
    """Total env steps of RL training (summed over the parallel envs; after the imitation pre-training when
    ``imitation.population`` is set, 0 = imitation only) [steps]."""
    seed: int = ranged(0, 0, 2**31 - 1)
    """Seed of torch, numpy, the action noise and the training envs (env i gets seed + i)."""
    n_envs: int = ranged(1, 1, 256)
    """Parallel envs (> 1: SB3 SubprocVecEnv, one process each)."""
    eval_every: int = ranged(20_000, 0, 100_000_000)
    """Evaluate every this many env steps (0 = never) [steps]."""
    eval_episodes: int = ranged(5, 1, 10_000)
    """Episodes per evaluation, on the fixed seeds eval_seed, eval_seed + 1, ... [-]."""
    eval_seed: int = ranged(10_000, 0, 2**31 - 1)
    """First seed of the evaluation episodes (disjoint from the training seeds)."""
    ppo: PpoParams = dataclasses.field(default_factory=PpoParams)
    """Used when algo = "ppo"."""
    sac: SacParams = dataclasses.field(default_factory=SacParams)
    """Used when algo = "sac"."""
    imitation: ImitationParams = dataclasses.field(default_factory=ImitationParams)
    """Imitation pre-training from a scripted population (:mod:`sharedenv.drivers.imitation`; off when its
    ``population`` is "")."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.timesteps == 0 and not self.imitation.population:
            raise ConfigError("TrainConfig.timesteps = 0: nothing to train; set timesteps ≥ 1 or "
                              "imitation.population")
        if not isinstance(self.arbitration, str) or not self.arbitration:
            raise ConfigError(f"TrainConfig.arbitration = {self.arbitration!r}: expected a variant name")
        self.reward_config()      # validate the reward and the scenario early (ConfigError naming the key)
        self.scenario_config()
        self.situation_scenarios()

    def undelayed(self) -> tuple[int, ...]:
        """Observation entries the surrogate perceives without its reaction delay."""
        return () if self.delay_proprioception else PROPRIOCEPTIVE

    def reward_config(self) -> RewardConfig:
        """The validated driver reward of this run."""
        return from_mapping(RewardConfig, self.reward, where="TrainConfig.reward")

    def scenario_config(self) -> ScenarioConfig:
        """The validated scenario of this run."""
        return load_scenario(self.scenario or self.use_case, overrides=self.scenario_overrides or None)

    def demonstrators(self) -> list[DriverParams]:
        """The scripted drivers to imitate: ``imitation.population``, its first ``imitation.drivers`` (0: all)."""
        from sharedenv.drivers.population import scripted_population

        drivers = scripted_population(self.imitation.population)
        return drivers[:self.imitation.drivers] if self.imitation.drivers else drivers

    def situation_scenarios(self) -> list[ScenarioConfig]:
        """The scenarios of ``imitation.situations`` (driver-validation situations of this use case)."""
        from sharedenv.drivers.validation import SITUATIONS

        own = [k for k, (uc, _) in SITUATIONS.items() if uc == self.use_case]
        out = []
        for name in self.imitation.situations:
            if name not in own:
                raise ConfigError(f"TrainConfig.imitation.situations: {name!r}; allowed for the {self.use_case} "
                                  f"use case: {own}")
            out.append(load_scenario(self.use_case, overrides=SITUATIONS[name][1]))
        return out


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns."""

    model: Any
    """The trained SB3 model."""
    config: TrainConfig
    seconds: float
    """Wall time of the imitation and ``model.learn`` (periodic evaluations included) [s]."""
    evaluations: list[dict[str, Any]]
    """One entry per periodic evaluation (timesteps, mean return, rates); see :func:`evaluate`."""
    path: Path | None = None
    cpu_seconds: float = 0.0
    """CPU time of this process over the same span [s] (SubprocVecEnv workers not included): on a shared
    machine a steadier measure than the wall time."""
    imitation: dict[str, Any] | None = None
    """The imitation pre-training summary (:func:`sharedenv.drivers.imitation.pretrain`), None without it."""
    imitation_seconds: float = 0.0
    """Wall time of the imitation pre-training alone [s] (0 without it); the rest of ``seconds`` is RL."""


# ------------------------------------------------------------------------------------------------ config
def config_path(use_case: str, algo: str) -> Path:
    """The shipped hyperparameter file ``agents/training/<use_case>-<algo>.toml``."""
    entry = resources.files("sharedenv") / "_data" / "agents" / "training" / f"{use_case}-{algo}.toml"
    return Path(str(entry))


def load_config(path: str | Path | None = None, *, use_case: str = "corrective", algo: str = "ppo",
                overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """Load a :class:`TrainConfig` (the shipped file for ``use_case``/``algo`` when ``path`` is None).

    Raises:
        ConfigError: missing file, invalid TOML, an unknown key, a wrong type or an out-of-range value, naming the
            file and the key; or a file whose use_case/algo contradicts the ones asked for.
    """
    file = Path(path) if path is not None else config_path(use_case, algo)
    cfg = load_toml(TrainConfig, file, overrides)
    if path is None and (cfg.use_case, cfg.algo) != (use_case, algo):
        raise ConfigError(f"{file}: use_case/algo = {cfg.use_case!r}/{cfg.algo!r}, expected {use_case!r}/{algo!r}")
    return cfg


# ------------------------------------------------------------------------------------------------ envs
def make_raw_env(config: TrainConfig, scenario: ScenarioConfig | None = None) -> gym.Env[np.ndarray, np.ndarray]:
    """The sharedenv env of a training run (no wrappers: what the scripted demonstrators drive)."""
    return gym.make(ENV_IDS[config.use_case], arbitration=config.arbitration, action_mode=config.action_mode,
                    scenario=scenario if scenario is not None else config.scenario_config(),
                    reward=config.reward_config())


def make_env(config: TrainConfig, scenario: ScenarioConfig | None = None) -> gym.Env[np.ndarray, np.ndarray]:
    """The surrogate's training env: the sharedenv env, the reaction delay, then the fixed scaling."""
    return ScaledObservation(ReactionDelay(make_raw_env(config, scenario), config.reaction_time,
                                           undelayed=config.undelayed()))


def _env_factory(config: TrainConfig, scenario: ScenarioConfig) -> Callable[[], gym.Env[np.ndarray, np.ndarray]]:
    def factory() -> gym.Env[np.ndarray, np.ndarray]:
        return make_env(config, scenario)
    return factory


def _native_vec_env(config: TrainConfig, scenario: ScenarioConfig) -> Any:
    """The training envs as ONE native vector env (sharedenv.envs.vector, batched NMPC and plant) behind SB3's
    VecEnv API, with the reaction delay and the scaling of :func:`make_env` applied per env."""
    from sharedenv.drivers.wrappers import ObservationDelay, delay_steps
    from sharedenv.envs.sb3_vec import SB3VecEnv
    from sharedenv.envs.vector import make_vec

    venv = make_vec(ENV_IDS[config.use_case], config.n_envs, autoreset_mode="SameStep",
                    arbitration=config.arbitration, action_mode=config.action_mode, scenario=scenario,
                    reward=config.reward_config())
    delays = [ObservationDelay(delay_steps(config.reaction_time), config.undelayed()) for _ in range(config.n_envs)]
    scaled = ScaledObservation(venv.base_envs[0])

    def see(i: int, obs: np.ndarray, reset: bool) -> np.ndarray:
        return scaled.observation(delays[i].reset(obs) if reset else delays[i].push(obs))

    sb3 = SB3VecEnv(venv, see, scaled.observation_space)
    sb3.seed(config.seed)
    return sb3


def _set_determinism(seed: int) -> None:
    import torch
    from stable_baselines3.common.utils import set_random_seed

    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    set_random_seed(seed)            # python random, numpy, torch.manual_seed


def build_model(config: TrainConfig, env: Any) -> Any:
    """A fresh SB3 model for ``config`` on the (vectorised) ``env``, seeded by ``config.seed``."""
    from stable_baselines3 import PPO, SAC

    _set_determinism(config.seed)
    if config.algo == "ppo":
        p = config.ppo
        return PPO("MlpPolicy", env, learning_rate=p.learning_rate, n_steps=p.n_steps, batch_size=p.batch_size,
                   n_epochs=p.n_epochs, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
                   ent_coef=p.ent_coef, vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm,
                   policy_kwargs={"net_arch": {"pi": list(p.net_arch), "vf": list(p.net_arch)},
                                  "log_std_init": p.log_std_init,
                                  "optimizer_kwargs": {"eps": 1e-5, **ADAM_FOREACH}},  # eps: SB3's PPO default
                   seed=config.seed, device="cpu", verbose=0)
    s = config.sac
    return SAC("MlpPolicy", env, learning_rate=s.learning_rate, buffer_size=s.buffer_size,
               learning_starts=s.learning_starts, batch_size=s.batch_size, tau=s.tau, gamma=s.gamma,
               train_freq=s.train_freq, gradient_steps=s.gradient_steps, ent_coef=f"auto_{s.ent_coef_init}",
               policy_kwargs={"net_arch": list(s.net_arch), "optimizer_kwargs": dict(ADAM_FOREACH)},
               seed=config.seed, device="cpu", verbose=0)


# ------------------------------------------------------------------------------------------------ evaluation
def evaluate(policy: Any, config: TrainConfig, episodes: int | None = None, first_seed: int | None = None,
             env: gym.Env[np.ndarray, np.ndarray] | None = None, progress: bool = False) -> dict[str, Any]:
    """Run ``policy.predict`` (deterministic) on episodes with the seeds first_seed, first_seed + 1, ...

    ``policy`` sees the training observation (delayed and scaled); the training command passes the model's policy
    as :class:`~sharedenv.drivers.imitation.LeanPolicy` (the actions of ``model.predict``, bit for bit, cheaper).
    Returns the mean return and length, the fraction of episodes ending in a crash / road departure / full length,
    the largest |e_y| [m] and the mean per-episode KPIs ``driver_effort``, ``tlc_time_below`` and ``yaw_rate_max``
    (sharedenv.kpi). ``progress``: a progress bar over the episodes on stderr.
    """
    n = config.eval_episodes if episodes is None else episodes
    seed0 = config.eval_seed if first_seed is None else first_seed
    own = env is None
    env = make_env(config) if env is None else env
    returns, lengths, crashes, departures, full, ey_max = [], [], [], [], [], 0.0
    effort, tlc_below, yaw_max = [], [], []
    bar = progress_bar(n, "evaluation", progress, unit="ep")
    try:
        for i in range(n):
            obs, _ = env.reset(seed=seed0 + i)
            while True:
                action, _ = policy.predict(obs, deterministic=True)
                obs, _r, terminated, truncated, info = env.step(action)
                ey_max = max(ey_max, abs(float(info["e_y"])))
                if terminated or truncated:
                    break
            ep = info["kpis"]
            returns.append(float(ep["r"]))
            lengths.append(int(ep["l"]))
            crashes.append(bool(ep["crashed"]))
            departures.append(bool(ep["road_departure"]))
            full.append(bool(truncated and not terminated))
            effort.append(float(ep.get("driver_effort") or 0.0))
            tlc_below.append(float(ep.get("tlc_time_below") or 0.0))
            yaw_max.append(float(ep.get("yaw_rate_max") or 0.0))
            bar.update()
    finally:
        bar.close()
        if own:
            env.close()
    return {
        "episodes": n, "first_seed": seed0, "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)), "mean_length": float(np.mean(lengths)),
        "crash_rate": float(np.mean(crashes)), "road_departure_rate": float(np.mean(departures)),
        "full_episode_rate": float(np.mean(full)), "max_abs_e_y": ey_max,
        "driver_effort": float(np.mean(effort)), "tlc_time_below": float(np.mean(tlc_below)),
        "yaw_rate_max": float(np.mean(yaw_max)),
    }


def steps_callback(total: int, desc: str) -> Any:
    """An SB3 callback showing a tqdm progress bar over env steps on stderr (SB3's own bar needs ``rich``) that
    ends at ``total``: PPO finishes its last rollout (n_steps × n_envs) beyond it, those steps are not counted."""
    from stable_baselines3.common.callbacks import BaseCallback

    class TqdmCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = progress_bar(total, desc, True, unit="step")

        def _on_step(self) -> bool:
            self.bar.update(min(self.training_env.num_envs, total - self.bar.n))
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return TqdmCallback()


def _callbacks(config: TrainConfig, total: int, progress: bool, verbose: bool,
               evaluations: list[dict[str, Any]]) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    class PeriodicEval(BaseCallback):
        """Every ``eval_every`` env steps: :func:`evaluate` on the fixed evaluation seeds (own env)."""

        def _on_training_start(self) -> None:
            self.env = make_env(config)
            self.next_at = config.eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += config.eval_every
                self._evaluate()
            return True

        def _evaluate(self) -> None:
            result = {"timesteps": int(self.num_timesteps),
                      **evaluate(LeanPolicy(self.model.policy), config, env=self.env)}
            evaluations.append(result)
            if verbose:
                from tqdm.auto import tqdm

                tqdm.write(f"eval @ {result['timesteps']:>8d}: return {result['mean_return']:8.2f} "
                           f"± {result['std_return']:.2f}, length {result['mean_length']:6.1f}, crash "
                           f"{result['crash_rate']:.2f}, departure {result['road_departure_rate']:.2f}, "
                           f"max|e_y| {result['max_abs_e_y']:.2f} m", file=sys.stderr)

        def _on_training_end(self) -> None:
            if not evaluations or evaluations[-1]["timesteps"] != self.num_timesteps:
                self._evaluate()
            self.env.close()

    cbs: list[BaseCallback] = []
    if progress:
        cbs.append(steps_callback(total, f"{config.use_case}-{config.algo}"))
    if config.eval_every > 0:
        cbs.append(PeriodicEval())
    return CallbackList(cbs)


# ------------------------------------------------------------------------------------------------ training
def train(config: TrainConfig, out: str | Path | None = None, *, progress: bool = False, verbose: bool = False,
          command: str | None = None, vec: str = "subproc") -> TrainResult:
    """Train one surrogate; save it to ``out`` (a .zip with the sharedenv metadata) when given.

    ``vec``: "subproc" (``n_envs > 1``: SB3's SubprocVecEnv, one process per env) or "native" (all envs in this
    process as one :mod:`sharedenv.envs.vector` env: their NMPC solves and plants batched)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    scenario = config.scenario_config()
    _set_determinism(config.seed)
    if vec not in ("subproc", "native"):
        raise ValueError(f"train: vec = {vec!r}; allowed 'subproc' or 'native'")
    if vec == "native":
        venv = _native_vec_env(config, scenario)
    else:
        vec_cls = SubprocVecEnv if config.n_envs > 1 else DummyVecEnv
        venv = make_vec_env(_env_factory(config, scenario), n_envs=config.n_envs, seed=config.seed,
                            vec_env_cls=vec_cls)
    evaluations: list[dict[str, Any]] = []
    imitation = None
    try:
        model = build_model(config, venv)
        t0, c0 = time.perf_counter(), time.process_time()
        imitation_seconds = 0.0
        if config.imitation.population:
            imitation = _pretrain(model, config, scenario, config.n_envs if vec == "native" else 1, progress)
            imitation_seconds = time.perf_counter() - t0
        if config.timesteps > 0:
            model.learn(total_timesteps=config.timesteps,
                        callback=_callbacks(config, config.timesteps, progress, verbose, evaluations))
        elif config.eval_every > 0:
            evaluations.append({"timesteps": 0, **evaluate(LeanPolicy(model.policy), config, progress=progress)})
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        venv.close()
    result = TrainResult(model=model, config=config, seconds=seconds, evaluations=evaluations,
                         imitation=imitation, cpu_seconds=cpu, imitation_seconds=imitation_seconds)
    if out is not None:
        result.path = save(result, out, command=command)
    return result


def _pretrain(model: Any, config: TrainConfig, scenario: ScenarioConfig, lanes: int = 1,
              progress: bool = False) -> dict[str, Any]:
    """Imitation pre-training of ``model.policy`` on raw training envs (:func:`pretrain`, with its progress bar
    when ``progress``); ``lanes`` > 1 envs per scenario run the DAgger rounds' episodes in lock step with one
    batched policy call per step (the native vector env's training: ``--vec native``)."""
    scenarios = [scenario, *config.situation_scenarios()]
    envs = [[make_raw_env(config, s) for _ in range(lanes)] for s in scenarios]
    try:
        return pretrain(model.policy, envs[0][0], config.demonstrators(), config.imitation, config.reaction_time,
                        config.seed, situation_envs=[e[0] for e in envs[1:]], undelayed=config.undelayed(),
                        lanes=[e[1:] for e in envs], progress=progress)
    finally:
        for group in envs:
            for env in group:
                env.close()


def policy_spec(config: TrainConfig) -> dict[str, Any]:
    """What :class:`sharedenv.drivers.surrogate.SurrogateDriver` needs to rebuild the policy network without
    unpickling anything: the algorithm's policy class, the layer widths and the initial log std."""
    if config.algo == "ppo":
        return {"class": "ActorCriticPolicy", "net_arch": list(config.ppo.net_arch),
                "log_std_init": config.ppo.log_std_init}
    return {"class": "SACPolicy", "net_arch": list(config.sac.net_arch)}


def metadata(result: TrainResult, command: str | None = None) -> dict[str, Any]:
    """The ``sharedenv.json`` member of a saved surrogate."""
    cfg = result.config
    return {
        "format": 2, "algo": cfg.algo, "policy": policy_spec(cfg), "imitation": result.imitation,
        "imitation_config": dataclasses.asdict(cfg.imitation) if cfg.imitation.population else None,
        "use_case": cfg.use_case, "scenario": cfg.scenario or cfg.use_case,
        "scenario_overrides": cfg.scenario_overrides, "reward": cfg.reward, "arbitration": cfg.arbitration,
        "action_mode": cfg.action_mode, "reaction_time": cfg.reaction_time,
        "undelayed": [int(i) for i in cfg.undelayed()], "control_dt": 0.05,
        "obs_scale": [float(x) for x in OBS_SCALE], "seed": cfg.seed, "timesteps": cfg.timesteps,
        "n_envs": cfg.n_envs, "train_seconds": round(result.seconds, 1),
        "imitation_seconds": round(result.imitation_seconds, 1),
        "train_cpu_seconds": round(result.cpu_seconds, 1), "command": command,
        "final_evaluation": result.evaluations[-1] if result.evaluations else None,
    }


def save(result: TrainResult, out: str | Path, command: str | None = None) -> Path:
    """Save the surrogate atomically as a zip of two members: ``policy.pth`` (the policy's state dict, plain
    tensors, ``torch.save``) and ``sharedenv.json`` (:func:`metadata`: everything needed to rebuild the network
    and the percept). No pickled Python objects and no optimizer state (a shipped file stays tens of kB);
    :meth:`sharedenv.drivers.surrogate.SurrogateDriver.load` reads it without unpickling."""
    import io

    import torch

    from sharedenv.files import write_atomic

    path = Path(out)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    weights = io.BytesIO()
    torch.save({k: v.detach().cpu().clone() for k, v in result.model.policy.state_dict().items()}, weights)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in (("policy.pth", weights.getvalue()),
                           (METADATA_NAME, json.dumps(metadata(result, command), indent=2, sort_keys=True))):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))   # fixed: same run, same bytes
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, data)
    write_atomic(path, buf.getvalue())
    return path
