"""Per-episode sampling: :func:`sample_episode` draws one episode's event parameters (an :class:`EpisodeSpec`)
from a scenario's ranges with a ``numpy.random.Generator``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sharedenv.world.acc import acc_acceleration, acc_trajectory
from sharedenv.world.scenario import Range, ScenarioConfig

__all__ = ["EpisodeSpec", "sample_episode", "overtake_duration"]

def _draws(rng: np.random.Generator, ranges: list[Range]) -> list[float]:
    """One uniform draw from [low, high] for each range in turn (exactly low when the range is a point, no draw
    consumed), the doubles from one ``rng.random`` call.

    Each value is what ``rng.uniform(low, high)`` returns for the same double u: numpy's ``random_uniform``
    computes low + (high − low)·u, a product then a sum (tests/world/test_sampling.py compares them).
    """
    bounds = [(float(r[0]), float(r[1])) for r in ranges]
    n = sum(lo != hi for lo, hi in bounds)
    us = iter(rng.random(n).tolist()) if n else iter(())
    return [lo if lo == hi else lo + (hi - lo) * next(us) for lo, hi in bounds]


_UNIT: Range = (0.0, 1.0)
"""The range of ``rng.random()`` as a :func:`_draws` entry (0 + (1 − 0)·u is u)."""

_NOMINAL_DT = 0.05
"""Time step of the nominal ego trajectory the meetings are placed on [s]."""

_GRID = np.arange(0) * _NOMINAL_DT
"""Its time grid 0, dt, 2 dt, ... [s], grown on demand; ``_GRID[:n]`` equals ``np.arange(n) * dt``."""


# ------------------------------------------------------------------------------------------- sampling


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """The sampled parameters of one episode (stored in the log meta via :meth:`to_dict`). SI units."""

    scenario: str
    """Scenario name."""
    use_case: str
    """"corrective" or "evasive"."""
    duration: float
    """Episode length [s]."""
    ego_s0: float
    """Initial ego arc length [m] (l = 0, heading along the lane)."""
    ego_speed0: float
    """Initial ego speed [m/s]."""
    acc_set_speed: float
    """ACC set speed [m/s]."""
    visibility: float
    """Driver's visibility distance [m]."""
    sensor_range: float
    """Automation's sensor range [m]."""
    truck_enabled: bool
    """Whether there is a truck."""
    truck_s0: float
    """Truck centre's initial arc length [m] (nan without a truck)."""
    truck_speed: float
    """Truck speed [m/s] (0 without a truck)."""
    oncoming_s0: tuple[float, ...]
    """Initial arc length of each oncoming car's centre [m]."""
    oncoming_speed: tuple[float, ...]
    """Speed of each oncoming car [m/s]."""
    oncoming_meet_time: tuple[float, ...]
    """Nominal time each car's front reaches the ego's front (ego following its ACC in its lane) [s]."""
    overtake_time: float
    """Driver's intended overtake start (cue) [s]."""
    overtake_duration: float
    """Nominal duration of the overtake (lane change out, pass, lane change back) [s] (0 without a truck)."""
    unsafe_overtake: bool
    """True if an oncoming car meets the ego inside [overtake_time, overtake_time + overtake_duration]."""
    moto_enabled: bool
    """Whether there is the invading motorcycle."""
    moto_s0: float
    """Motorcycle centre's initial arc length [m] (nan without it)."""
    moto_speed: float
    """Motorcycle speed [m/s]."""
    moto_invasion_time: float
    """Invasion start [s]."""
    moto_l_invade: float
    """Motorcycle lateral offset at full invasion [m] (lane_width/2 − depth)."""
    moto_ramp_in: float
    """Duration of the move in [s]."""
    moto_hold: float
    """Time held at full invasion [s]."""
    moto_ramp_out: float
    """Duration of the move back [s]."""
    moto_meet_time: float
    """Nominal time the motorcycle's front reaches the ego's front [s]."""

    def to_dict(self) -> dict[str, Any]:
        """Strict-JSON-ready dict: tuples become lists, nan (absent truck / motorcycle) becomes None."""
        out = dict(self.__dict__)           # the fields in declaration order (a frozen dataclass, no slots)
        for name in _TUPLE_FIELDS:          # tuples of floats
            out[name] = [None if x != x else x for x in out[name]]
        for name in _SCALAR_FIELDS:         # str, bool, int, float: only a float nan is not equal to itself
            v = out[name]
            if v != v:
                out[name] = None
        return out


_SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(EpisodeSpec))
"""The field names of :class:`EpisodeSpec` in declaration order (its ``to_dict`` keys), read once."""
_TUPLE_FIELDS = tuple(f.name for f in dataclasses.fields(EpisodeSpec) if str(f.type).startswith("tuple"))
"""The fields of :class:`EpisodeSpec` that hold a tuple of floats."""
_SCALAR_FIELDS = tuple(name for name in _SPEC_FIELDS if name not in _TUPLE_FIELDS)
"""The other fields of :class:`EpisodeSpec` (str, bool, int, float)."""


def overtake_duration(gap: float, truck_length: float, ego_length: float, v_truck: float,
                      config: ScenarioConfig) -> float:
    """Nominal overtake duration [s]: two lane changes + the time to gain gap + lengths + merge margin.

    The ego starts at the truck's speed and accelerates at ``acc.a_max`` up to ``acc.set_speed``.
    """
    d = gap + truck_length + ego_length + config.driver.merge_margin
    dv = max(config.acc.set_speed - v_truck, 0.5)
    a = config.acc.a_max
    t_acc = dv / a
    d_acc = 0.5 * dv * t_acc
    t_gain = math.sqrt(2.0 * d / a) if d <= d_acc else t_acc + (d - d_acc) / dv
    return 2.0 * config.driver.lane_change_time + t_gain


def _nominal_ego(config: ScenarioConfig, ego_s0: float, v0: float, truck_s0: float, v_truck: float,
                 truck_length: float, ego_length: float, t_end: float, dt: float = _NOMINAL_DT) -> np.ndarray:
    """Nominal ego arc length at times 0, dt, ... t_end (ACC in its lane behind a constant-speed truck)."""
    n = int(math.ceil(t_end / dt)) + 1
    acc = config.acc
    if not config.truck.enabled and acc_acceleration(v0, acc.set_speed, math.inf, 0.0, acc) == 0.0:
        return ego_s0 + v0 * dt * np.arange(n)      # cruising at the set speed: the loop below, in closed form
    lead = (truck_s0, v_truck, 0.5 * (truck_length + ego_length)) if config.truck.enabled else None
    return acc_trajectory(acc, ego_s0, v0, lead, n, dt)


def sample_episode(config: ScenarioConfig, rng: np.random.Generator, ego_length: float = 4.6) -> EpisodeSpec:
    """Draw one episode's parameters from the scenario's ranges (reproducible for a seeded Generator).

    Oncoming cars and the motorcycle are placed so that they meet the ego at their sampled times along the
    nominal ego trajectory (ACC in its lane; a driver who overtakes shifts the meeting by under a second).
    """
    global _GRID
    c = config
    t_truck, onc, m = c.truck, c.oncoming, c.motorcycle
    # the draws in their fixed order, in two calls: the event's frame, then (once the first meeting's window is
    # known) the traffic
    first = [c.ego.speed, c.driver.visibility, c.sensor_range, c.driver.overtake_time]
    if t_truck.enabled:
        first += [t_truck.speed, t_truck.gap]
    split = onc.early_share > 0.0 or onc.alongside_share > 0.0    # one draw decides the first meeting's window
    if split:
        first.append(_UNIT)
    drawn = _draws(rng, first)
    ego_speed0, visibility, sensor_range, overtake_time = drawn[:4]
    if t_truck.enabled:
        truck_speed, gap0 = drawn[4], drawn[5]
        truck_s0 = c.ego.s0 + 0.5 * (ego_length + t_truck.length) + gap0
        follow_gap = c.acc.standstill_gap + c.acc.time_gap * truck_speed
        t_ot = overtake_duration(follow_gap, t_truck.length, ego_length, truck_speed, c)
    else:
        truck_speed, truck_s0, t_ot = 0.0, math.nan, 0.0
    window = onc.first_meet
    if split:
        u = drawn[-1]
        if u < onc.early_share:
            window = onc.early_meet
        elif u < onc.early_share + onc.alongside_share:
            window = onc.alongside_meet
    second = [window]
    for k in range(onc.count):
        second += [onc.headway, onc.speed] if k > 0 else [onc.speed]
    if m.enabled:
        second += [m.speed, m.invasion_time, m.time_to_meet, m.depth, m.ramp_in, m.hold, m.ramp_out]
    drawn = _draws(rng, second)
    speeds, meets = [], []
    t_meet = overtake_time + drawn[0]
    at = 1
    for k in range(onc.count):
        if k > 0:
            t_meet += drawn[at]
            at += 1
        speeds.append(drawn[at])
        at += 1
        meets.append(t_meet)
    if m.enabled:
        moto_speed, inv_t, to_meet, depth, ramp_in, hold, ramp_out = drawn[at:]
        moto_meet = inv_t + to_meet
        l_invade = 0.5 * c.road.lane_width - depth
    else:
        moto_speed = inv_t = moto_meet = l_invade = ramp_in = hold = ramp_out = 0.0
    # the nominal ego up to the last meeting: the trajectory (a causal loop) and its grid are prefixes of the ones
    # to max(duration, meetings), and every meeting lies at least 0.1 s inside, in the same grid interval
    last = max([moto_meet, *meets, 0.0])
    t_end = min(max(c.duration, last), (math.ceil(last / _NOMINAL_DT) + 2) * _NOMINAL_DT)
    ego_nom = _nominal_ego(c, c.ego.s0, ego_speed0, truck_s0, truck_speed, t_truck.length, ego_length, t_end)
    n = len(ego_nom)
    if len(_GRID) < n:
        _GRID = np.arange(n) * _NOMINAL_DT
    # the nominal ego's arc length at each meeting, one interpolation for all (elementwise the same)
    ego_at = np.interp([*meets, moto_meet], _GRID[:n], ego_nom).tolist()
    onc_s0 = tuple(e + 0.5 * (ego_length + onc.length) + v * t
                   for e, t, v in zip(ego_at, meets, speeds, strict=False))
    moto_s0 = (ego_at[-1] + 0.5 * (ego_length + m.length) + moto_speed * moto_meet
               if m.enabled else math.nan)
    unsafe = bool(t_truck.enabled and any(overtake_time <= t <= overtake_time + t_ot for t in meets))
    return EpisodeSpec(
        scenario=c.name, use_case=c.use_case, duration=c.duration, ego_s0=c.ego.s0, ego_speed0=ego_speed0,
        acc_set_speed=c.acc.set_speed, visibility=visibility, sensor_range=sensor_range,
        truck_enabled=t_truck.enabled, truck_s0=truck_s0, truck_speed=truck_speed,
        oncoming_s0=onc_s0, oncoming_speed=tuple(speeds), oncoming_meet_time=tuple(meets),
        overtake_time=overtake_time, overtake_duration=t_ot, unsafe_overtake=unsafe,
        moto_enabled=m.enabled, moto_s0=moto_s0, moto_speed=moto_speed, moto_invasion_time=inv_t,
        moto_l_invade=l_invade, moto_ramp_in=ramp_in, moto_hold=hold, moto_ramp_out=ramp_out,
        moto_meet_time=moto_meet,
    )
