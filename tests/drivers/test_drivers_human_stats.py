"""Driver-behaviour statistics on synthetic traces with known answers, and the reference table's form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.drivers import human_stats as hs
from sharedenv.drivers.scripted import quintic

DT = 0.05


def test_sdlp_of_a_sine_is_its_rms():
    t = np.arange(0, 100, DT)
    y = 0.2 * np.sin(2 * np.pi * 0.1 * t)            # 10 whole periods: std = A/sqrt(2)
    assert hs.sdlp(y) == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)
    assert math.isnan(hs.sdlp([1.0]))


def test_tlc_of_a_constant_lateral_speed_is_distance_over_speed():
    y = 0.1 + 0.2 * np.arange(0, 2, DT)            # 0.2 m/s to the left, half_free 0.8 m
    tlc = hs.time_to_line_crossing(y, DT, 0.8)
    assert tlc[5] == pytest.approx((0.8 - y[5]) / 0.2, rel=1e-9)
    assert np.isinf(hs.time_to_line_crossing(np.zeros(20), DT, 0.8)).all()   # no lateral motion


def test_tlc_with_lateral_acceleration_solves_the_quadratic():
    t = np.arange(0, 2, DT)
    y = 0.5 * 0.1 * t ** 2                          # from rest at 0.1 m/s²: d = a t²/2 -> t = sqrt(2 d / a)
    tlc = hs.time_to_line_crossing(y, DT, 0.8)
    k = 10
    v, a = 0.1 * t[k], 0.1
    expected = (-v + math.sqrt(v * v + 2 * a * (0.8 - y[k]))) / a
    assert tlc[k] == pytest.approx(expected, rel=1e-6)


def test_tlc_minima_of_a_weaving_trace():
    t = np.arange(0, 60, DT)
    y = 0.3 * np.sin(2 * np.pi * t / 10.0)           # 6 periods: two minima of TLC per period
    mins = hs.tlc_minima(hs.time_to_line_crossing(y, DT, 0.8))
    assert 10 <= mins.size <= 14
    assert np.all(mins > 0.0)


def test_reaction_time_finds_the_first_threshold_crossing():
    t = np.arange(0, 10, DT)
    s = np.where(t >= 4.5, -0.1 * (t - 4.5), 0.0)   # starts falling at 4.5 s at 0.1 rad/s
    assert hs.reaction_time(t, s, 3.0, 0.035, direction=-1) == pytest.approx(1.85, abs=DT)
    assert math.isnan(hs.reaction_time(t, s, 3.0, 0.035, direction=+1))
    assert math.isnan(hs.reaction_time(t, s, 20.0, 0.035))


@settings(max_examples=25, deadline=None)
@given(st.floats(2.0, 8.0), st.floats(1.0, 5.0))
def test_lane_change_duration_of_a_quintic_profile(duration, t0):
    t = np.arange(0, t0 + duration + 5.0, DT)
    y = np.array([3.5 * quintic((tk - t0) / duration) for tk in t])
    (d,) = hs.lane_change_durations(y, DT, 3.5, tol=0.1)
    # within 0.1 m of each centre until quintic(tau) = 0.1/3.5 (and from 1 - tau on, by symmetry): the change
    # lasts (1 - 2 tau) T; the measured one runs from the last sample before to the first sample after, so it is
    # longer by less than one sample period at each end
    lo, hi = 0.0, 0.5
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if quintic(mid) <= 0.1 / 3.5 else (lo, mid)
    exact = (1 - 2 * hi) * duration
    assert exact - 1e-9 <= d <= exact + 2 * DT + 1e-9


def test_an_aborted_lane_change_is_not_a_lane_change():
    t = np.arange(0, 12, DT)
    up = np.array([3.5 * quintic((tk - 1) / 4) for tk in t])
    y = np.where(t < 3.5, up, np.maximum(up[int(3.5 / DT)] - 1.2 * (t - 3.5), 0.0))   # back before the centre
    assert hs.lane_change_durations(y, DT) == []


def test_left_lane_times():
    y = np.zeros(400)
    y[100:300] = 3.5
    y[350:] = 3.5                                     # still in the left lane at the end: not counted
    assert hs.left_lane_times(y, DT) == [pytest.approx(200 * DT)]


def test_raff_critical_gap_on_a_known_set():
    # accepted: 8, 10, 12, 14; rejected: 3, 5, 7, 9 -> #acc < t = #rej > t at t between 8 and 9
    t = hs.critical_gap_raff([8, 10, 12, 14], [3, 5, 7, 9])
    assert 8.0 <= t <= 9.0
    assert math.isnan(hs.critical_gap_raff([], [1.0]))


def test_reversal_rate_of_a_square_sweep():
    # triangle wave of amplitude 5 deg, period 6 s: two reversals of 10 deg per period = 20 per minute
    t = np.arange(0, 60, DT)
    x = 5.0 * (2.0 / np.pi) * np.arcsin(np.sin(2 * np.pi * t / 6.0))
    assert hs.steering_reversal_rate(x, DT, 3.0, None) == pytest.approx(20.0 * 60 / (60 - DT), abs=1.1)
    assert hs.steering_reversal_rate(x, DT, 12.0, None) == 0.0          # gap larger than the swing
    assert hs.steering_reversal_rate(0.01 * x, DT, 3.0, 0.6) == 0.0     # tiny corrections: none


def test_reference_table_is_complete_and_well_formed():
    keys = [r.key for r in hs.HUMAN_REFERENCES]
    assert len(keys) == len(set(keys))
    for needed in ("sdlp", "tlc_min_median", "reaction_surprise", "lane_change_duration", "accepted_gap_median",
                   "rejected_gap_median", "critical_gap", "left_lane_time", "reversal_rate_3deg"):
        assert needed in keys
    for r in hs.HUMAN_REFERENCES:
        assert r.low < r.high and r.quality in ("read", "recalled") and r.source and r.value
        assert "Table 3" not in r.source and "Marcano" not in r.source     # never the paper's outcomes
