"""``sharedenv trace``: run one episode and draw its time traces.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sharedenv.cli.study import add_common_arguments, nonnegative_int, scenario_arguments
from sharedenv.drivers.population import scripted_population
from sharedenv.kpi import episode_kpis
from sharedenv.study.jobs import arbitration_for
from sharedenv.study.report import plot_trace
from sharedenv.study.trace import pick_driver, trace_episode
from sharedenv.validation import ConfigError

__all__ = ["add_parser"]

def _trace_cli(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    try:
        population = scripted_population(args.population)
    except ConfigError as exc:
        parser.error(f"argument --population: {exc}")
    try:
        driver = pick_driver(population, args.driver)
    except ValueError as exc:
        parser.error(f"argument --driver: {exc}")
    _, scenario = scenario_arguments(parser, args.use_case, args.scenario, args.overrides)
    try:
        from sharedenv.control.arbitration import make_arbitration

        make_arbitration(arbitration_for(args.arbitration, args.use_case), args.use_case)
    except (ValueError, TypeError) as exc:
        parser.error(f"argument --arbitration: {exc}")
    log = trace_episode(args.use_case, driver, args.seed, args.arbitration, scenario, args.action_mode,
                        args.exposure)
    out = Path(args.out or f"runs/trace_{args.use_case}_{driver.name}_{args.seed}.png")
    plot_trace(log, args.use_case, out)
    kpis = episode_kpis(log, args.use_case)
    print(f"{args.use_case}, driver {driver.name}, seed {args.seed}, {args.arbitration} "
          f"({arbitration_for(args.arbitration, args.use_case)}), exposure {args.exposure}: {kpis.steps} steps, "
          f"{len(kpis.events)} events"
          f"{', crashed' if kpis.crashed else ''}{', road departure' if kpis.road_departure else ''}")
    for ev in kpis.events:
        print(f"  event {ev.key}: t {ev.t_start:.2f}-{ev.t_end:.2f} s, {ev.outcome}, TTC {ev.ttc:.3g} s, "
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
    p.add_argument("--exposure", type=nonnegative_int, default=0, metavar="K",
                   help="the driver's prior exposure: lane invasions met before (default 0, a surprise); to "
                        "rerun a study's episode give its event index k (the _e<k> of its episode file; 0 "
                        "for every episode of a --no-repeated-exposure study)")
    p.add_argument("--arbitration", default="shared", metavar="NAME",
                   help="baseline | shared | an arbitration variant (manual, fixed:4, fuzzy, rules)")
    p.add_argument("--out", default=None, metavar="PNG",
                   help="figure path (default: runs/trace_<use_case>_<driver>_<seed>.png)")
    p.add_argument("--log", default=None, metavar="NPZ", help="also save the episode log")
    p.set_defaults(func=_trace_cli, parser=p)
    return p
