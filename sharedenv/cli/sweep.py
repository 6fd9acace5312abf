"""``sharedenv sweep``: run a grid of studies from a sweep TOML.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sharedenv.cli.study import positive_int
from sharedenv.study.jobs import StudyConfigError, make_jobs
from sharedenv.study.run import WorkerLostError
from sharedenv.study.sweep import SweepError, load_sweep, run_sweep

__all__ = ["add_parser"]


def _sweep_cli(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    if args.address is not None and args.backend != "ray":
        parser.error("argument --address: needs --backend ray")
    try:
        config = load_sweep(args.sweep)
    except SweepError as exc:
        parser.error(str(exc))
    out = Path(args.out or f"runs/sweeps/{Path(args.sweep).stem}")
    n_jobs = sum(len(make_jobs(config.study_config(r, out, args.workers))) for r in config.rows())
    print(f"sweep {args.sweep}: {len(config.rows())} rows, {n_jobs} episodes, backend {args.backend} "
          f"-> {out}",
          file=sys.stderr)
    from sharedenv.study.ray_backend import select_backend

    try:
        with select_backend(args.backend, args.address, args.workers, n_jobs, args.batch_size) as (be, size):
            run_sweep(config, out, args.workers, be, size, progress=not args.no_progress)
    except SweepError as exc:  # a scenario or population file changed since validation
        parser.error(str(exc))
    except StudyConfigError as exc:  # RayAddressError: nothing at --address
        parser.error(f"argument {exc.field}: {exc.detail}")
    except KeyboardInterrupt:
        print(f"interrupted: finished episodes are kept under {out}/studies; rerun to resume",
              file=sys.stderr)
        return 130
    except WorkerLostError as exc:
        print(f"{parser.prog}: error: {exc} (under {out}/studies)", file=sys.stderr)
        return 1
    print((out / "sweep.md").read_text(encoding="utf-8"))
    print(f"table: {out / 'sweep.md'} (.csv, .json), plot: {out / 'sweep.png'}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv sweep SWEEP.toml``."""
    p = subparsers.add_parser(
        "sweep", help="run a grid of studies (arbitration variants × populations × scenarios)",
        description="Run one study per row of variants × populations × scenarios (SWEEP.toml) and write a "
                    "table (sweep.md/.csv/.json) and plot (sweep.png) comparing them with confidence "
                    "intervals.")
    p.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (e.g. scenarios/sweeps/authority.toml)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray tasks")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT|ray://HOST:PORT",
                   help="Ray cluster (with --backend ray; default: a private local instance with --workers "
                        "CPUs)")
    p.add_argument("--workers", type=positive_int, default=2, metavar="K",
                   help="local worker processes / CPUs of the local Ray instance (default: 2)")
    p.add_argument("--batch-size", type=positive_int, default=None, metavar="N",
                   help="episodes per task (default: automatic, ≤ 4 for the local pool, ≤ 8 for Ray)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: runs/sweeps/<file stem>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_sweep_cli, parser=p)
    return p
