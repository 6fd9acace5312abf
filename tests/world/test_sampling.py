"""The event schedule's arithmetic: the nominal ego trajectory (acc_trajectory, the ACC law written out) equals
the acc_acceleration loop bit for bit, and the batched uniform draws equal numpy's one by one."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.world.acc import acc_acceleration
from sharedenv.world.sampling import _UNIT, _draws, _nominal_ego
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


_RANGE = st.one_of(
    st.just(_UNIT),
    st.floats(-1e3, 1e3).map(lambda x: (x, x)),                        # a point: no draw
    st.tuples(st.floats(-1e3, 1e3), st.floats(0.0, 1e3)).map(lambda t: (t[0], t[0] + t[1])),
    st.tuples(st.integers(-50, 50), st.integers(0, 50)).map(lambda t: (t[0], t[0] + t[1])))


@settings(max_examples=200, deadline=None)
@given(ranges=st.lists(_RANGE, max_size=14), seed=st.integers(0, 2**32 - 1))
def test_batched_draws_equal_numpys_uniform_one_by_one(ranges: list, seed: int) -> None:
    """``_draws`` returns, bit for bit, what ``rng.uniform`` (``rng.random`` for the unit range) returns draw by
    draw, skips points, and leaves the generator where the single draws leave it."""
    one, batch = np.random.default_rng(seed), np.random.default_rng(seed)
    want = [float(r[0]) if r[0] == r[1] else (one.random() if r is _UNIT else float(one.uniform(r[0], r[1])))
            for r in ranges]
    got = _draws(batch, ranges)
    assert np.array_equal(np.array(got, dtype=float).view(np.int64), np.array(want, dtype=float).view(np.int64))
    assert all(type(v) is float for v in got)
    assert one.random() == batch.random()


def _to_dict_reference(spec: object) -> dict:
    """EpisodeSpec.to_dict as first written: every tuple as a list (nan elements None), every nan None."""
    def plain(v: object) -> object:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return None if isinstance(v, float) and math.isnan(v) else v

    out = dict(spec.__dict__)
    for name, v in out.items():
        out[name] = plain(v) if type(v) is tuple else (None if v != v else v)
    return out


def test_spec_to_dict_equals_its_reference_on_sampled_and_nan_specs() -> None:
    from sharedenv.world.sampling import sample_episode

    rng = np.random.default_rng(11)
    for name in ("corrective", "evasive", "corrective_curved", "evasive_curved"):
        cfg = load_scenario(name)
        for _ in range(50):
            spec = sample_episode(cfg, rng)
            assert repr(spec.to_dict()) == repr(_to_dict_reference(spec))
        odd = dataclasses.replace(spec, oncoming_s0=(math.nan, 1.0), truck_speed=math.nan, visibility=math.inf)
        assert repr(odd.to_dict()) == repr(_to_dict_reference(odd))
        assert odd.to_dict()["oncoming_s0"] == [None, 1.0] and odd.to_dict()["truck_speed"] is None
