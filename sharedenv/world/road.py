"""The two-way road: analytic geometry of the right-lane centre line, classification, a highway-env network.

Frames. World coordinates (x, y) [m] with headings [rad] counter-clockwise from +x (highway-env's frame).
Road coordinates (s, l): ``s`` is the arc length along the centre line of the right (ego-direction) lane [m]
and ``l`` the signed offset from that centre line, positive to the left, i.e. towards the oncoming lane [m].
The left-lane centre is at ``l = lane_width`` (+3.5 m), the paved lanes span
``[-lane_width/2, 1.5·lane_width]`` (= [-1.75, 5.25] m) and a paved shoulder of ``shoulder_width`` lies
outside each outer lane line; the road edge is the outer edge of the shoulder.

The centre line is a chain of tangent-continuous pieces of constant curvature (straight lines and circular
arcs), given as ``(length, curvature)`` segments; the road after the listed segments is straight. Curvature
is positive for a left turn [1/m]. All hot-path methods use plain Python floats and ``math`` (numpy is
slower for scalar calls); highway-env is imported lazily, only to build a ``RoadNetwork`` for rendering.
"""

# ruff: noqa: E741  (``l`` is the lateral road coordinate throughout, as in the paper's notation)

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Any

import numpy as np

from sharedenv.validation import ConfigError, check_fields, ranged

__all__ = ["RoadConfig", "TwoWayRoad"]

_TWO_PI = 2.0 * math.pi
_BAND = 50.0
"""Half width of the band around the centre line where projections are trusted [m] (to_road picks pieces)."""


_KAPPA_MIN = 1e-6
"""Smallest non-zero curvature magnitude a segment may have [1/m] (radius 1000 km; 0 = straight)."""

@dataclasses.dataclass(frozen=True)
class RoadConfig:
    """Geometry of a two-way road with one lane per direction."""

    lane_width: float = ranged(3.5, 2.0, 6.0)
    """Width of each lane [m]."""
    shoulder_width: float = ranged(1.0, 0.0, 5.0)
    """Width of the paved shoulder outside each outer lane line [m]; the road edge is its outer edge."""
    length: float = ranged(3000.0, 50.0, 100_000.0)
    """Total length of the road along the right-lane centre line [m]."""
    segments: tuple[tuple[float, float], ...] = ()
    """Curvature profile: ``(length [m], curvature [1/m], + left)`` pieces from s = 0; the rest straight."""

    def __post_init__(self) -> None:
        check_fields(self)
        # The outer road edge must stay on the inner side of every arc's centre (1 - κ·l > 0 everywhere).
        reach = 1.5 * self.lane_width + self.shoulder_width
        kappa_max = 0.5 / reach
        total = 0.0
        for i, seg in enumerate(self.segments):
            if len(seg) != 2:
                raise ConfigError(f"RoadConfig.segments[{i}] = {seg!r}: expected (length, curvature)")
            seg_len, kappa = seg
            if not (math.isfinite(seg_len) and seg_len > 0.0):
                raise ConfigError(
                    f"RoadConfig.segments[{i}] length = {seg_len!r} is out of range; allowed (0, inf)")
            if not (math.isfinite(kappa) and abs(kappa) <= kappa_max):
                raise ConfigError(
                    f"RoadConfig.segments[{i}] curvature = {kappa!r} is out of range; allowed "
                    f"[{-kappa_max:.4g}, {kappa_max:.4g}] 1/m (radius ≥ 2 × the road half-extent)")
            if 0.0 < abs(kappa) < _KAPPA_MIN:
                raise ConfigError(
                    f"RoadConfig.segments[{i}] curvature = {kappa!r} is out of range; allowed 0 (straight) or "
                    f"|κ| ≥ {_KAPPA_MIN:g} 1/m (radius ≤ 1000 km: smaller curvatures overflow 1/κ)")
            if abs(kappa * seg_len) >= _TWO_PI:
                raise ConfigError(
                    f"RoadConfig.segments[{i}] turns by {kappa * seg_len!r} rad; allowed (-2π, 2π)")
            total += seg_len
        if total > self.length + 1e-9:
            raise ConfigError(
                f"RoadConfig.segments total length {total!r} exceeds RoadConfig.length = {self.length!r}")

    @property
    def paved_left(self) -> float:
        """Left edge of the paved lanes (outer line of the oncoming lane), l = 1.5·lane_width [m]."""
        return 1.5 * self.lane_width

    @property
    def paved_right(self) -> float:
        """Right edge of the paved lanes (outer line of the ego lane), l = −lane_width/2 [m]."""
        return -0.5 * self.lane_width


class TwoWayRoad:
    """Analytic geometry of the two-way road of a :class:`RoadConfig` (all methods take and return floats)."""

    def __init__(self, config: RoadConfig = RoadConfig()) -> None:
        self.config = config
        self.lane_width = config.lane_width
        self.length = config.length
        pieces = list(config.segments)
        used = sum(p[0] for p in pieces)
        if config.length - used > 1e-9:
            pieces.append((config.length - used, 0.0))
        # Per piece: s0, s1, kappa, x0, y0, h0, (arc centre cx, cy).
        self._s0: list[float] = []
        self._pieces: list[tuple[float, float, float, float, float, float, float, float]] = []
        s, x, y, h = 0.0, 0.0, 0.0, 0.0
        for seg_len, kappa in pieces:
            kappa = float(kappa)
            cx = x - math.sin(h) / kappa if kappa else 0.0
            cy = y + math.cos(h) / kappa if kappa else 0.0
            self._s0.append(s)
            self._pieces.append((s, s + seg_len, kappa, x, y, h, cx, cy))
            x, y, h = self._piece_world(self._pieces[-1], s + seg_len, 0.0)
            s += seg_len
        self._single = len(self._pieces) == 1
        # what _project needs of each piece, evaluated once (the same expressions, so the same bits): straight
        # (s0, s1, 0, x0, y0, h0, cos h0, sin h0); arc (s0, s1, κ, cx, cy, 1/κ, mid heading, mid s, trusted |l|)
        self._proj: list[tuple[float, float, float, float, float, float, float, float, float]] = [
            (s0, s1, 0.0, x0, y0, h0, math.cos(h0), math.sin(h0), 0.0) if kappa == 0.0 else
            (s0, s1, kappa, cx, cy, 1.0 / kappa, h0 + 0.5 * kappa * (s1 - s0), 0.5 * (s0 + s1),
             min(0.5 / abs(kappa), _BAND))
            for s0, s1, kappa, x0, y0, h0, cx, cy in self._pieces]
        half = 0.5 * config.lane_width
        self._paved = (-half, 3.0 * half)       # paved lanes [m]: off_road_extent
        self._edges = (-half - config.shoulder_width, 3.0 * half + config.shoulder_width)   # road_departure_extent
        self._kappa_array = np.array([p[2] for p in self._pieces])      # for curvature_profile
        self._s0_array = np.array(self._s0)
        self.is_straight = all(p[2] == 0.0 for p in self._pieces)
        self._hint = 0
        self._network: Any = None

    # ------------------------------------------------------------------ geometry (hot path)
    @staticmethod
    def _piece_world(p: tuple[float, ...], s: float, l: float) -> tuple[float, float, float]:
        s0, _, kappa, x0, y0, h0, cx, cy = p
        if kappa == 0.0:
            c, sn = math.cos(h0), math.sin(h0)
            ds = s - s0
            return x0 + ds * c - l * sn, y0 + ds * sn + l * c, h0
        h = h0 + kappa * (s - s0)
        r = 1.0 / kappa - l  # signed distance centre -> point along -n(h)
        return cx + r * math.sin(h), cy - r * math.cos(h), h

    def _index(self, s: float) -> int:
        if self._single:
            return 0
        return max(0, bisect.bisect_right(self._s0, s) - 1)

    def to_world(self, s: float, l: float) -> tuple[float, float, float]:
        """World pose of road point (s, l): (x, y) [m] and the lane-direction heading there [rad].

        Beyond the ends (s < 0 or s > length) the first / last piece is extended.
        """
        return self._piece_world(self._pieces[self._index(s)], s, l)

    def to_road(self, x: float, y: float) -> tuple[float, float, float]:
        """Road coordinates of world point (x, y): (s [m], l [m], heading of the lane direction at s [rad]).

        Projects on every piece and keeps the one whose projection falls inside it with the smallest |l|
        (outside all pieces: the nearest extension). Valid within the road band (|l| < the smallest radius).
        """
        if self._single:
            s, l, h, _ = self._project(self._proj[0], x, y)
            return s, l, h
        # Within the road band the projection is unique (radii ≥ 2 × the band): try the last piece first.
        hit = self._project(self._proj[self._hint], x, y)
        if hit[3] == 0.0:
            return hit[:3]
        best = hit
        for i, p in enumerate(self._proj):
            cand = self._project(p, x, y)
            if cand[3] < best[3] or (cand[3] == best[3] and abs(cand[1]) < abs(best[1])):
                best = cand
                self._hint = i
        return best[:3]

    @staticmethod
    def _project(p: tuple[float, ...], x: float, y: float) -> tuple[float, float, float, float]:
        """(s, l, heading, miss) of (x, y) on piece p (an entry of ``_proj``); miss = how far the projection falls
        outside it [m]."""
        if p[2] == 0.0:
            s0, s1, _, x0, y0, h, c, sn, _ = p
            dx, dy = x - x0, y - y0
            s = s0 + dx * c + dy * sn
            l = -dx * sn + dy * c
            beside = abs(l) - _BAND
            miss = (beside if beside > 0.0 else 0.0) * 1e6  # far beside a straight piece: another piece is nearer
        else:
            s0, s1, kappa, cx, cy, inv_kappa, h_mid, s_mid, trusted = p
            dx, dy = x - cx, y - cy
            dist = math.hypot(dx, dy)
            if kappa > 0.0:
                h = math.atan2(dx, -dy)
                l = inv_kappa - dist
            else:
                h = math.atan2(-dx, dy)
                l = dist + inv_kappa
            dh = (h - h_mid + math.pi) % _TWO_PI - math.pi
            h = h_mid + dh
            s = s_mid + dh / kappa
            # beyond half the radius (towards the centre or past it) the arc is not the right projection
            beside = abs(l) - trusted
            miss = (beside if beside > 0.0 else 0.0) * 1e6
        if s < s0:
            miss += s0 - s
        elif s > s1:
            miss += s - s1
        return s, l, h, miss

    def heading(self, s: float) -> float:
        """Lane-direction heading of the right-lane centre line at arc length s [rad]."""
        p = self._pieces[self._index(s)]
        return p[5] + p[2] * (s - p[0])

    def curvature(self, s: float) -> float:
        """Curvature of the right-lane centre line at arc length s [1/m], + left."""
        return self._pieces[0 if self._single else self._index(s)][2]

    def curvature_profile(self, s: np.ndarray) -> np.ndarray:
        """Curvature [1/m] at each arc length of ``s`` (vectorised; for the NMPC horizon)."""
        if self._single:
            return np.full(np.shape(s), self._pieces[0][2])
        idx = np.searchsorted(self._s0_array, np.asarray(s, dtype=np.float64), side="right") - 1
        return self._kappa_array[np.maximum(idx, 0)]     # searchsorted - 1 <= len - 1: only the low end clips

    # ------------------------------------------------------------------ classification
    @staticmethod
    def lateral_extent(heading_err: float, length: float, width: float) -> float:
        """Half extent across the lane of a body of ``length`` × ``width`` [m] at heading error [rad] [m]."""
        return 0.5 * (length * abs(math.sin(heading_err)) + width * abs(math.cos(heading_err)))

    def off_road(self, l: float, heading_err: float, length: float, width: float) -> bool:
        """True if part of the body (centre offset l [m]) is outside the paved lanes [−lw/2, 1.5·lw].

        The body is the rectangle ``length`` × ``width`` [m] rotated by ``heading_err`` [rad] relative to the
        lane; on either side (on the ego's shoulder or on the far side beyond the oncoming lane).
        """
        return self.off_road_extent(l, self.lateral_extent(heading_err, length, width))

    @property
    def paved_band(self) -> tuple[float, float]:
        """Lateral extent of the paved lanes (right edge, left edge) [m]: :meth:`off_road_extent`."""
        return self._paved

    @property
    def edge_band(self) -> tuple[float, float]:
        """Lateral extent of the road incl. shoulders (right edge, left edge) [m]: :meth:`road_departure_extent`."""
        return self._edges

    def off_road_extent(self, l: float, ext: float) -> bool:
        """:meth:`off_road` for a body of half extent ``ext`` across the lane [m] (:meth:`lateral_extent`)."""
        lo, hi = self._paved
        return l - ext < lo or l + ext > hi

    def road_departure(self, l: float, heading_err: float, length: float, width: float) -> bool:
        """True if the whole body is beyond the road edge (paved lanes + shoulder) on either side.

        Right side: the body's leftmost point has l < −lw/2 − shoulder; left side: its rightmost point has
        l > 1.5·lw + shoulder. Same arguments as :meth:`off_road`.
        """
        return self.road_departure_extent(l, self.lateral_extent(heading_err, length, width))

    def road_departure_extent(self, l: float, ext: float) -> bool:
        """:meth:`road_departure` for a body of half extent ``ext`` across the lane [m]."""
        lo, hi = self._edges
        return l + ext < lo or l - ext > hi

    # ------------------------------------------------------------------ highway-env (rendering only)
    @property
    def pieces(self) -> list[tuple[float, float, float]]:
        """The pieces of the centre line as (s0, s1, curvature)."""
        return [(p[0], p[1], p[2]) for p in self._pieces]

    def _lane(self, p: tuple[float, ...], offset: float, width: float, line_types: Any, reverse: bool) -> Any:
        from highway_env.road.lane import CircularLane, StraightLane

        s0, s1, kappa = p[0], p[1], p[2]
        if kappa == 0.0:
            a = self._piece_world(p, s0, offset)[:2]
            b = self._piece_world(p, s1, offset)[:2]
            if reverse:
                a, b = b, a
            return StraightLane(a, b, width=width, line_types=line_types)
        radius = 1.0 / abs(kappa) - math.copysign(offset, kappa)
        h0, h1 = p[5], p[5] + kappa * (s1 - s0)
        left_turn = kappa > 0.0
        if reverse:  # driving the arc backwards turns the other way
            h0, h1 = h1 + math.pi, h0 + math.pi
            left_turn = not left_turn
        if left_turn:  # highway-env "clockwise" (phase increasing) = a left turn in this frame
            return CircularLane((p[6], p[7]), radius, h0 - math.pi / 2, h1 - math.pi / 2, clockwise=True,
                                width=width, line_types=line_types)
        return CircularLane((p[6], p[7]), radius, h0 + math.pi / 2, h1 + math.pi / 2, clockwise=False,
                            width=width, line_types=line_types)

    def lane_piece(self, index: int, offset: float = 0.0, reverse: bool = False) -> Any:
        """A highway-env lane along piece ``index`` at lateral ``offset`` [m] (for tests and rendering)."""
        from highway_env.road.lane import LineType

        lt = (LineType.NONE, LineType.NONE)
        return self._lane(self._pieces[index], offset, self.lane_width, lt, reverse)

    @property
    def network(self) -> Any:
        """highway-env ``RoadNetwork`` of this road (built on first use; rendering only).

        Edges ``("p{i}", "p{i+1}")`` carry the ego lane (index 0), the oncoming lane (1) and the two
        shoulders (2 right, 3 left) of piece i; edges ``("q{i+1}", "q{i}")`` carry the oncoming lane in its
        own direction.
        """
        if self._network is None:
            from highway_env.road.lane import LineType
            from highway_env.road.road import RoadNetwork

            net = RoadNetwork()
            lw, sw = self.lane_width, self.config.shoulder_width
            c, st, n = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE
            for i, p in enumerate(self._pieces):
                a, b = f"p{i}", f"p{i + 1}"
                net.add_lane(a, b, self._lane(p, 0.0, lw, (c, st), False))
                net.add_lane(a, b, self._lane(p, lw, lw, (n, c), False))
                if sw > 0.0:
                    net.add_lane(a, b, self._lane(p, -0.5 * lw - 0.5 * sw, sw, (c, n), False))
                    net.add_lane(a, b, self._lane(p, 1.5 * lw + 0.5 * sw, sw, (n, c), False))
                net.add_lane(f"q{i + 1}", f"q{i}", self._lane(p, lw, lw, (n, n), True))
            self._network = net
        return self._network

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_network"] = None  # rebuilt lazily; keeps pickles small and free of highway-env objects
        return state
