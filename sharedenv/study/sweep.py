"""Sweeps: a grid of studies over arbitration variants × driver populations × scenario overrides, one table.

``sharedenv sweep SWEEP.toml [--backend local|ray] [--address ...] [--workers K] [--out DIR]`` runs one
study (:func:`sharedenv.study.run.run_study`) per row of the grid ``variants × populations × scenarios`` into
``DIR/studies/<row>/`` (each a complete study folder: kpis.json, report.md, figures, episodes; resumable),
then writes one table comparing the rows on the KPIs with confidence intervals: ``sweep.md``,
``sweep.csv``, ``sweep.json`` and ``sweep.png``. Every study uses the sweep's seed, so all rows see the same
events with the same drivers (common random numbers across variants).

The sweep file (see ``scenarios/sweeps/authority.toml``)::

    [sweep]                  # all optional except use_case
    use_case = "corrective"  # "corrective" | "evasive"
    seed = 0                 # study seed of every row
    events = 2               # episodes per driver and row
    action_mode = "angle"    # driver action mode ("angle" | "torque")
    confidence = 0.95        # level of the confidence intervals
    bootstrap = 2000         # bootstrap resamples for medians and means
    [overrides]              # scenario overrides of every row, e.g. duration = 20.0
    [[variant]]              # one or more; a list value of lambda / method expands to one row per value
    name = "fixed"           # row label (unique)
    arbitration = "fixed"    # a `study --conditions` name: baseline, shared, manual, fixed, fuzzy, rules
    lambda = [0.0, 4.0]      # fixed only: authority λ [N·m] -> "fixed:0", "fixed:4"
    method = ["sugeno"]      # fuzzy only: "sugeno" | "mamdani"
    [[population]]           # optional (default: the shipped population, all drivers)
    name = "default"; drivers = "default"; n_drivers = 4
    [[scenario]]             # optional (default: the use case's scenario)
    name = "fog"; scenario = "corrective"; overrides = {driver = {visibility = [80.0, 120.0]}}

Unknown keys, wrong types and invalid values raise :class:`SweepError` naming the file and the key.

Confidence intervals: Wilson score intervals for the proportions over events (crash, near miss, off-road,
road departure, safe; outcomes by the KPI priority crash > near miss > off-road > safe except the
crash and road-departure flags), percentile bootstrap for the median TTC (corrective: return TTC) or DTC
(evasive) and lateral deviation over events and for the means of the per-episode KPIs (conflict time,
driver effort, authority) over episodes. The bootstrap generator is seeded from the sweep seed and the row
name, so the table is deterministic (byte-identical for any backend, worker count or rerun).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import math
import re
import sys
import threading
import zlib
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import ConfigError, merge_mappings
from sharedenv.files import load_toml, write_atomic
from sharedenv.kpi import USE_CASES
from sharedenv.study.jobs import StudyConfig, StudyConfigError, make_jobs
from sharedenv.study.report import EpisodeRecord
from sharedenv.study.run import Backend, LocalPool, run_study
from sharedenv.study.stats import bootstrap_ci, wilson

__all__ = ["SweepError", "Variant", "Population", "ScenarioVariant", "Row", "SweepConfig", "load_sweep",
           "row_summary", "run_sweep", "COLUMNS"]


class SweepError(ConfigError):
    """An invalid sweep file: the message names the file and the key."""


def _safe(name: str) -> str:
    """A readable folder name of a row label (lossy: labels that map to the same name are refused on load)."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One arbitration variant: its row label and the study condition (an arbitration spec or alias)."""

    name: str
    condition: str
    key: str
    """Where it came from in the sweep file (for error messages), e.g. ``variant[1].lambda``."""


@dataclasses.dataclass(frozen=True)
class Population:
    """A driver population: shipped name or TOML path, and how many of its drivers."""

    name: str
    drivers: str = "default"
    n_drivers: int | None = None


@dataclasses.dataclass(frozen=True)
class ScenarioVariant:
    """A scenario (None: the use case's) with its overrides (merged over the sweep's ``[overrides]``)."""

    name: str
    scenario: str | None = None
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Row:
    """One study of the sweep."""

    variant: Variant
    population: Population
    scenario: ScenarioVariant
    name: str
    """Row label and folder name under ``studies/``."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A validated sweep file."""

    path: str
    use_case: str
    seed: int
    n_events: int
    action_mode: str
    confidence: float
    bootstrap: int
    overrides: Mapping[str, Any]
    variants: tuple[Variant, ...]
    populations: tuple[Population, ...]
    scenarios: tuple[ScenarioVariant, ...]

    def rows(self) -> list[Row]:
        """The grid variants × populations × scenarios (variant-major); a row name shows only the axes that
        have more than one entry."""
        out = []
        for v in self.variants:
            for p in self.populations:
                for s in self.scenarios:
                    parts = [v.name] + ([p.name] if len(self.populations) > 1 else []) + (
                        [s.name] if len(self.scenarios) > 1 else [])
                    out.append(Row(v, p, s, "__".join(_safe(x) for x in parts)))
        return out

    def study_config(self, row: Row, out: str | Path, workers: int = 2) -> StudyConfig:
        """The row's study (raises :class:`SweepError` naming the sweep key of an invalid value)."""
        keys = {"conditions": row.variant.key, "drivers": f"population {row.population.name!r}.drivers",
                "n_drivers": f"population {row.population.name!r}.n_drivers",
                "scenario": f"scenario {row.scenario.name!r} (or [overrides])", "overrides": "[overrides]",
                "n_events": "sweep.events", "seed": "sweep.seed", "action_mode": "sweep.action_mode"}
        try:
            return StudyConfig(use_case=self.use_case, drivers=row.population.drivers,
                               n_drivers=row.population.n_drivers, n_events=self.n_events,
                               conditions=(row.variant.condition,), seed=self.seed, workers=workers,
                               out=str(out), scenario=row.scenario.scenario,
                               overrides=merge_mappings(self.overrides, row.scenario.overrides),
                               action_mode=self.action_mode)
        except StudyConfigError as exc:
            raise SweepError(f"{self.path}: {keys.get(exc.field, exc.field)}: {exc.detail}") from None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (for sweep.json)."""
        d = dataclasses.asdict(self)
        d.pop("path")
        return d


# ------------------------------------------------------------------------------------------------ parsing

_TABLES: dict[str, dict[str, tuple[type, ...]]] = {
    "sweep": {"use_case": (str,), "seed": (int,), "events": (int,), "action_mode": (str,),
              "confidence": (float, int), "bootstrap": (int,), "description": (str,)},
    "variant": {"name": (str,), "arbitration": (str,), "lambda": (float, int, list), "method": (str, list)},
    "population": {"name": (str,), "drivers": (str,), "n_drivers": (int,)},
    "scenario": {"name": (str,), "scenario": (str,), "overrides": (dict,)},
}
_TOP = {"sweep": dict, "overrides": dict, "variant": list, "population": list, "scenario": list}
_PARAMS = {"fixed": "lambda", "fuzzy": "method"}


def _check(path: str, where: str, table: Any, spec: Mapping[str, tuple[type, ...]],
           required: Sequence[str] = ()) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise SweepError(f"{path}: {where}: expected a table, got {type(table).__name__}")
    for key, value in table.items():
        if key not in spec:
            raise SweepError(f"{path}: {where}.{key}: unknown key; allowed {sorted(spec)}")
        types = spec[key]
        if isinstance(value, bool) or not isinstance(value, types):
            names = " or ".join("number" if t is float else t.__name__ for t in types if t is not int or
                                float not in types)
            raise SweepError(f"{path}: {where}.{key}: {value!r} has type {type(value).__name__}; "
                             f"expected {names}")
    for key in required:
        if key not in table:
            raise SweepError(f"{path}: {where}.{key}: missing (required)")
    return table


def _names_unique(path: str, table: str, names: Sequence[str]) -> None:
    seen: set[str] = set()
    for n in names:
        if not n.strip() or _safe(n) in seen:
            raise SweepError(f"{path}: {table}.name: {n!r} is empty or not unique")
        seen.add(_safe(n))


def _variants(path: str, entries: list[Any]) -> tuple[Variant, ...]:
    out: list[Variant] = []
    for i, entry in enumerate(entries):
        where = f"variant[{i}]"
        t = _check(path, where, entry, _TABLES["variant"], required=("arbitration",))
        base = t["arbitration"].strip()
        name = t.get("name", base)
        kind = base.split(":")[0].lower()
        params = [k for k in ("lambda", "method") if k in t]
        if not params:
            out.append(Variant(name, base, f"{where}.arbitration"))
            continue
        key = params[0]
        if len(params) > 1 or _PARAMS.get(kind) != key or ":" in base:
            raise SweepError(f"{path}: {where}.{key}: only arbitration = 'fixed' takes lambda and only "
                             f"'fuzzy' takes method (got arbitration = {base!r})")
        values = t[key] if isinstance(t[key], list) else [t[key]]
        if not values:
            raise SweepError(f"{path}: {where}.{key}: empty list")
        for v in values:
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            ok = isinstance(v, str) if key == "method" else number
            if not ok:
                raise SweepError(f"{path}: {where}.{key}: {v!r}; expected "
                                 f"{'a string' if key == 'method' else 'a number [N·m]'}")
            arg = f"{v:g}" if key == "lambda" else v
            out.append(Variant(f"{name}:{arg}", f"{kind}:{arg}", f"{where}.{key}"))
    _names_unique(path, "variant", [v.name for v in out])
    return tuple(out)


def load_sweep(path: str | Path) -> SweepConfig:
    """Read and validate a sweep file (every row's study is validated too).

    Raises:
        SweepError: missing file, invalid TOML, unknown key, wrong type or invalid value (file and key named).
    """
    p = str(path)
    data = load_toml(path, SweepError)
    for key, value in data.items():
        if key not in _TOP:
            raise SweepError(f"{p}: {key}: unknown key; allowed {sorted(_TOP)}")
        if not isinstance(value, _TOP[key]):
            shape = f"a table [{key}]" if _TOP[key] is dict else f"an array of tables [[{key}]]"
            raise SweepError(f"{p}: {key}: expected {shape}, got {type(value).__name__}")
    sweep = _check(p, "sweep", data.get("sweep", {}), _TABLES["sweep"], required=("use_case",))
    if sweep["use_case"] not in USE_CASES:
        raise SweepError(f"{p}: sweep.use_case: {sweep['use_case']!r}; allowed one of {USE_CASES}")
    confidence = float(sweep.get("confidence", 0.95))
    if not 0.5 <= confidence < 1.0:
        raise SweepError(f"{p}: sweep.confidence: {confidence!r}; allowed 0.5 ≤ confidence < 1")
    bootstrap = sweep.get("bootstrap", 2000)
    if not 100 <= bootstrap <= 100_000:
        raise SweepError(f"{p}: sweep.bootstrap: {bootstrap!r}; allowed 100..100000")
    if not data.get("variant"):
        raise SweepError(f"{p}: variant: at least one [[variant]] table is required")
    variants = _variants(p, data["variant"])
    pops = []
    for i, entry in enumerate(data.get("population", [])):
        t = _check(p, f"population[{i}]", entry, _TABLES["population"])
        drivers = t.get("drivers", "default")
        pops.append(Population(t.get("name", drivers), drivers, t.get("n_drivers")))
    scens = []
    for i, entry in enumerate(data.get("scenario", [])):
        t = _check(p, f"scenario[{i}]", entry, _TABLES["scenario"])
        scens.append(ScenarioVariant(t.get("name", t.get("scenario", f"scenario{i}")), t.get("scenario"),
                                     t.get("overrides", {})))
    _names_unique(p, "population", [x.name for x in pops])
    _names_unique(p, "scenario", [x.name for x in scens])
    cfg = SweepConfig(p, sweep["use_case"], sweep.get("seed", 0), sweep.get("events", 2),
                      sweep.get("action_mode", "angle"), confidence, bootstrap, data.get("overrides", {}),
                      variants, tuple(pops) or (Population("default"),),
                      tuple(scens) or (ScenarioVariant(sweep["use_case"]),))
    for row in cfg.rows():
        cfg.study_config(row, "unused")
    return cfg


# ------------------------------------------------------------------------------------------------ summaries
_RATES = (("crash", lambda e: e.crash), ("near_miss", lambda e: e.outcome == "near_miss"),
          ("off_road", lambda e: e.outcome == "off_road"), ("road_departure", lambda e: e.road_departure),
          ("safe", lambda e: e.outcome == "safe"))
_EPISODE_MEANS = ("conflict_time", "driver_effort", "authority_mean")


def _metric(use_case: str) -> str:
    return "ttc" if use_case == "corrective" else "dtc"


def columns(use_case: str) -> list[str]:
    """The table's columns (CSV header, JSON row keys); ``_lo`` / ``_hi`` are the interval bounds."""
    cols = ["row", "variant", "arbitration", "population", "scenario", "episodes", "drivers", "events"]
    stats = [f"{r}_rate" for r, _ in _RATES] + [f"{_metric(use_case)}_median", "lateral_deviation_median"]
    stats += [f"{k.removesuffix('_mean')}_mean" for k in _EPISODE_MEANS]
    for s in stats:
        cols += [s, f"{s}_lo", f"{s}_hi"]
    return cols + ["study"]


COLUMNS = {u: columns(u) for u in USE_CASES}
"""Columns of the sweep table per use case."""


def row_summary(row: Row, records: Sequence[EpisodeRecord], use_case: str, confidence: float,
                resamples: int, seed: int) -> dict[str, Any]:
    """One table row: counts, Wilson intervals of the event outcome rates, bootstrap intervals."""
    recs = sorted(records, key=lambda r: (str(r.driver), int(r.seed)))
    evs = [e for r in recs for e in r.kpis.events]
    out: dict[str, Any] = {"row": row.name, "variant": row.variant.name, "arbitration": row.variant.condition,
                           "population": row.population.name, "scenario": row.scenario.name,
                           "episodes": len(recs), "drivers": len({str(r.driver) for r in recs}),
                           "events": len(evs)}
    for name, hit in _RATES:
        p, lo, hi = wilson(sum(bool(hit(e)) for e in evs), len(evs), confidence)
        out.update({f"{name}_rate": p, f"{name}_rate_lo": lo, f"{name}_rate_hi": hi})
    metric = _metric(use_case)
    samples = {f"{metric}_median": ("median", [getattr(e, metric) for e in evs]),
               "lateral_deviation_median": ("median", [e.lateral_deviation for e in evs
                                                       if math.isfinite(e.lateral_deviation)])}
    for k in _EPISODE_MEANS:
        samples[f"{k.removesuffix('_mean')}_mean"] = ("mean", [getattr(r.kpis, k) for r in recs])
    for i, (col, (stat, values)) in enumerate(samples.items()):
        rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(row.name.encode()), i]))
        v, lo, hi = bootstrap_ci(values, stat, confidence, resamples, rng)
        out.update({col: v, f"{col}_lo": lo, f"{col}_hi": hi})
    out["study"] = f"studies/{row.name}"
    return out


# ------------------------------------------------------------------------------------------------ outputs

def _json_value(v: Any) -> Any:
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = round(v, 6)
        return 0.0 if r == 0.0 else r
    return v


def _cell(v: Any) -> str:
    v = _json_value(v)
    return "" if v is None else str(v)


def _fmt(v: Any, pct: bool = False) -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return "∞"
    return f"{100 * v:.0f}" if pct else f"{v:.2f}"


def _ci(row: Mapping[str, Any], key: str, pct: bool = False) -> str:
    if row[key] is None:
        return "–"
    return f"{_fmt(row[key], pct)} [{_fmt(row[key + '_lo'], pct)}, {_fmt(row[key + '_hi'], pct)}]"


def render_table(rows: Sequence[Mapping[str, Any]], use_case: str, confidence: float) -> str:
    """sweep.md: the rows with the main KPIs and their intervals."""
    metric = _metric(use_case)
    head = ["row", "episodes", "events", "crash %", "near miss %", "off-road %", f"{metric.upper()} median",
            "lat. dev. median [m]", "driver effort [N·m]", "authority [N·m]"]
    lines = [f"# Sweep ({use_case})", "",
             f"Values with {100 * confidence:g} % confidence intervals: Wilson for the rates over events, "
             "percentile bootstrap (seeded) for medians over events and means over episodes. Rates are "
             "exclusive outcomes (crash > near miss > off-road > safe); each row's report.md also gives the "
             "paper's overlapping counts. Per-row study folders: `studies/<row>/` (report.md, kpis.json).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["row"], str(r["episodes"]), str(r["events"]), _ci(r, "crash_rate", True),
                 _ci(r, "near_miss_rate", True), _ci(r, "off_road_rate", True), _ci(r, f"{metric}_median"),
                 _ci(r, "lateral_deviation_median"), _ci(r, "driver_effort_mean"), _ci(r, "authority_mean")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_sweep(rows: Sequence[Mapping[str, Any]], use_case: str, path: Path) -> Path:
    """sweep.png: one panel per KPI, a point with its interval per row."""
    from sharedenv.study.figures import pyplot, save_png

    plt = pyplot()
    metric = _metric(use_case)
    panels = [("crash_rate", "crash rate"), ("near_miss_rate", "near-miss rate"),
              ("off_road_rate", "off-road rate"),
              (f"{metric}_median", f"median {metric.upper()} [{'s' if metric == 'ttc' else 'm'}]"),
              ("lateral_deviation_median", "median lateral deviation [m]"),
              ("driver_effort_mean", "driver effort [N·m]")]
    fig, axes = plt.subplots(2, 3, figsize=(max(9.0, 1.1 * len(rows) + 5.0), 6.5), squeeze=False)
    x = np.arange(len(rows))
    for ax, (key, label) in zip(axes.flat, panels, strict=True):
        def num(v: Any) -> float:
            return math.nan if v is None or (isinstance(v, float) and math.isinf(v)) else float(v)

        y = np.array([num(r[key]) for r in rows])
        lo = np.array([num(r[key + "_lo"]) for r in rows])
        hi = np.array([num(r[key + "_hi"]) for r in rows])
        err = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
        ax.errorbar(x, y, yerr=np.nan_to_num(err), fmt="o", capsize=4)
        ax.set_title(label, fontsize=10)
        ax.set_xticks(x, [r["row"] for r in rows], rotation=45, ha="right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{use_case} sweep (intervals: Wilson / bootstrap)")
    fig.tight_layout()
    return save_png(fig, path)


_TICK = 0.2
"""Longest a sweep's main thread waits for its concurrent rows at a time [s]: Python runs a signal's handler in the
main thread, and a Ctrl-C the system delivers to another thread does not wake a main thread blocked in one long
wait (it would be seen only when a row ends)."""


def run_sweep(config: SweepConfig, out: str | Path, workers: int = 2, backend: Backend | None = None,
              batch_size: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) every row's study, then write sweep.md / .csv / .json / .png; return the sweep.json
    document (``rows`` in grid order).

    All rows share one backend. With the local backend (default: one :class:`sharedenv.study.run.LocalPool` for
    the whole sweep) or a :class:`sharedenv.study.ray_backend.RayBackend` and ``workers > 1`` the rows run
    concurrently, their episodes interleaved in the one worker pool or on the cluster; every row's files are the
    same as when run alone (a study is a pure function of its config).
    """
    out = Path(out)
    with contextlib.ExitStack() as stack:
        if backend is None:
            backend = stack.enter_context(LocalPool())
        studies = [(row, config.study_config(row, out / "studies" / row.name, workers)) for row in config.rows()]
        if progress:
            for row, study in studies:
                print(f"sweep row {row.name}: {len(make_jobs(study))} episodes -> {study.out}", file=sys.stderr)
        concurrent = bool(getattr(backend, "concurrent", False)) and workers > 1 and len(studies) > 1
        if concurrent:
            backend.start(workers)  # type: ignore[attr-defined]  # once, before the rows (a pool: no row in-process)
            rows_pool = ThreadPoolExecutor(max_workers=len(studies))
            cancel = threading.Event()
            try:
                futures = [rows_pool.submit(run_study, study, False, backend, batch_size, cancel)
                           for _, study in studies]
                pending = set(futures)
                while pending:      # short waits: a Ctrl-C delivered to another thread is seen within _TICK s
                    done, pending = wait(pending, timeout=_TICK, return_when=FIRST_EXCEPTION)
                    for f in done:
                        f.result()  # a failed row: its error now
                results = [f.result() for f in futures]
            except BaseException:
                # Ctrl-C, or a row failed: raise now instead of waiting for the other rows to run to their end.
                # They stop at their next result (a row still starting: before its first batch), and closing the
                # backend, which the caller does next, ends the ones waiting; their finished episodes are kept.
                cancel.set()
                rows_pool.shutdown(wait=False, cancel_futures=True)
                raise
            rows_pool.shutdown()
        else:
            results = [run_study(study, progress=progress, backend=backend, batch_size=batch_size)
                       for _, study in studies]
    rows = [row_summary(row, result.records[row.variant.condition], config.use_case, config.confidence,
                        config.bootstrap, config.seed) for (row, _), result in zip(studies, results, strict=True)]
    cols = COLUMNS[config.use_case]
    doc = {"use_case": config.use_case, "sweep": config.as_dict(), "columns": cols,
           "rows": [{k: _json_value(r[k]) for k in cols} for r in rows]}
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "sweep.json", json.dumps(doc, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=False)
           + "\n")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for r in rows:
        writer.writerow([_cell(r[k]) for k in cols])
    write_atomic(out / "sweep.csv", buf.getvalue())
    write_atomic(out / "sweep.md", render_table(rows, config.use_case, config.confidence))
    plot_sweep(rows, config.use_case, out / "sweep.png")
    return doc
