"""``sharedenv study``: run an in-silico study from the command line.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Iterable
from typing import Any

from sharedenv.cli.main import int_at_least
from sharedenv.config import ACTION_MODES
from sharedenv.kpi import USE_CASES
from sharedenv.study.jobs import DEFAULT_EPISODES, StudyConfig, StudyConfigError, make_jobs
from sharedenv.study.report import MIN_EVENTS
from sharedenv.study.run import WorkerLostError, kpi_table, run_study
from sharedenv.validation import ConfigError
from sharedenv.world.scenario import ScenarioConfig, load_scenario

__all__ = ["add_parser"]


_FLAGS = {"use_case": "use_case", "drivers": "--population", "n_drivers": "--drivers",
          "n_events": "--events", "conditions": "--conditions", "seed": "--seed", "workers": "--workers",
          "scenario": "--scenario", "overrides": "--set", "action_mode": "--action-mode",
          "out": "--out", "kpi": "--kpi", "repeated_exposure": "--no-repeated-exposure",
          "trusted": "--trust"}


positive_int = int_at_least(1)
"""argparse type: an integer ≥ 1."""
nonnegative_int = int_at_least(0)
"""argparse type: an integer ≥ 0."""


def condition_list(text: str) -> tuple[str, ...]:
    """argparse type: comma-separated condition names (at least one)."""
    names = tuple(s.strip() for s in text.split(","))
    if not names or any(not n for n in names):
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated names, e.g. baseline,shared")
    return names


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (dotted keys, TOML values: 20.0, [150.0, 150.0], true) -> nested overrides."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{item!r}: expected KEY=VALUE, e.g. duration=20.0 or "
                             "driver.visibility=[150.0,150.0]")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = parsed
    return out


def scenario_arguments(parser: argparse.ArgumentParser, use_case: str, scenario: str | None,
                       items: Iterable[str]) -> tuple[dict[str, Any], ScenarioConfig]:
    """The ``--set`` overrides and the scenario of ``--scenario`` with them applied; a bad value exits 2 naming
    the flag at fault (the scenario file for ``--scenario``, the key for ``--set``)."""
    try:
        base = load_scenario(scenario or use_case)
        if base.use_case != use_case:
            raise ConfigError(f"{base.name!r} is a {base.use_case!r} scenario; the use case here is {use_case!r}")
    except ConfigError as exc:
        parser.error(f"argument --scenario: {exc}")
    try:
        overrides = parse_overrides(items)
        merged = load_scenario(base, overrides=overrides) if overrides else base   # errors name the key, no file
        if merged.use_case != use_case:
            raise ConfigError(f"use_case = {merged.use_case!r}; the use case here is {use_case!r}")
    except (ConfigError, ValueError) as exc:
        parser.error(f"argument --set: {exc}")
    return overrides, load_scenario(scenario or use_case, overrides=overrides or None)


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by ``study`` and ``trace``: use case, population, scenario, overrides, action mode."""
    p.add_argument("use_case", choices=USE_CASES, help="corrective (overtaking in fog) or evasive (a motorcycle "
                   "invades the lane)")
    p.add_argument("--population", default="default", metavar="NAME|PATH",
                   help="driver population: shipped name or TOML path (default: default); study: scripted, "
                        "surrogate and recorded drivers in any mixture, or a folder of recorded sessions")
    p.add_argument("--scenario", default=None, metavar="NAME|PATH", help="scenario (default: the use case's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="scenario override, TOML value, dotted key (repeatable), e.g. --set duration=20.0")
    p.add_argument("--action-mode", choices=ACTION_MODES, default="angle+pedal",
                   help="the drivers' input: steering angle or torque, +pedal: they also brake / accelerate")


def _study_cli(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    if args.address is not None and args.backend != "ray":
        parser.error("argument --address: needs --backend ray")
    overrides, _ = scenario_arguments(parser, args.use_case, args.scenario, args.overrides)
    try:
        kpi = parse_overrides(args.kpi)
    except ValueError as exc:
        parser.error(f"argument --kpi: {exc}")
    try:
        config = StudyConfig(use_case=args.use_case, drivers=args.population, n_drivers=args.drivers,
                             n_events=args.events, conditions=args.conditions, seed=args.seed,
                             workers=args.workers, out=args.out or f"runs/{args.use_case}",
                             scenario=args.scenario, overrides=overrides, action_mode=args.action_mode,
                             kpi=kpi, repeated_exposure=not args.no_repeated_exposure, trusted=args.trust)
    except StudyConfigError as exc:
        parser.error(f"argument {_FLAGS.get(exc.field, exc.field)}: {exc.detail}")
    if config.recorded:
        print(f"{config.use_case} study of the recorded sessions in {config.drivers} -> {config.out}",
              file=sys.stderr)
    else:
        print(f"{config.use_case} study: {len(config.selected_drivers())} drivers × {config.n_events} "
              f"episodes × {len(config.conditions)} conditions = {len(make_jobs(config))} episodes, "
              f"{config.workers} workers -> {config.out}", file=sys.stderr)
    try:
        if args.backend == "local":
            result = run_study(config, progress=not args.no_progress)
        else:  # Ray tasks (sharedenv/study/ray_backend.py), local instance or --address
            from sharedenv.study.ray_backend import select_backend

            n_jobs = len(make_jobs(config))
            with select_backend(args.backend, args.address, config.workers, n_jobs) as (be, n):
                result = run_study(config, progress=not args.no_progress, backend=be, batch_size=n)
    except StudyConfigError as exc:
        parser.error(f"argument {_FLAGS.get(exc.field, exc.field)}: {exc.detail}")
    except KeyboardInterrupt:
        print(f"interrupted: finished episodes are kept in {config.out}/episodes; rerun the same command to "
              "resume", file=sys.stderr)
        return 130
    except WorkerLostError as exc:
        print(f"{parser.prog}: error: {exc} (in {config.out}/episodes)", file=sys.stderr)
        return 1
    print(kpi_table(result.kpis))
    print()
    label = "correction" if config.use_case == "corrective" else "evasion"
    for c, recs in result.records.items():
        n_ev = sum(len(r.kpis.events) for r in recs)
        if n_ev == 0:
            print(f"WARNING: condition {c!r}: no {label} events in {len(recs)} episodes: the drivers never "
                  "produced the situation this study measures", file=sys.stderr)
        elif n_ev < MIN_EVENTS:
            print(f"WARNING: condition {c!r}: {n_ev} {label} events (< {MIN_EVENTS}): too few for a verdict; "
                  "use more --events or --drivers", file=sys.stderr)
    t = result.timing
    scored = f", {result.episodes_scored} recorded scored" if result.episodes_scored else ""
    print(f"{result.episodes_run} episodes run, {result.episodes_resumed} resumed{scored}, {t['run_time_s']:.1f} s "
          f"wall time; report: {result.paths['report']}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv study corrective|evasive``."""
    p = subparsers.add_parser(
        "study", help="run an in-silico study (drivers × events × conditions) and write its KPI report",
        description="Run the paper's protocol in silico: a driver population × events × conditions with "
                    "common random numbers; writes kpis.json, events.csv, report.md, figures and "
                    "timing.json.")
    add_common_arguments(p)
    p.add_argument("--drivers", type=positive_int, default=None, metavar="N",
                   help="use the first N drivers of the population (default: all, 8)")
    p.add_argument("--events", type=positive_int, default=None, metavar="N",
                   help="episodes per driver and condition (default: "
                        + ", ".join(f"{n} {u}" for u, n in DEFAULT_EPISODES.items())
                        + "; at least 40 events per condition)")
    p.add_argument("--conditions", type=condition_list, default=("baseline", "shared"), metavar="A,B,...",
                   help="conditions: baseline, shared or arbitration variants like fixed:4 (default: "
                        "baseline,shared)")
    p.add_argument("--seed", type=nonnegative_int, default=0, metavar="S", help="study seed (default: 0)")
    p.add_argument("--workers", type=positive_int, default=2, metavar="K",
                   help="worker processes (default: 2)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: runs/<use_case>)")
    p.add_argument("--kpi", action="append", default=[], metavar="KEY=VALUE",
                   help="KPI threshold override (a KpiConfig field, repeatable), e.g. --kpi off_road_evasive=1.0 "
                        "(default: the paper's thresholds)")
    p.add_argument("--no-repeated-exposure", action="store_true",
                   help="every episode is the driver's first encounter of the critical event (a surprise, "
                        "Green 2000); default: episode k runs with prior exposure k, so from the second on an "
                        "evasion is 'unexpected but common' (StudyConfig.repeated_exposure)")
    p.add_argument("--trust", action="store_true",
                   help="let the population's surrogate zips that the safe loader cannot read (foreign SB3 zips) "
                        "be loaded by SB3, which unpickles them and so can run code from them: only for files "
                        "whose origin you trust (default: refuse them)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray tasks (a local Ray instance with --workers "
                        "CPUs, or the cluster at --address)")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT|ray://HOST:PORT",
                   help="Ray cluster to run on (with --backend ray; default: a private local instance)")
    p.set_defaults(func=_study_cli, parser=p)
    return p
