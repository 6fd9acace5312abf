"""The world's hot path compiled: one numba call advances the traffic and answers every query of a step.

:class:`sharedenv.world.world.World` keeps its road users' moving state (s, l, speed, v_l) in one float64 matrix
(row 0 the ego, then ``World.users``) and their fixed parameters in another; :func:`world_step` advances the
users (the motion models of :mod:`sharedenv.world.traffic`: constant speed, the truck's IDM, the motorcycle's
invasion profile), then computes the body distances, TTCs, the ACC's lead, the oncoming queries, the off-road
flags and the driver's perceived road users (:meth:`World.perceived`, the observation's vehicle slots).

The Python classes of :mod:`sharedenv.world.traffic` and ``World._update_reference`` are the readable
reference of the same arithmetic; this module repeats it operation for operation, so the results are the same
bits (``tests/world/test_world_kernel.py`` compares them on random situations and whole episodes). Two things keep
it so: :func:`py_hypot` is CPython's ``math.hypot`` (the C library's ``hypot`` rounds differently), and every
``x ** 2`` of the reference is ``x ** C[CTWO]`` with the exponent read at run time, so that LLVM keeps the C
library's ``pow`` (which CPython's ``**`` calls, and which differs from ``x * x`` in ≈ 0.1 % of cases) instead of
folding it into a multiplication. No fast-math: every operation rounds as in Python.
"""

# ruff: noqa: E741  (``l`` is the lateral road coordinate throughout)

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sharedenv.observation import SLOT_SIZE

__all__ = ["py_hypot", "world_step", "out_layout", "KIND_CODES", "X_COLUMNS", "P_COLUMNS",
           "C_FIELDS", "Q_FIELDS"]

X_COLUMNS = ("s", "l", "speed", "vl")
"""Columns of the moving-state matrix (row 0 the ego, row i + 1 ``World.users[i]``) [m, m, m/s, m/s]."""
XS, XL, XSPEED, XVL = range(4)

KIND_CODES = {"truck": 0.0, "car": 1.0, "motorcycle": 2.0}
"""Code of a road user's ``kind`` in column ``kind`` of the parameter matrix (any other kind: 3)."""
_TRUCK, _CAR, _MOTO = 0.0, 1.0, 2.0

P_COLUMNS = ("kind", "length", "width", "direction", "idm", "v0", "time_gap", "s0", "a_max", "b_comf", "delta",
             "half_lane", "l_base", "l_invade", "t_start", "ramp_in", "hold", "ramp_out")
"""Columns of the parameter matrix (row i = ``World.users[i]``): the kind code, the body [m], the direction
(±1), the truck's IDM (idm = 1 if it follows the IDM; sharedenv.world.traffic.IdmParams) and half lane width [m],
the motorcycle's invasion profile (sharedenv.world.traffic.Motorcycle)."""
(PKIND, PLEN, PWID, PDIR, PIDM, PV0, PTG, PS0, PAMAX, PBCOMF, PDELTA, PHALF, PLBASE, PLINV, PTSTART, PRIN, PHOLD,
 PROUT) = range(len(P_COLUMNS))

C_FIELDS = ("ego_length", "ego_width", "visibility", "paved_lo", "paved_hi", "edge_lo", "edge_hi", "lead_margin",
            "exact_within", "two", "slots")
"""The first entries of the constants vector ``C`` (``World`` fills them; the visibility per episode): the ego body
[m], the driver's visibility [m], the paved lanes' and the road's lateral edges [m], ``World.LEAD_MARGIN`` and
``World.EXACT_WITHIN`` [m], the exponent 2 (read at run time, see the module docstring) and the number of
perception slots; then the lower and the upper perception bounds, (slots, SLOT_SIZE) each in row order."""
(CLEN, CWID, CVIS, CPAVLO, CPAVHI, CEDGLO, CEDGHI, CMARGIN, CNEAR, CTWO, CSLOTS) = range(len(C_FIELDS))

Q_FIELDS = ("lead_gap", "lead_speed", "oncoming_gap", "oncoming_closing_speed", "oncoming_visible", "ttc",
            "ttc_oncoming", "dtc", "dtc_oncoming", "dtc_moto", "dtc_lead", "moto_e_y", "crashed", "off_road",
            "road_departure", "n_perceived")
"""The queries :func:`world_step` writes, in this order (``World.LOG_FIELDS`` then the perception count)."""
_NQ, _NC = len(Q_FIELDS), len(C_FIELDS)


def out_layout(n_users: int, slots: int) -> list[tuple[str, int, int]]:
    """(name, start, stop) of the parts of the output vector ``OUT``: the :data:`Q_FIELDS`, the users' body
    distances [m], their TTCs [s], the perception slots ((slots, 6) in row order)."""
    nq = len(Q_FIELDS)
    return [("queries", 0, nq), ("dtc", nq, nq + n_users), ("ttc", nq + n_users, nq + 2 * n_users),
            ("perception", nq + 2 * n_users, nq + 2 * n_users + SLOT_SIZE * slots)]


# ----------------------------------------------------------------------------------------------- arithmetic
@njit(inline="always")
def _two_product(x: float, y: float) -> tuple[float, float]:
    """x·y as an exact sum hi + lo (Dekker's product with Veltkamp's split; CPython's ``dl_mul``, whose fused
    multiply-add gives the same two numbers when nothing overflows)."""
    z = x * y
    c = 134217729.0              # 2**27 + 1
    tx = c * x
    xh = tx - (tx - x)
    xl = x - xh
    ty = c * y
    yh = ty - (ty - y)
    yl = y - yh
    return z, ((xh * yh - z) + xh * yl + xl * yh) + xl * yl


@njit(inline="always")
def _norm2(a: float, b: float, big: float) -> float:
    """CPython 3.11's ``vector_norm`` for two finite coordinates a, b ≥ 0 with max ``big`` > 0 (normal range)."""
    _, max_e = math.frexp(big)
    scale = math.ldexp(1.0, -max_e)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    x = a * scale
    hi, lo = _two_product(x, x)
    sm = csum + hi
    frac2 += (csum - sm) + hi
    csum = sm
    frac1 += lo
    x = b * scale
    hi, lo = _two_product(x, x)
    sm = csum + hi
    frac2 += (csum - sm) + hi
    csum = sm
    frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    sm = csum + hi
    frac2 += (csum - sm) + hi
    csum = sm
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@njit(cache=True)
def py_hypot(x: float, y: float) -> float:
    """``math.hypot(x, y)`` exactly as CPython 3.11 computes it (its ``vector_norm``), NaN and inf included."""
    a = abs(x)
    b = abs(y)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    big = a if a > b else b
    if big == 0.0:
        return big
    _, max_e = math.frexp(big)
    if max_e < -1023:            # ldexp(1, -max_e) would overflow: scale the subnormals to normal numbers first
        tiny = 2.2250738585072014e-308
        return tiny * _norm2(a / tiny, b / tiny, big / tiny)
    return _norm2(a, b, big)


@njit(inline="always")
def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@njit(inline="always")
def _smootherstep(x: float) -> tuple[float, float]:
    """sharedenv.world.traffic.smootherstep."""
    if x <= 0.0:
        return 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0
    x2 = x * x
    return x2 * x * (10.0 + x * (6.0 * x - 15.0)), 30.0 * x2 * (1.0 - x) * (1.0 - x)


@njit(inline="always")
def _moto_lateral(P, i, t):  # type: ignore[no-untyped-def]
    """sharedenv.world.traffic.Motorcycle.lateral of user i at time t: (l [m], v_l [m/s])."""
    l_base, l_invade, ramp_in, ramp_out = P[i, PLBASE], P[i, PLINV], P[i, PRIN], P[i, PROUT]
    tau = t - P[i, PTSTART]
    depth = l_invade - l_base
    if tau <= 0.0:
        return l_base, 0.0
    if tau < ramp_in:
        p, dp = _smootherstep(tau / ramp_in)
        return l_base + depth * p, depth * dp / ramp_in
    tau -= ramp_in + P[i, PHOLD]
    if tau <= 0.0:
        return l_invade, 0.0
    p, dp = _smootherstep(tau / ramp_out)
    return l_invade - depth * p, -depth * dp / ramp_out


@njit(inline="always")
def _idm_acceleration(P, i, v, gap, v_lead, two):  # type: ignore[no-untyped-def]
    """sharedenv.world.traffic.IdmParams.acceleration with user i's parameters."""
    v0, a_max = P[i, PV0], P[i, PAMAX]
    free = 1.0 - (v / v0) ** P[i, PDELTA] if v0 > 0.0 else -1.0
    if gap == math.inf:
        return a_max * free
    dyn = v * (v - v_lead) / (2.0 * math.sqrt(a_max * P[i, PBCOMF]))
    s_dyn = v * P[i, PTG] + dyn
    s_star = P[i, PS0] + (s_dyn if s_dyn > 0.0 else 0.0)
    return a_max * (free - (s_star / (0.1 if 0.1 > gap else gap)) ** two)


@njit(inline="always")
def _advance(X, P, C, t, dt):  # type: ignore[no-untyped-def]
    """RoadUser.advance of every user in ``World.users`` order (each sees the others' state of that moment)."""
    n = P.shape[0]
    for i in range(n):
        r = i + 1
        kind = P[i, PKIND]
        if kind == _TRUCK:
            speed = X[r, XSPEED]
            if P[i, PIDM] == 0.0:
                X[r, XS] += speed * dt
                continue
            gap, v_lead = math.inf, 0.0
            half_lane = P[i, PHALF]
            s, l, length = X[r, XS], X[r, XL], P[i, PLEN]
            for o in range(n + 1):       # the ego (row 0) and every user: same-direction ones in its lane
                if o == 0:
                    o_dir, o_wid, o_len = 1.0, C[CWID], C[CLEN]
                else:
                    o_dir, o_wid, o_len = P[o - 1, PDIR], P[o - 1, PWID], P[o - 1, PLEN]
                if o_dir != 1.0 or o == r or abs(X[o, XL] - l) > half_lane + 0.5 * o_wid:
                    continue
                o_s = X[o, XS]
                g = o_s - s - 0.5 * (o_len + length)
                if o_s > s and g < gap:
                    gap, v_lead = g, X[o, XSPEED]
            a = _idm_acceleration(P, i, speed, gap, v_lead, C[CTWO])
            v_new = speed + a * dt
            if not v_new > 0.0:
                v_new = 0.0
            X[r, XS] = s + 0.5 * (speed + v_new) * dt
            X[r, XSPEED] = v_new
        elif kind == _MOTO:
            X[r, XS] -= X[r, XSPEED] * dt
            X[r, XL], X[r, XVL] = _moto_lateral(P, i, t)
        else:
            X[r, XS] += P[i, PDIR] * X[r, XSPEED] * dt


# ------------------------------------------------------------------------------------- rectangle geometry
@njit(inline="always")
def _separation_cs_all(px, py, cr, sr, hla, hwa, hlb, hwb, two):  # type: ignore[no-untyped-def]
    """sharedenv.world.traffic.separation_cs_all."""
    best = math.inf
    for i in (1.0, -1.0):
        for j in (1.0, -1.0):
            x, y = i * hla - px, j * hwa - py
            ex = abs(x * cr + y * sr) - hlb
            ey = abs(y * cr - x * sr) - hwb
            best = min(best, (ex if ex > 0.0 else 0.0) ** two + (ey if ey > 0.0 else 0.0) ** two)
            x, y = i * hlb * cr - j * hwb * sr + px, i * hlb * sr + j * hwb * cr + py
            ex = abs(x) - hla
            ey = abs(y) - hwa
            best = min(best, (ex if ex > 0.0 else 0.0) ** two + (ey if ey > 0.0 else 0.0) ** two)
    return math.sqrt(best)


@njit(inline="always")
def _corner(x, y, c, s, hx, hy):  # type: ignore[no-untyped-def]
    """Squared distance of the point (x, y), rotated by (c, s), to the centred box of half sizes (hx, hy)."""
    ex = abs(x * c + y * s) - hx
    ey = abs(y * c - x * s) - hy
    return (ex * ex if ex > 0.0 else 0.0) + (ey * ey if ey > 0.0 else 0.0)


@njit(inline="always")
def _separation_cs(sa, la, ca, sna, hla, hwa, sb, lb, cb, snb, hlb, hwb, two):  # type: ignore[no-untyped-def]
    """sharedenv.world.traffic.separation_cs (the same candidate vertices in the same order)."""
    dx, dy = sb - sa, lb - la
    px = dx * ca + dy * sna
    py = dy * ca - dx * sna
    cr = cb * ca + snb * sna
    sr = snb * ca - cb * sna
    acr = cr if cr >= 0.0 else -cr
    asr = sr if sr >= 0.0 else -sr
    qx = -px * cr - py * sr
    qy = px * sr - py * cr
    ebx = acr * hlb + asr * hwb
    eby = asr * hlb + acr * hwb
    eax = acr * hla + asr * hwa
    eay = asr * hla + acr * hwa
    if ((px if px >= 0.0 else -px) <= hla + ebx and (py if py >= 0.0 else -py) <= hwa + eby
            and (qx if qx >= 0.0 else -qx) <= hlb + eax and (qy if qy >= 0.0 else -qy) <= hwb + eay):
        return 0.0
    best = math.inf
    ai_pos, ai_neg = px + ebx >= hla, px - ebx <= -hla
    aj_pos, aj_neg = py + eby >= hwa, py - eby <= -hwa
    for i in (1.0, -1.0):
        if not (ai_pos if i > 0.0 else ai_neg):
            continue
        for j in (1.0, -1.0):
            if not (aj_pos if j > 0.0 else aj_neg):
                continue
            d = _corner(i * hla - px, j * hwa - py, cr, sr, hlb, hwb)
            if d < best:
                best = d
    bi_pos, bi_neg = qx + eax >= hlb, qx - eax <= -hlb
    bj_pos, bj_neg = qy + eay >= hwb, qy - eay <= -hwb
    for i in (1.0, -1.0):
        if not (bi_pos if i > 0.0 else bi_neg):
            continue
        for j in (1.0, -1.0):
            if not (bj_pos if j > 0.0 else bj_neg):
                continue
            d = _corner(i * hlb - qx, j * hwb - qy, cr, -sr, hla, hwa)
            if d < best:
                best = d
    if best == math.inf:
        return _separation_cs_all(px, py, cr, sr, hla, hwa, hlb, hwb, two)
    return math.sqrt(best)


# -------------------------------------------------------------------------------------------- one step
@njit(cache=True)
def world_step(X, P, C, OUT, t, dt, advance, ego_s, ego_l, ego_speed, ego_heading):  # type: ignore[no-untyped-def]
    """Advance the users by ``dt`` to time ``t`` (if ``advance``), set the ego (row 0 of ``X``) and compute the
    queries (``World.update``) into ``OUT`` (:func:`out_layout`): the :data:`Q_FIELDS`, per user the body distance
    [m] and the TTC [s], and the perceived users within the visibility, nearest |ds| first, as observation slots
    (present, ds, l, dv, vl, length) clamped to the bounds in ``C`` (:data:`C_FIELDS`; empty slots: zeros,
    clamped). Few arguments on purpose: each array costs ≈ 0.1 µs of numba's dispatch."""
    n = P.shape[0]
    nq = _NQ
    Q = OUT[:nq]
    DTC = OUT[nq:nq + n]
    TTC = OUT[nq + n:nq + 2 * n]
    slots = int(C[CSLOTS])
    width = SLOT_SIZE
    SEEN = OUT[nq + 2 * n:].reshape(slots, width)
    nc = _NC
    LO = C[nc:nc + slots * width].reshape(slots, width)
    HI = C[nc + slots * width:].reshape(slots, width)
    if advance:
        _advance(X, P, C, t, dt)
    X[0, XS], X[0, XL], X[0, XSPEED] = ego_s, ego_l, ego_speed
    ca, sa = math.cos(ego_heading), math.sin(ego_heading)
    X[0, XVL] = ego_speed * sa
    vs_ego = ego_speed * ca
    hla, hwa = 0.5 * C[CLEN], 0.5 * C[CWID]
    aca, asa = abs(ca), abs(sa)
    exa, eya = hla * aca + hwa * asa, hla * asa + hwa * aca
    lead_band = hwa + C[CMARGIN]
    vis = C[CVIS]
    near = C[CNEAR]
    two = C[CTWO]
    inf = math.inf
    crashed = 0.0
    dtc = ttc_min = inf
    lead_gap, lead_speed, dtc_lead = inf, 0.0, inf
    onc_ds, onc_gap, onc_close, onc_vis, ttc_onc, dtc_onc = inf, inf, 0.0, 0.0, inf, inf
    dtc_moto, moto_e_y = inf, inf
    for i in range(n):
        r = i + 1
        us, ul, speed, vl = X[r, XS], X[r, XL], X[r, XSPEED], X[r, XVL]
        direction = P[i, PDIR]
        vsu = direction * speed
        hlb, hwb = 0.5 * P[i, PLEN], 0.5 * P[i, PWID]
        cb = sb = 0.0
        if vl == 0.0:
            exb, eyb = hlb, hwb
        else:
            hyp = py_hypot(vsu, vl)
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
            d = py_hypot(gx if gx > 0.0 else 0.0, gy if gy > 0.0 else 0.0)
        else:
            if vl == 0.0:
                cb, sb = (1.0 if vsu >= 0.0 else -1.0), 0.0
            d = _separation_cs(ego_s, ego_l, ca, sa, hla, hwa, us, ul, cb, sb, hlb, hwb, two)
        if gy >= 0.0:
            tt = inf
        elif gx <= 0.0:
            tt = 0.0
        else:
            closing = (vs_ego - vsu) if ds > 0.0 else (vsu - vs_ego)
            tt = gx / closing if closing > 0.0 else inf
        DTC[i] = d
        TTC[i] = tt
        if d < dtc:
            dtc = d
            if d == 0.0:
                crashed = 1.0
        if tt < ttc_min:
            ttc_min = tt
        if direction == 1.0:
            if ds > 0.0 and adl < lead_band + hwb:
                g = ds - hla - hlb
                if g < lead_gap:
                    lead_gap, lead_speed, dtc_lead = g, speed, d
        elif P[i, PKIND] == _CAR:
            if d < dtc_onc:
                dtc_onc = d
            if 0.0 < ds < onc_ds:
                onc_ds, onc_gap, onc_close = ds, ds - hla - hlb, ego_speed + speed
                onc_vis, ttc_onc = (1.0 if d <= vis else 0.0), tt
        else:
            dtc_moto, moto_e_y = d, ul
    Q[0], Q[1], Q[2], Q[3], Q[4] = lead_gap, lead_speed, onc_gap, onc_close, onc_vis
    Q[5], Q[6], Q[7], Q[8], Q[9], Q[10], Q[11] = ttc_min, ttc_onc, dtc, dtc_onc, dtc_moto, dtc_lead, moto_e_y
    Q[12] = crashed
    Q[13] = 1.0 if (ego_l - eya < C[CPAVLO] or ego_l + eya > C[CPAVHI]) else 0.0
    Q[14] = 1.0 if (ego_l + eya < C[CEDGLO] or ego_l - eya > C[CEDGHI]) else 0.0
    # perception (World.perceived): the users within the visibility, sorted by |ds| (stable), into the slots
    seen = 0
    order = np.empty(n, dtype=np.int64)
    if dtc <= vis:
        for i in range(n):
            if DTC[i] <= vis:
                key = abs(X[i + 1, XS] - ego_s)
                k = seen
                while k > 0 and abs(X[order[k - 1] + 1, XS] - ego_s) > key:
                    order[k] = order[k - 1]
                    k -= 1
                order[k] = i
                seen += 1
    Q[15] = float(seen)
    for k in range(slots):
        if k < seen:
            i = order[k]
            r = i + 1
            SEEN[k, 0] = _clamp(1.0, LO[k, 0], HI[k, 0])
            SEEN[k, 1] = _clamp(X[r, XS] - ego_s, LO[k, 1], HI[k, 1])
            SEEN[k, 2] = _clamp(X[r, XL], LO[k, 2], HI[k, 2])
            SEEN[k, 3] = _clamp(P[i, PDIR] * X[r, XSPEED] - ego_speed, LO[k, 3], HI[k, 3])
            SEEN[k, 4] = _clamp(X[r, XVL], LO[k, 4], HI[k, 4])
            SEEN[k, 5] = _clamp(P[i, PLEN], LO[k, 5], HI[k, 5])
        else:
            for j in range(width):
                SEEN[k, j] = _clamp(0.0, LO[k, j], HI[k, j])
