"""``sharedenv trace corrective|evasive``: run one episode and draw its time traces (Figs. 8, 9).

The episode is the one a study runs for the same driver, seed and condition (the seed is the event seed in a
study's events.csv), drawn by :func:`sharedenv.report.plot_trace`: λ; T_mpc, T_motor, T_driver with ±λ;
Ṫ_mpc with its limit; yaw rate with ±r_max; e_y with the NMPC bounds; detected events shaded.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sharedenv.config import ConfigError
from sharedenv.drivers import DriverParams, load_population
from sharedenv.episode_log import EpisodeLog
from sharedenv.kpi import episode_kpis
from sharedenv.report import plot_trace
from sharedenv.study import (
    ENV_IDS,
    add_common_arguments,
    arbitration_for,
    nonnegative_int,
    parse_overrides,
    run_episode,
)

__all__ = ["pick_driver", "trace_episode", "add_parser"]


def pick_driver(population: list[DriverParams], key: str) -> DriverParams:
    """A driver by 1-based index ("3") or by name ("D3"); ValueError naming the allowed values otherwise."""
    names = [d.name for d in population]
    if key.isdigit():
        k = int(key)
        if 1 <= k <= len(population):
            return population[k - 1]
        raise ValueError(f"{key!r}: index out of range; allowed 1..{len(population)} or a name in {names}")
    for d in population:
        if d.name == key:
            return d
    raise ValueError(f"{key!r}: no such driver; allowed 1..{len(population)} or a name in {names}")


def trace_episode(use_case: str, driver: DriverParams, seed: int, arbitration: str = "shared",
                  scenario: Any = None, action_mode: str = "angle") -> EpisodeLog:
    """Run one episode (condition name or arbitration spec ``arbitration``) and return its log."""
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)

    env = gym.make(ENV_IDS[use_case], arbitration=arbitration_for(arbitration, use_case),
                   action_mode=action_mode, scenario=scenario)
    try:
        return run_episode(env, driver, seed)
    finally:
        env.close()


def _trace_cli(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    try:
        population = load_population(args.population)
    except ConfigError as exc:
        parser.error(f"argument --population: {exc}")
    try:
        driver = pick_driver(population, args.driver)
    except ValueError as exc:
        parser.error(f"argument --driver: {exc}")
    try:
        from sharedenv.scenario import load_scenario

        overrides = parse_overrides(args.overrides) or None
        scenario = load_scenario(args.scenario or args.use_case, overrides=overrides)
        if scenario.use_case != args.use_case:
            raise ConfigError(f"{scenario.name!r} is a {scenario.use_case!r} scenario")
    except (ConfigError, ValueError) as exc:
        parser.error(f"argument --scenario/--set: {exc}")
    try:
        from sharedenv.arbitration import make_arbitration

        make_arbitration(arbitration_for(args.arbitration, args.use_case), args.use_case)
    except (ValueError, TypeError) as exc:
        parser.error(f"argument --arbitration: {exc}")
    log = trace_episode(args.use_case, driver, args.seed, args.arbitration, scenario, args.action_mode)
    out = Path(args.out or f"runs/trace_{args.use_case}_{driver.name}_{args.seed}.png")
    plot_trace(log, args.use_case, out)
    kpis = episode_kpis(log, args.use_case)
    print(f"{args.use_case}, driver {driver.name}, seed {args.seed}, {args.arbitration} "
          f"({arbitration_for(args.arbitration, args.use_case)}): {kpis.steps} steps, "
          f"{len(kpis.events)} events"
          f"{', crashed' if kpis.crashed else ''}{', road departure' if kpis.road_departure else ''}")
    for ev in kpis.events:
        print(f"  event {ev.index}: t {ev.t_start:.2f}-{ev.t_end:.2f} s, {ev.outcome}, TTC {ev.ttc:.3g} s, "
              f"DTC {ev.dtc:.3g} m, lateral deviation {ev.lateral_deviation:.3g} m")
    if args.log:
        print(f"episode log: {log.save(args.log)}")
    print(f"trace: {out}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv trace corrective|evasive``."""
    p = subparsers.add_parser("trace", help="run one episode and draw its time traces (Figs. 8/9)",
                              description=__doc__.splitlines()[0])
    add_common_arguments(p)
    p.add_argument("--driver", required=True, metavar="K|NAME",
                   help="driver: 1-based index into the population or its name (e.g. D3)")
    p.add_argument("--seed", type=nonnegative_int, required=True, metavar="S",
                   help="episode seed (a study's event seed, see its events.csv)")
    p.add_argument("--arbitration", default="shared", metavar="NAME",
                   help="baseline | shared | an arbitration variant (manual, fixed:4, fuzzy, rules)")
    p.add_argument("--out", default=None, metavar="PNG",
                   help="figure path (default: runs/trace_<use_case>_<driver>_<seed>.png)")
    p.add_argument("--log", default=None, metavar="NPZ", help="also save the episode log")
    p.set_defaults(func=_trace_cli, parser=p)
    return p
