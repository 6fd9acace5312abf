"""``sharedenv train``: train an RL surrogate driver.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from sharedenv.cli.main import float_in, int_at_least
from sharedenv.control.arbitration import make_arbitration
from sharedenv.drivers.train import ALGOS, USE_CASES, load_config, train
from sharedenv.files import check_output_path
from sharedenv.validation import ConfigError

__all__ = ["add_parser"]

def add_parser(subparsers: Any) -> None:
    """Register ``sharedenv train``."""
    p = subparsers.add_parser(
        "train", help="train an RL surrogate driver (stable-baselines3 PPO/SAC)",
        description="Train a stable-baselines3 policy as a surrogate driver on a sharedenv env (driver reward = "
                    "the env's reward, observation delayed by the reaction time). Hyperparameters come from "
                    "agents/training/<use_case>-<algo>.toml (or --config); options override them.")
    p.add_argument("use_case", choices=USE_CASES, help="the env: corrective (Corrective-v1) or evasive (Evasive-v1)")
    p.add_argument("--algo", choices=ALGOS, default=None, help="algorithm (default: ppo, or the --config file's)")
    p.add_argument("--config", type=Path, default=None, metavar="TOML",
                   help="hyperparameter TOML (default: the shipped one)")
    p.add_argument("--timesteps", type=int_at_least(1), default=None, metavar="N",
                   help="total env steps (default: the config's)")
    p.add_argument("--seed", type=int_at_least(0), default=None, metavar="S",
                   help="seed (torch, numpy, envs; default: the config's)")
    p.add_argument("--n-envs", type=int_at_least(1, 256), default=None, metavar="K",
                   help="parallel envs (> 1: SubprocVecEnv; default: the config's)")
    p.add_argument("--vec", choices=("subproc", "native"), default="subproc",
                   help="how --n-envs envs run: subproc (one process each, default) or native (one batched "
                        "vector env in this process)")
    p.add_argument("--arbitration", default=None, metavar="NAME",
                   help="arbitration variant during training (default: the config's, manual)")
    p.add_argument("--reaction-time", type=float_in(0.0, 5.0), default=None, metavar="S",
                   help="observation delay [s] (default: the config's)")
    p.add_argument("--eval-every", type=int_at_least(0), default=None, metavar="N",
                   help="evaluate every N env steps (0 = never; default: the config's)")
    p.add_argument("--out", type=Path, default=None, metavar="ZIP",
                   help="output zip (default: <use_case>-<algo>.zip in the current folder)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    overrides = {key: value for key, value in (
        ("timesteps", args.timesteps), ("seed", args.seed), ("n_envs", args.n_envs),
        ("arbitration", args.arbitration), ("reaction_time", args.reaction_time),
        ("eval_every", args.eval_every)) if value is not None}
    try:
        if args.config is None:
            config = load_config(use_case=args.use_case, algo=args.algo or "ppo", overrides=overrides)
        else:
            overrides["use_case"] = args.use_case
            if args.algo is not None:
                overrides["algo"] = args.algo
            config = load_config(args.config, overrides=overrides)
    except ConfigError as exc:
        print(f"sharedenv train: error: {exc}", file=sys.stderr)
        return 2
    out = args.out if args.out is not None else Path(f"{config.use_case}-{config.algo}.zip")
    try:                        # refused before training, not after it
        make_arbitration(config.arbitration, config.use_case)
        check_output_path(out, "--out")
    except ValueError as exc:
        print(f"sharedenv train: error: {exc}", file=sys.stderr)
        return 2
    command = _command(args, out)
    result = train(config, out, progress=not args.no_progress, verbose=True, command=command, vec=args.vec)
    assert result.path is not None
    final = result.evaluations[-1] if result.evaluations else None
    done = int(result.model.num_timesteps)
    extra = f" ({config.timesteps} requested; the last rollout completed)" if done != config.timesteps else ""
    rl_seconds = result.seconds - result.imitation_seconds
    print(f"saved {result.path} ({result.path.stat().st_size / 1024:.0f} kB) after {done} env steps{extra} in "
          f"{result.seconds:.1f} s wall, {result.cpu_seconds:.1f} s CPU"
          + (f" (imitation {result.imitation_seconds:.1f} s, RL {rl_seconds:.1f} s)" if result.imitation else "")
          + (f", {done / max(rl_seconds, 1e-9):.0f} RL steps/s" if done else ""))
    if final is not None:
        print("final evaluation: " + json.dumps({k: (round(v, 4) if isinstance(v, float) and math.isfinite(v)
                                                      else v) for k, v in final.items()}))
    return 0


def _command(args: argparse.Namespace, out: Path) -> str:
    """The canonical command line of this run (the options given, in a fixed order)."""
    parts = ["sharedenv", "train", args.use_case]
    for flag, value in (("--algo", args.algo), ("--config", args.config), ("--timesteps", args.timesteps),
                        ("--seed", args.seed), ("--n-envs", args.n_envs), ("--arbitration", args.arbitration),
                        ("--reaction-time", args.reaction_time), ("--eval-every", args.eval_every),
                        ("--vec", args.vec if args.vec != "subproc" else None), ("--out", out)):
        if value is not None:
            parts += [flag, str(value)]
    return " ".join(shlex.quote(p) for p in parts)
