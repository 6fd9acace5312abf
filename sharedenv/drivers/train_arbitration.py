"""Training learned arbitrations: teacher-guided initialisation, then SB3 PPO; the command is
``sharedenv train-arbitration``.

The agent is the automation's tactical level (:mod:`sharedenv.envs.arbitration_env`); the drivers are a population
(:class:`sharedenv.drivers.arbitration.PopulationDrivers`, by default ``arbitration-train``: other drivers than the
studies' default population). The recipe (``init = "teacher"``, the default):

1. **Behaviour cloning of the hand-written arbitration** (the teacher: the use case's paper variant, the fuzzy
   system in the corrective and the rules of eq. 20-21 in the evasive use case, the env's
   ``default_arbitration``). Round 0: the teacher drives ``imitation.episodes`` episodes through the learned
   limits; every step stores the observation and the teacher's decision mapped into the agent's action space
   (:meth:`~sharedenv.control.arbitration.learned.LearnedLimits.action_of`, the inverse of the documented
   mapping). The actor's mean action is fitted to these labels by mean-squared error
   (:func:`sharedenv.drivers.imitation.clone`).
2. **DAgger** (Ross, Gordon & Bagnell 2011, AISTATS): for ``imitation.dagger_rounds`` rounds the cloned policy
   drives while the teacher labels every state it visits from the same context; the states are added to the data
   set and cloning continues, so the policy learns the teacher's decisions on its own state distribution.
3. **Value pre-fit** on the discounted (scaled) returns of the last round (:func:`sharedenv.drivers.imitation.
   fit_value`), so that PPO's first advantages come from a critic of the cloned policy.
4. **PPO fine-tuning** (Schulman et al. 2017) from that start, with a small initial exploration noise
   (``ppo.log_std_init``) and rewards multiplied by ``reward_scale`` during training (the crash penalty of 50
   would otherwise dominate the clipped gradient norm through the value loss); evaluations report unscaled
   returns.

``init = "none"`` skips 1-3 (PPO from a random initialisation). The result is saved as a learned arbitration
(:func:`sharedenv.control.learned_io.save_learned`: the actor's state_dict + a JSON description with the command,
the training CPU time and the evaluation of the trained policy, the clone before PPO, the teacher through the
same limits and uniformly random actions on the same fixed seeds), usable as a study condition
``learned:<name>``.

Reproducible: one env, ``torch.manual_seed`` through SB3's ``set_random_seed``, a seeded generator for the
cloning minibatches, episode seeds from ``SeedSequence([seed, round, 0, episode])``, deterministic torch
algorithms, one torch thread; two runs with one seed give the same weights.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import USE_CASES
from sharedenv.control.arbitration import Arbitration, make_arbitration
from sharedenv.control.arbitration.learned import action_size
from sharedenv.control.learned_io import save_learned
from sharedenv.drivers.arbitration import TRAIN_POPULATION, make_arbitration_env
from sharedenv.drivers.imitation import (
    ADAM_FOREACH,
    Demonstrations,
    ImitationParams,
    LeanPolicy,
    _discounted,
    _episode_seed,
    clone,
    fit_value,
    progress_bar,
)
from sharedenv.drivers.train import PpoParams, _set_determinism, steps_callback
from sharedenv.envs.arbitration_env import ArbitrationEnv, load_reward
from sharedenv.validation import ConfigError, check_fields, one_of, ranged

__all__ = ["INITS", "ArbitrationTrainConfig", "evaluate_policy", "teacher_for", "teacher_init", "train_arbitration"]

INITS: tuple[str, ...] = ("teacher", "none")
"""Initialisations of the actor before PPO: behaviour cloning + DAgger of the teacher, or none (random)."""


@dataclasses.dataclass(frozen=True)
class ArbitrationTrainConfig:
    """One training run of a learned arbitration (module docstring)."""

    use_case: str = one_of("corrective", USE_CASES)
    """"corrective" or "evasive"."""
    population: str = TRAIN_POPULATION
    """Driver population (name or TOML path)."""
    timesteps: int = ranged(100_000, 0, 100_000_000)
    """Env steps of PPO after the initialisation (0: the clone itself) [steps]."""
    seed: int = ranged(0, 0, 2**31 - 1)
    """Seed of torch, numpy, the training env and the teacher episodes."""
    eval_episodes: int = ranged(16, 1, 10_000)
    """Episodes of the final evaluation, on the seeds eval_seed, eval_seed + 1, ... [-]."""
    eval_seed: int = ranged(10_000, 0, 2**31 - 1)
    """First evaluation seed (disjoint from the training episodes' seeds)."""
    reward: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Overrides of the :class:`~sharedenv.envs.arbitration_env.ArbitrationReward` weights."""
    scenario: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Overrides of the use case's scenario (e.g. ``{"duration": 12.0}`` for short test runs)."""
    init: str = one_of("teacher", INITS)
    """"teacher": behaviour cloning + DAgger of the use case's paper arbitration, then PPO; "none": PPO only."""
    imitation: ImitationParams = dataclasses.field(default_factory=lambda: ImitationParams(
        episodes=16, dagger_rounds=3, epochs=30, batch_size=256, learning_rate=1e-3, value_epochs=20))
    """The teacher-guided initialisation: ``episodes`` per round, ``dagger_rounds`` after the teacher's round,
    cloning ``epochs`` / ``batch_size`` / ``learning_rate`` / ``weight_decay``, ``value_epochs`` of the value
    pre-fit with discount ``gamma`` (its ``population`` and ``drivers`` must stay unset: the env's population
    drives)."""
    reward_scale: float = ranged(0.1, 0.0, 1.0, low_open=True)
    """Factor on the rewards PPO and the value pre-fit see (evaluations report unscaled returns) [-]."""
    ppo: PpoParams = dataclasses.field(default_factory=lambda: PpoParams(
        learning_rate=1e-4, n_steps=2048, batch_size=128, n_epochs=5, clip_range=0.1, log_std_init=-2.0,
        net_arch=(32, 32)))
    """PPO hyperparameters (a small MLP: 14 → 32 → 32 → n)."""

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "reward", dict(self.reward))
        object.__setattr__(self, "scenario", dict(self.scenario))
        load_reward(self.reward)
        if self.imitation.population or self.imitation.drivers:
            raise ConfigError(f"ArbitrationTrainConfig.imitation: population = {self.imitation.population!r}, "
                              f"drivers = {self.imitation.drivers!r}; allowed '' and 0 (the teacher is the use "
                              "case's paper arbitration, the drivers are the env's population)")


def _env(config: ArbitrationTrainConfig) -> ArbitrationEnv:
    return make_arbitration_env(config.use_case, config.population, reward=config.reward,
                                scenario=config.scenario or None)


def teacher_for(env: ArbitrationEnv) -> Arbitration:
    """The teacher of an arbitration env: its use case's paper arbitration (fuzzy / rules, the inner env's
    ``default_arbitration``)."""
    return make_arbitration(env.env.default_arbitration, env.use_case, env.env.nmpc_config.N)


Act = Callable[[np.ndarray, np.ndarray | None], Any]
"""``act(observation, teacher_label or None) -> action``."""


def _rollouts(env: ArbitrationEnv, seeds: Sequence[int], act: Act, teacher: Arbitration | None = None,
              gamma: float = 0.99, reward_scale: float = 1.0, on_episode: Callable[[], Any] | None = None
              ) -> tuple[Demonstrations, dict[str, Any]]:
    """Episodes with the given seeds driven by ``act``; with a ``teacher``, every step's observation is stored
    with the teacher's decision on the same context as an action (the label). Returns the labelled data (with
    the discounted returns of the scaled rewards) and the episodes' mean return (unscaled) and KPI counts.
    ``on_episode()`` is called as each episode ends (a progress bar's tick)."""
    data = Demonstrations()
    returns, counts = [], {"events": 0, "crashes": 0, "near_misses": 0, "off_roads": 0}
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        if teacher is not None:
            teacher.reset()
        seen, labels, rewards, done = [], [], [], False
        while not done:
            label = None
            if teacher is not None:
                assert env.context is not None
                label = env.limits.action_of(teacher.decide(env.context))
                seen.append(obs)
                labels.append(label)
            obs, r, terminated, truncated, info = env.step(act(obs, label))
            rewards.append(float(r))
            done = terminated or truncated
        returns.append(math.fsum(rewards))
        for k in counts:
            counts[k] += int(info["kpis"]["counts"][k])
        if teacher is not None:
            data.obs.append(np.asarray(seen, np.float32))
            data.actions.append(np.asarray(labels, np.float32))
            data.returns.append(_discounted([r * reward_scale for r in rewards], gamma))
            data.episodes += 1
        if on_episode is not None:
            on_episode()
    summary = {"episodes": len(returns), "first_seed": int(seeds[0]) if len(seeds) else None,
               "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)), **counts}
    return data, summary


def evaluate_policy(predict: Any, env: ArbitrationEnv, seeds: Sequence[int],
                    on_episode: Callable[[], Any] | None = None) -> dict[str, Any]:
    """Mean return and KPI counts of ``predict(obs) -> action`` over episodes with the given seeds."""
    return _rollouts(env, seeds, lambda obs, _: predict(obs), on_episode=on_episode)[1]


def _evaluate_teacher(env: ArbitrationEnv, seeds: Sequence[int],
                      on_episode: Callable[[], Any] | None = None) -> dict[str, Any]:
    """The teacher's decisions through the learned limits (the clone's target, rate limit included)."""
    return _rollouts(env, seeds, lambda _, label: label, teacher_for(env), on_episode=on_episode)[1]


def teacher_init(policy: Any, env: ArbitrationEnv, params: ImitationParams, seed: int,
                 reward_scale: float = 1.0, progress: bool = False) -> dict[str, Any]:
    """Behaviour cloning + DAgger of :func:`teacher_for` and the value pre-fit on an SB3 PPO ``policy`` in place
    (module docstring, steps 1-3). Returns a summary per round (episodes, samples, cloning loss, the driving
    policy's mean return and crashes) and the value loss, for the training record. ``progress``: a progress
    bar on stderr over the episodes and the cloning and value-fit passes (the results are the same without)."""
    import torch

    generator = torch.Generator().manual_seed(seed)
    teacher = teacher_for(env)
    data = Demonstrations()
    rounds = []
    last = data
    lean = LeanPolicy(policy)                 # policy.predict(obs, deterministic=True)'s actions, bit for bit
    n_rounds = params.dagger_rounds + 1
    value_epochs = params.value_epochs
    with progress_bar(n_rounds * (params.episodes + params.epochs) + value_epochs, "teacher initialisation",
                      progress) as bar:
        for r in range(n_rounds):
            policy.set_training_mode(False)
            if r == 0:
                act: Act = lambda _, label: label                                       # noqa: E731
            else:
                act = lambda obs, _: lean.predict(obs)[0]                               # noqa: E731
            seeds = [_episode_seed(seed, r, 0, e) for e in range(params.episodes)]
            bar.set_description(f"teacher initialisation, round {r + 1}/{n_rounds}: driving")
            last, summary = _rollouts(env, seeds, act, teacher, params.gamma, reward_scale, bar.update)
            data.extend(last)
            policy.set_training_mode(True)
            bar.set_description(f"teacher initialisation, round {r + 1}/{n_rounds}: cloning")
            loss = clone(policy, data, params, generator, bar.update)
            bar.set_postfix_str(f"loss {loss:.4g}")
            rounds.append({"round": r, "driver": "teacher" if r == 0 else "policy", "episodes": last.episodes,
                           "samples": data.steps, "mean_return": summary["mean_return"],
                           "crashes": summary["crashes"], "events": summary["events"], "loss": loss})
        value_loss = None
        if value_epochs > 0:
            bar.set_description("teacher initialisation: value pre-fit")
            value_loss = fit_value(policy, last, params, generator, bar.update)
    policy.set_training_mode(False)
    return {"teacher": env.env.default_arbitration, "rounds": rounds, "value_loss": value_loss}


def train_arbitration(config: ArbitrationTrainConfig, out: str | Path | None = None,
                      command: str = "", progress: bool = False) -> dict[str, Any]:
    """Train one learned arbitration; save it to ``out`` (``<out>.pt`` + ``<out>.json``) when given; with
    ``progress``, progress bars on stderr (the initialisation, PPO's steps, the evaluations).

    Returns the training record (also stored in the JSON): timesteps, wall and CPU seconds (initialisation and
    PPO), the initialisation's rounds, and the evaluations on the same fixed seeds: the trained (deterministic)
    policy, the clone before PPO and the teacher (``init = "teacher"``), and uniformly random actions.
    """
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    _set_determinism(config.seed)
    env = _env(config)
    scale = config.reward_scale
    venv = DummyVecEnv([lambda: gym.wrappers.TransformReward(env, lambda r: scale * float(r))])
    venv.seed(config.seed)
    p = config.ppo
    model = PPO("MlpPolicy", venv, learning_rate=p.learning_rate, n_steps=p.n_steps, batch_size=p.batch_size,
                n_epochs=p.n_epochs, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
                ent_coef=p.ent_coef, vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm,
                policy_kwargs={"net_arch": {"pi": list(p.net_arch), "vf": list(p.net_arch)},
                               "log_std_init": p.log_std_init,
                               "optimizer_kwargs": {"eps": 1e-5, **ADAM_FOREACH}},   # eps: SB3's PPO default
                seed=config.seed, device="cpu", verbose=0)
    eval_env = _env(config)
    seeds = list(range(config.eval_seed, config.eval_seed + config.eval_episodes))
    lean = LeanPolicy(model.policy)           # model.predict(o, deterministic=True)'s actions, bit for bit
    deterministic = lambda o: lean.predict(o)[0]                                        # noqa: E731
    evaluation: dict[str, Any] = {"population": config.population}
    wall0, cpu0 = time.perf_counter(), time.process_time()
    init = None
    if config.init == "teacher":
        init = teacher_init(model.policy, env, config.imitation, config.seed, scale, progress)
    init_wall, init_cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    if init is not None:
        with progress_bar(len(seeds), "evaluation of the clone", progress, unit="ep") as bar:
            evaluation["clone"] = evaluate_policy(deterministic, eval_env, seeds, bar.update)
    wall1, cpu1 = time.perf_counter(), time.process_time()
    if config.timesteps > 0:
        model.learn(total_timesteps=config.timesteps,
                    callback=steps_callback(config.timesteps, f"{config.use_case} arbitration PPO") if progress
                    else None)
    wall, ppo_cpu = init_wall + time.perf_counter() - wall1, time.process_time() - cpu1
    with progress_bar(len(seeds) * (3 if init is not None else 2), "evaluation", progress, unit="ep") as bar:
        evaluation["trained"] = evaluate_policy(deterministic, eval_env, seeds, bar.update)
        if init is not None:
            evaluation["teacher"] = _evaluate_teacher(eval_env, seeds, bar.update)
        rng = np.random.default_rng(config.seed)
        size = action_size(eval_env.limits)
        evaluation["random"] = evaluate_policy(lambda o: rng.uniform(-1.0, 1.0, size).astype(np.float32),
                                               eval_env, seeds, bar.update)
    record = {"algo": "ppo", "command": command, "init": config.init, "timesteps": config.timesteps,
              "train_seconds": round(wall, 1), "train_cpu_seconds": round(init_cpu + ppo_cpu, 1),
              "init_cpu_seconds": round(init_cpu, 1), "ppo_cpu_seconds": round(ppo_cpu, 1),
              "config": dataclasses.asdict(config), "initialisation": init, "evaluation": evaluation}
    if out is not None:
        save_learned(out, model.policy.state_dict(), config.use_case, env.limits, record)
    venv.close()
    eval_env.close()
    return record
