"""Frame-timing statistics of the real-time loop (late frames, control-rate jitter) with a fake clock."""

import math

import numpy as np
import pytest

from sharedenv.drivers.human import LATE_FRACTION, RealTimePacer, frame_timing


def test_frame_timing_of_known_tick_times() -> None:
    times = [0.0, 0.05, 0.10, 0.20, 0.25]          # one interval of 100 ms at a 50 ms period
    st = frame_timing(times, 0.05)
    dt = np.diff(times)
    assert st["frames"] == 4 and st["late_frames"] == 1 and st["late_fraction"] == 0.25
    assert st["mean_period_ms"] == pytest.approx(62.5)
    assert st["jitter_ms"] == pytest.approx(1e3 * dt.std())
    assert st["max_period_ms"] == pytest.approx(100.0)
    just = frame_timing([0.0, 0.05 * (1 + LATE_FRACTION)], 0.05)
    assert just["late_frames"] == 0                 # exactly at the limit: not late
    empty = frame_timing([0.0], 0.05)
    assert empty["frames"] == 0 and math.isnan(empty["jitter_ms"]) and empty["late_fraction"] == 0.0


def test_pacer_records_its_ticks() -> None:
    now = [0.0]

    def clock() -> float:
        return now[0]

    def sleep(s: float) -> None:
        now[0] += s

    pacer = RealTimePacer(0.05, clock=clock, sleep=sleep)
    pacer.start()
    for k in range(6):
        now[0] += 0.01 if k != 3 else 0.12         # step 3 overruns by more than a period
        pacer.wait()
    st = pacer.statistics()
    assert st["frames"] == 6 and st["late_frames"] == 1 and pacer.overruns == 1
    assert st["max_period_ms"] == pytest.approx(120.0, abs=1e-6)   # 0.15 s -> 0.27 s
