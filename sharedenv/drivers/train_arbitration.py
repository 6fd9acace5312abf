"""Training learned arbitrations: SB3 PPO on the arbitration envs; the command is ``sharedenv train-arbitration``.

The agent is the automation's tactical level (:mod:`sharedenv.envs.arbitration_env`); the drivers are a scripted
population (:class:`sharedenv.drivers.arbitration.PopulationDrivers`, by default ``arbitration-train``: other
drivers than the studies' default population). The result is saved as a learned arbitration
(:func:`sharedenv.control.arbitration.learned.save_learned`: the actor's state_dict + a JSON description with
the command, the training time and the evaluation), usable as a study condition ``learned:<name>``.

Reproducible: one env, ``torch.manual_seed`` through SB3's ``set_random_seed``, deterministic torch algorithms,
one torch thread; two runs with one seed give the same weights.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import USE_CASES
from sharedenv.control.arbitration.learned import action_size
from sharedenv.control.learned_io import save_learned
from sharedenv.drivers.arbitration import TRAIN_POPULATION, make_arbitration_env
from sharedenv.drivers.train import PpoParams, _set_determinism
from sharedenv.envs.arbitration_env import ArbitrationEnv, load_reward
from sharedenv.validation import check_fields, one_of, ranged

__all__ = ["ArbitrationTrainConfig", "evaluate_policy", "train_arbitration"]


@dataclasses.dataclass(frozen=True)
class ArbitrationTrainConfig:
    """One PPO training run of a learned arbitration."""

    use_case: str = one_of("corrective", USE_CASES)
    """"corrective" or "evasive"."""
    population: str = TRAIN_POPULATION
    """Driver population (name or TOML path)."""
    timesteps: int = ranged(100_000, 1, 100_000_000)
    """Env steps of training [steps]."""
    seed: int = ranged(0, 0, 2**31 - 1)
    """Seed of torch, numpy and the training env."""
    eval_episodes: int = ranged(16, 1, 10_000)
    """Episodes of the final evaluation, on the seeds eval_seed, eval_seed + 1, ... [-]."""
    eval_seed: int = ranged(10_000, 0, 2**31 - 1)
    """First evaluation seed (disjoint from the training episodes' seeds)."""
    reward: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Overrides of the :class:`~sharedenv.envs.arbitration_env.ArbitrationReward` weights."""
    ppo: PpoParams = dataclasses.field(default_factory=lambda: PpoParams(
        n_steps=2048, batch_size=128, n_epochs=5, log_std_init=-0.5, net_arch=(32, 32)))
    """PPO hyperparameters (a small MLP: 14 → 32 → 32 → n)."""

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "reward", dict(self.reward))
        load_reward(self.reward)


def _env(config: ArbitrationTrainConfig) -> ArbitrationEnv:
    return make_arbitration_env(config.use_case, config.population, reward=config.reward)


def evaluate_policy(predict: Any, env: ArbitrationEnv, seeds: Sequence[int]) -> dict[str, Any]:
    """Mean return and KPI counts of ``predict(obs) -> action`` over episodes with the given seeds."""
    returns, counts = [], {"events": 0, "crashes": 0, "near_misses": 0, "off_roads": 0}
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, info = env.step(predict(obs))
            total += float(r)
            done = terminated or truncated
        returns.append(total)
        for k in counts:
            counts[k] += int(info["kpis"]["counts"][k])
    return {"episodes": len(returns), "first_seed": int(seeds[0]) if len(seeds) else None,
            "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)), **counts}


def train_arbitration(config: ArbitrationTrainConfig, out: str | Path | None = None,
                      command: str = "") -> dict[str, Any]:
    """Train one learned arbitration; save it to ``out`` (``<out>.pt`` + ``<out>.json``) when given.

    Returns the training record (also stored in the JSON): timesteps, wall and CPU seconds, the evaluation of
    the trained (deterministic) policy and of uniformly random actions on the same seeds.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    _set_determinism(config.seed)
    env = _env(config)
    venv = DummyVecEnv([lambda: env])
    venv.seed(config.seed)
    p = config.ppo
    model = PPO("MlpPolicy", venv, learning_rate=p.learning_rate, n_steps=p.n_steps, batch_size=p.batch_size,
                n_epochs=p.n_epochs, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
                ent_coef=p.ent_coef, vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm,
                policy_kwargs={"net_arch": {"pi": list(p.net_arch), "vf": list(p.net_arch)},
                               "log_std_init": p.log_std_init},
                seed=config.seed, device="cpu", verbose=0)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=config.timesteps)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    eval_env = _env(config)
    seeds = list(range(config.eval_seed, config.eval_seed + config.eval_episodes))
    trained = evaluate_policy(lambda o: model.predict(o, deterministic=True)[0], eval_env, seeds)
    rng = np.random.default_rng(config.seed)
    size = action_size(eval_env.limits)
    random = evaluate_policy(lambda o: rng.uniform(-1.0, 1.0, size).astype(np.float32), eval_env, seeds)
    record = {"algo": "ppo", "command": command, "timesteps": config.timesteps, "train_seconds": round(wall, 1),
              "train_cpu_seconds": round(cpu, 1), "config": dataclasses.asdict(config),
              "evaluation": {"population": config.population, "trained": trained, "random": random}}
    if out is not None:
        save_learned(out, model.policy.state_dict(), config.use_case, env.limits, record)
    venv.close()
    eval_env.close()
    return record

