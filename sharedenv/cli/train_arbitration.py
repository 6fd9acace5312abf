"""``sharedenv train-arbitration``: train a learned arbitration (the automation's tactical level): behaviour
cloning + DAgger of the paper's arbitration, then PPO fine-tuning (``sharedenv.drivers.train_arbitration``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from sharedenv.cli.main import float_in, int_at_least
from sharedenv.config import USE_CASES, ConfigError, load_toml
from sharedenv.drivers.arbitration import TRAIN_POPULATION
from sharedenv.envs.arbitration_env import ArbitrationReward

__all__ = ["add_parser"]

_PPO_FLAGS = (("--learning-rate", "learning_rate"), ("--n-steps", "n_steps"), ("--n-epochs", "n_epochs"),
              ("--clip-range", "clip_range"), ("--log-std-init", "log_std_init"))
_TEACHER_FLAGS = (("--dagger-rounds", "dagger_rounds"), ("--teacher-episodes", "episodes"),
                  ("--bc-epochs", "epochs"), ("--value-epochs", "value_epochs"))


def add_parser(subparsers: Any) -> None:
    """Register ``sharedenv train-arbitration`` (its defaults are those of ``ArbitrationTrainConfig``)."""
    p = subparsers.add_parser(
        "train-arbitration", help="train a learned arbitration (teacher-guided PPO) on "
                                  "sharedenv/<UseCase>Arbitration-v0",
        description="Train a stable-baselines3 PPO policy as the automation's tactical level (λ every 50 ms; "
                    "evasive: also the upper lateral bound) against a driver population, within the hand-written "
                    "variants' hard limits. With --init teacher (default) the actor is first cloned from the "
                    "paper's arbitration (fuzzy / rules eq. 20-21) on the states the population drivers visit, "
                    "DAgger-style, then fine-tuned by PPO. Saves OUT.pt (the actor's state_dict) and OUT.json "
                    "(its description, the command, CPU time and evaluation); use it as the study condition "
                    "learned:OUT.")
    p.add_argument("use_case", choices=USE_CASES)
    p.add_argument("--population", default=TRAIN_POPULATION, metavar="NAME|PATH",
                   help="driver population, name or TOML path")
    p.add_argument("--init", choices=("teacher", "none"), default="teacher",
                   help="actor initialisation: behaviour cloning + DAgger of the paper's arbitration, or none "
                        "(PPO from random weights)")
    p.add_argument("--dagger-rounds", type=int_at_least(0, 100), default=3, metavar="N",
                   help="DAgger rounds after the teacher's round (--init teacher)")
    p.add_argument("--teacher-episodes", type=int_at_least(1, 10_000), default=16, metavar="N",
                   help="episodes per initialisation round (--init teacher)")
    p.add_argument("--bc-epochs", type=int_at_least(1, 10_000), default=30, metavar="N",
                   help="cloning passes over the data after each round (--init teacher)")
    p.add_argument("--value-epochs", type=int_at_least(0, 10_000), default=20, metavar="N",
                   help="passes of the value pre-fit (--init teacher; 0: none)")
    p.add_argument("--timesteps", type=int_at_least(0), default=100_000, metavar="N",
                   help="PPO env steps after the initialisation (0: ship the clone)")
    p.add_argument("--seed", type=int_at_least(0, 2**31 - 1), default=0, metavar="S",
                   help="seed of torch, numpy and the env")
    p.add_argument("--eval-episodes", type=int_at_least(1, 10_000), default=16, metavar="N",
                   help="episodes of the final evaluation")
    p.add_argument("--learning-rate", type=float_in(1e-8, 1.0), default=1e-4, metavar="X", help="PPO Adam step size")
    p.add_argument("--n-steps", type=int_at_least(2, 1_000_000), default=2048, metavar="N", help="PPO rollout length")
    p.add_argument("--n-epochs", type=int_at_least(1, 1000), default=5, metavar="N", help="PPO passes per rollout")
    p.add_argument("--clip-range", type=float_in(1e-6, 1.0), default=0.1, metavar="X", help="PPO ratio clip")
    p.add_argument("--log-std-init", type=float_in(-10.0, 2.0), default=-2.0, metavar="X",
                   help="initial log standard deviation of PPO's Gaussian (normalised action; use about -0.5 "
                        "with --init none)")
    p.add_argument("--reward-scale", type=float_in(1e-6, 1.0), default=0.1, metavar="X",
                   help="factor on the rewards PPO and the value pre-fit see (evaluations are unscaled)")
    p.add_argument("--reward", type=Path, default=None, metavar="TOML",
                   help="TOML of ArbitrationReward weights (default: the documented defaults)")
    p.add_argument("--out", type=Path, default=None, metavar="STEM", help="output stem (default <use_case>-ppo)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)


def _dest(flag: str) -> str:
    return flag[2:].replace("-", "_")


def _run(args: argparse.Namespace) -> int:
    from sharedenv.drivers.train_arbitration import ArbitrationTrainConfig, train_arbitration

    try:
        reward = {} if args.reward is None else dict(vars(load_toml(ArbitrationReward, args.reward)))
        config = ArbitrationTrainConfig(use_case=args.use_case, population=str(args.population),
                                        timesteps=args.timesteps, seed=args.seed, init=args.init,
                                        eval_episodes=args.eval_episodes, reward=reward,
                                        reward_scale=args.reward_scale)
        config = dataclasses.replace(
            config, ppo=dataclasses.replace(config.ppo, **{f: getattr(args, _dest(a)) for a, f in _PPO_FLAGS}),
            imitation=dataclasses.replace(config.imitation, **{f: getattr(args, _dest(a))
                                                                for a, f in _TEACHER_FLAGS}))
        from sharedenv.drivers.arbitration import PopulationDrivers

        PopulationDrivers(config.population)
    except ConfigError as exc:
        print(f"sharedenv train-arbitration: error: {exc}", file=sys.stderr)
        return 2
    out = args.out if args.out is not None else Path(f"{args.use_case}-ppo")
    parts = ["sharedenv", "train-arbitration", args.use_case, "--population", str(args.population),
             "--init", args.init]
    flags = (_TEACHER_FLAGS if args.init == "teacher" else ()) + (
        ("--timesteps", ""), ("--seed", ""), ("--eval-episodes", "")) + _PPO_FLAGS + (("--reward-scale", ""),)
    for flag, _ in flags:
        parts += [flag, str(getattr(args, _dest(flag)))]
    if args.reward is not None:
        parts += ["--reward", str(args.reward)]
    parts += ["--out", str(out)]
    record = train_arbitration(config, out, command=" ".join(shlex.quote(p) for p in parts),
                               progress=not args.no_progress)
    ev = record["evaluation"]
    print(f"saved {Path(out).with_suffix('.json')} and .pt: {record['train_cpu_seconds']} s CPU "
          f"(initialisation {record['init_cpu_seconds']} s, PPO {args.timesteps} steps {record['ppo_cpu_seconds']} "
          f"s), {record['train_seconds']} s wall")
    print("evaluation (same seeds): " + json.dumps(
        {k: {m: (round(v, 3) if isinstance(v, float) else v) for m, v in ev[k].items()}
         for k in ev if k != "population"}))
    return 0
