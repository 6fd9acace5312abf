"""Study backends: episodes per second of one study on local 1 / 2 workers and Ray (2 CPUs); Ray overhead.

    .venv/bin/python benchmarks/bench_backends.py [--drivers 4] [--events 2] [--duration 20] [--repeats 1]

The study: evasive, ``--drivers`` × ``--events`` × {baseline, shared}, ``--duration`` s episodes, each run
into a fresh folder (nothing resumed). Measured, each as the wall time of ``run_study`` (reports included):

* ``local-1 cold`` / ``warm``: in-process, the first run (builds the envs) and later runs (envs cached in
  the process); ``local-2``: ``local_backend`` with 2 workers (a pool that lives for one study: pays the
  workers' start-up, imports and env construction every time);
* ``local-2 pool cold`` / ``warm``: one :class:`sharedenv.study.run.LocalPool` with 2 workers kept for two
  studies, as ``sharedenv sweep`` / ``study`` keep it for the whole command (the second study pays no
  start-up); ``2 vs 1 workers`` = local-1 warm / local-2 pool warm. Worker start-up: an empty batch's round
  trip on a fresh pool (spawn + import + kernels) and on the warm pool;
* ``ray-2 cold``: a fresh local Ray instance with 2 CPUs, the study's first run (workers start, import,
  build envs); the ``ray.init`` time is reported separately;
* ``ray-2 warm``: the same study again on the same instance (workers and their envs reused, as in a sweep,
  whose studies all run on one instance while the local pool restarts for every study).

Ray overhead per episode: the round trip of one task carrying an empty batch (submit, schedule, unpickle
the batch with its scenario, run nothing, return the code digest), divided by the batch size; the size of
one pickled episode result (the log of every step) is reported beside it. kpis.json is checked to be
byte-identical across all runs.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from calibration import calibration_line

from sharedenv.study.jobs import Batch, StudyConfig, make_jobs
from sharedenv.study.ray_backend import RayBackend, default_batch_size
from sharedenv.study.run import LocalPool, run_batch, run_study


def _study(out: Path, workers: int, args: argparse.Namespace) -> StudyConfig:
    return StudyConfig(use_case="evasive", n_drivers=args.drivers, n_events=args.events, workers=workers,
                       out=str(out), overrides={"duration": args.duration})


def _timed(config: StudyConfig, **kw: object) -> tuple[float, bytes]:
    t0 = time.perf_counter()
    run_study(config, progress=False, **kw)  # type: ignore[arg-type]
    return time.perf_counter() - t0, (Path(config.out) / "kpis.json").read_bytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drivers", type=int, default=4)
    ap.add_argument("--events", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    print(calibration_line(), file=sys.stderr)
    os.environ.pop("RAY_ADDRESS", None)
    root = Path(tempfile.mkdtemp(prefix="se_bench_"))
    n = len(make_jobs(_study(root / "x", 1, args)))
    times: dict[str, list[float]] = {}
    digests: set[bytes] = set()

    def record(name: str, seconds: float, kpis: bytes) -> None:
        times.setdefault(name, []).append(seconds)
        digests.add(kpis)

    record("local-1 cold", *_timed(_study(root / "r0", 1, args)))  # first run in this process: builds envs
    k = 0
    for _ in range(args.repeats):
        for name, workers in (("local-1 warm", 1), ("local-2", 2)):
            k += 1
            record(name, *_timed(_study(root / f"r{k}", workers, args)))
        empty = Batch("evasive", _study(root / "x", 2, args).scenario_config(), "angle", ())
        with LocalPool() as pool:
            t0 = time.perf_counter()
            list(pool([empty] * 2, 2))
            times.setdefault("pool start-up", []).append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            list(pool([empty] * 2, 2))
            times.setdefault("pool warm round trip", []).append(time.perf_counter() - t0)
            for phase in ("cold", "warm"):
                k += 1
                record(f"local-2 pool {phase}", *_timed(_study(root / f"r{k}", 2, args), backend=pool))
        backend = RayBackend(num_cpus=2, log_to_driver=False)
        t0 = time.perf_counter()
        backend.start(2)
        times.setdefault("ray.init", []).append(time.perf_counter() - t0)
        size = default_batch_size(n, 2)
        for phase in ("cold", "warm"):
            k += 1
            cfg = _study(root / f"r{k}", 2, args)
            record(f"ray-2 {phase}", *_timed(cfg, backend=backend, batch_size=size))
        # the per-task round trip of the Ray path: empty batches (same scenario payload, no episodes)
        list(backend([empty] * 20, 2))
        t0 = time.perf_counter()
        list(backend([empty] * 200, 2))
        times.setdefault("task round trip", []).append((time.perf_counter() - t0) / 200)
        backend.close()
    one = run_batch(Batch("evasive", _study(root / "x", 1, args).scenario_config(), "angle",
                          tuple(make_jobs(_study(root / "x", 1, args))[:1])))
    result_bytes = len(pickle.dumps(one))
    shutil.rmtree(root, ignore_errors=True)
    med = {name: statistics.median(v) for name, v in times.items()}
    rows = {name: {"seconds": med[name], "episodes_per_s": n / med[name]}
            for name in ("local-1 cold", "local-1 warm", "local-2", "local-2 pool cold", "local-2 pool warm",
                         "ray-2 cold", "ray-2 warm")}
    out = {"episodes": n, "duration_s": args.duration, "batch_size": default_batch_size(n, 2),
           "ray_init_s": med["ray.init"], "ray_task_round_trip_ms": 1e3 * med["task round trip"],
           "ray_overhead_per_episode_ms": 1e3 * med["task round trip"] / default_batch_size(n, 2),
           "episode_result_kib": result_bytes / 1024, "backends": rows, "repeats": args.repeats,
           "kpis_identical": len(digests) == 1, "load_average": os.getloadavg(),
           "pool_start_up_s": med["pool start-up"], "pool_warm_round_trip_s": med["pool warm round trip"],
           "speedup_2_vs_1_workers": med["local-1 warm"] / med["local-2 pool warm"],
           "local_pool_vs_warm_ray": med["local-2 pool warm"] / med["ray-2 warm"], "calibration": calibration_line()}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"study: evasive, {n} episodes of {args.duration:g} s; median of {args.repeats} run(s); "
          f"load average {out['load_average'][0]:.1f}")
    print(f"{'backend':<13} {'run_study [s]':>14} {'episodes/s':>11}")
    for name, r in rows.items():
        print(f"{name:<13} {r['seconds']:>14.2f} {r['episodes_per_s']:>11.2f}")
    print(f"2 vs 1 workers (local-1 warm / local-2 pool warm): {out['speedup_2_vs_1_workers']:.2f}x; local pool warm "
          f"/ Ray warm: {out['local_pool_vs_warm_ray']:.2f}; pool start-up (2 workers, empty batches) "
          f"{out['pool_start_up_s']:.2f} s, on the warm pool {out['pool_warm_round_trip_s'] * 1e3:.1f} ms")
    print(f"ray.init (local instance, 2 CPUs): {out['ray_init_s']:.1f} s; task round trip "
          f"{out['ray_task_round_trip_ms']:.2f} ms; batch size {out['batch_size']} -> "
          f"{out['ray_overhead_per_episode_ms']:.2f} ms per episode; an episode result is "
          f"{out['episode_result_kib']:.0f} KiB; kpis.json identical across runs: {out['kpis_identical']}")


if __name__ == "__main__":
    main()
