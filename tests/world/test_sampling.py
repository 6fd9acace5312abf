"""The nominal ego trajectory behind the event schedule: acc_trajectory (the ACC law written out) equals the
acc_acceleration loop bit for bit."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.world.acc import acc_acceleration
from sharedenv.world.sampling import _nominal_ego
from sharedenv.world.scenario import load_scenario


def _reference(config, ego_s0, v0, truck_s0, v_truck, truck_length, ego_length, t_end, dt=0.05):  # type: ignore[no-untyped-def]
    """The function written with :func:`acc_acceleration` (the ACC's one home), closed form included."""
    n = int(math.ceil(t_end / dt)) + 1
    if not config.truck.enabled and acc_acceleration(v0, config.acc.set_speed, math.inf, 0.0, config.acc) == 0.0:
        return ego_s0 + v0 * dt * np.arange(n)
    out = np.empty(n)
    s, v = ego_s0, v0
    for k in range(n):
        out[k] = s
        gap = (truck_s0 + v_truck * k * dt - s - 0.5 * (truck_length + ego_length)
               if config.truck.enabled else math.inf)
        a = acc_acceleration(v, config.acc.set_speed, gap, v_truck, config.acc)
        v_new = max(0.0, v + a * dt)
        s += 0.5 * (v + v_new) * dt
        v = v_new
    return out


@settings(max_examples=40, deadline=None)
@given(v0=st.floats(0.0, 40.0), v_truck=st.floats(0.0, 30.0), gap=st.floats(1.0, 200.0),
       set_speed=st.floats(5.0, 40.0), truck=st.booleans())
def test_nominal_ego_equals_the_acc_loop_bit_for_bit(v0: float, v_truck: float, gap: float, set_speed: float,
                                                     truck: bool) -> None:
    base = load_scenario("corrective")
    config = dataclasses.replace(base, acc=dataclasses.replace(base.acc, set_speed=set_speed),
                                 truck=dataclasses.replace(base.truck, enabled=truck))
    truck_s0 = 10.0 + 0.5 * (16.5 + 4.6) + gap
    args = (config, 10.0, v0, truck_s0, v_truck, 16.5, 4.6, 40.0)
    got, want = _nominal_ego(*args), _reference(*args)
    assert got.shape == want.shape and got.tobytes() == want.tobytes()
