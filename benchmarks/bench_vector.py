"""The native vector env against single envs, in one process and one run (ratios; never asserted in tests).

    .venv/bin/python benchmarks/bench_vector.py [--steps 200] [--repeats 3] [--n 16] [--train-steps 0]
        [--train-repeats 1] [--json]

Cases (passive driver, action 0; autoreset included): ``sharedenv.make_vec(id, n)`` with seeds 0..n-1 for
``--steps`` batched steps, against the same n episodes in n single envs (``gym.make``, one ``step`` per call, one
env after another), so both sides simulate the same situations; steps/s counts env steps, per core = per CPU
second of this process (``time.process_time``), so other jobs on the machine do not enter the ratio.
``--train-steps K`` also times ``sharedenv train corrective --timesteps K`` with ``--n-envs 2`` (SubprocVecEnv)
and with ``--n-envs n --vec native``: the wall times the command prints (the imitation pre-training, the RL
part ``model.learn``, both together) and the whole command; ``--train-repeats K`` alternates K runs of each and
reports the medians beside each pair's ratio (the subprocess run's time varies with how its processes share the
cores).
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from calibration import calibration_line

import sharedenv
from sharedenv.config import ENV_IDS


def _single(env_id: str, n: int, steps: int, arbitration: str | None) -> tuple[float, float]:
    """The reference: the vector's N episodes (seeds 0..N-1, ``steps`` steps each) in N single envs, stepped
    one env after another through ``gym.make``'s wrappers."""
    kw = {"arbitration": arbitration} if arbitration else {}
    envs = [gym.make(env_id, **kw) for _ in range(n)]
    for i, env in enumerate(envs):
        env.reset(seed=i)
    a = np.zeros(1, dtype=np.float32)
    w0, c0 = time.perf_counter(), time.process_time()
    for env in envs:
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
    return n * steps / (time.perf_counter() - w0), n * steps / (time.process_time() - c0)


def _vector(env_id: str, n: int, steps: int, arbitration: str | None) -> tuple[float, float]:
    """``sharedenv.make_vec(id, N)`` over the same episodes: ``steps`` batched steps (autoreset included)."""
    kw = {"arbitration": arbitration} if arbitration else {}
    vec = sharedenv.make_vec(env_id, n, **kw)
    vec.reset(seed=list(range(n)))
    a = np.zeros((n, 1), dtype=np.float32)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        vec.step(a)
    return n * steps / (time.perf_counter() - w0), n * steps / (time.process_time() - c0)


def _train(timesteps: int, extra: list[str]) -> dict[str, float]:
    out = Path("/tmp") / f"bench_vector_{time.time_ns()}.zip"
    cmd = [sys.executable, "-m", "sharedenv.cli", "train", "corrective", "--timesteps", str(timesteps),
           "--eval-every", "0", "--no-progress", "--out", str(out), *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    total = time.perf_counter() - t0
    out.unlink(missing_ok=True)
    train = re.search(r"in ([0-9.]+) s wall", res.stdout)
    split = re.search(r"imitation ([0-9.]+) s, RL ([0-9.]+) s", res.stdout)
    nan = float("nan")
    return {"train": float(train.group(1)) if train else nan, "imitation": float(split.group(1)) if split else 0.0,
            "rl": float(split.group(2)) if split else (float(train.group(1)) if train else nan), "command": total}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200, help="steps per env, run and case (default 200)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved runs (default 3)")
    p.add_argument("--n", type=int, default=16, help="envs of the vector env (default 16)")
    p.add_argument("--train-steps", type=int, default=0, help="also time sharedenv train (0 = skip)")
    p.add_argument("--train-repeats", type=int, default=1, help="alternated training runs of each kind (default 1)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    cal = calibration_line()
    rows: dict[str, dict[str, list[float]]] = {}
    cases = [(uc, arb) for uc in ("corrective", "evasive") for arb in (None, "manual")]
    for env_id, arb in [(ENV_IDS[uc], a) for uc, a in cases]:       # warm-up: compile, caches
        _single(env_id, 2, 20, arb)
        _vector(env_id, 2, 20, arb)
    for _ in range(args.repeats):
        for uc, arb in cases:
            env_id = ENV_IDS[uc]
            name = f"{uc} {arb or 'shared'}"
            for kind in ("single", f"vector {args.n}"):
                wall, cpu = (_single(env_id, args.n, args.steps, arb) if kind == "single"
                             else _vector(env_id, args.n, args.steps, arb))
                r = rows.setdefault(f"{name} | {kind}", {"wall": [], "cpu": []})
                r["wall"].append(wall)
                r["cpu"].append(cpu)
    result: dict[str, Any] = {"calibration": cal, "cases": {}}
    print(cal)
    print(f"{'case':40s} {'steps/s wall':>13s} {'steps/s per CPU s':>18s} {'ratio per core':>15s}")
    for key, r in rows.items():
        wall, cpu = statistics.median(r["wall"]), statistics.median(r["cpu"])
        single = statistics.median(rows[key.split(" | ")[0] + " | single"]["cpu"])
        result["cases"][key] = {"wall": wall, "cpu": cpu, "ratio_per_core": cpu / single}
        print(f"{key:40s} {wall:13,.0f} {cpu:18,.0f} {cpu / single:14.2f}x")
    if args.train_steps:
        runs: dict[str, list[dict[str, float]]] = {"subproc_2": [], f"native_{args.n}": []}
        for _ in range(args.train_repeats):                 # alternated: both see the same machine state
            runs["subproc_2"].append(_train(args.train_steps, ["--n-envs", "2"]))
            runs[f"native_{args.n}"].append(_train(args.train_steps, ["--n-envs", str(args.n), "--vec", "native"]))
        sub, nat = ({k: statistics.median(r[k] for r in rs) for k in rs[0]} for rs in runs.values())
        result["train"] = {"subproc_2": sub, f"native_{args.n}": nat, "runs": runs,
                           **{f"speedup_{k}": sub[k] / nat[k] for k in sub if nat[k] > 0}}
        print(f"train {args.train_steps} steps, wall s, median of {args.train_repeats} alternated run(s) "
              f"(--n-envs 2 subproc | --n-envs {args.n} --vec native | ratio | per-run ratios):")
        for k in sub:
            ratio = f"{sub[k] / nat[k]:.2f}x" if nat[k] > 0 else "-"
            each = ", ".join(f"{a[k] / b[k]:.2f}x" for a, b in zip(*runs.values(), strict=True) if b[k] > 0)
            print(f"  {k:10s} {sub[k]:8.1f} {nat[k]:8.1f} {ratio:>8s}   {each}")
    if args.json:
        print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
