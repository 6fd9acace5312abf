"""Study report: kpis.json, per-event CSV, report.md (Tables 3/4 beside the paper), PNG figures.

Input: per condition, a sequence of :class:`EpisodeRecord` (driver id, event seed, :class:`EpisodeKpis`).
Records are sorted by (driver, seed) before anything is computed, so the output does not depend on the
order in which a process pool returned them.

Events are matched across conditions by their id ``"<driver>/<seed>/<key>"`` (:func:`event_id`; the key
names the scheduled situation, see :mod:`sharedenv.kpi`). Events present in some conditions only are listed
in kpis.json and report.md, never dropped silently.

kpis.json (:func:`build_kpis`, :func:`kpis_json`) — ``{"kpi_version", "use_case", "reference", "order" (the
conditions' display order), "kpi_config" (the thresholds used), "min_events", "conditions": {name: {...}},
"events": {"ids_only_in": ...}, "tests": {"<name>_vs_<reference>": {...}}}``, keys sorted, floats rounded to
``digits`` (6) decimals, non-finite -> null. Per condition:

* ``counts``: ``overlapping`` (the paper's Tables 3-4: every flag on its own) and ``exclusive`` (priority
  crash > near miss > off-road > safe), see :func:`sharedenv.kpi.count_events`; ``rates``: each count as a
  proportion of the events with its 95 % Wilson interval.
* ``distributions``: median, quartiles and a 95 % bootstrap interval of the median of ``ttc`` (corrective:
  return TTC; evasive: min TTC), ``dtc`` and ``lateral_deviation`` over events (inf TTC/DTC = no conflict /
  nothing in range count as large values; undefined lateral deviations, i.e. no return, are left out); the
  shares below the paper's thresholds, with Wilson intervals.
* ``episodes_kpis``: the beyond-paper KPIs over episodes; ``per_driver``: event counts and medians per driver.

Tests of each condition against the reference (``baseline`` if present, else the first condition):

* on matched events (the primary analysis: the same situation in both conditions): exact McNemar on crash,
  near miss, off-road and "unsafe" (crash or near miss) per event, Holm across them; exact Wilcoxon
  signed-rank on the paired TTC or DTC and lateral deviation, Holm across them;
* per driver: exact Wilcoxon on the drivers' rates and medians (Holm); event level: Mann-Whitney U (Holm).

Verdicts (report.md): a difference is stated only when its matched-event test has Holm p < 0.05 and at least
``min_events`` (:data:`MIN_EVENTS`, 20) matched events exist; below that the report says "not enough
events"; otherwise "no significant difference".

Wall-clock numbers never enter kpis.json; :func:`sharedenv.kpi.timing_kpis` is for a separate timing.json.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import NMPC_PRESETS
from sharedenv.episode_log import EpisodeLog
from sharedenv.files import write_atomic
from sharedenv.kpi import KPI_VERSION, USE_CASES, EpisodeKpis, EventKpis, KpiConfig, count_events, events
from sharedenv.study.figures import pyplot, save_png
from sharedenv.study.stats import (
    TestResult,
    bootstrap_median_interval,
    mann_whitney,
    mcnemar_exact,
    paired_wilcoxon,
    wilson_interval,
    with_holm,
)

__all__ = [
    "EpisodeRecord", "PAPER", "MIN_EVENTS", "CONDITION_COLORS", "event_id", "paper_counts", "build_kpis",
    "kpis_json", "write_events_csv", "render_report", "summary_table", "condition_color", "safety_figure",
    "plot_safety", "plot_distributions",
    "plot_trace", "write_report",
]

PAPER: dict[str, dict[str, Any]] = {
    "corrective": {
        "table": "Table 3", "event_label": "Correction events", "prefix": "1",
        "baseline": {"events": 46, "crashes": 0, "near_misses": 26, "road_departures": 0, "off_roads": 6},
        "shared": {"events": 41, "crashes": 0, "near_misses": 13, "road_departures": 1, "off_roads": 4},
        "p": {"ttc": 0.0203, "lateral_deviation": 0.829},
    },
    "evasive": {
        "table": "Table 4", "event_label": "Evasion events", "prefix": "2",
        "baseline": {"events": 72, "crashes": 7, "near_misses": 28, "road_departures": 1, "off_roads": 41},
        "shared": {"events": 81, "crashes": 2, "near_misses": 16, "road_departures": 0, "off_roads": 22},
        "p": {"dtc": 0.1449, "lateral_deviation": 0.0756},
    },
}
"""The paper's Tables 3-4 and the p-values of Sec. VI (baseline vs shared control)."""

MIN_EVENTS = 20
"""Fewest matched events for a verdict [-]: with fewer, McNemar needs nearly all pairs discordant and the
report says "not enough events" instead of judging."""

CONDITION_COLORS: dict[str, str] = {"baseline": "#4c72b0", "shared": "#dd8452"}
"""Fixed colour per condition name in every figure; other conditions take :data:`_PALETTE` in sorted order."""
_PALETTE = ("#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3", "#8c8c8c", "#ccb974", "#64b5cd")

_DEFAULT_CONFIG = KpiConfig()

_COUNT_ROWS = (("events", None), ("crashes", "Crashes"), ("near_misses", "Near misses"),
               ("road_departures", "Road departures"), ("off_roads", "Off-roads"))
_RATE_KEYS = ("crashes", "near_misses", "road_departures", "off_roads", "safe")
_BINARY = {"crash": "crash", "near_miss": "near miss", "off_road": "off-road", "unsafe": "crash or near miss"}
_CONVENTIONS = {"overlapping": "overlapping (the paper's convention: each flag counted on its own)",
                "exclusive": "exclusive (one outcome per event: crash > near miss > off-road > safe)"}


@dataclasses.dataclass(frozen=True)
class EpisodeRecord:
    """One episode of a study: who drove, which event seed, its KPIs."""

    driver: str
    seed: int
    kpis: EpisodeKpis


def event_id(driver: str, seed: int, key: str) -> str:
    """The id of an event across conditions: ``"<driver>/<seed>/<key>"``."""
    return f"{driver}/{int(seed)}/{key}"


def condition_color(name: str, names: Sequence[str]) -> str:
    """The fixed colour of a condition (:data:`CONDITION_COLORS`, else the palette by sorted name)."""
    if name in CONDITION_COLORS:
        return CONDITION_COLORS[name]
    others = sorted(n for n in names if n not in CONDITION_COLORS)
    return _PALETTE[others.index(name) % len(_PALETTE)] if name in others else _PALETTE[-1]


# ------------------------------------------------------------------------------------------------ numbers

def _round(obj: Any, digits: int) -> Any:
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        if not math.isfinite(obj):
            return None
        r = round(float(obj), digits)
        return 0.0 if r == 0.0 else r
    if isinstance(obj, Mapping):
        return {str(k): _round(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_round(v, digits) for v in obj]
    if isinstance(obj, TestResult):
        return _round(obj.as_dict(), digits)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def _sorted(records: Sequence[EpisodeRecord]) -> list[EpisodeRecord]:
    return sorted(records, key=lambda r: (str(r.driver), int(r.seed)))


def _events(records: Sequence[EpisodeRecord]) -> list[EventKpis]:
    return [e for r in records for e in r.kpis.events]


def _by_id(records: Sequence[EpisodeRecord]) -> dict[str, EventKpis]:
    return {event_id(str(r.driver), r.seed, e.key): e for r in records for e in r.kpis.events}


def _reference(results: Mapping[str, Any], reference: str | None) -> str:
    if reference is not None:
        return reference
    return "baseline" if "baseline" in results else next(iter(results))


def _order(results: Mapping[str, Any], ref: str, order: Sequence[str] | None) -> list[str]:
    """The conditions in the order given (e.g. a study's ``--conditions``); without one, the reference first
    and the others by name (so the output does not depend on the mapping's order)."""
    if order is None:
        return [ref] + sorted(n for n in results if n != ref)
    names = list(order)
    if sorted(names) != sorted(results):
        raise ValueError(f"order {names} must name each condition {sorted(results)} once")
    return names


def _names(kpis: Mapping[str, Any]) -> list[str]:
    """The conditions of a kpis document in their display order (``order``; a document written before the
    order was recorded: the reference first, the others by name)."""
    if "order" in kpis:
        return list(kpis["order"])
    return _order(kpis["conditions"], kpis["reference"], None)


def _main_metric(use_case: str) -> str:
    return "ttc" if use_case == "corrective" else "dtc"


def _percentile(values: np.ndarray, q: float) -> float:
    """Linear-interpolation percentile that keeps inf values meaningful (between x and inf -> inf)."""
    a = np.sort(np.asarray(values, dtype=float))
    pos = q / 100.0 * (len(a) - 1)
    lo = int(math.floor(pos))
    frac = pos - lo
    if frac == 0.0 or a[lo] == a[lo + 1]:
        return float(a[lo])
    return float(a[lo] + frac * (a[lo + 1] - a[lo]))


def _quartiles(values: Sequence[float], finite_only: bool = False) -> dict[str, Any]:
    a = np.asarray(values, dtype=float)
    if finite_only:
        a = a[np.isfinite(a)]
    if len(a) == 0:
        return {"n": 0, "q1": None, "median": None, "q3": None, "median_ci": None}
    q1, med, q3 = (_percentile(a, q) for q in (25, 50, 75))
    ci = bootstrap_median_interval(a.tolist())
    return {"n": int(len(a)), "q1": q1, "median": med, "q3": q3, "median_ci": list(ci) if ci else None}


def _rate(k: int, n: int) -> dict[str, Any]:
    ci = wilson_interval(k, n)
    return {"k": int(k), "n": int(n), "rate": k / n if n else None, "ci": list(ci) if ci else None}


def _share(values: Sequence[float], threshold: float) -> dict[str, Any]:
    a = np.asarray(values, dtype=float)
    return _rate(int((a < threshold).sum()), len(a))


def _median(values: Sequence[float]) -> float | None:
    a = np.asarray(values, dtype=float)
    return _percentile(a, 50) if len(a) else None


def _lat(evs: Sequence[EventKpis]) -> list[float]:
    return [e.lateral_deviation for e in evs if math.isfinite(e.lateral_deviation)]


def _driver_summary(records: Sequence[EpisodeRecord], use_case: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    metric = _main_metric(use_case)
    for driver in sorted({str(r.driver) for r in records}):
        rs = [r for r in records if str(r.driver) == driver]
        evs = _events(rs)
        c = count_events(evs)["overlapping"]
        n = c["events"]
        out[driver] = {
            **c,
            "episodes": len(rs),
            "near_miss_rate": c["near_misses"] / n if n else None,
            "off_road_rate": c["off_roads"] / n if n else None,
            "crash_rate": c["crashes"] / n if n else None,
            f"{metric}_median": _median([getattr(e, metric) for e in evs]),
            "lateral_deviation_median": _median(_lat(evs)),
            "conflict_time_mean": float(np.mean([r.kpis.conflict_time for r in rs])),
            "driver_effort_mean": float(np.mean([r.kpis.driver_effort for r in rs])),
        }
    return out


def _condition(records: Sequence[EpisodeRecord], use_case: str, config: KpiConfig) -> dict[str, Any]:
    evs = _events(records)
    counts = count_events(evs)
    n = len(evs)
    eps = [r.kpis for r in records]
    ttc = [e.ttc for e in evs]
    dtc = [e.dtc for e in evs]
    lat = _lat(evs)

    def mean(attr: str) -> float | None:
        return float(np.mean([getattr(k, attr) for k in eps])) if eps else None

    return {
        "episodes": len(records),
        "drivers": len({str(r.driver) for r in records}),
        "counts": counts,
        "rates": {conv: {k: _rate(c[k], n) for k in _RATE_KEYS} for conv, c in counts.items()},
        "distributions": {
            "ttc": _quartiles(ttc), "dtc": _quartiles(dtc), "lateral_deviation": _quartiles(lat, True),
            "share_ttc_below_near_miss": _share(ttc, config.near_miss_ttc),
            "share_dtc_below_near_miss": _share(dtc, config.near_miss_dtc),
            "share_lateral_deviation_below_off_road": _share(lat, config.off_road_threshold(use_case)),
        },
        "episodes_kpis": {
            "conflict_time_mean": mean("conflict_time"),
            "conflict_fraction_mean": mean("conflict_fraction"),
            "driver_effort_mean": mean("driver_effort"),
            "authority_mean": mean("authority_mean"),
            "authority_max": max((k.authority_max for k in eps), default=None),
            "nmpc_failures_total": sum(k.nmpc_failures for k in eps),
            "tlc_min_median": _median([k.tlc_min for k in eps]),
            "tlc_time_below_mean": mean("tlc_time_below"),
            "yaw_rate_max": max((k.yaw_rate_max for k in eps), default=None),
            "torque_rate_max": max((k.torque_rate_max for k in eps), default=None),
            "overtakes_completed_total": sum(k.overtakes_completed for k in eps),
            "episodes_crashed": sum(k.crashed for k in eps),
            "episodes_road_departure": sum(k.road_departure for k in eps),
            "episodes_diverged": sum(k.diverged for k in eps),
            "duration_total": float(sum(k.duration for k in eps)),
        },
        "per_driver": _driver_summary(records, use_case),
    }


def _binary(e: EventKpis, kpi: str) -> bool:
    return bool(e.crash or e.near_miss) if kpi == "unsafe" else bool(getattr(e, kpi))


def _tests(ref: Sequence[EpisodeRecord], other: Sequence[EpisodeRecord], use_case: str) -> dict[str, Any]:
    metric = _main_metric(use_case)
    ia, ib = _by_id(ref), _by_id(other)
    common = sorted(set(ia) & set(ib))
    ea, eb = [ia[k] for k in common], [ib[k] for k in common]
    matched_binary = with_holm({kpi: mcnemar_exact([_binary(e, kpi) for e in ea], [_binary(e, kpi) for e in eb])
                                for kpi in _BINARY})

    def lat(e: EventKpis) -> float:
        return e.lateral_deviation if math.isfinite(e.lateral_deviation) else math.nan

    matched_continuous = with_holm({
        metric: paired_wilcoxon([getattr(e, metric) for e in ea], [getattr(e, metric) for e in eb]),
        "lateral_deviation": paired_wilcoxon([lat(e) for e in ea], [lat(e) for e in eb]),
    })
    da, db = _driver_summary(ref, use_case), _driver_summary(other, use_case)
    drivers = sorted(set(da) & set(db))
    paired_keys = ("near_miss_rate", "off_road_rate", "crash_rate", f"{metric}_median",
                   "lateral_deviation_median", "conflict_time_mean", "driver_effort_mean")

    def col(d: dict[str, dict[str, Any]], key: str) -> list[float]:
        return [math.nan if d[x][key] is None else d[x][key] for x in drivers]

    xa, xb = _events(ref), _events(other)
    return {
        "matched_events": len(common),
        "ids_only_reference": sorted(set(ia) - set(ib)),
        "ids_only_compared": sorted(set(ib) - set(ia)),
        "matched_mcnemar": matched_binary,
        "matched_wilcoxon": matched_continuous,
        "drivers_paired": len(drivers),
        "per_driver_wilcoxon": with_holm({k: paired_wilcoxon(col(da, k), col(db, k)) for k in paired_keys}),
        "event_mann_whitney": with_holm({
            metric: mann_whitney([getattr(e, metric) for e in xa], [getattr(e, metric) for e in xb]),
            "lateral_deviation": mann_whitney(_lat(xa), _lat(xb)),
        }),
    }


def paper_counts(use_case: str) -> dict[str, dict[str, Any]]:
    """The paper's counts per condition with what can be derived from them: ``flag_sum`` (crashes + near
    misses + off-roads), ``safe_if_exclusive`` (events − flag_sum, None when negative: the counts then
    cannot be exclusive) and ``consistent_exclusive``."""
    out = {}
    for cond in ("baseline", "shared"):
        p = dict(PAPER[use_case][cond])
        s = p["crashes"] + p["near_misses"] + p["off_roads"]
        safe = p["events"] - s
        out[cond] = {**p, "flag_sum": s, "safe_if_exclusive": safe if safe >= 0 else None,
                     "consistent_exclusive": safe >= 0}
    return out


def build_kpis(results: Mapping[str, Sequence[EpisodeRecord]], use_case: str, reference: str | None = None,
               config: KpiConfig = _DEFAULT_CONFIG, digits: int = 6,
               order: Sequence[str] | None = None) -> dict[str, Any]:
    """The kpis.json document (see the module docstring); deterministic for equal inputs in any order.
    ``order``: the display order of the conditions (``doc["order"]``; default: reference first, then by name)."""
    if use_case not in USE_CASES:
        raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")
    if not results:
        raise ValueError("build_kpis: no conditions")
    ref = _reference(results, reference)
    if ref not in results:
        raise ValueError(f"reference condition {ref!r} not among {sorted(results)}")
    data = {name: _sorted(recs) for name, recs in results.items()}
    ids = {name: set(_by_id(recs)) for name, recs in data.items()}
    every = set.intersection(*ids.values()) if ids else set()
    doc = {
        "kpi_version": KPI_VERSION,
        "use_case": use_case,
        "reference": ref,
        "order": _order(results, ref, order),
        "kpi_config": dataclasses.asdict(config),
        "min_events": MIN_EVENTS,
        "conditions": {name: _condition(recs, use_case, config) for name, recs in data.items()},
        "events": {"in_every_condition": len(every),
                   "ids_only_in": {name: sorted(i - every) for name, i in ids.items()}},
        "paper": paper_counts(use_case),
        "tests": {f"{name}_vs_{ref}": _tests(data[ref], recs, use_case)
                  for name, recs in data.items() if name != ref},
    }
    return _round(doc, digits)


def kpis_json(kpis: Mapping[str, Any]) -> str:
    """Canonical JSON text of a kpis dict (sorted keys, 2-space indent, trailing newline, no NaN)."""
    return json.dumps(kpis, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=False) + "\n"


# ------------------------------------------------------------------------------------------------ CSV

_EVENT_FIELDS = [f.name for f in dataclasses.fields(EventKpis)] + ["outcome"]


def write_events_csv(results: Mapping[str, Sequence[EpisodeRecord]], path: str | Path,
                     digits: int = 6, order: Sequence[str] | None = None) -> Path:
    """One row per event: condition (in ``order``, default by name), event id, driver, seed, then every
    EventKpis field (empty cell = inf/undefined)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["condition", "event_id", "driver", "seed", *_EVENT_FIELDS])
        for name in (sorted(results) if order is None else order):
            for rec in _sorted(results[name]):
                for ev in rec.kpis.events:
                    d = _round(ev.as_dict(), digits)
                    w.writerow([name, event_id(str(rec.driver), rec.seed, ev.key), rec.driver, rec.seed,
                                *("" if d[k] is None else (int(d[k]) if isinstance(d[k], bool) else d[k])
                                  for k in _EVENT_FIELDS)])
    return path


# ------------------------------------------------------------------------------------------------ report.md

def _f(v: Any, digits: int = 2) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def _p(v: float | None) -> str:
    if v is None:
        return "—"
    return f"{v:.4f}" if v >= 1e-4 else (f"{v:.1e}" if v > 0.0 else "< 1e-6")


def _peq(v: float | None) -> str:
    """"= 0.0123" or "< 1e-6" for a sentence."""
    text = _p(v)
    return text if text.startswith("<") else f"= {text}"


def _q(v: float | None) -> str:
    """A quantile of a non-empty sample: None stands for inf there (kpis.json writes inf as null)."""
    return "∞" if v is None else _f(v)


def _rate_cell(r: Mapping[str, Any]) -> str:
    """"k (p % [lo, hi])" with the Wilson interval."""
    if not r["n"]:
        return f"{r['k']}"
    lo, hi = r["ci"]
    return f"{r['k']} ({100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}])"


def _median_cell(q: Mapping[str, Any]) -> str:
    if not q["n"]:
        return "— (n = 0)"
    ci = q["median_ci"]
    ci_txt = f"[{_q(ci[0])}, {_q(ci[1])}]" if ci else "—"
    return f"{_q(q['median'])} {ci_txt} (n = {q['n']})"


def _paper_cell(p: Mapping[str, Any], key: str) -> str:
    v = p[key]
    if key == "events":
        return str(v)
    lo, hi = wilson_interval(v, p["events"]) or (0.0, 0.0)
    return f"{v} ({100 * v / p['events']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}])"


def _verdict(label: str, r: Mapping[str, Any], matched: int, ref: str, other: str,
             lower_is_better: bool | None, diff: float | None) -> str:
    if matched < MIN_EVENTS:
        return f"- {label}: not enough events ({matched} matched < {MIN_EVENTS}); no verdict."
    p = r.get("p_holm") if r.get("p_holm") is not None else r.get("p_value")
    if p is None or p >= 0.05 or diff is None or diff == 0.0:
        return f"- {label}: no significant difference between `{other}` and `{ref}` (p {_peq(p)}, n = {r['n']})."
    if lower_is_better is None:          # a quantity without a better direction: say which way it moved
        word = "higher" if diff > 0.0 else "lower"
    else:
        better = diff < 0.0 if lower_is_better else diff > 0.0
        word = ("higher" if diff > 0.0 else "lower") + (" (better)" if better else " (worse)")
    return f"- {label}: **`{other}` is {word} than `{ref}`** (Holm p {_peq(p)}, n = {r['n']})."


def _paper_footnotes(use_case: str) -> list[str]:
    notes = []
    for cond, label in (("baseline", "baseline"), ("shared", "shared control")):
        p = paper_counts(use_case)[cond]
        if not p["consistent_exclusive"]:
            notes.append(f"The paper's {label} counts overlap: {p['crashes']} crashes + {p['near_misses']} near "
                         f"misses + {p['off_roads']} off-roads = {p['flag_sum']} outcomes for {p['events']} "
                         f"events, so they cannot be exclusive and the paper's number of safe events cannot be "
                         f"derived; the figures draw no paper bar for it.")
    if use_case == "corrective":
        notes.append("The paper's text gives 12.2 % off-road excursions for shared control, which is (4 off-roads "
                     "+ 1 road departure) / 41; Table 3's 4 off-roads alone are 9.8 %.")
    return notes


def render_report(kpis: Mapping[str, Any], figures: Mapping[str, str] | None = None) -> str:
    """report.md text: Tables 3/4 in both counting conventions beside the paper, verdicts backed by the
    matched-event tests, distributions with intervals, beyond-paper KPIs, the tests and the figures
    (``figures``: caption -> relative PNG path)."""
    use_case = kpis["use_case"]
    paper = PAPER[use_case]
    pc = paper_counts(use_case)
    conds = kpis["conditions"]
    ref = kpis["reference"]
    names = _names(kpis)
    metric = _main_metric(use_case)
    cfg = kpis["kpi_config"]
    listing = ", ".join(f"`{n}` ({conds[n]['episodes']} episodes, {conds[n]['drivers']} drivers, "
                        f"{conds[n]['counts']['overlapping']['events']} events)" for n in names)
    lines = [f"# {use_case.capitalize()} study", "",
             f"Conditions: {listing}. Reference: `{ref}`. KPI definitions version {kpis['kpi_version']}. The "
             "paper's numbers (8 human drivers in a dynamic simulator) are a reference, not a target: this "
             "study's drivers are models.", ""]
    notes = _paper_footnotes(use_case)
    marks = "".join(f"[^{i}]" for i in range(1, len(notes) + 1))
    for conv, caption in _CONVENTIONS.items():
        lines += [f"## Safety assessment ({paper['table']} layout), {caption}", "",
                  "| KPI | Description | " + " | ".join(f"`{n}`" for n in names)
                  + (" | paper baseline | paper SC |" if conv == "overlapping" else " |"),
                  "|---|---|" + "---|" * len(names) + ("---|---|" if conv == "overlapping" else "")]
        rows = list(_COUNT_ROWS) + [("safe", "Safe (no flag)" if conv == "overlapping" else "Safe")]
        for i, (key, label) in enumerate(rows, start=1):
            desc = f"# {paper['event_label']}" if label is None else f"# {label}"
            cells = [str(conds[n]["counts"][conv]["events"]) if key == "events"
                     else _rate_cell(conds[n]["rates"][conv][key]) for n in names]
            kpi_no = f"{paper['prefix']}.{i}" if key != "safe" else "–"
            row = f"| {kpi_no} | {desc} | " + " | ".join(cells)
            if conv == "overlapping":
                if key == "safe":
                    row += "".join(f" | ≥ {pc[c]['safe_if_exclusive']}" if pc[c]["consistent_exclusive"]
                                   else f" | — {marks}" for c in ("baseline", "shared")) + " |"
                else:
                    row += f" | {_paper_cell(pc['baseline'], key)} | {_paper_cell(pc['shared'], key)} |"
            else:
                row += " |"
            lines.append(row)
        lines.append("")
    lines += ["Cells: count (% of the column's events [95 % Wilson interval]). Overlapping: every flag is "
              "counted on its own (an event can be a near miss and an off-road), as in the paper's tables; "
              "safe = no flag. Exclusive: one outcome per event by priority; road departures are a flag in "
              "both. The paper's percentages use its own event counts; its number of safe events is not "
              "printed: with overlapping counts it is at least events − crashes − near misses − off-roads "
              "(shown as ≥ where that is not negative).", ""]
    for i, note in enumerate(notes, start=1):
        lines.append(f"[^{i}]: {note}")
    if notes:
        lines.append("")

    lines += ["## Does the compared condition improve the KPIs?", "",
              f"Verdicts come from the tests on matched events (the same driver, seed and scheduled situation in "
              f"both conditions), Holm-adjusted within each family; with fewer than {kpis['min_events']} "
              "matched events no verdict is given.", ""]
    for other in (n for n in names if n != ref):
        t = kpis["tests"][f"{other}_vs_{ref}"]
        m = t["matched_events"]
        lines.append(f"`{other}` vs `{ref}`: {m} matched events; {len(t['ids_only_reference'])} only in "
                     f"`{ref}`, {len(t['ids_only_compared'])} only in `{other}`.")
        lines.append("")
        for kpi, label in _BINARY.items():
            r = t["matched_mcnemar"][kpi]
            lines.append(_verdict(f"{label} per event", r, m, ref, other, True, r["effect_size"]))
        for kpi, label, lower in ((metric, f"{metric.upper()}", False),
                                  ("lateral_deviation", "lateral deviation", None)):
            r = t["matched_wilcoxon"][kpi]
            lines.append(_verdict(f"{label} (paired)", r, m, ref, other, lower, r["effect_size"]))
        lines.append("")

    lines += ["## Distributions over events", "",
              "Median [95 % bootstrap interval] (n); shares with 95 % Wilson intervals.", "",
              "| quantity | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    for key, unit in (("ttc", "s"), ("dtc", "m"), ("lateral_deviation", "m")):
        lines.append(f"| {key} median [{unit}] | "
                     + " | ".join(_median_cell(conds[n]["distributions"][key]) for n in names) + " |")
        lines.append(f"| {key} quartiles [{unit}] | " + " | ".join(
            (f"{_q(conds[n]['distributions'][key]['q1'])} – {_q(conds[n]['distributions'][key]['q3'])}"
             if conds[n]["distributions"][key]["n"] else "—") for n in names) + " |")
    off = cfg["off_road_corrective"] if use_case == "corrective" else cfg["off_road_evasive"]
    for key, label in (("share_ttc_below_near_miss", f"share TTC < {cfg['near_miss_ttc']:g} s"),
                       ("share_dtc_below_near_miss", f"share DTC < {cfg['near_miss_dtc']:g} m"),
                       ("share_lateral_deviation_below_off_road", f"share lateral deviation < {off:g} m")):
        lines.append(f"| {label} | " + " | ".join(_rate_cell(conds[n]["distributions"][key]) for n in names)
                     + " |")
    lines += ["", "inf TTC: the ego was never on a collision course with that vehicle (a valid, large value).",
              ""]

    lines += ["## Beyond the paper (per episode)", "",
              "| KPI | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    for key, label in (("conflict_time_mean", "conflict time, mean [s]"),
                       ("conflict_fraction_mean", "conflict fraction, mean [-]"),
                       ("driver_effort_mean", "driver effort (RMS torque), mean [N·m]"),
                       ("authority_mean", "authority λ, time-average [N·m]"),
                       ("authority_max", "authority λ, max [N·m]"),
                       ("nmpc_failures_total", "NMPC fallback steps, total"),
                       ("tlc_min_median", "min TLC, median over episodes [s]"),
                       ("tlc_time_below_mean", "time with TLC < threshold, mean [s]"),
                       ("yaw_rate_max", "max yaw-rate magnitude [rad/s] (NMPC limit 0.4)"),
                       ("torque_rate_max", "max torque-rate magnitude dT_mpc/dt [N·m/s]"),
                       ("overtakes_completed_total", "completed overtakes"),
                       ("episodes_crashed", "episodes ending in a crash"),
                       ("episodes_road_departure", "episodes ending in a road departure"),
                       ("episodes_diverged", "episodes ending in a numerical failure (not crashes)")):
        lines.append(f"| {label} | " + " | ".join(_f(conds[n]["episodes_kpis"][key]) for n in names) + " |")
    lines.append("")

    lines += ["## Statistical tests", "",
              "Matched events: exact McNemar per binary outcome (effect: difference of the proportions, + = "
              "more often in the compared condition) and exact Wilcoxon signed-rank on the paired values "
              "(effect: rank-biserial r, + = larger in the compared condition). Per driver: exact Wilcoxon on "
              "the drivers' rates and medians (with 8 drivers the smallest possible p is 0.0078). Event level: "
              "Mann-Whitney U (effect: P(b > a) − P(b < a)), as the paper's figures suggest. Holm within "
              "each family.", ""]
    for key, t in kpis["tests"].items():
        lines += [f"### {key.replace('_vs_', ' vs ')} ({t['matched_events']} matched events, "
                  f"{t['drivers_paired']} paired drivers)", "",
                  "| family | KPI | n | statistic | p | p (Holm) | effect | paper p | note |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for fam in ("matched_mcnemar", "matched_wilcoxon", "per_driver_wilcoxon", "event_mann_whitney"):
            for kpi, r in t[fam].items():
                paper_p = paper["p"].get(kpi) if fam == "event_mann_whitney" else None
                lines.append(f"| {fam} | {kpi} | {r['n']} | {_f(r['statistic'])} | {_p(r['p_value'])} | "
                             f"{_p(r['p_holm'])} | {_f(r['effect_size'])} | {_p(paper_p)} | {r['note']} |")
        lines.append("")
    only = {n: ids for n, ids in kpis["events"]["ids_only_in"].items() if ids}
    lines += ["## Events present in some conditions only", ""]
    if not only:
        lines += ["None: every event was observed in every condition.", ""]
    for n, ids in sorted(only.items()):
        lines += [f"- only in `{n}` ({len(ids)}): " + ", ".join(f"`{i}`" for i in ids), ""]
    lines += ["An event is missing from a condition when that episode ended (crash, road departure) before the "
              "scheduled situation arose, or when the attempt that exposed it did not happen there.", ""]
    if figures:
        lines += ["## Figures", ""]
        for caption, rel in figures.items():
            lines += [f"![{caption}]({rel})", "", f"*{caption}*", ""]
    lines += ["## Definitions", "",
              "Event detection and every KPI are defined in `sharedenv/kpi.py` (module docstring) and in the "
              "README's KPIs section.", ""]
    return "\n".join(lines)


def summary_table(kpis: Mapping[str, Any]) -> str:
    """The safety tables (both conventions) and the verdicts of report.md, for the terminal."""
    text = render_report(kpis)
    start = text.index("## Safety assessment")
    end = text.index("## Distributions over events")
    return text[start:end].strip()


# ------------------------------------------------------------------------------------------------ figures

def safety_figure(kpis: Mapping[str, Any]) -> Any:
    """The safety figure (Figs. 11, 15) as a matplotlib Figure: one panel per counting convention, % of events
    per outcome with 95 % Wilson intervals and n in the legend; the paper's counts beside the overlapping
    panel (hatched; no paper "safe" bar where the paper's counts cannot be exclusive)."""
    plt = pyplot()
    use_case, conds = kpis["use_case"], kpis["conditions"]
    names = _names(kpis)
    pc = paper_counts(use_case)
    keys = ("crashes", "near_misses", "off_roads", "road_departures", "safe")
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2), dpi=100, sharey=True)
    for ax, conv in zip(axes, ("overlapping", "exclusive"), strict=True):
        series: list[tuple[str, str, list[float | None], list[tuple[float, float] | None], bool]] = []
        for n in names:
            rates = conds[n]["rates"][conv]
            vals = [None if rates[k]["rate"] is None else 100.0 * rates[k]["rate"] for k in keys]
            cis = [None if rates[k]["ci"] is None else (100.0 * rates[k]["ci"][0], 100.0 * rates[k]["ci"][1])
                   for k in keys]
            series.append((f"{n} (n = {conds[n]['counts'][conv]['events']})", condition_color(n, names), vals,
                           cis, False))
        if conv == "overlapping":
            for cond, label in (("baseline", "paper baseline"), ("shared", "paper SC")):
                p = pc[cond]
                safe = p["safe_if_exclusive"] if p["consistent_exclusive"] else None
                counts = {**{k: p[k] for k in keys if k != "safe"}, "safe": safe}
                vals = [None if counts[k] is None else 100.0 * counts[k] / p["events"] for k in keys]
                cis = []
                for k in keys:
                    ci = None if counts[k] is None else wilson_interval(counts[k], p["events"])
                    cis.append(None if ci is None else (100.0 * ci[0], 100.0 * ci[1]))
                series.append((f"{label} (n = {p['events']})", CONDITION_COLORS[cond], vals, cis, True))
        width = 0.8 / len(series)
        x = np.arange(len(keys))
        for i, (label, color, vals, cis, hatched) in enumerate(series):
            xs = x + (i - (len(series) - 1) / 2) * width
            h = [0.0 if v is None else max(0.0, v) for v in vals]
            ax.bar(xs, h, width, label=label, color=color, alpha=0.45 if hatched else 0.95,
                   hatch="//" if hatched else None, edgecolor="0.3", linewidth=0.5)
            bars = [(xi, v, max(0.0, v - ci[0]), max(0.0, ci[1] - v))
                    for xi, v, ci in zip(xs, vals, cis, strict=True) if v is not None and ci is not None]
            for xi, v in zip(xs, vals, strict=True):
                if v is None:
                    ax.text(xi, 1.0, "n/a", ha="center", va="bottom", fontsize=6, rotation=90)
            if bars:                                # the series' intervals in one call (one artist set)
                bx, by, lo, hi = (list(c) for c in zip(*bars, strict=True))
                ax.errorbar(bx, by, yerr=[lo, hi], fmt="none", ecolor="k", elinewidth=0.8, capsize=2)
        ax.set_xticks(x, [k.replace("_", "\n") for k in keys])
        ax.set_ylim(0.0, 105.0)
        ax.set_title(f"{conv} counts" + (" (paper's convention)" if conv == "overlapping" else
                                         " (crash > near miss > off-road > safe)"), fontsize=9)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("% of events (95 % Wilson interval)")
    bad = [c for c in ("baseline", "shared") if not pc[c]["consistent_exclusive"]]
    note = "paper 'safe' (hatched) = events − crashes − near misses − off-roads: a lower bound"
    if bad:
        note += "; n/a where its counts overlap (" + "; ".join(
            f"{c}: {pc[c]['flag_sum']} outcomes for {pc[c]['events']} events" for c in bad) + ")"
    fig.suptitle(f"Safety assessment, {use_case} ({PAPER[use_case]['table']} categories)", fontsize=10)
    fig.text(0.5, 0.01, note, ha="center", fontsize=7)
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 0.95))
    return fig


def plot_safety(kpis: Mapping[str, Any], path: str | Path) -> Path:
    """Write :func:`safety_figure` to ``path``."""
    return save_png(safety_figure(kpis), path)


_STRIP_BELOW = 10
"""Below this many values a distribution is drawn as points with its median and interval only (no box)."""


def plot_distributions(results: Mapping[str, Sequence[EpisodeRecord]], use_case: str, path: str | Path,
                       reference: str | None = None, cap: float = 5.0,
                       config: KpiConfig = _DEFAULT_CONFIG, order: Sequence[str] | None = None) -> Path:
    """TTC (corrective) or DTC (evasive) and lateral deviation per event and condition (Figs. 12, 16): the
    events as points (deterministic jitter), a box from n >= 10, the median with its 95 % bootstrap interval,
    n under each condition, labelled thresholds. Infinite TTC/DTC values are drawn at ``cap`` (s or m)."""
    plt = pyplot()
    ref = _reference(results, reference)
    names = _order(results, ref, order)
    metric = _main_metric(use_case)
    evs = {n: _events(_sorted(results[n])) for n in names}
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 4.2), dpi=100)
    main = [np.minimum([getattr(e, metric) for e in evs[n]], cap) for n in names]
    lat = [np.array(_lat(evs[n])) for n in names]
    off = config.off_road_threshold(use_case)
    near = (config.near_miss_ttc, f"near miss {config.near_miss_ttc:g} s") if metric == "ttc" else (
        config.near_miss_dtc, f"near miss {config.near_miss_dtc:g} m")
    unit = "s" if metric == "ttc" else "m"
    lat_label = "overshoot after the return [m]" if use_case == "corrective" else "peak evasion offset [m]"
    rng = np.random.default_rng(0)
    for ax, data, label, (thr, thr_label) in ((axes[0], main, f"{metric.upper()} [{unit}]", near),
                                              (axes[1], lat, f"lateral deviation: {lat_label}",
                                               (off, f"off-road {off:g} m"))):
        for i, (n, d) in enumerate(zip(names, data, strict=True)):
            color = condition_color(n, names)
            if len(d) >= _STRIP_BELOW:
                ax.boxplot([d], positions=[i], widths=0.5, showfliers=False,
                           medianprops={"color": "k"}, boxprops={"color": color})
            ax.scatter(i + rng.uniform(-0.18, 0.18, len(d)), d, s=10, color=color, alpha=0.6, zorder=3)
            if len(d):
                med = float(np.median(d))
                ci = bootstrap_median_interval(d.tolist())
                if ci is not None:
                    ax.errorbar(i + 0.3, med, yerr=[[max(0.0, med - ci[0])], [max(0.0, ci[1] - med)]], fmt="D",
                                color="k", ms=4, capsize=3, zorder=4)
        ax.axhline(thr, color="r", ls="--", lw=0.8)
        ax.annotate(thr_label, (1.0, thr), xycoords=("axes fraction", "data"), xytext=(-2, 2),
                    textcoords="offset points", ha="right", va="bottom", color="r", fontsize=7)
        ax.set_xticks(range(len(names)), [f"{n}\nn = {len(d)}" for n, d in zip(names, data, strict=True)])
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.set_ylabel(label)
    axes[0].set_title(f"{metric.upper()} per event (inf drawn at {cap:g} {unit}; ◆ median, 95 % CI)",
                      fontsize=8)
    axes[1].set_title("lateral deviation per event (◆ median, 95 % CI)", fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)


def plot_trace(log: EpisodeLog, use_case: str, path: str | Path, config: KpiConfig = _DEFAULT_CONFIG) -> Path:
    """Time traces of one episode (Figs. 8, 9): λ; T_mpc beside T_motor and T_driver with ±λ; Ṫ_mpc with its
    ±limit; yaw rate with ±r_max; e_y with the NMPC bounds (drawn only at steps where the NMPC ran); DTC and
    TTC to the use case's vehicle with the near-miss thresholds. Events are shaded and labelled; the title
    names the driver, seed and condition (from ``log.meta``)."""
    if use_case not in USE_CASES:
        raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")
    plt = pyplot()
    nmpc = NMPC_PRESETS[use_case]
    t = log["t"]
    ran = log["nmpc_status"] >= 0
    fig, axes = plt.subplots(6, 1, figsize=(8.0, 12.0), dpi=100, sharex=True)
    lam = log["authority"]
    axes[0].plot(t, lam, color="C0")
    axes[0].set_ylabel("λ [N·m]")
    axes[1].plot(t, log["torque_motor"], color="C1", lw=1.6, label="T_motor")
    axes[1].plot(t, log["torque_mpc"], color="C3", lw=1.0, ls="--", label="T_mpc")
    axes[1].plot(t, log["torque_driver"], color="C2", lw=1.0, label="T_driver")
    axes[1].plot(t, lam, "k:", lw=0.8, label="±λ")
    axes[1].plot(t, -lam, "k:", lw=0.8)
    axes[1].set_ylabel("torque [N·m]")
    axes[1].legend(fontsize=7, ncol=4)
    axes[2].plot(t, log["torque_mpc_rate"], color="C3")
    for sgn in (1, -1):
        axes[2].axhline(sgn * nmpc.torque_rate_max, color="r", ls="--", lw=0.8)
    axes[2].annotate(f"±{nmpc.torque_rate_max:g} N·m/s (Table 1)", (1.0, nmpc.torque_rate_max),
                     xycoords=("axes fraction", "data"), ha="right", va="bottom", color="r", fontsize=7)
    axes[2].set_ylabel("dT_mpc/dt [N·m/s]")
    axes[3].plot(t, log["yaw_rate"], color="C4")
    for sgn in (1, -1):
        axes[3].axhline(sgn * nmpc.r_max, color="r", ls="--", lw=0.8)
    axes[3].annotate(f"±{nmpc.r_max:g} rad/s (Table 1)", (1.0, nmpc.r_max), xycoords=("axes fraction", "data"),
                     ha="right", va="bottom", color="r", fontsize=7)
    axes[3].set_ylabel("yaw rate [rad/s]")
    axes[4].plot(t, log["e_y"], label="e_y")
    upper = np.where(ran, np.minimum(log["ey_upper_min"], nmpc.ey_max), np.nan)
    lower = np.where(ran, nmpc.ey_min, np.nan)
    axes[4].plot(t, upper, "r--", lw=0.8, label="e_y upper bound (NMPC running)")
    axes[4].plot(t, lower, "r:", lw=0.8, label="e_y lower bound (NMPC running)")
    axes[4].axhline(config.inside_ey, color="0.5", ls="-.", lw=0.6, label="body over the centre line")
    axes[4].set_ylabel("e_y [m]")
    axes[4].legend(fontsize=7)
    cap = 10.0
    dtc_col, ttc_col, who = (("dtc_oncoming", "ttc_oncoming", "oncoming car") if use_case == "corrective"
                             else ("dtc_moto", "ttc", "motorcycle"))
    axes[5].plot(t, np.minimum(log[dtc_col], cap), color="C5", label=f"DTC to the {who} [m]")
    axes[5].plot(t, np.minimum(log[ttc_col], cap), color="C6", label="TTC [s]")
    thr_t, thr_d = config.near_miss_ttc, (config.near_miss_dtc_corrective if use_case == "corrective"
                                          else config.near_miss_dtc)
    axes[5].axhline(thr_t, color="r", ls="--", lw=0.8)
    axes[5].annotate(f"near miss: TTC {thr_t:g} s / DTC {thr_d:g} m", (1.0, thr_t),
                     xycoords=("axes fraction", "data"), ha="right", va="bottom", color="r", fontsize=7)
    axes[5].set_ylim(0.0, cap)
    axes[5].set_ylabel(f"DTC [m], TTC [s]\n(capped at {cap:g})")
    axes[5].set_xlabel("t [s]")
    axes[5].legend(fontsize=7)
    evs = events(log, use_case, config) if len(log) and "spec" in log.meta else []
    for i, ev in enumerate(evs):
        for ax in axes:
            ax.axvspan(ev.t_start, ev.t_end, color="0.88", zorder=0)
        axes[0].annotate(f"{ev.key}: {ev.outcome}", (ev.t_start, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, -10 - 9 * i), textcoords="offset points", fontsize=7)
    m = log.meta
    who_txt = ", ".join(f"{k} {m[k]}" for k in ("driver", "seed", "condition") if m.get(k) is not None)
    arb = f" ({m['arbitration']})" if m.get("arbitration") and m.get("arbitration") != m.get("condition") else ""
    axes[0].set_title(f"{use_case} episode: {who_txt or 'unnamed log'}{arb}; shaded: {len(evs)} event(s)",
                      fontsize=9)
    fig.tight_layout()
    return save_png(fig, path)


# ------------------------------------------------------------------------------------------------ all at once

def write_report(results: Mapping[str, Sequence[EpisodeRecord]], use_case: str, out_dir: str | Path,
                 reference: str | None = None, trace: EpisodeLog | None = None,
                 config: KpiConfig = _DEFAULT_CONFIG, order: Sequence[str] | None = None,
                 trace_figure: Path | None = None) -> dict[str, Path]:
    """Write kpis.json, events.csv, report.md and the figures into ``out_dir``; return their paths. ``order``:
    the conditions' order in tables, figures and events.csv (default: reference first, then by name).
    ``trace_figure``: ``out_dir/trace.png`` written already by :func:`plot_trace` (a study draws it while its
    other episodes still run); then ``trace`` is not drawn again."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    kpis = build_kpis(results, use_case, reference, config, order=order)
    paths = {"kpis": out / "kpis.json"}
    write_atomic(paths["kpis"], kpis_json(kpis))
    paths["events"] = write_events_csv(results, out / "events.csv", order=kpis["order"])
    paths["safety"] = plot_safety(kpis, out / "safety.png")
    paths["distributions"] = plot_distributions(results, use_case, out / "distributions.png",
                                                kpis["reference"], config=config, order=kpis["order"])
    fig_no = {"corrective": (11, 12, 8), "evasive": (15, 16, 9)}[use_case]
    metric = _main_metric(use_case).upper()
    figures = {f"Safety assessment (cf. Fig. {fig_no[0]})": "safety.png",
               f"{metric} and lateral deviation (cf. Fig. {fig_no[1]})": "distributions.png"}
    if trace_figure is not None:
        paths["trace"] = trace_figure
    elif trace is not None:
        paths["trace"] = plot_trace(trace, use_case, out / "trace.png", config)
    if "trace" in paths:
        figures[f"Time traces of one episode (cf. Fig. {fig_no[2]})"] = "trace.png"
    paths["report"] = out / "report.md"
    write_atomic(paths["report"], render_report(kpis, figures))
    return paths
