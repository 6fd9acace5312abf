"""What a driver does in the two manoeuvres, measured from episode logs alone (the same for every driver kind).

Corrective (overtaking the slow truck), per episode, from ``e_y`` [m] and ``lead_gap`` [m] of the log
(:class:`sharedenv.episode_log.EpisodeLog`) and the KPI geometry (:class:`sharedenv.kpi.KpiConfig`):

- **attempt**: ``e_y`` rises above ``attempt_onset_ey`` (0.5 m toward the oncoming lane) — the onset rule the
  KPIs use for drivers whose intents are not recorded (:mod:`sharedenv.kpi`);
- **completed**: an excursion over the centre line that ends with no lead vehicle ahead
  (:attr:`sharedenv.kpi.EpisodeKpis.overtakes_completed`);
- **aborted**: an attempt that ends (``e_y`` back below the onset) with the lead still ahead and the episode
  still running, i.e. the driver fell back in behind the truck.

Evasive (the motorcycle's lane invasion): **evaded** = the episode's invasion event has no crash and no road
departure (:func:`sharedenv.kpi.episode_kpis`).

:func:`drive` runs any :class:`~sharedenv.drivers.base.Driver` through seeded episodes of a raw env and returns
the per-episode :class:`ManeuverStats`; :func:`summary` counts them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from sharedenv.episode_log import EpisodeLog
from sharedenv.kpi import KpiConfig, episode_kpis

__all__ = ["ManeuverStats", "maneuver_stats", "drive", "summary"]


@dataclasses.dataclass(frozen=True)
class ManeuverStats:
    """One episode's manoeuvre outcome (module docstring)."""

    seed: int
    attempts: int
    completed: int
    aborted: int
    evaded: bool | None
    """Evasive: the invasion was evaded without crash or road departure; corrective: None."""
    crashed: bool
    road_departure: bool
    max_e_y: float
    """Largest e_y (toward the oncoming lane) [m]."""
    min_e_y: float
    """Smallest e_y (toward the right road edge) [m]."""


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the True runs of ``mask`` (end inclusive)."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(padded)
    return list(zip(np.flatnonzero(d == 1).tolist(), (np.flatnonzero(d == -1) - 1).tolist(), strict=True))


def maneuver_stats(log: EpisodeLog, use_case: str, seed: int, config: KpiConfig = KpiConfig()) -> ManeuverStats:
    """The manoeuvre outcome of one logged episode (module docstring)."""
    e_y = np.asarray(log["e_y"], dtype=float)
    lead = np.asarray(log["lead_gap"], dtype=float)
    kpis = episode_kpis(log, use_case, config)
    n = len(e_y)
    runs = _runs(e_y > config.attempt_onset_ey)
    aborted = sum(1 for _, b in runs if b + 1 < n and np.isfinite(lead[b + 1]))
    evaded = None
    if use_case == "evasive":
        evaded = bool(kpis.events) and not any(e.crash or e.road_departure for e in kpis.events)
    return ManeuverStats(seed=int(seed), attempts=len(runs), completed=int(kpis.overtakes_completed),
                         aborted=int(aborted), evaded=evaded, crashed=bool(kpis.crashed),
                         road_departure=bool(kpis.road_departure), max_e_y=float(e_y.max(initial=0.0)),
                         min_e_y=float(e_y.min(initial=0.0)))


def drive(env: Any, make_driver: Callable[[int], Any], seeds: Iterable[int], use_case: str,
          reset_options: dict[str, Any] | None = None) -> list[ManeuverStats]:
    """Drive one episode per seed (``make_driver(seed)`` returns a reset driver) and measure each."""
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed), options=reset_options)
        driver = make_driver(int(seed))
        while True:
            action, _ = driver.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        out.append(maneuver_stats(env.unwrapped.episode_log, use_case, int(seed)))
    return out


def summary(stats: Sequence[ManeuverStats]) -> dict[str, Any]:
    """Episode counts (k of n): attempts, completions, aborts (corrective), evasions (evasive), crashes and
    road departures (intervals: :func:`sharedenv.study.stats.wilson`)."""
    n = len(stats)
    flags = {"attempted": [s.attempts > 0 for s in stats], "completed": [s.completed > 0 for s in stats],
             "aborted": [s.aborted > 0 for s in stats], "crashed": [s.crashed for s in stats],
             "road_departure": [s.road_departure for s in stats]}
    if stats and stats[0].evaded is not None:
        flags["evaded"] = [bool(s.evaded) for s in stats]
    out: dict[str, Any] = {"episodes": n}
    for key, values in flags.items():
        k = int(sum(values))
        out[key] = k
    return out
