"""Env steps per second and real-time factor: sharedenv vs highway-env's two-way road, in one process.

    .venv/bin/python benchmarks/bench_env.py [--steps 2000] [--repeats 3] [--resets 200] [--builds 30] [--json]

Measured for both ids with ``arbitration="manual"`` (no NMPC: the 1 kHz loop, world, observation and log) and
with the paper's arbitration (``fuzzy`` / ``rules`` + the NMPC every step). The peer is highway-env's two-way road
(``two-way-v0``) with a continuous, dynamical (bicycle) steering action at 100 Hz policy and simulation frequency
and its Kinematics observation; two-way-v0's own reward needs discrete-action attributes, so the peer overrides it
with a lane-keeping term (its cost is negligible next to the simulation). Real-time factor = simulated seconds per
wall second. Each figure is the median over ``--repeats`` interleaved runs. Then the seeded reset of the
shared-control envs (in steps of the same run) and the construction of an env (``gym.make`` + ``close``, in a
warm process, against the peer's construction).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym
from calibration import calibration_line

import sharedenv  # noqa: F401
from sharedenv.cli.bench import steps_per_second


def _peer_env() -> gym.Env:
    import highway_env  # noqa: F401
    from highway_env.envs.two_way_env import TwoWayEnv

    class ContinuousTwoWay(TwoWayEnv):
        def _rewards(self, action: Any) -> dict[str, float]:
            lane = self.vehicle.lane
            _, lat = lane.local_coordinates(self.vehicle.position)
            return {"lane_centering": 1.0 / (1.0 + lat * lat)}

        def _reward(self, action: Any) -> float:
            return self._rewards(action)["lane_centering"]

    return ContinuousTwoWay(config={
        "observation": {"type": "Kinematics"},
        "action": {"type": "ContinuousAction", "longitudinal": False, "lateral": True, "dynamical": True},
        "policy_frequency": 100, "simulation_frequency": 100, "duration": 10_000,
    })


def _run(env: gym.Env, steps: int, dt: float, seed: int) -> tuple[float, float]:
    rate = steps_per_second(env, steps, seed)
    return rate, rate * dt


def _reset_ms(env: gym.Env, resets: int) -> float:
    """Median wall time of one ``reset(seed=k)`` [ms] over ``resets`` seeds (a new event drawn each time)."""
    times = []
    for k in range(resets):
        t0 = time.perf_counter()
        env.reset(seed=k)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _make_ms(make: Any, n: int) -> float:
    """Median wall time of building an env with ``make()`` and closing it [ms] over ``n`` builds (warm process)."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        make().close()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per run (default 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved runs per case (default 3)")
    parser.add_argument("--peer-steps", type=int, default=300, help="steps per peer run (default 300)")
    parser.add_argument("--resets", type=int, default=200, help="seeded resets timed per env (default 200)")
    parser.add_argument("--builds", type=int, default=30, help="env constructions timed per env (default 30)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args(argv)
    print(calibration_line(), file=sys.stderr)

    cases: dict[str, tuple[gym.Env, float, int]] = {}
    for env_id, paper in (("sharedenv/Corrective-v1", "fuzzy"), ("sharedenv/Evasive-v1", "rules")):
        short = env_id.split("/")[1]
        cases[f"{short} manual"] = (gym.make(env_id, arbitration="manual"), 0.05, args.steps)
        cases[f"{short} {paper}"] = (gym.make(env_id, arbitration=paper), 0.05, args.steps)
    cases["highway-env two-way 100 Hz (peer)"] = (_peer_env(), 0.01, args.peer_steps)
    for env, dt, _ in cases.values():        # warm-up: JIT, compiled NMPC load, highway-env imports
        _run(env, 50, dt, 0)
    samples: dict[str, list[tuple[float, float]]] = {k: [] for k in cases}
    for rep in range(args.repeats):
        for name, (env, dt, steps) in cases.items():
            samples[name].append(_run(env, steps, dt, rep))
    result: dict[str, Any] = {}
    for name, runs in samples.items():
        result[name] = {"steps_per_s": statistics.median(r for r, _ in runs),
                        "real_time_factor": statistics.median(f for _, f in runs)}
    peer_rtf = result["highway-env two-way 100 Hz (peer)"]["real_time_factor"]
    for entry in result.values():
        entry["rtf_vs_peer"] = entry["real_time_factor"] / peer_rtf
    resets = {}
    for name, (env, _, _) in cases.items():
        if "peer" not in name and "manual" not in name:
            step_ms = 1e3 / result[name]["steps_per_s"]
            reset_ms = _reset_ms(env, args.resets)
            resets[name] = {"reset_ms": reset_ms, "step_ms": step_ms, "reset_per_step": reset_ms / step_ms}
    result["resets"] = resets
    builds = {"peer": _make_ms(_peer_env, args.builds)}
    for env_id, paper in (("sharedenv/Corrective-v1", "fuzzy"), ("sharedenv/Evasive-v1", "rules")):
        builds[f"{env_id.split('/')[1]} {paper}"] = _make_ms(lambda i=env_id, a=paper: gym.make(i, arbitration=a),
                                                            args.builds)
    result["builds"] = builds
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{'case':40s} {'steps/s':>10s} {'real-time x':>12s} {'vs peer':>9s}")
        for name, e in result.items():
            if name not in ("resets", "builds"):
                print(f"{name:40s} {e['steps_per_s']:10.0f} {e['real_time_factor']:12.1f} {e['rtf_vs_peer']:9.1f}")
        for name, r in resets.items():
            print(f"reset {name}: median {r['reset_ms']:.3f} ms = {r['reset_per_step']:.2f} shared-control steps "
                  f"({r['step_ms']:.3f} ms each, same run)")
        for name, ms in builds.items():
            if name != "peer":
                print(f"build {name} (gym.make + close): median {ms:.2f} ms = {ms / builds['peer']:.2f}x the "
                      f"peer's construction ({builds['peer']:.2f} ms, same run)")
    return result


if __name__ == "__main__":
    main()
