"""Study backends: episodes per second of one study on local 1 / 2 workers and Ray (2 CPUs); start-up; a sweep.

    .venv/bin/python benchmarks/bench_backends.py [--drivers 4] [--events 2] [--duration 20] [--repeats 1]
    .venv/bin/python benchmarks/bench_backends.py --sweep scenarios/sweeps/authority.toml [--repeats 1]

The study: ``--use-case`` (evasive by default), ``--drivers`` × ``--events`` × {baseline, shared}, ``--duration`` s
episodes, each run into a fresh folder (nothing resumed). Measured, each as the wall time of ``run_study``
(reports included):

* worker start-up, first of all (nothing started yet): a fresh :class:`sharedenv.study.run.LocalPool` with 2
  workers, from :meth:`~sharedenv.study.run.LocalPool.start` to each worker's initializer having finished
  (``first worker``: the fork server's imports + one fork; ``further worker``: how much later the last one was
  ready), and the same for a second fresh pool of the same process (the fork server runs already);
* ``local-1 cold`` / ``warm``: in-process, the first run (builds the envs) and later runs (envs cached in
  the process); ``local-2``: ``local_backend`` with 2 workers (a pool that lives for one study: pays the
  workers' start-up and env construction every time);
* ``local-2 pool cold`` / ``warm``: one :class:`sharedenv.study.run.LocalPool` with 2 workers kept for two
  studies, as ``sharedenv sweep`` / ``study`` keep it for the whole command (the second study pays no
  start-up); ``2 vs 1 workers`` = local-1 warm / local-2 pool warm; the pool's round trip of two empty
  batches when warm;
* ``ray-2 cold``: a fresh local Ray instance with 2 CPUs, the study's first run (workers start, import,
  build envs); the ``ray.init`` time is reported separately;
* ``ray-2 warm``: the same study again on the same instance (workers and their envs reused).

With ``--sweep FILE`` the sweep instead (:func:`sharedenv.study.sweep.run_sweep`, reports and table included):
``sweep local`` as ``sharedenv sweep FILE --workers 2`` runs it (a fresh pool, cold), and on a local Ray
instance with 2 CPUs started beforehand, ``sweep ray cold`` (its first sweep: Ray workers start) and
``sweep ray warm`` (the next one; batch size as the CLI picks it); ``local / Ray warm`` is the ratio (medians
of ``--repeats``); sweep.json must be identical across all runs.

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
from sharedenv.study.run import LocalPool, run_batch, run_study

# Ray and the sweep (scipy) are imported in main(): a pool worker runs this file's top level again


def _study(out: Path, workers: int, args: argparse.Namespace) -> StudyConfig:
    return StudyConfig(use_case=args.use_case, n_drivers=args.drivers, n_events=args.events, workers=workers,
                       out=str(out), overrides={"duration": args.duration})


def _timed(config: StudyConfig, **kw: object) -> tuple[float, bytes]:
    t0 = time.perf_counter()
    run_study(config, progress=False, **kw)  # type: ignore[arg-type]
    return time.perf_counter() - t0, (Path(config.out) / "kpis.json").read_bytes()


def _start_up(workers: int = 2) -> tuple[float, float]:
    """(first worker ready, last worker ready - first) [s] of a fresh pool, from ``start`` on."""
    with LocalPool() as pool:
        t0 = time.time()
        pool.start(workers)
        ready = [t for _, t in pool.ready()]
    return ready[0] - t0, ready[-1] - ready[0]


def _timed_sweep(path: str, out: Path, **kw: object) -> tuple[float, bytes]:
    from sharedenv.study.sweep import load_sweep, run_sweep

    t0 = time.perf_counter()
    run_sweep(load_sweep(path), out, workers=2, progress=False, **kw)  # type: ignore[arg-type]
    return time.perf_counter() - t0, (out / "sweep.json").read_bytes()


def _sweep(args: argparse.Namespace, root: Path, load_start: float) -> None:
    """The ``--sweep`` mode: the sweep on a fresh local pool, and on a started Ray instance (cold, warm)."""
    from sharedenv.study.ray_backend import RayBackend, default_batch_size
    from sharedenv.study.sweep import load_sweep

    cfg = load_sweep(args.sweep)
    n = sum(len(make_jobs(cfg.study_config(r, root, 2))) for r in cfg.rows())
    times: dict[str, list[float]] = {}
    tables: set[bytes] = set()
    for k in range(args.repeats):
        seconds, table = _timed_sweep(args.sweep, root / f"local{k}")  # a fresh LocalPool, as the CLI
        times.setdefault("local", []).append(seconds)
        tables.add(table)
        with RayBackend(num_cpus=2, log_to_driver=False) as backend:
            backend.start(2)
            for phase in ("cold", "warm"):
                seconds, table = _timed_sweep(args.sweep, root / f"ray-{phase}{k}", backend=backend,
                                              batch_size=default_batch_size(n, 2))
                times.setdefault(f"ray {phase}", []).append(seconds)
                tables.add(table)
    med = {name: statistics.median(v) for name, v in times.items()}
    print(f"sweep {args.sweep}: {len(cfg.rows())} rows, {n} episodes; median of {args.repeats} run(s); load "
          f"average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")
    print(f"local (fresh pool, 2 workers) {med['local']:.1f} s; Ray (local instance, 2 CPUs, started "
          f"beforehand): cold {med['ray cold']:.1f} s, warm {med['ray warm']:.1f} s; local / Ray warm "
          f"{med['local'] / med['ray warm']:.2f}; sweep.json identical across runs: {len(tables) == 1}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--use-case", choices=("evasive", "corrective"), default="evasive")
    ap.add_argument("--drivers", type=int, default=4)
    ap.add_argument("--events", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--sweep", default=None, metavar="FILE", help="time this sweep instead: local pool vs Ray")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from sharedenv.study.ray_backend import RayBackend, default_batch_size

    print(calibration_line(), file=sys.stderr)
    os.environ.pop("RAY_ADDRESS", None)
    root = Path(tempfile.mkdtemp(prefix="se_bench_"))
    load_start = os.getloadavg()[0]
    if args.sweep:
        _sweep(args, root, load_start)
        shutil.rmtree(root, ignore_errors=True)
        return
    n = len(make_jobs(_study(root / "x", 1, args)))
    times: dict[str, list[float]] = {}
    digests: set[bytes] = set()

    def record(name: str, seconds: float, kpis: bytes) -> None:
        times.setdefault(name, []).append(seconds)
        digests.add(kpis)

    first, further = _start_up()       # before anything started a fork server
    later_first, later_further = _start_up()
    record("local-1 cold", *_timed(_study(root / "r0", 1, args)))  # first run in this process: builds envs
    k = 0
    for _ in range(args.repeats):
        for name, workers in (("local-1 warm", 1), ("local-2", 2)):
            k += 1
            record(name, *_timed(_study(root / f"r{k}", workers, args)))
        cfg2 = _study(root / "x", 2, args)
        empty = Batch(args.use_case, cfg2.scenario_config(), cfg2.action_mode, ())
        with LocalPool() as pool:
            for phase in ("cold", "warm"):
                k += 1
                record(f"local-2 pool {phase}", *_timed(_study(root / f"r{k}", 2, args), backend=pool))
            t0 = time.perf_counter()
            list(pool([empty] * 2, 2))
            times.setdefault("pool warm round trip", []).append(time.perf_counter() - t0)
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
    cfg1 = _study(root / "x", 1, args)
    one = run_batch(Batch(args.use_case, cfg1.scenario_config(), cfg1.action_mode, tuple(make_jobs(cfg1)[:1])))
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
           "first_worker_ready_s": first, "further_worker_after_first_s": further,
           "later_pool_first_worker_ready_s": later_first, "later_pool_further_worker_s": later_further,
           "pool_warm_round_trip_s": med["pool warm round trip"],
           "speedup_2_vs_1_workers": med["local-1 warm"] / med["local-2 pool warm"],
           "local_pool_vs_warm_ray": med["local-2 pool warm"] / med["ray-2 warm"],
           "calibration": calibration_line()}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"study: {args.use_case}, {n} episodes of {args.duration:g} s; median of {args.repeats} run(s); "
          f"load average {load_start:.1f} at the start, {out['load_average'][0]:.1f} at the end")
    print(f"{'backend':<17} {'run_study [s]':>14} {'episodes/s':>11}")
    for name, r in rows.items():
        print(f"{name:<17} {r['seconds']:>14.2f} {r['episodes_per_s']:>11.2f}")
    print(f"2 vs 1 workers (local-1 warm / local-2 pool warm): {out['speedup_2_vs_1_workers']:.2f}x; local pool warm "
          f"/ Ray warm: {out['local_pool_vs_warm_ray']:.2f}")
    print(f"worker start-up (2 workers): first pool: first worker ready after {first:.2f} s, the other "
          f"{further:.3f} s later; a later pool: {later_first:.3f} s / {later_further:.3f} s; warm pool round "
          f"trip {out['pool_warm_round_trip_s'] * 1e3:.1f} ms")
    print(f"ray.init (local instance, 2 CPUs): {out['ray_init_s']:.1f} s; task round trip "
          f"{out['ray_task_round_trip_ms']:.2f} ms; batch size {out['batch_size']} -> "
          f"{out['ray_overhead_per_episode_ms']:.2f} ms per episode; an episode result is "
          f"{out['episode_result_kib']:.0f} KiB; kpis.json identical across runs: {out['kpis_identical']}")


if __name__ == "__main__":
    main()
