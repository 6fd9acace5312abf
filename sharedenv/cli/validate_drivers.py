"""``sharedenv validate-drivers``: the scripted population in manual mode against published human statistics.

Writes ``OUT/driver-validation.md`` (every statistic with its source, model value, band, pass/fail),
``OUT/driver-validation.json`` and ``OUT/driver-validation.png``; prints the table. Exit code 0 also when a
statistic is outside its band (the report says so); 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from sharedenv.cli.main import int_at_least

__all__ = ["add_parser"]


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this report (every option explicit)."""
    parts = ["sharedenv validate-drivers", f"--population {args.population}", f"--episodes {args.episodes}",
             f"--seed {args.seed}", f"--action-mode {args.action_mode}", f"--out {args.out}"]
    if args.drivers:
        parts.append(f"--drivers {args.drivers}")
    return " ".join(parts)


def _run(args: argparse.Namespace) -> int:
    from sharedenv.config import ConfigError
    from sharedenv.drivers.validation import ValidationConfig, report_markdown, run_validation, save_figures

    try:
        config = ValidationConfig(population=args.population, episodes=args.episodes, seed=args.seed,
                                  action_mode=args.action_mode, drivers=args.drivers)
        result = run_validation(config, progress=None if args.quiet else (lambda m: print(m, file=sys.stderr)))
    except (ConfigError, ValueError) as exc:
        print(f"sharedenv validate-drivers: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    text = report_markdown(result, command=_command(args))
    (out / "driver-validation.md").write_text(text, encoding="utf-8")
    doc: dict[str, Any] = {"config": dataclasses.asdict(config), "rows": [
        {"key": r.reference.key, "statistic": r.reference.statistic, "human": r.reference.value,
         "source": r.reference.source, "quality": r.reference.quality, "model": r.model, "n": r.n,
         "band": [r.reference.low, r.reference.high], "passed": r.passed} for r in result.rows]}
    (out / "driver-validation.json").write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n", encoding="utf-8")
    if not args.no_figures:
        save_figures(result, out)
    print(text)
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("validate-drivers", help="compare the scripted population with published human data",
                              description=__doc__.splitlines()[0])
    p.add_argument("--population", default="default", help="population name or TOML path (default: default)")
    p.add_argument("--episodes", type=int_at_least(1), default=3, help="episodes per driver and situation")
    p.add_argument("--drivers", type=int_at_least(0), default=0, help="only the first N drivers (0: all)")
    p.add_argument("--seed", type=int_at_least(0), default=2024, help="seed of the episode seeds")
    p.add_argument("--action-mode", default="angle+pedal", choices=("angle", "torque", "angle+pedal",
                                                                    "torque+pedal"),
                   help="the drivers' input: steering angle or torque, +pedal: they also brake / accelerate")
    p.add_argument("--out", default="runs/driver-validation", help="output folder")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_run)
    return p
