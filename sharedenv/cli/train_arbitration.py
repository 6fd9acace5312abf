"""``sharedenv train-arbitration``: train a learned arbitration (the automation's tactical level) with PPO.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from sharedenv.cli.main import int_at_least
from sharedenv.config import USE_CASES, ConfigError, load_toml
from sharedenv.drivers.arbitration import TRAIN_POPULATION
from sharedenv.envs.arbitration_env import ArbitrationReward

__all__ = ["add_parser"]


def add_parser(subparsers: Any) -> None:
    """Register ``sharedenv train-arbitration``."""
    p = subparsers.add_parser(
        "train-arbitration", help="train a learned arbitration (PPO) on sharedenv/<UseCase>Arbitration-v0",
        description="Train a stable-baselines3 PPO policy as the automation's tactical level (λ every 50 ms; "
                    "evasive: also the upper lateral bound) against a scripted driver population, within the "
                    "hand-written variants' hard limits. Saves OUT.pt (the actor's state_dict) and OUT.json (its "
                    "description, the command, training time and evaluation); use it as the study condition "
                    "learned:OUT.")
    p.add_argument("use_case", choices=USE_CASES)
    p.add_argument("--population", default=TRAIN_POPULATION,
                   help=f"driver population, name or TOML path (default: {TRAIN_POPULATION})")
    p.add_argument("--timesteps", type=int_at_least(1), default=100_000, help="env steps (default 100000)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of torch, numpy and the env (default 0)")
    p.add_argument("--eval-episodes", type=int_at_least(1), default=16,
                   help="episodes of the final evaluation (default 16)")
    p.add_argument("--learning-rate", type=float, default=None, help="PPO Adam step size (default 3e-4)")
    p.add_argument("--n-steps", type=int_at_least(2), default=None, help="PPO rollout length (default 2048)")
    p.add_argument("--n-epochs", type=int_at_least(1), default=None, help="PPO passes per rollout (default 5)")
    p.add_argument("--reward", type=Path, default=None,
                   help="TOML of ArbitrationReward weights (default: the documented defaults)")
    p.add_argument("--out", type=Path, default=None, help="output stem (default <use_case>-ppo)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from sharedenv.drivers.train_arbitration import ArbitrationTrainConfig, train_arbitration

    try:
        reward = {} if args.reward is None else dict(vars(load_toml(ArbitrationReward, args.reward)))
        ppo = {k: v for k, v in (("learning_rate", args.learning_rate), ("n_steps", args.n_steps),
                                 ("n_epochs", args.n_epochs)) if v is not None}
        config = ArbitrationTrainConfig(use_case=args.use_case, population=str(args.population),
                                        timesteps=args.timesteps, seed=args.seed,
                                        eval_episodes=args.eval_episodes, reward=reward)
        config = dataclasses.replace(config, ppo=dataclasses.replace(config.ppo, **ppo))
        from sharedenv.drivers.arbitration import PopulationDrivers

        PopulationDrivers(config.population)
    except ConfigError as exc:
        print(f"sharedenv train-arbitration: error: {exc}", file=sys.stderr)
        return 2
    out = args.out if args.out is not None else Path(f"{args.use_case}-ppo")
    parts = ["sharedenv", "train-arbitration", args.use_case, "--population", str(args.population),
             "--timesteps", str(args.timesteps), "--seed", str(args.seed), "--eval-episodes",
             str(args.eval_episodes)]
    for flag, value in (("--learning-rate", args.learning_rate), ("--n-steps", args.n_steps),
                        ("--n-epochs", args.n_epochs), ("--reward", args.reward)):
        if value is not None:
            parts += [flag, str(value)]
    parts += ["--out", str(out)]
    record = train_arbitration(config, out, command=" ".join(shlex.quote(p) for p in parts))
    ev = record["evaluation"]
    print(f"saved {Path(out).with_suffix('.json')} and .pt after {args.timesteps} steps in "
          f"{record['train_seconds']} s wall, {record['train_cpu_seconds']} s CPU")
    print("evaluation (trained vs random actions, same seeds): " + json.dumps(
        {k: {m: (round(v, 3) if isinstance(v, float) else v) for m, v in ev[k].items()}
         for k in ("trained", "random")}))
    return 0
