"""Road users in road coordinates (plain Python floats), rectangle collision, body distance, TTC.

Every road user is a rectangle ``length`` × ``width`` moving in road coordinates (s, l) of
:class:`sharedenv.world.road.TwoWayRoad` (s along the right lane [m], l + left [m]). ``direction`` is +1 for the
ego's direction and −1 for oncoming traffic; ``speed`` ≥ 0 is the speed along the own direction [m/s] and
``vl`` the lateral speed (+ left) [m/s]. The body heading relative to the road's +s direction is
``atan2(vl, direction·speed)``.

Geometry is evaluated in the (s, l) frame: exact on straight roads; on curves the (s, l) frame is stretched
by (1 − κ·l), which changes distances between nearby bodies by less than |κ|·|Δl|·gap (≈ 1 % at R = 300 m
across the road). highway-env's vehicle motion and polygon tests are not used on the hot path (≈ 100×
slower here) and its IDM's pitfall is avoided: the truck follows only same-direction road users in its own
lane, so a motorcycle invading from the oncoming lane never brakes it.
"""

# ruff: noqa: E741, E743  (``l`` is the lateral road coordinate throughout)

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "RoadUser", "Truck", "OncomingCar", "Motorcycle", "IdmParams",
    "separation", "separation_cs", "rectangles_intersect", "ttc", "smootherstep",
]


class RoadUser:
    """A rectangle in road coordinates moving at constant speed along its lane (base class).

    Its moving state (``s``, ``l``, ``speed``, ``vl``) is one row of a float64 matrix: its own until a
    :class:`sharedenv.world.world.World` adopts it into the world's matrix, which the world's compiled step
    (:mod:`sharedenv.world.kernel`) advances in place. Reading or setting the attributes works the same either way.
    """

    __slots__ = ("kind", "length", "width", "direction", "_x", "_row")

    def __init__(self, kind: str, s: float, l: float, speed: float, length: float, width: float,
                 direction: int = 1, vl: float = 0.0, *, state: tuple[np.ndarray, int] | None = None) -> None:
        self.kind = kind
        if state is None:
            self._x, self._row = np.array(((float(s), float(l), float(speed), float(vl)),)), 0
        else:   # a world's matrix whose row already holds (s, l, speed, vl)
            self._x, self._row = state
        self.length = float(length)
        self.width = float(width)
        self.direction = 1 if direction >= 0 else -1

    @property
    def s(self) -> float:
        """Arc length of the centre along the road [m]."""
        return self._x.item(self._row, 0)

    @s.setter
    def s(self, value: float) -> None:
        self._x[self._row, 0] = value

    @property
    def l(self) -> float:
        """Lateral offset of the centre from the right-lane centre, + left [m]."""
        return self._x.item(self._row, 1)

    @l.setter
    def l(self, value: float) -> None:
        self._x[self._row, 1] = value

    @property
    def speed(self) -> float:
        """Speed along its own direction, ≥ 0 [m/s]."""
        return self._x.item(self._row, 2)

    @speed.setter
    def speed(self, value: float) -> None:
        self._x[self._row, 2] = value

    @property
    def vl(self) -> float:
        """Lateral speed, + left [m/s]."""
        return self._x.item(self._row, 3)

    @vl.setter
    def vl(self, value: float) -> None:
        self._x[self._row, 3] = value

    @property
    def v_s(self) -> float:
        """Velocity along the road's +s direction [m/s] (negative for oncoming traffic)."""
        return self.direction * self.speed

    @property
    def heading(self) -> float:
        """Body heading relative to the road's +s direction [rad] (≈ π for oncoming traffic)."""
        return math.atan2(self.vl, self.direction * self.speed)

    def advance(self, dt: float, t: float, others: list[RoadUser]) -> None:
        """Move over ``dt`` [s] ending at time ``t`` [s] (``others``: every road user incl. the ego)."""
        self.s += self.direction * self.speed * dt

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(s={self.s:.2f}, l={self.l:.2f}, speed={self.speed:.2f}, "
                f"vl={self.vl:.2f}, direction={self.direction})")


class OncomingCar(RoadUser):
    """A car at constant speed in the oncoming (left) lane, direction −1."""

    __slots__ = ()

    def __init__(self, s: float, speed: float, l: float = 3.5, length: float = 4.5,
                 width: float = 1.8, *, state: tuple[np.ndarray, int] | None = None) -> None:
        super().__init__("car", s, l, speed, length, width, direction=-1, state=state)


class IdmParams:
    """Intelligent Driver Model (Treiber et al. 2000): a = a_max[1 − (v/v0)^δ − (s*/gap)²]."""

    __slots__ = ("v0", "time_gap", "s0", "a_max", "b_comf", "delta")

    def __init__(self, v0: float, time_gap: float = 1.5, s0: float = 5.0, a_max: float = 1.0,
                 b_comf: float = 2.0, delta: float = 4.0) -> None:
        self.v0 = v0            # desired speed [m/s]
        self.time_gap = time_gap  # T [s]
        self.s0 = s0            # standstill gap [m]
        self.a_max = a_max      # [m/s²]
        self.b_comf = b_comf    # comfortable deceleration [m/s²]
        self.delta = delta      # acceleration exponent [-]

    def acceleration(self, v: float, gap: float, v_lead: float) -> float:
        """IDM acceleration [m/s²] for speed v, bumper gap [m] (inf: free road) and leader speed [m/s]."""
        free = 1.0 - (v / self.v0) ** self.delta if self.v0 > 0.0 else -1.0
        if gap == math.inf:
            return self.a_max * free
        dyn = v * (v - v_lead) / (2.0 * math.sqrt(self.a_max * self.b_comf))
        s_dyn = v * self.time_gap + dyn
        s_star = self.s0 + (s_dyn if s_dyn > 0.0 else 0.0)     # max(0, ·) and max(gap, 0.1) without the calls
        return self.a_max * (free - (s_star / (0.1 if 0.1 > gap else gap)) ** 2)


class Truck(RoadUser):
    """A slow truck in the ego lane: constant speed, or IDM following same-direction users in its own lane."""

    __slots__ = ("idm", "half_lane")

    def __init__(self, s: float, speed: float, l: float = 0.0, length: float = 16.5, width: float = 2.55,
                 idm: IdmParams | None = None, lane_width: float = 3.5, *,
                 state: tuple[np.ndarray, int] | None = None) -> None:
        super().__init__("truck", s, l, speed, length, width, direction=1, state=state)
        self.idm = idm
        self.half_lane = 0.5 * lane_width

    def advance(self, dt: float, t: float, others: list[RoadUser]) -> None:
        idm = self.idm
        if idm is None:
            self.s += self.speed * dt
            return
        gap, v_lead = math.inf, 0.0
        half_lane = self.half_lane
        s, l, speed, length = self.s, self.l, self.speed, self.length
        for o in others:
            # only same-direction users overlapping its lane: an invading oncoming motorcycle is ignored
            if o.direction != 1 or o is self or abs(o.l - l) > half_lane + 0.5 * o.width:
                continue
            o_s = o.s
            g = o_s - s - 0.5 * (o.length + length)
            if o_s > s and g < gap:
                gap, v_lead = g, o.speed
        a = idm.acceleration(speed, gap, v_lead)
        v_new = speed + a * dt
        if not v_new > 0.0:
            v_new = 0.0
        self.s = s + 0.5 * (speed + v_new) * dt
        self.speed = v_new


def smootherstep(x: float) -> tuple[float, float]:
    """Quintic smootherstep p(x) = 10x³ − 15x⁴ + 6x⁵ on [0, 1] (clamped) and its derivative dp/dx."""
    if x <= 0.0:
        return 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0
    x2 = x * x
    return x2 * x * (10.0 + x * (6.0 * x - 15.0)), 30.0 * x2 * (1.0 - x) * (1.0 - x)


class Motorcycle(RoadUser):
    """An oncoming motorcycle (direction −1) that invades the ego lane and goes back.

    Lateral profile: l(t) = l_base + (l_invade − l_base)·p(t), where p rises 0 → 1 with a quintic
    smootherstep over ``ramp_in`` [s] from ``t_start`` [s], stays 1 for ``hold`` [s] and falls back to 0 over
    ``ramp_out`` [s].
    vl = dl/dt is analytic (C² profile: continuous lateral acceleration).
    """

    __slots__ = ("l_base", "l_invade", "t_start", "ramp_in", "hold", "ramp_out")

    def __init__(self, s: float, speed: float, l_base: float, l_invade: float, t_start: float, ramp_in: float,
                 hold: float, ramp_out: float, length: float = 2.2, width: float = 0.8, *,
                 state: tuple[np.ndarray, int] | None = None) -> None:
        super().__init__("motorcycle", s, l_base, speed, length, width, direction=-1, state=state)
        self.l_base = float(l_base)
        self.l_invade = float(l_invade)
        self.t_start = float(t_start)
        self.ramp_in = float(ramp_in)
        self.hold = float(hold)
        self.ramp_out = float(ramp_out)

    def lateral(self, t: float) -> tuple[float, float]:
        """(l [m], vl [m/s]) of the invasion profile at time t [s]."""
        tau = t - self.t_start
        depth = self.l_invade - self.l_base
        if tau <= 0.0:
            return self.l_base, 0.0
        if tau < self.ramp_in:
            p, dp = smootherstep(tau / self.ramp_in)
            return self.l_base + depth * p, depth * dp / self.ramp_in
        tau -= self.ramp_in + self.hold
        if tau <= 0.0:
            return self.l_invade, 0.0
        p, dp = smootherstep(tau / self.ramp_out)
        return self.l_invade - depth * p, -depth * dp / self.ramp_out

    def advance(self, dt: float, t: float, others: list[RoadUser]) -> None:
        self.s -= self.speed * dt
        self.l, self.vl = self.lateral(t)


# ------------------------------------------------------------------------------------- rectangle geometry


def separation(sa: float, la: float, ha: float, hla: float, hwa: float,
               sb: float, lb: float, hb: float, hlb: float, hwb: float) -> float:
    """Exact distance between two rectangles [m]; 0 when they touch or overlap.

    Each rectangle: centre (s, l) [m], heading h [rad], half length hl and half width hw [m]. Overlap is the
    separating-axis test on the 4 edge normals; for disjoint convex polygons the closest pair always contains
    a vertex, so the distance is the smallest vertex-to-rectangle distance over the 8 vertices.
    """
    return separation_cs(sa, la, math.cos(ha), math.sin(ha), hla, hwa,
                         sb, lb, math.cos(hb), math.sin(hb), hlb, hwb)


def separation_cs(sa: float, la: float, ca: float, sna: float, hla: float, hwa: float,
                  sb: float, lb: float, cb: float, snb: float, hlb: float, hwb: float) -> float:
    """:func:`separation` with each heading given as (cos, sin) (the hot path: no trigonometry).

    Only the vertices that can be closest are evaluated: a vertex v of one rectangle is the closest point to
    the other only if the other lies (partly) in v's corner region (outside both slabs of the first rectangle
    at v), checked against the other's bounding box; typically 1-2 of the 8 vertices remain.
    """
    dx, dy = sb - sa, lb - la
    px = dx * ca + dy * sna            # B's centre in A's frame
    py = dy * ca - dx * sna
    cr = cb * ca + snb * sna           # rotation of B relative to A
    sr = snb * ca - cb * sna
    acr = cr if cr >= 0.0 else -cr
    asr = sr if sr >= 0.0 else -sr
    qx = -px * cr - py * sr            # A's centre in B's frame
    qy = px * sr - py * cr
    ebx = acr * hlb + asr * hwb        # B's bounding-box half extents in A's frame
    eby = asr * hlb + acr * hwb
    eax = acr * hla + asr * hwa        # A's bounding-box half extents in B's frame
    eay = asr * hla + acr * hwa
    if ((px if px >= 0.0 else -px) <= hla + ebx and (py if py >= 0.0 else -py) <= hwa + eby
            and (qx if qx >= 0.0 else -qx) <= hlb + eax and (qy if qy >= 0.0 else -qy) <= hwb + eay):
        return 0.0
    best = math.inf
    # vertices of A (i·hla, j·hwa) against B, evaluated in B's frame
    for i in ((1.0,) if px + ebx >= hla else ()) + ((-1.0,) if px - ebx <= -hla else ()):
        for j in ((1.0,) if py + eby >= hwa else ()) + ((-1.0,) if py - eby <= -hwa else ()):
            x, y = i * hla - px, j * hwa - py
            ex = abs(x * cr + y * sr) - hlb
            ey = abs(y * cr - x * sr) - hwb
            d = (ex * ex if ex > 0.0 else 0.0) + (ey * ey if ey > 0.0 else 0.0)
            if d < best:
                best = d
    # vertices of B (i·hlb, j·hwb) against A, evaluated in A's frame (B's frame rotated by −rel)
    for i in ((1.0,) if qx + eax >= hlb else ()) + ((-1.0,) if qx - eax <= -hlb else ()):
        for j in ((1.0,) if qy + eay >= hwb else ()) + ((-1.0,) if qy - eay <= -hwb else ()):
            x, y = i * hlb - qx, j * hwb - qy
            ex = abs(x * cr - y * sr) - hla
            ey = abs(y * cr + x * sr) - hwa
            d = (ex * ex if ex > 0.0 else 0.0) + (ey * ey if ey > 0.0 else 0.0)
            if d < best:
                best = d
    if best == math.inf:  # rounding removed every candidate (exactly equal extents): check all 8 vertices
        return separation_cs_all(px, py, cr, sr, hla, hwa, hlb, hwb)
    return math.sqrt(best)


def separation_cs_all(px: float, py: float, cr: float, sr: float, hla: float, hwa: float, hlb: float,
                      hwb: float) -> float:
    """Distance of disjoint rectangles from all 8 vertex-to-rectangle distances (B at (px, py), rotation
    (cr, sr) in A's frame)."""
    best = math.inf
    for i in (1.0, -1.0):
        for j in (1.0, -1.0):
            x, y = i * hla - px, j * hwa - py
            ex = abs(x * cr + y * sr) - hlb
            ey = abs(y * cr - x * sr) - hwb
            best = min(best, (ex if ex > 0.0 else 0.0) ** 2 + (ey if ey > 0.0 else 0.0) ** 2)
            x, y = i * hlb * cr - j * hwb * sr + px, i * hlb * sr + j * hwb * cr + py
            ex = abs(x) - hla
            ey = abs(y) - hwa
            best = min(best, (ex if ex > 0.0 else 0.0) ** 2 + (ey if ey > 0.0 else 0.0) ** 2)
    return math.sqrt(best)


def rectangles_intersect(sa: float, la: float, ha: float, length_a: float, width_a: float,
                         sb: float, lb: float, hb: float, length_b: float, width_b: float) -> bool:
    """True if two rectangles (centre, heading, full length and width) overlap or touch."""
    return separation(sa, la, ha, 0.5 * length_a, 0.5 * width_a,
                      sb, lb, hb, 0.5 * length_b, 0.5 * width_b) == 0.0


def ttc(sa: float, la: float, ha: float, hla: float, hwa: float, vsa: float,
        sb: float, lb: float, hb: float, hlb: float, hwb: float, vsb: float) -> float:
    """Time to collision [s]: longitudinal gap / closing speed while the bodies overlap laterally, else inf.

    Extents along and across the road come from the rotated half sizes; ``vs`` is each body's velocity
    along +s [m/s]. Oncoming head-on: (s_b − s_a − (L_a + L_b)/2) / (v_a + v_b). 0 if the bodies already
    overlap longitudinally and laterally; inf if not closing or not overlapping laterally.
    """
    ca, sna = abs(math.cos(ha)), abs(math.sin(ha))
    cb, snb = abs(math.cos(hb)), abs(math.sin(hb))
    if abs(lb - la) >= hla * sna + hwa * ca + hlb * snb + hwb * cb:
        return math.inf
    ds = sb - sa
    gap = abs(ds) - (hla * ca + hwa * sna + hlb * cb + hwb * snb)
    if gap <= 0.0:
        return 0.0
    closing = (vsa - vsb) if ds > 0.0 else (vsb - vsa)
    return gap / closing if closing > 0.0 else math.inf
