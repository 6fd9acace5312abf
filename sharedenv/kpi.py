"""KPIs from an episode log: events from situations, the paper's safety assessment (Tables 3-4), KPIs beyond it.

Pure functions of an :class:`~sharedenv.episode_log.EpisodeLog` (numpy only), so simulated, replayed and
recorded human sessions are scored alike. Conventions of the log: ``e_y`` is the ego centre's offset from
the right-lane centre, + left [m]; missing distances / TTCs are ``inf``. All thresholds live in
:class:`KpiConfig`; :data:`KPI_VERSION` changes whenever a definition below changes.

Events are *situations*, not outcomes: they come from the episode's schedule (``log.meta["spec"]``, the
sampled :class:`~sharedenv.scenario.EpisodeSpec` that every env log carries) and from the driver's intent, so
the same situation is an event in every condition of a paired study, whatever the automation did. Each event
has a ``key`` ("oncoming0", "oncoming1", ... or "motorcycle"); a study identifies it by (driver, seed, key).

Geometry. Lane width ``w_l`` (3.5 m), ego body width ``w_b`` (VehicleParams.width, 1.85 m). The ego body
is inside the right lane while ``e_y <= e_in = w_l/2 - w_b/2`` (0.825 m by default); above it the body is
over the centre line, in the oncoming lane.

Corrective use case — *correction event* (Table 3, KPI 1.1): a meeting with an oncoming car during an
overtake attempt.
    * Attempt onsets: the driver's overtake intents when the log records the driver's events
      (``log.meta["driver_events"]``, pairs ``[t, name]`` with name "overtake", written by the study's episode
      loop for scripted drivers); otherwise (e.g. a recorded human session) every upward crossing of ``e_y``
      over the low threshold ``attempt_onset_ey`` (0.5 m toward the left lane, below the centre line). Either
      way an attempt that the automation keeps inside the right lane is still an attempt, and lane-keeping
      wander of a driver whose intents are known is not one. An attempt's window is ``[t_a, t_a + T_ot]``
      with ``T_ot`` the episode's nominal overtake duration (``spec.overtake_duration``, the scenario's own
      definition of an unsafe overtake window).
    * Event: oncoming car k is an event of the earliest attempt whose window contains its *scheduled*
      meeting time ``spec.oncoming_meet_time[k]`` (fixed by the seed, the same in every condition). The
      event is present in a log when the car actually reached the ego (its front passed the ego's front)
      or when the log ended in a crash / road departure before car k (or an earlier car) arrived.
    * Car k's position is exact from the schedule (oncoming cars drive at constant speed): ``s_k(t) =
      s0_k - v_k t``; its gap ``s_k - s - (L_ego + L_car)/2`` (the half lengths are read from the log's
      ``oncoming_gap`` while car k is the nearest car ahead); arrival step ``p_k``: first step of the attempt
      with that gap <= 0 (the fronts meet).
    * return TTC (the paper's "TTC when returning to the lane"): the log's TTC to car k (gap / closing speed
      while the bodies overlap laterally, ``ttc_oncoming``) at the last step before the car's arrival at
      which the ego was still in its path, i.e. the time left when the ego got out of the way; 0 when it was
      still in the path at the arrival (a head-on crash); inf when it never was in the path during the
      attempt (e.g. an attempt the automation kept in the right lane). A log that ended (crash / road
      departure) before ``p_k``: the same over the steps up to the end.
    * DTC: min ``dtc_oncoming`` over the window at the steps where car k is the nearest oncoming car.
    * return step ``r``: the first step with the body back inside the right lane after the ego left car k's
      path (never in the path: after its first excursion over the centre line; never over the line: the
      attempt start).
    * lateral deviation (the signal of the off-road KPI): the overshoot beyond the lane centre toward the
      right road edge after the return, ``max(0, -min e_y)`` over ``[r, r + return_window]`` (never over the
      line: from the attempt start to ``p_k + return_window``); undefined (inf) when the ego never came back.
    * near miss: not a crash and (return TTC < ``near_miss_ttc``, 0.2 s, Sec. VI.A, or 0 < DTC <
      ``near_miss_dtc_corrective``, 0.2 m: a pass without lateral overlap has no TTC, so a completed
      overtake that passes the car at a few centimetres is a near miss, not safe); off-road: lateral
      deviation > ``off_road_corrective`` (1 m, Sec. VI.A: "deviation from the centre of the lane greater
      than 1 m").
    * window: from the attempt start to ``max(p_k, r) + return_window``, cut at the log end.
    * ``completed``: the overtake ended in front of the truck (no lead vehicle at the window end after the
      body had been over the centre line); ``entered``: the body crossed the centre line between the attempt
      start and ``p_k``.

Evasive use case — *evasion event* (Table 4, KPI 2.1): every motorcycle invasion (key "motorcycle").
    * Window: from the scheduled invasion start ``spec.moto_invasion_time`` to the end of its move back
      (+ ramp in + hold + ramp out) + ``return_window``, cut at the log end; present when the log reached the
      invasion start.
    * DTC: min ``dtc_moto`` over the window; near miss: ``0 < DTC < near_miss_dtc`` (0.2 m, Sec. VI.B).
    * TTC: min ``ttc`` over the window (reported; "too low to interpret" here, Sec. VI.B).
    * lateral deviation: the peak evasion offset toward the right road edge, ``max(0, -min e_y)`` over the
      window; off-road: above ``off_road_evasive`` (1.5 m: the NMPC's e_y constraint, Table 1, against which
      the paper's text compares its off-road shares; eq. (20) itself commands e_y = -1.25 m).

Both use cases
    * crash: ``crashed`` set at any step of the window, or DTC <= 0; ``crash_target`` is "oncoming" /
      "motorcycle" when that DTC reached 0, else "other" (e.g. the truck).
    * road departure: ``road_departure`` set in the window (the body left the road; the simulation stops).
    * ``left_pavement``: the log's ``off_road`` flag (part of the body beyond the paved lanes) in the window.
    * counting conventions (:func:`count_events`): *overlapping* (the paper's Tables 3-4: each flag counted on
      its own, so one event can be a near miss and an off-road; "safe" = no flag at all) and *exclusive*
      (one outcome per event by priority crash > near miss > off-road > safe; Sarabia et al., Sensors 2024,
      24(2):562); road departures are a flag in both.

Per episode, beyond the paper (:class:`EpisodeKpis`)
    * conflict time [s]: time with ``torque_driver`` and ``torque_motor`` of opposite sign and both ``|T| >
      conflict_torque`` (1 N·m); also as a fraction of the episode duration.
    * driver effort [N·m]: RMS of ``torque_driver``; authority usage [N·m]: time-average and maximum of λ.
    * NMPC failures: the number of steps with ``nmpc_status > 0`` (a fallback was used).
    * time-to-lane-crossing (TLC) [s], first order (van Winsum): at each step with the body inside the right
      lane, the distance from the body edge to the lane line it moves towards divided by the lateral speed
      ``de_y/dt = v_x sin(e_psi) + v_y cos(e_psi)`` (inf when not moving laterally). Reported: the minimum
      over the episode and the time with TLC < ``tlc_threshold`` (1 s).
    * peak |yaw rate| and |torque rate| (the NMPC's constraint quantities, Table 1).
    * completed overtakes: excursions over the centre line that ended with no lead vehicle ahead.

Wall-clock numbers (NMPC solve time p50/p99/max from ``nmpc_ms``) are not reproducible; they are kept out of
:class:`EpisodeKpis` and returned only by :func:`timing_kpis`, for a separate ``timing.json``.

``as_dict()`` returns JSON-safe plain Python values; a non-finite or undefined float is ``None`` (JSON null).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np

from sharedenv.config import USE_CASES, VehicleParams
from sharedenv.episode_log import EpisodeLog
from sharedenv.validation import ConfigError, check_fields, check_range, positive, ranged

__all__ = [
    "KPI_VERSION",
    "USE_CASES",
    "OUTCOMES",
    "FLAGS",
    "INTENT_EVENT",
    "KpiConfig",
    "EventKpis",
    "EpisodeKpis",
    "count_events",
    "events",
    "episode_kpis",
    "timing_kpis",
    "time_to_lane_crossing",
]

KPI_VERSION = 2
"""Version of the event and KPI definitions (recorded in kpis.json); 2: events from situations."""

UseCase = Literal["corrective", "evasive"]
OUTCOMES: tuple[str, ...] = ("crash", "near_miss", "off_road", "safe")
"""Exclusive event outcomes in priority order (Sarabia et al., Sensors 2024, 24(2):562)."""
FLAGS: tuple[str, ...] = ("crash", "near_miss", "road_departure", "off_road")
"""Event flags counted on their own in the paper's overlapping convention (Tables 3-4 rows)."""
INTENT_EVENT = "overtake"
"""Name of the driver event (``log.meta["driver_events"]``) that marks an overtake intent."""


@dataclasses.dataclass(frozen=True)
class KpiConfig:
    """Thresholds of the event detection and classification (defaults: the paper, Sec. VI)."""

    lane_width: float = positive(3.5)
    """Lane width w_l [m]."""
    ego_width: float = positive(VehicleParams().width)
    """Ego body width w_b [m]; the body is inside the right lane while e_y <= w_l/2 - w_b/2."""
    attempt_onset_ey: float = 0.5
    """Corrective: e_y rising above this starts an overtake attempt (with or without a recorded intent) [m];
    low and early (below the centre-line limit e_in), so a suppressed attempt still counts."""
    return_window: float = positive(3.0)
    """Time after the return (corrective) / the invasion (evasive) included in the event window [s]."""
    near_miss_ttc: float = positive(0.2)
    """Corrective near miss: return TTC below this [s] (Sec. VI.A)."""
    near_miss_dtc: float = positive(0.2)
    """Evasive near miss: 0 < DTC below this [m] (Sec. VI.B)."""
    near_miss_dtc_corrective: float = ranged(0.2, 0.0, None)
    """Corrective near miss also when 0 < DTC to the oncoming car is below this [m] (a pass without lateral
    overlap has no TTC; 0 turns this criterion off)."""
    off_road_corrective: float = positive(1.0)
    """Corrective off-road: overshoot beyond the lane centre after the return above this [m] (Sec. VI.A)."""
    off_road_evasive: float = positive(1.5)
    """Evasive off-road: peak evasion offset above this [m] (the NMPC's e_y bound, Table 1; Sec. VI.B)."""
    conflict_torque: float = positive(1.0)
    """Conflict: |torque_driver| and |torque_motor| both above this, with opposite signs [N·m]."""
    tlc_threshold: float = positive(1.0)
    """Time with TLC below this is reported [s]."""
    dt: float = positive(0.05)
    """Step duration used when a log has fewer than two rows [s]."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.ego_width >= self.lane_width:
            raise ConfigError(f"KpiConfig.ego_width = {self.ego_width!r} must be below lane_width = "
                              f"{self.lane_width!r}")
        check_range(self, "attempt_onset_ey", 0.0, self.inside_ey, low_open=True)

    @property
    def inside_ey(self) -> float:
        """e_in = w_l/2 - w_b/2: the body is inside the right lane while e_y <= e_in [m]."""
        return 0.5 * (self.lane_width - self.ego_width)

    def off_road_threshold(self, use_case: str) -> float:
        """The off-road threshold of a use case [m]."""
        return self.off_road_corrective if use_case == "corrective" else self.off_road_evasive


def _plain(value: Any) -> Any:
    """JSON-safe plain value: numpy scalars -> Python, non-finite floats -> None, tuples -> lists."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return value.as_dict()  # type: ignore[attr-defined]
    return value


@dataclasses.dataclass(frozen=True)
class EventKpis:
    """One correction / evasion event (definitions in the module docstring). Times are log times [s]."""

    use_case: str
    key: str
    """The scheduled situation: "oncoming<k>" (car k of the schedule) or "motorcycle"."""
    index: int
    """Event number within its episode (0-based, in key order)."""
    t_start: float
    t_end: float
    """Times of the first and the last step of the event window [s]."""
    t_meet: float
    """Corrective: arrival of car k at the ego's front; evasive: scheduled nominal meeting [s] (inf: the log
    ended before)."""
    t_return: float
    """Corrective: the return step used for TTC / lateral deviation; evasive: end of the invasion [s] (inf:
    never returned)."""
    entered: bool
    """Corrective: the body crossed the centre line before the car arrived; evasive: always False."""
    completed: bool
    """Corrective: the overtake ended in front of the truck; evasive: always False."""
    crash: bool
    crash_target: str
    """"" (no crash), "oncoming" / "motorcycle" (the use case's DTC reached 0) or "other" (e.g. the truck)."""
    near_miss: bool
    off_road: bool
    road_departure: bool
    left_pavement: bool
    """The log's off_road flag (part of the body outside the paved lanes) was set during the window."""
    ttc: float
    """Corrective: return TTC; evasive: min TTC over the window [s]; inf: no conflict (a valid, safe value)."""
    dtc: float
    """Minimum body distance to oncoming car k (corrective) / the motorcycle (evasive) [m]."""
    lateral_deviation: float
    """Corrective: overshoot beyond the lane centre after the return; evasive: peak evasion offset [m]
    (toward the right road edge, >= 0); inf = undefined (the ego never returned)."""
    max_abs_e_y: float
    """max |e_y| over the whole window [m]."""
    peak_e_y: float
    """max e_y over the window (how far into the oncoming lane) [m]."""

    @property
    def outcome(self) -> str:
        """Exclusive outcome: crash > near_miss > off_road > safe."""
        if self.crash:
            return "crash"
        if self.near_miss:
            return "near_miss"
        if self.off_road:
            return "off_road"
        return "safe"

    @property
    def safe(self) -> bool:
        """No flag at all (the overlapping convention's "safe")."""
        return not (self.crash or self.near_miss or self.off_road or self.road_departure)

    def as_dict(self) -> dict[str, Any]:
        """JSON-safe dict (non-finite floats -> None), including ``outcome``."""
        d = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        d["outcome"] = self.outcome
        return d


def count_events(evs: Sequence[EventKpis]) -> dict[str, dict[str, int]]:
    """Event counts in both conventions.

    ``overlapping`` (Tables 3-4 as printed): events, crashes, near_misses, road_departures, off_roads each
    count their own flag; safe = events with no flag. ``exclusive``: crashes, near_misses, off_roads, safe
    by priority (they sum to events); road_departures is the flag.
    """
    over = {"events": len(evs), "crashes": sum(e.crash for e in evs),
            "near_misses": sum(e.near_miss for e in evs),
            "road_departures": sum(e.road_departure for e in evs),
            "off_roads": sum(e.off_road for e in evs), "safe": sum(e.safe for e in evs)}
    excl = {"events": len(evs), "crashes": sum(e.outcome == "crash" for e in evs),
            "near_misses": sum(e.outcome == "near_miss" for e in evs),
            "road_departures": sum(e.road_departure for e in evs),
            "off_roads": sum(e.outcome == "off_road" for e in evs),
            "safe": sum(e.outcome == "safe" for e in evs)}
    return {"overlapping": over, "exclusive": excl}


@dataclasses.dataclass(frozen=True)
class EpisodeKpis:
    """KPIs of one episode: its events plus the per-episode KPIs beyond the paper."""

    use_case: str
    events: tuple[EventKpis, ...]
    duration: float
    """Number of steps × step duration [s]."""
    steps: int
    crashed: bool
    road_departure: bool
    overtakes_completed: int
    """Corrective: excursions over the centre line that ended with no lead vehicle ahead; evasive: 0."""
    conflict_time: float
    """Time with opposite-sign driver and motor torques both above the threshold [s]."""
    conflict_fraction: float
    """conflict_time / duration [-]."""
    driver_effort: float
    """RMS driver torque [N·m]."""
    authority_mean: float
    """Time-average haptic authority λ [N·m]."""
    authority_max: float
    """Largest λ [N·m]."""
    nmpc_failures: int
    """Steps with nmpc_status > 0 (fallback used)."""
    tlc_min: float
    """Smallest time-to-lane-crossing while inside the right lane [s] (inf: never moving towards a line)."""
    tlc_time_below: float
    """Time with TLC < tlc_threshold [s]."""
    yaw_rate_max: float
    """max |yaw rate| [rad/s]."""
    torque_rate_max: float
    """max |Ṫ_mpc| [N·m/s]."""
    diverged: bool = False
    """The episode ended in a numerical failure (non-finite or diverged plant state; ``meta["numerical_failure"]``
    holds the message): its own terminal status, never counted as a crash."""

    def counts(self) -> dict[str, int]:
        """Overlapping counts (Tables 3-4 rows, :func:`count_events`) plus ``off_road_any`` (= off_roads)."""
        c = dict(count_events(self.events)["overlapping"])
        c["off_road_any"] = c["off_roads"]
        return c

    def as_dict(self) -> dict[str, Any]:
        """JSON-safe dict (non-finite floats -> None); events as a list of dicts; plus ``counts``."""
        d = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        d["counts"] = self.counts()
        return d


# ------------------------------------------------------------------------------------------------ helpers

def _use_case(log: EpisodeLog, use_case: str | None) -> str:
    """The given use case, else ``log.meta["use_case"]`` (set by the env); validated."""
    uc = use_case if use_case is not None else log.meta.get("use_case")
    if uc not in USE_CASES:
        where = "" if use_case is not None else " (from log.meta['use_case'])"
        raise ValueError(f"use_case = {uc!r}{where}; allowed one of {USE_CASES}")
    return str(uc)


def _spec(log: EpisodeLog) -> Mapping[str, Any]:
    spec = log.meta.get("spec")
    if not isinstance(spec, Mapping):
        raise ValueError("log.meta['spec'] is missing: events come from the episode's schedule (the sampled "
                         "EpisodeSpec.to_dict() that every env log carries)")
    return spec


def _step_dt(log: EpisodeLog, config: KpiConfig) -> float:
    t = log["t"]
    if len(t) < 2:
        return config.dt
    return float(np.median(np.diff(t)))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as inclusive (start, end) index pairs."""
    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _min(a: np.ndarray) -> float:
    return float(a.min()) if len(a) else math.inf


def _index_at(t: np.ndarray, time: float) -> int:
    """First step whose time is >= ``time`` (len(t) if none)."""
    return int(np.searchsorted(t, time - 1e-9, side="left"))


def _flags(log: EpisodeLog, w: slice, dtc: float, use_case: str) -> tuple[bool, str, bool, bool]:
    crash = bool(log["crashed"][w].any() or dtc <= 0.0)
    target = "" if not crash else ("other" if dtc > 0.0 else
                                   ("oncoming" if use_case == "corrective" else "motorcycle"))
    return crash, target, bool(log["road_departure"][w].any()), bool(log["off_road"][w].any())


def _attempt_starts(log: EpisodeLog, config: KpiConfig, window: float) -> list[int]:
    """Attempt start steps: the driver's overtake intents when the log records the driver's events, else the
    onsets of e_y > attempt_onset_ey (an onset inside an earlier onset's window belongs to that attempt)."""
    t, e_y = log["t"], log["e_y"]
    n = len(t)
    if "driver_events" in log.meta:
        return sorted({k for k in (_index_at(t, float(tt)) for tt, name in log.meta["driver_events"]
                                   if name == INTENT_EVENT) if k < n})
    above = e_y > config.attempt_onset_ey
    out: list[int] = []
    for k in (a for a, _ in _runs(above) if a > 0 or not above[0]):
        if not out or k > _index_at(t, t[out[-1]] + window):
            out.append(k)
    return out


def _corrective(log: EpisodeLog, config: KpiConfig) -> list[EventKpis]:
    spec = _spec(log)
    n = len(log)
    t, s, e_y = log["t"], log["s"], log["e_y"]
    dt = _step_dt(log, config)
    win = int(round(config.return_window / dt))
    window = float(spec.get("overtake_duration") or 0.0)
    starts = _attempt_starts(log, config, window)
    s0 = [float(x) for x in spec.get("oncoming_s0", ())]
    speeds = [float(x) for x in spec.get("oncoming_speed", ())]
    meets = [float(x) for x in spec.get("oncoming_meet_time", ())]
    if not starts or not s0:
        return []
    pos = np.array([x0 - v * t for x0, v in zip(s0, speeds, strict=True)])          # (cars, steps)
    ahead = np.where(pos > s, pos - s, np.inf)
    nearest_ahead = np.where(np.isfinite(ahead.min(axis=0)), ahead.argmin(axis=0), -1)
    nearest = np.abs(pos - s).argmin(axis=0)
    gap_log, dtc_log, ttc_log = log["oncoming_gap"], log["dtc_oncoming"], log["ttc_oncoming"]
    ended_badly = bool(log["crashed"][-1] or log["road_departure"][-1])
    out = e_y > config.inside_ey
    found: list[EventKpis] = []
    arrived_last = False       # an earlier car arrived at the last step (the log ended with it)
    for k in range(len(s0)):
        a = next((i for i in starts if t[i] <= meets[k] <= t[i] + window), None)
        if a is None:
            continue
        ident = (nearest_ahead == k) & np.isfinite(gap_log)
        half = float(np.median((pos[k] - s - gap_log)[ident])) if ident.any() else 4.55
        arrivals = np.flatnonzero(pos[k][a:] - s[a:] - half <= 0.0)
        p = a + int(arrivals[0]) if len(arrivals) else None
        if p is None and not (ended_badly and nearest_ahead[-1] == k and not arrived_last):
            continue                  # the car had not arrived when the log ended: no meeting
        arrived_last = p == n - 1
        last = p if p is not None else n - 1
        seg = slice(a, last + 1)
        in_path = np.flatnonzero((nearest_ahead[seg] == k) & np.isfinite(ttc_log[seg]))
        ttc = float(ttc_log[a + int(in_path[-1])]) if len(in_path) else math.inf
        entered = bool(out[seg].any())
        # the return to the right lane: first step inside the lane after leaving car k's path (or after the
        # attempt's first excursion); the attempt start when the body never left the lane
        left = a + int(in_path[-1]) if len(in_path) else (a + int(np.argmax(out[seg])) if entered else a)
        back = np.flatnonzero(~out[left:])
        r = left + int(back[0]) if len(back) else None
        if r is None:
            lat = math.inf
        else:
            seg_end = last if r == a else r                    # never out: the whole approach of the car
            lat = max(0.0, -float(e_y[r:min(n, seg_end + win + 1)].min()))
        end = n - 1 if p is None else min(n - 1, max(p, r if r is not None else p) + win)
        w = slice(a, end + 1)
        dtc = _min(dtc_log[w][nearest[w] == k])
        crash, target, departed, pavement = _flags(log, w, dtc, "corrective")
        near = ttc < config.near_miss_ttc or 0.0 < dtc < config.near_miss_dtc_corrective
        found.append(EventKpis(
            use_case="corrective", key=f"oncoming{k}", index=len(found), t_start=float(t[a]),
            t_end=float(t[end]), t_meet=float(t[p]) if p is not None else math.inf,
            t_return=float(t[r]) if r is not None and r != a else math.inf,
            entered=entered, completed=bool(entered and not crash and not np.isfinite(log["lead_gap"][end])),
            crash=crash, crash_target=target, near_miss=bool(not crash and near),
            off_road=bool(math.isfinite(lat) and lat > config.off_road_corrective),
            road_departure=departed, left_pavement=pavement, ttc=ttc, dtc=dtc,
            lateral_deviation=lat, max_abs_e_y=float(np.abs(e_y[w]).max()), peak_e_y=float(e_y[w].max())))
    return found


def _evasive(log: EpisodeLog, config: KpiConfig) -> list[EventKpis]:
    spec = _spec(log)
    if not spec.get("moto_enabled"):
        return []
    n = len(log)
    t, e_y = log["t"], log["e_y"]
    t0 = float(spec["moto_invasion_time"])
    t_back = t0 + float(spec["moto_ramp_in"]) + float(spec["moto_hold"]) + float(spec["moto_ramp_out"])
    a = _index_at(t, t0)
    if a >= n:
        return []
    b = min(n - 1, _index_at(t, t_back))
    end = min(n - 1, _index_at(t, t_back + config.return_window))
    w = slice(a, end + 1)
    dtc = _min(log["dtc_moto"][w])
    crash, target, departed, pavement = _flags(log, w, dtc, "evasive")
    lat = max(0.0, -float(e_y[w].min()))
    return [EventKpis(
        use_case="evasive", key="motorcycle", index=0, t_start=float(t[a]), t_end=float(t[end]),
        t_meet=float(spec.get("moto_meet_time", math.inf)), t_return=float(t[b]), entered=False,
        completed=False, crash=crash, crash_target=target,
        near_miss=bool(0.0 < dtc < config.near_miss_dtc),
        off_road=bool(lat > config.off_road_evasive), road_departure=departed, left_pavement=pavement,
        ttc=_min(log["ttc"][w]), dtc=dtc, lateral_deviation=lat,
        max_abs_e_y=float(np.abs(e_y[w]).max()), peak_e_y=float(e_y[w].max()))]


def _overtakes_completed(log: EpisodeLog, config: KpiConfig) -> int:
    e_y, lead = log["e_y"], log["lead_gap"]
    n = len(log)
    return sum(1 for _, b in _runs(e_y > config.inside_ey) if b + 1 < n and not np.isfinite(lead[b + 1]))


# ------------------------------------------------------------------------------------------------ public API

def events(log: EpisodeLog, use_case: str | None = None, config: KpiConfig = KpiConfig()) -> list[EventKpis]:
    """The correction (corrective) or evasion (evasive) events of one episode, from its schedule
    (``log.meta["spec"]``) and the driver's intent (``use_case`` None: taken from ``log.meta["use_case"]``)."""
    use_case = _use_case(log, use_case)
    if len(log) == 0:
        return []
    return _corrective(log, config) if use_case == "corrective" else _evasive(log, config)


def time_to_lane_crossing(log: EpisodeLog, config: KpiConfig = KpiConfig()) -> np.ndarray:
    """First-order TLC per step [s]: inf while the body is outside the right lane or not moving laterally."""
    e_y, e_psi = log["e_y"], log["e_psi"]
    rate = log["v_x"] * np.sin(e_psi) + log["v_y"] * np.cos(e_psi)
    e_in = config.inside_ey
    dist = np.where(rate > 0.0, e_in - e_y, e_y + e_in)
    tlc = np.full(len(e_y), np.inf)
    ok = (np.abs(e_y) <= e_in) & (rate != 0.0)
    tlc[ok] = dist[ok] / np.abs(rate[ok])
    return tlc


def episode_kpis(log: EpisodeLog, use_case: str | None = None,
                 config: KpiConfig = KpiConfig()) -> EpisodeKpis:
    """All reproducible KPIs of one episode (events + per-episode KPIs); no wall-clock numbers
    (``use_case`` None: taken from ``log.meta["use_case"]``)."""
    use_case = _use_case(log, use_case)
    n = len(log)
    dt = _step_dt(log, config)
    evs = events(log, use_case, config) if n else []
    completed = _overtakes_completed(log, config) if n and use_case == "corrective" else 0
    td, tm = log["torque_driver"], log["torque_motor"]
    thr = config.conflict_torque
    conflict = (td * tm < 0.0) & (np.abs(td) > thr) & (np.abs(tm) > thr)
    duration = n * dt
    conflict_time = float(conflict.sum()) * dt
    tlc = time_to_lane_crossing(log, config)

    def stat(fn: Any, a: np.ndarray) -> float:
        return float(fn(a)) if n else 0.0

    return EpisodeKpis(
        use_case=use_case, events=tuple(evs), duration=duration, steps=n,
        crashed=bool(log["crashed"].any()), road_departure=bool(log["road_departure"].any()),
        overtakes_completed=completed,
        conflict_time=conflict_time, conflict_fraction=conflict_time / duration if n else 0.0,
        driver_effort=stat(lambda a: np.sqrt(np.mean(a * a)), td),
        authority_mean=stat(np.mean, log["authority"]), authority_max=stat(np.max, log["authority"]),
        nmpc_failures=int((log["nmpc_status"] > 0).sum()),
        tlc_min=_min(tlc), tlc_time_below=float((tlc < config.tlc_threshold).sum()) * dt,
        yaw_rate_max=stat(lambda a: np.abs(a).max(), log["yaw_rate"]),
        torque_rate_max=stat(lambda a: np.abs(a).max(), log["torque_mpc_rate"]),
        diverged=bool(log.meta.get("numerical_failure")),
    )


def timing_kpis(logs: EpisodeLog | Sequence[EpisodeLog]) -> dict[str, float | int | None]:
    """NMPC wall-clock statistics [ms] over the steps of one or several logs where it ran (nmpc_status >= 0).
    NOT reproducible: write these to a separate file (timing.json), never into kpis.json."""
    group = [logs] if isinstance(logs, EpisodeLog) else list(logs)
    ms = np.concatenate([g["nmpc_ms"][g["nmpc_status"] >= 0] for g in group]) if group else np.zeros(0)
    if len(ms) == 0:
        return {"solves": 0, "solve_ms_p50": None, "solve_ms_p99": None, "solve_ms_max": None}
    return {"solves": int(len(ms)), "solve_ms_p50": float(np.percentile(ms, 50)),
            "solve_ms_p99": float(np.percentile(ms, 99)), "solve_ms_max": float(ms.max())}
