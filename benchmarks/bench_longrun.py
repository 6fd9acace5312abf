"""Long-run benchmark: 2,000 episodes in one process — memory growth (RSS slope) and throughput drift.

Runs short episodes (default 5 s = 100 env steps) alternating the two envs with the paper's arbitration,
scripted drivers of the default population and fresh seeds, all in one process with one env per id (as a
study worker does). Samples the resident set size (Linux /proc/self/statm, after gc) and the episode rate in
windows. Reports the RSS growth after warm-up (total and the least-squares slope per 1,000 episodes) and the
episodes/s of the first and last windows (drift). Replay identity: the first ``--replays`` episodes are run
again at the end, in the same long-lived envs and in fresh ones, and their log digests compared with the first
run (an env that carried state from one episode into the next would differ). Goals: RSS growth < 20 MB after
warm-up, no slowdown, every replay bit-identical.

    .venv/bin/python benchmarks/bench_longrun.py [--episodes 2000] [--duration 5.0] [--replays 20] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np
from calibration import calibration_line


def rss_mb() -> float:
    """Current resident set size [MB] (Linux /proc; the peak would hide a leak that is freed later)."""
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def run(episodes: int, duration: float, warmup: int, window: int, replays: int = 20) -> dict[str, Any]:
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)
    from sharedenv.drivers import load_population
    from sharedenv.study.run import run_episode

    drivers = load_population("default")

    def make_envs() -> list[Any]:
        return [gym.make("sharedenv/Corrective-v1", scenario={"duration": duration}),
                gym.make("sharedenv/Evasive-v1", scenario={"duration": duration})]

    def episode(envs: list[Any], k: int) -> Any:
        return run_episode(envs[k % 2], drivers[k % len(drivers)], seed=1_000_000 + k)
    envs = make_envs()
    first: list[str] = []
    samples: list[tuple[int, float]] = []      # (episodes done, RSS MB)
    rates: list[float] = []                    # episodes/s per window
    steps = 0
    gc.collect()
    rss_start = rss_mb()
    t_window = t0 = time.perf_counter()
    for k in range(episodes):
        log = episode(envs, k)
        if k < replays:
            first.append(log.digest())
        steps += len(log)
        if (k + 1) % window == 0:
            now = time.perf_counter()
            rates.append(window / (now - t_window))
            gc.collect()
            samples.append((k + 1, rss_mb()))
            t_window = time.perf_counter()
    wall = time.perf_counter() - t0
    fresh = make_envs()
    same_env = sum(episode(envs, k).digest() == d for k, d in enumerate(first))
    fresh_env = sum(episode(fresh, k).digest() == d for k, d in enumerate(first))
    after = [(n, r) for n, r in samples if n >= warmup]
    n_arr = np.array([n for n, _ in after], dtype=float)
    r_arr = np.array([r for _, r in after])
    slope = float(np.polyfit(n_arr, r_arr, 1)[0] * 1000.0) if len(after) >= 2 else float("nan")
    return {
        "episodes": episodes, "episode_duration_s": duration, "env_steps": steps, "wall_s": round(wall, 1),
        "episodes_per_s": round(episodes / wall, 2), "steps_per_s": round(steps / wall, 0),
        "rss_start_mb": round(rss_start, 1), "rss_after_warmup_mb": round(after[0][1], 1) if after else None,
        "rss_end_mb": round(samples[-1][1], 1),
        "rss_growth_after_warmup_mb": round(after[-1][1] - after[0][1], 2) if after else None,
        "rss_slope_mb_per_1000_episodes": round(slope, 2), "warmup_episodes": warmup, "window": window,
        "rate_first_window": round(rates[0], 2), "rate_last_window": round(rates[-1], 2),
        "rate_drift_percent": round(100.0 * (rates[-1] - rates[0]) / rates[0], 1),
        "rate_median_first_half": round(float(np.median(rates[: len(rates) // 2])), 2),
        "rate_median_second_half": round(float(np.median(rates[len(rates) // 2:])), 2),
        "replays": len(first), "replays_identical_same_env": same_env, "replays_identical_fresh_env": fresh_env,
        "rss_samples": [[n, round(r, 2)] for n, r in samples],
        "machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--duration", type=float, default=5.0, help="episode length [s] (default 5)")
    p.add_argument("--warmup", type=int, default=200, help="episodes before the RSS baseline (default 200)")
    p.add_argument("--window", type=int, default=100, help="episodes per sample (default 100)")
    p.add_argument("--replays", type=int, default=20, help="episodes replayed at the end (default 20)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    args = p.parse_args(argv)
    print(calibration_line(), file=sys.stderr)
    if not os.path.exists("/proc/self/statm"):
        print("bench_longrun needs Linux /proc for the RSS", file=sys.stderr)
        return 2
    res = run(args.episodes, args.duration, args.warmup, args.window, args.replays)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{res['episodes']} episodes × {res['episode_duration_s']} s ({res['env_steps']} steps) in "
          f"{res['wall_s']} s: {res['episodes_per_s']} episodes/s, {res['steps_per_s']:.0f} steps/s")
    print(f"RSS: {res['rss_start_mb']} MB at start, {res['rss_after_warmup_mb']} MB after {res['warmup_episodes']} "
          f"warm-up episodes, {res['rss_end_mb']} MB at the end: growth after warm-up "
          f"{res['rss_growth_after_warmup_mb']} MB, slope {res['rss_slope_mb_per_1000_episodes']} MB / 1000 episodes")
    print(f"episodes/s per {res['window']}-episode window: first {res['rate_first_window']}, last "
          f"{res['rate_last_window']} ({res['rate_drift_percent']:+.1f} %); medians first/second half "
          f"{res['rate_median_first_half']} / {res['rate_median_second_half']}")
    print(f"replays of the first {res['replays']} episodes after the run: {res['replays_identical_same_env']} "
          f"bit-identical in the same envs, {res['replays_identical_fresh_env']} in fresh envs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
