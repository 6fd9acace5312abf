"""The world of one episode: road + traffic; advances the traffic and answers the env's queries in plain floats.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sharedenv import observation as ob
from sharedenv.world import kernel
from sharedenv.world.road import TwoWayRoad
from sharedenv.world.sampling import EpisodeSpec
from sharedenv.world.scenario import ScenarioConfig
from sharedenv.world.traffic import IdmParams, Motorcycle, OncomingCar, RoadUser, Truck, separation_cs

__all__ = ["World"]


_INF = math.inf


def _abs_ds(row: tuple[float, ...]) -> float:
    return abs(row[0])


def _parameters(u: RoadUser) -> list[float]:
    """The row of :data:`sharedenv.world.kernel.P_COLUMNS` of road user ``u`` (its motion model by its class)."""
    row = [0.0] * len(kernel.P_COLUMNS)
    if isinstance(u, Truck):
        kind = "truck"
        row[kernel.PHALF] = u.half_lane
        idm = u.idm
        if idm is not None:
            row[kernel.PIDM:kernel.PDELTA + 1] = [1.0, idm.v0, idm.time_gap, idm.s0, idm.a_max, idm.b_comf,
                                                   idm.delta]
    elif isinstance(u, Motorcycle):
        kind = "motorcycle"
        row[kernel.PLBASE:kernel.PROUT + 1] = [u.l_base, u.l_invade, u.t_start, u.ramp_in, u.hold, u.ramp_out]
    else:                   # constant speed; the queries treat kind "car" as oncoming traffic
        kind = "car" if u.kind == "car" else "other"
    row[kernel.PKIND:kernel.PDIR + 1] = [kernel.KIND_CODES.get(kind, 3.0), u.length, u.width, float(u.direction)]
    return row


class World:
    """Road + traffic of one episode; advances the traffic and answers the env's queries in plain floats.

    After :meth:`update` (or :meth:`step`) these attributes hold the situation for the given ego state (names
    as the log columns of :mod:`sharedenv.episode_log`): ``lead_gap``, ``lead_speed``, ``oncoming_gap``,
    ``oncoming_closing_speed``, ``oncoming_visible``, ``ttc``, ``ttc_oncoming``, ``dtc``, ``dtc_oncoming``,
    ``dtc_moto``, ``dtc_lead``, ``moto_e_y``, ``crashed``, ``off_road``, ``road_departure``; per road user
    (aligned with ``users``) ``dtcs`` [m] and ``ttcs`` [s].

    Lead (the ACC's target) = nearest same-direction user whose centre is ahead of the ego's and whose body
    overlaps the ego's body laterally, widened by ``LEAD_MARGIN`` on each side. So the truck stays the lead
    until the ego has fully left the right lane, and becomes the lead again as soon as a returning ego comes
    near its lane: the ACC then brakes to merge back behind it (gap < 0 alongside it) instead of cruising
    into its side, as a lane-change-aware ACC does. Oncoming = oncoming cars (not the motorcycle);
    ``oncoming_*`` refer to the nearest one whose centre is ahead of the ego's centre, ``dtc_oncoming`` to
    the nearest at all. ``perception`` holds the driver's perceived users as observation slots (sharedenv.observation:
    present, ds, l, dv, vl, length), nearest |ds| first, clamped to ``perception_bounds`` (empty slots: zeros,
    clamped), float64 (slots, 6), rewritten by every :meth:`update`; ``perception_flat`` is the same in one row.

    Args:
        config, spec: the scenario and the episode (``reset`` takes the next episode's spec).
        road: the road (default: built from ``config.road``).
        ego_length, ego_width: the ego's body [m].
        perception_bounds: (low, high), each (slots, 6): the bounds :attr:`perception` is clamped to (the
            observation space's vehicle part; default: 3 unbounded slots).
        compiled: False runs the Python reference instead of :mod:`sharedenv.world.kernel` (tests compare them).
    """

    LEAD_MARGIN = 0.5
    """Lateral margin on each side of the ego body for the ACC's lead selection [m]."""

    EXACT_WITHIN = 20.0
    """Bounding-box gap below which DTC is computed exactly for the rotated rectangles [m]."""

    def __init__(self, config: ScenarioConfig, spec: EpisodeSpec, road: TwoWayRoad | None = None,
                 ego_length: float = 4.6, ego_width: float = 1.85,
                 perception_bounds: tuple[np.ndarray, np.ndarray] | None = None, compiled: bool = True) -> None:
        self.config = config
        self.road = road if road is not None else TwoWayRoad(config.road)
        self.ego_length = ego_length
        self.ego_width = ego_width
        self.compiled = compiled
        """True: :meth:`step` and :meth:`update` run the compiled :func:`sharedenv.world.kernel.world_step`;
        False: the Python reference of the same arithmetic (the same bits, slower)."""
        if perception_bounds is None:
            lo = np.full((ob.N_VEHICLE_SLOTS, ob.SLOT_SIZE), -np.inf)
            perception_bounds = (lo, -lo)
        lo, hi = (np.array(b, dtype=np.float64) for b in perception_bounds)
        if lo.ndim != 2 or lo.shape[1] != ob.SLOT_SIZE or hi.shape != lo.shape:
            raise ValueError(f"perception_bounds: expected two ({ob.N_VEHICLE_SLOTS}, {ob.SLOT_SIZE}) arrays "
                             f"(one row per observation slot), got shapes {lo.shape} and {hi.shape}")
        self._bounds = (lo, hi)
        paved, edges = self.road.paved_band, self.road.edge_band
        consts = {"ego_length": ego_length, "ego_width": ego_width, "visibility": 0.0, "paved_lo": paved[0],
                  "paved_hi": paved[1], "edge_lo": edges[0], "edge_hi": edges[1], "lead_margin": self.LEAD_MARGIN,
                  "exact_within": self.EXACT_WITHIN, "two": 2.0, "slots": float(lo.shape[0])}
        self._c = np.concatenate(([consts[f] for f in kernel.C_FIELDS], lo.reshape(-1), hi.reshape(-1)))
        """The kernel's constants (sharedenv.world.kernel.C_FIELDS, then the perception bounds)."""
        self._ps: dict[tuple[bool, int, bool], np.ndarray] = {}
        """Per layout (truck, number of oncoming cars, motorcycle): the kernel's parameter matrix
        (sharedenv.world.kernel.P_COLUMNS)."""
        self._outs: dict[int, tuple[np.ndarray, ...]] = {}
        """Per number of road users: the kernel's output vector (sharedenv.world.kernel.out_layout) and its views."""
        self._stage_times: dict[tuple[int, float], np.ndarray] = {}
        self.reset(spec)

    def reset(self, spec: EpisodeSpec) -> None:
        """Place the traffic of ``spec`` at t = 0 (the ego at its initial state)."""
        c = self.config
        lw = c.road.lane_width
        self.spec = spec
        self.t = 0.0
        truck_on, moto_on = spec.truck_enabled, spec.moto_enabled
        rows = [(spec.ego_s0, 0.0, spec.ego_speed0, 0.0)]        # the moving state: the ego, then the users
        if truck_on:
            rows.append((spec.truck_s0, 0.0, spec.truck_speed, 0.0))
        rows += [(s, lw, v, 0.0) for s, v in zip(spec.oncoming_s0, spec.oncoming_speed, strict=True)]
        if moto_on:
            rows.append((spec.moto_s0, lw, spec.moto_speed, 0.0))
        self._x = x = np.array(rows, dtype=np.float64)     # (a list of tuples: numpy's fast path)
        self.ego = RoadUser("ego", *rows[0][:3], self.ego_length, self.ego_width, state=(x, 0))
        row = 1
        self.truck: Truck | None = None
        if truck_on:
            tc = c.truck
            idm = (IdmParams(spec.truck_speed, tc.idm_time_gap, tc.idm_standstill, tc.idm_a_max,
                             tc.idm_b_comf) if tc.model == "idm" else None)
            self.truck = Truck(spec.truck_s0, spec.truck_speed, 0.0, tc.length, tc.width, idm, lw, state=(x, row))
            row += 1
        length, width = c.oncoming.length, c.oncoming.width
        self.oncoming = [OncomingCar(s, v, lw, length, width, state=(x, row + k))
                         for k, (s, v) in enumerate(zip(spec.oncoming_s0, spec.oncoming_speed, strict=True))]
        row += len(self.oncoming)
        self.motorcycle: Motorcycle | None = None
        if moto_on:
            m = c.motorcycle
            self.motorcycle = Motorcycle(spec.moto_s0, spec.moto_speed, lw, spec.moto_l_invade,
                                         spec.moto_invasion_time, spec.moto_ramp_in, spec.moto_hold,
                                         spec.moto_ramp_out, m.length, m.width, state=(x, row))
        self.users: list[RoadUser] = ([self.truck] if self.truck else []) + self.oncoming + (
            [self.motorcycle] if self.motorcycle else [])
        self._all = [self.ego, *self.users]
        n = len(self.users)
        # the parameter rows: read off the road users once per layout (the scenario fixes them), then only the
        # episode's drawn values are written: the truck's IDM desired speed, the motorcycle's invasion profile
        layout = (truck_on, len(self.oncoming), moto_on)
        p = self._ps.get(layout)
        if p is None:
            p = self._ps[layout] = np.array([_parameters(u) for u in self.users]).reshape(n, len(kernel.P_COLUMNS))
        else:
            if self.truck is not None and self.truck.idm is not None:
                p[0, kernel.PV0] = spec.truck_speed
            if self.motorcycle is not None:
                p[n - 1, kernel.PLBASE:] = (lw, spec.moto_l_invade, spec.moto_invasion_time, spec.moto_ramp_in,
                                            spec.moto_hold, spec.moto_ramp_out)
        self._p = p
        self._c[kernel.CVIS] = spec.visibility
        views = self._outs.get(n)
        if views is None:
            views = self._outs[n] = self._views(np.zeros(kernel.out_layout(n, self._bounds[0].shape[0])[-1][2]))
        self._out, self._q, self._dtc, self._ttc, self.perception_flat, self.perception = views
        self.update(spec.ego_s0, 0.0, spec.ego_speed0, 0.0)

    def _views(self, out: np.ndarray) -> tuple[np.ndarray, ...]:
        """``out`` (the kernel's output vector for the current users) and its parts as views: queries, dtc, ttc,
        perception in one row (:attr:`perception_flat`) and by slot (:attr:`perception`)."""
        slots = self._bounds[0].shape[0]
        parts = {name: out[a:b] for name, a, b in kernel.out_layout(len(self.users), slots)}
        flat = parts["perception"]
        return out, parts["queries"], parts["dtc"], parts["ttc"], flat, flat.reshape(slots, ob.SLOT_SIZE)

    def __getstate__(self) -> dict[str, Any]:
        # views do not survive pickling (each would become a copy of its own): rebuilt in __setstate__
        state = self.__dict__.copy()
        for view in ("_q", "_dtc", "_ttc", "perception", "perception_flat"):
            del state[view]
        state["_outs"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        views = self._outs[len(self.users)] = self._views(self._out)
        self._out, self._q, self._dtc, self._ttc, self.perception_flat, self.perception = views

    def step(self, dt: float, ego_s: float, ego_l: float, ego_speed: float, ego_heading: float = 0.0) -> None:
        """Advance the traffic by ``dt`` [s] and update the queries for the ego's new state.

        Args:
            dt: period [s] (one control step, 0.05 s).
            ego_s, ego_l: ego centre in road coordinates at the end of the period [m].
            ego_speed: its speed [m/s].
            ego_heading: its heading error to the lane [rad].
        """
        self.t += dt
        if self.compiled:
            kernel.world_step(self._x, self._p, self._c, self._out, self.t, dt, True, ego_s, ego_l, ego_speed,
                              ego_heading)
            self._read_queries()
            return
        t = self.t
        all_users = self._all
        for u in self.users:
            u.advance(dt, t, all_users)
        self._update_reference(ego_s, ego_l, ego_speed, ego_heading)

    def update(self, ego_s: float, ego_l: float, ego_speed: float, ego_heading: float = 0.0) -> None:
        """Recompute every query for the ego state (same arguments as :meth:`step`), traffic unchanged.

        The compiled :func:`sharedenv.world.kernel.world_step`, or :meth:`_update_reference` (``compiled=False``).
        """
        if self.compiled:
            kernel.world_step(self._x, self._p, self._c, self._out, self.t, 0.0, False, ego_s, ego_l, ego_speed,
                              ego_heading)
            self._read_queries()
        else:
            self._update_reference(ego_s, ego_l, ego_speed, ego_heading)

    def _read_queries(self) -> None:
        """The query attributes from the kernel's output."""
        q = self._q.tolist()
        self._log_values = tuple(q[:15])
        (self.lead_gap, self.lead_speed, self.oncoming_gap, self.oncoming_closing_speed, self.oncoming_visible,
         self.ttc, self.ttc_oncoming, self.dtc, self.dtc_oncoming, self.dtc_moto, self.dtc_lead, self.moto_e_y,
         crashed, off_road, departure, _) = q
        self.crashed, self.off_road, self.road_departure = crashed == 1.0, off_road == 1.0, departure == 1.0

    @property
    def dtcs(self) -> list[float]:
        """Body distance of each road user (aligned with ``users``) [m]."""
        return self._dtc.tolist()

    @property
    def ttcs(self) -> list[float]:
        """Time to collision of each road user (aligned with ``users``) [s]."""
        return self._ttc.tolist()

    def _update_reference(self, ego_s: float, ego_l: float, ego_speed: float, ego_heading: float = 0.0) -> None:
        """:meth:`update` in plain Python: the readable reference of the kernel's arithmetic.

        Bodies are compared in road coordinates through their bounding boxes along/across the road (extents
        from the rotated half sizes): TTC = longitudinal gap / closing speed while the boxes overlap laterally
        (as :func:`sharedenv.world.traffic.ttc`). DTC is the exact rectangle distance
        (:func:`sharedenv.world.traffic.separation_cs`) whenever the boxes are closer than ``EXACT_WITHIN`` on both
        axes, else the box distance (a lower bound, short by at most ≈ length·|sin ψ|, e.g. 0.2 m at 2.5°).
        """
        ego = self.ego
        ego.s, ego.l, ego.speed = ego_s, ego_l, ego_speed
        ca, sa = math.cos(ego_heading), math.sin(ego_heading)
        ego.vl = ego_speed * sa
        vs_ego = ego_speed * ca
        hla, hwa = 0.5 * self.ego_length, 0.5 * self.ego_width
        aca, asa = abs(ca), abs(sa)
        exa, eya = hla * aca + hwa * asa, hla * asa + hwa * aca
        lead_band = hwa + self.LEAD_MARGIN
        vis = self.spec.visibility
        near = self.EXACT_WITHIN
        dtcs: list[float] = []
        ttcs: list[float] = []
        crashed = False
        dtc = ttc_min = _INF
        lead_gap, lead_speed, dtc_lead = _INF, 0.0, _INF
        onc_ds, onc_gap, onc_close, onc_vis, ttc_onc, dtc_onc = _INF, _INF, 0.0, 0.0, _INF, _INF
        dtc_moto, moto_e_y = _INF, _INF
        hypot = math.hypot
        for u in self.users:
            us, ul, speed, vl, direction = u.s, u.l, u.speed, u.vl, u.direction
            vsu = direction * speed
            hlb, hwb = 0.5 * u.length, 0.5 * u.width
            if vl == 0.0:       # heading along the road (cos, sin) = (±1, 0): its box is its body
                exb, eyb = hlb, hwb
            else:
                hyp = hypot(vsu, vl)
                cb, sb = vsu / hyp, vl / hyp
                acb, asb = abs(cb), abs(sb)
                exb, eyb = hlb * acb + hwb * asb, hlb * asb + hwb * acb
            ds = us - ego_s
            dl = ul - ego_l
            ads = ds if ds >= 0.0 else -ds
            adl = dl if dl >= 0.0 else -dl
            gx = ads - exa - exb
            gy = adl - eya - eyb
            if gx > near or gy > near:
                d = hypot(gx if gx > 0.0 else 0.0, gy if gy > 0.0 else 0.0)
            else:
                if vl == 0.0:
                    cb, sb = (1.0 if vsu >= 0.0 else -1.0), 0.0
                d = separation_cs(ego_s, ego_l, ca, sa, hla, hwa, us, ul, cb, sb, hlb, hwb)
            if gy >= 0.0:
                tt = _INF
            elif gx <= 0.0:
                tt = 0.0
            else:
                closing = (vs_ego - vsu) if ds > 0.0 else (vsu - vs_ego)
                tt = gx / closing if closing > 0.0 else _INF
            dtcs.append(d)
            ttcs.append(tt)
            if d < dtc:
                dtc = d
                if d == 0.0:
                    crashed = True
            if tt < ttc_min:
                ttc_min = tt
            if direction == 1:
                if ds > 0.0 and adl < lead_band + hwb:
                    g = ds - hla - hlb
                    if g < lead_gap:
                        lead_gap, lead_speed, dtc_lead = g, speed, d
            elif u.kind == "car":
                if d < dtc_onc:
                    dtc_onc = d
                if 0.0 < ds < onc_ds:
                    onc_ds, onc_gap, onc_close = ds, ds - hla - hlb, ego_speed + speed
                    onc_vis, ttc_onc = (1.0 if d <= vis else 0.0), tt
            else:
                dtc_moto, moto_e_y = d, ul
        self._dtc[:] = dtcs
        self._ttc[:] = ttcs
        self.crashed = crashed
        self.dtc, self.ttc = dtc, ttc_min
        self.lead_gap, self.lead_speed, self.dtc_lead = lead_gap, lead_speed, dtc_lead
        self.oncoming_gap, self.oncoming_closing_speed = onc_gap, onc_close
        self.oncoming_visible, self.ttc_oncoming, self.dtc_oncoming = onc_vis, ttc_onc, dtc_onc
        self.dtc_moto, self.moto_e_y = dtc_moto, moto_e_y
        self.off_road = self.road.off_road_extent(ego_l, eya)
        self.road_departure = self.road.road_departure_extent(ego_l, eya)
        self._log_values = (self.lead_gap, self.lead_speed, self.oncoming_gap, self.oncoming_closing_speed,
                            self.oncoming_visible, self.ttc, self.ttc_oncoming, self.dtc, self.dtc_oncoming,
                            self.dtc_moto, self.dtc_lead, self.moto_e_y, 1.0 if self.crashed else 0.0,
                            1.0 if self.off_road else 0.0, 1.0 if self.road_departure else 0.0)
        lo, hi, out = self._bounds[0].tolist(), self._bounds[1].tolist(), self.perception
        seen = self.perceived()
        for k in range(out.shape[0]):
            row = [1.0, *seen[k]] if k < len(seen) else [0.0] * out.shape[1]
            out[k] = [a if v < a else (b if v > b else v) for v, a, b in zip(row, lo[k], hi[k], strict=True)]

    # ---------------------------------------------------------------- perception
    def _within(self, distance: float) -> list[tuple[float, float, float, float, float]]:
        out: list[tuple[float, float, float, float, float]] = []
        if not self.dtc <= distance:        # dtc = min(dtcs): nobody within
            return out
        ego_s, ego_v = self.ego.s, self.ego.speed
        for u, d in zip(self.users, self.dtcs, strict=True):
            if d <= distance:
                out.append((u.s - ego_s, u.l, u.direction * u.speed - ego_v, u.vl, u.length))
        if len(out) > 1:
            out.sort(key=_abs_ds)
        return out

    def perceived(self) -> list[tuple[float, float, float, float, float]]:
        """The driver's view: (ds [m], l [m], dv [m/s], vl [m/s], length [m]) of each user whose body distance
        is within the visibility, nearest |ds| first (the observation's vehicle slots)."""
        return self._within(self.spec.visibility)

    def sensed(self) -> list[tuple[float, float, float, float, float]]:
        """The automation's view: like :meth:`perceived` within the sensor range."""
        return self._within(self.spec.sensor_range)

    def motorcycle_sensed(self) -> bool:
        """True if the motorcycle exists and is within the sensor range."""
        if self.motorcycle is None:
            return False
        return self.dtcs[self.users.index(self.motorcycle)] <= self.spec.sensor_range

    def predict(self, user: RoadUser, n: int, ts: float) -> np.ndarray:
        """Constant-velocity prediction of ``user``'s centre: (n+1, 2) array of (s, l) at k·ts, k = 0..n."""
        key = (n, ts)
        k = self._stage_times.get(key)
        if k is None:
            k = self._stage_times[key] = np.arange(n + 1) * ts
        out = np.empty((n + 1, 2))
        s_col, l_col = out[:, 0], out[:, 1]
        np.multiply(k, user.direction * user.speed, out=s_col)
        s_col += user.s
        np.multiply(k, user.vl, out=l_col)
        l_col += user.l
        return out

    def motorcycle_prediction(self, n: int, ts: float) -> np.ndarray | None:
        """Constant-velocity (s, l) prediction (n+1, 2) of the motorcycle if sensed, else None."""
        if not self.motorcycle_sensed():
            return None
        assert self.motorcycle is not None
        return self.predict(self.motorcycle, n, ts)

    def sensed_oncoming(self) -> tuple[float, float]:
        """What the automation senses of the oncoming traffic: (DTC [m], closing speed [m/s]) of the nearest
        oncoming car within the sensor range, else (inf, 0)."""
        if self.dtc_oncoming <= self.spec.sensor_range:
            return self.dtc_oncoming, self.oncoming_closing_speed
        return _INF, 0.0

    LOG_FIELDS: tuple[str, ...] = (
        "lead_gap", "lead_speed", "oncoming_gap", "oncoming_closing_speed", "oncoming_visible", "ttc",
        "ttc_oncoming", "dtc", "dtc_oncoming", "dtc_moto", "dtc_lead", "moto_e_y", "crashed", "off_road",
        "road_departure",
    )
    """The world's part of the episode log row (sharedenv.episode_log.LOG_COLUMNS), in :meth:`log_values` order."""

    def log_values(self) -> tuple[float, ...]:
        """The values of :attr:`LOG_FIELDS` as floats."""
        return self._log_values

    def row(self) -> dict[str, float]:
        """The world's log columns (sharedenv.episode_log.LOG_COLUMNS) as floats, by name."""
        return dict(zip(self.LOG_FIELDS, self.log_values(), strict=True))
