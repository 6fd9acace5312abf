"""Evaluation of the shipped surrogate drivers (docs/surrogates.md, docs/surrogates.json).

Three parts, each on fixed seeds, deterministic policies, the shipped scenarios, action mode "angle+pedal":

1. **Manoeuvres** (:mod:`sharedenv.drivers.maneuvers`): per driver, episodes with an overtake attempt, a
   completed overtake, an abort, a crash, a road departure (corrective), evasions (evasive), as k/n with Wilson
   95 % intervals, beside the scripted population (the demonstrators, with and without the scenario's overtake
   cue) and, for the corrective use case, in the clear-oncoming-lane variant (``oncoming.count = 0``); the
   population row drives episode k with surrogate k mod n, as the scripted rows drive driver k mod 8.
2. **Human-likeness**: ``sharedenv validate-drivers`` statistics (:mod:`sharedenv.drivers.validation`) of the
   surrogate populations beside the scripted population's (docs/driver-validation.json).
3. **Co-adaptation**: the surrogate trained under manual driving and the one trained with fuzzy arbitration in
   the loop, each driven under both arbitrations (manoeuvres plus the per-episode driver effort and conflict
   time, :mod:`sharedenv.kpi`).

    python benchmarks/surrogates_report.py --episodes 30 --out docs
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.config import ENV_IDS
from sharedenv.drivers.maneuvers import drive, summary
from sharedenv.drivers.population import load_population, scripted_population
from sharedenv.drivers.scripted import ScriptedDriver
from sharedenv.drivers.surrogate import SurrogateDriver, read_metadata, surrogate_dir, surrogate_names
from sharedenv.drivers.validation import ValidationConfig, run_validation
from sharedenv.kpi import episode_kpis
from sharedenv.study.stats import wilson

MODE = "angle+pedal"
POPULATIONS = ("surrogates-corrective", "surrogates-evasive")
FIRST_SEED = 1000
"""Evaluation seeds FIRST_SEED, FIRST_SEED + 1, ... (disjoint from the training seeds)."""


def _env(use_case: str, arbitration: str, overrides: dict[str, Any] | None = None) -> Any:
    return gym.make(ENV_IDS[use_case], arbitration=arbitration, action_mode=MODE, scenario=overrides or None)


def _scripted_factory(env: Any, cue: bool) -> Any:
    drivers = scripted_population("default")

    def make(seed: int) -> ScriptedDriver:
        base = env.unwrapped
        params = drivers[seed % len(drivers)]
        params = dataclasses.replace(params, overtake_delay=base.episode_spec.overtake_time if cue else 0.0)
        d = ScriptedDriver(params, action_mode=MODE, dt=base.plant_config.rates.control_dt,
                           driver_input=base.driver_input, overtake=base.episode_spec.truck_enabled)
        d.reset(seed)
        return d
    return make


def _surrogate_factory(name: str) -> Any:
    driver = SurrogateDriver.load(name)

    def make(seed: int) -> SurrogateDriver:
        driver.reset(seed)
        return driver
    return make


def _population_factory(population: str) -> Any:
    """The surrogates of a population, episode seed k driven by surrogate k mod n (as the scripted rows)."""
    drivers = [SurrogateDriver.load(spec.path) for spec in load_population(population)]

    def make(seed: int) -> SurrogateDriver:
        driver = drivers[seed % len(drivers)]
        driver.reset(seed)
        return driver
    return make


def _cell(env: Any, make: Any, use_case: str, episodes: int) -> dict[str, Any]:
    return summary(drive(env, make, range(FIRST_SEED, FIRST_SEED + episodes), use_case))


def _with_kpis(env: Any, make: Any, use_case: str, episodes: int) -> dict[str, Any]:
    """Manoeuvre counts plus the mean driver effort [N·m] and conflict time [s] per episode."""
    from sharedenv.drivers.maneuvers import maneuver_stats

    stats, effort, conflict = [], [], []
    for seed in range(FIRST_SEED, FIRST_SEED + episodes):
        obs, _ = env.reset(seed=seed)
        driver = make(seed)
        while True:
            obs, _, terminated, truncated, _ = env.step(driver.predict(obs, deterministic=True)[0])
            if terminated or truncated:
                break
        log = env.unwrapped.episode_log
        stats.append(maneuver_stats(log, use_case, seed))
        k = episode_kpis(log, use_case)
        effort.append(k.driver_effort)
        conflict.append(k.conflict_time)
    return {**summary(stats), "driver_effort_mean": float(np.mean(effort)),
            "conflict_time_mean": float(np.mean(conflict))}


def _fmt_rate(k: int, n: int) -> str:
    p, lo, hi = wilson(k, n)
    return "–" if p is None else f"{k}/{n} ({100 * p:.0f} %, {100 * lo:.0f}–{100 * hi:.0f})"  # type: ignore[operator]


def maneuvers(episodes: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for use_case, variants in (("corrective", {"shipped": None, "clear": {"oncoming": {"count": 0}}}),
                               ("evasive", {"shipped": None})):
        names = [n for n in surrogate_names() if read_metadata(surrogate_dir() / f"{n}.zip")["use_case"] == use_case
                 and read_metadata(surrogate_dir() / f"{n}.zip")["arbitration"] == "manual"]
        for variant, overrides in variants.items():
            env = _env(use_case, "manual", overrides)
            rows: dict[str, Any] = {}
            rows["scripted D1-D8 (no cue)"] = _cell(env, _scripted_factory(env, cue=False), use_case, episodes)
            if use_case == "corrective":
                rows["scripted D1-D8 (study: overtake cue)"] = _cell(env, _scripted_factory(env, cue=True),
                                                                     use_case, episodes)
            pop = f"surrogates-{use_case}"
            members = ", ".join(s.name for s in load_population(pop))
            rows[f"population {pop} ({members})"] = _cell(env, _population_factory(pop), use_case, episodes)
            for name in names:
                rows[name] = _cell(env, _surrogate_factory(name), use_case, episodes)
            out[f"{use_case}/{variant}"] = rows
            env.close()
    return out


def coadaptation(episodes: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for arbitration in ("manual", "fuzzy"):
        env = _env("corrective", arbitration)
        for name in (n for n in ("corrective-ppo", "corrective-ppo-fuzzy") if n in surrogate_names()):
            out[f"{name} under {arbitration}"] = _with_kpis(env, _surrogate_factory(name), "corrective", episodes)
        out[f"scripted D1-D8 (no cue) under {arbitration}"] = _with_kpis(
            env, _scripted_factory(env, cue=False), "corrective", episodes)
        env.close()
    return out


def human_likeness(episodes: int) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    scripted = json.loads((Path(__file__).resolve().parents[1] / "docs" / "driver-validation.json").read_text())
    for r in scripted["rows"]:
        rows[r["key"]] = {"statistic": r["statistic"], "human": r["human"], "band": r["band"],
                          "scripted": r["model"], "scripted_n": r["n"]}
    for pop in POPULATIONS:
        result = run_validation(ValidationConfig(population=pop, episodes=episodes, action_mode=MODE))
        for r in result.rows:
            rows[r.reference.key][pop] = r.model
            rows[r.reference.key][f"{pop}_n"] = r.n
    return rows


def _num(x: Any) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3g}"


def markdown(doc: dict[str, Any], command: str) -> str:
    doc = {"maneuvers": {}, "human_likeness": {}, "coadaptation": {}, **doc}
    lines = ["# Surrogate drivers: evaluation", "", f"Written by `{command}` (benchmarks/surrogates_report.py); "
             f"seeds {FIRST_SEED}–{FIRST_SEED + doc['episodes'] - 1}, deterministic policies, action mode "
             f"`{MODE}`. Rates are episodes k/n (%, Wilson 95 % interval).", ""]
    heads = {"corrective": ["attempted", "completed", "aborted", "crashed", "road_departure"],
             "evasive": ["evaded", "crashed", "road_departure"]}
    for key, rows in doc["maneuvers"].items():
        use_case, variant = key.split("/")
        title = {"corrective/shipped": "Corrective, shipped scenario (fog, oncoming cars), manual driving",
                 "corrective/clear": "Corrective, oncoming lane clear (`oncoming.count = 0`), manual driving",
                 "evasive/shipped": "Evasive, shipped scenario (the motorcycle's invasion), manual driving"}[key]
        lines += [f"## {title}", "", "| driver | " + " | ".join(heads[use_case]) + " |",
                  "|---|" + "---|" * len(heads[use_case])]
        for name, s in rows.items():
            lines.append(f"| {name} | " + " | ".join(_fmt_rate(s[h], s["episodes"]) for h in heads[use_case]) + " |")
        lines.append("")
    lines += ["## Human-likeness (`sharedenv validate-drivers` statistics)", "",
              "| statistic | human (band) | scripted D1-D8 (n) | corrective surrogates (n) | evasive surrogates (n) |",
              "|---|---|---|---|---|"]
    for r in doc["human_likeness"].values():
        lines.append(f"| {r['statistic']} | {r['human']} [{r['band'][0]}, {r['band'][1]}] | "
                     f"{_num(r['scripted'])} ({r['scripted_n']}) | "
                     f"{_num(r.get('surrogates-corrective'))} ({r.get('surrogates-corrective_n', 0)}) | "
                     f"{_num(r.get('surrogates-evasive'))} ({r.get('surrogates-evasive_n', 0)}) |")
    lines += ["", "## Co-adaptation: trained under manual vs with fuzzy arbitration in the loop", "",
              "| driver, driven under | attempted | completed | aborted | crashed | driver effort [N·m] | "
              "conflict time [s] |", "|---|---|---|---|---|---|---|"]
    for name, s in doc["coadaptation"].items():
        n = s["episodes"]
        lines.append(f"| {name} | " + " | ".join(_fmt_rate(s[h], n) for h in ("attempted", "completed", "aborted",
                                                                            "crashed"))
                     + f" | {s['driver_effort_mean']:.2f} | {s['conflict_time_mean']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=30, help="episodes per driver and cell")
    p.add_argument("--validation-episodes", type=int, default=3, help="episodes per driver and situation")
    p.add_argument("--out", type=Path, default=Path("docs"))
    p.add_argument("--parts", default="maneuvers,coadaptation,human_likeness",
                   help="comma-separated parts to (re)compute; the others are kept from OUT/surrogates.json")
    args = p.parse_args(argv)
    command = (f"python benchmarks/surrogates_report.py --episodes {args.episodes} --validation-episodes "
               f"{args.validation_episodes} --out {args.out}")
    parts = set(args.parts.split(","))
    stored = args.out / "surrogates.json"
    doc = json.loads(stored.read_text(encoding="utf-8")) if stored.is_file() else {}
    doc.update({"episodes": args.episodes, "first_seed": FIRST_SEED, "command": command,
                "populations": {p: [s.name for s in load_population(p)] for p in POPULATIONS}})
    for part, fn, n in (("maneuvers", maneuvers, args.episodes), ("coadaptation", coadaptation, args.episodes),
                        ("human_likeness", human_likeness, args.validation_episodes)):
        if part in parts:
            doc[part] = fn(n)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "surrogates.json").write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n", encoding="utf-8")
    (args.out / "surrogates.md").write_text(markdown(doc, command), encoding="utf-8")
    print(args.out / "surrogates.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
