"""The world's compiled step (sharedenv.world.kernel) gives the bits of its Python reference.

CPython's ``math.hypot`` and ``**`` against the kernel's own, the rectangle distance against
``sharedenv.world.traffic.separation_cs``, and whole worlds (traffic, queries, perception) stepped by the kernel
and by ``World._update_reference`` side by side over env episodes of every scenario; the matrix-backed road
users read and written from Python; pickling keeps the world's buffers bound.
"""

# ruff: noqa: E741  (``l`` is the lateral road coordinate)

import copy
import math
import pickle
import struct

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sharedenv  # noqa: F401
from sharedenv import observation as ob
from sharedenv.physics.steering import IVX
from sharedenv.world import kernel
from sharedenv.world.traffic import IdmParams, RoadUser, Truck, separation_cs
from sharedenv.world.world import World


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


@settings(max_examples=3000, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True))
def test_py_hypot_is_cpythons_hypot(x: float, y: float) -> None:
    assert _bits(kernel.py_hypot(x, y)) == _bits(math.hypot(x, y)) or (
        math.isnan(kernel.py_hypot(x, y)) and math.isnan(math.hypot(x, y)))


def test_py_hypot_on_a_million_wide_ranged_pairs() -> None:
    rng = np.random.default_rng(7)
    x = rng.standard_normal(1_000_000) * np.exp2(rng.integers(-60, 60, 1_000_000))
    y = rng.standard_normal(1_000_000) * np.exp2(rng.integers(-60, 60, 1_000_000))
    ours = np.array([kernel.py_hypot(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
    cpython = np.array([math.hypot(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
    assert np.array_equal(ours.view(np.int64), cpython.view(np.int64))
    # the C library's hypot is not CPython's: the kernel must not use it (this is why py_hypot exists)
    assert not np.array_equal(np.hypot(x, y).view(np.int64), cpython.view(np.int64))


def test_subnormal_and_exact_cases_of_py_hypot() -> None:
    for x, y in [(5e-324, 0.0), (5e-324, 5e-324), (1e-310, 3e-310), (3.0, 4.0), (0.0, -0.0), (-0.0, 0.0),
                 (1e308, 1e308), (2.2250738585072014e-308, 1e-320)]:
        assert _bits(kernel.py_hypot(x, y)) == _bits(math.hypot(x, y)), (x, y)


_coord = st.floats(-30.0, 30.0, allow_nan=False)
_half = st.floats(0.2, 9.0, allow_nan=False)
_angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=3000, deadline=None)
@given(_coord, _coord, _angle, _half, _half, _coord, _coord, _angle, _half, _half)
def test_kernel_separation_is_the_reference(sa: float, la: float, ha: float, hla: float, hwa: float,
                                            sb: float, lb: float, hb: float, hlb: float, hwb: float) -> None:
    args = (sa, la, math.cos(ha), math.sin(ha), hla, hwa, sb, lb, math.cos(hb), math.sin(hb), hlb, hwb)
    assert _bits(kernel._separation_cs(*args, 2.0)) == _bits(separation_cs(*args))


def test_kernel_separation_degenerate_fallback_is_the_reference() -> None:
    # equal extents side by side at a right angle: the vertex filter can drop every candidate (the fallback)
    for d in np.linspace(0.0, 3.0, 61).tolist():
        args = (0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 2.0 + d, 0.0, 0.0, 1.0, 1.0, 1.0)
        assert _bits(kernel._separation_cs(*args, 2.0)) == _bits(separation_cs(*args))


def _twin(world: World) -> World:
    return World(world.config, world.spec, ego_length=world.ego_length, ego_width=world.ego_width,
                 perception_bounds=world._bounds, compiled=False)


def _state(world: World) -> tuple:
    return (world.log_values(), world.dtcs, world.ttcs, world.perception.tolist(), world._x.tolist(),
            world.crashed, world.off_road, world.road_departure, world.perceived(), world.sensed(),
            world.sensed_oncoming(), world.motorcycle_sensed())


@pytest.mark.parametrize("env_id, scenario", [
    ("sharedenv/Corrective-v1", "corrective"), ("sharedenv/Corrective-v1", "corrective_curved"),
    ("sharedenv/Evasive-v1", "evasive"), ("sharedenv/Evasive-v1", "evasive_curved"),
])
def test_compiled_world_steps_as_the_reference(env_id: str, scenario: str) -> None:
    """Every step of 10 episodes (random steering, so lane changes, overtakes, crashes and departures occur):
    the kernel's world and a Python twin fed the same ego states hold the same bits."""
    steps = 0
    for seed in range(10):
        env = gym.make(env_id, arbitration="manual", scenario=scenario).unwrapped
        env.reset(seed=seed)
        world = env.world
        twin = _twin(world)
        assert repr(_state(world)) == repr(_state(twin))
        rng = np.random.default_rng(seed)
        for _ in range(600):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-0.5, 0.5, 1).astype(np.float32))
            twin.step(0.05, env._s, env._e_y, env.plant.state.item(IVX), env._e_psi)
            assert repr(_state(world)) == repr(_state(twin)), (seed, world.t)
            steps += 1
            if terminated or truncated:
                break
    assert steps > 1000


def test_road_users_read_and_write_the_worlds_matrix() -> None:
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual").unwrapped
    env.reset(seed=3)
    world = env.world
    truck = world.truck
    assert truck is not None and truck._x is world._x
    truck.l = 3.5                       # moved to the left lane by hand: the kernel sees it
    truck.s = world.ego.s + 30.0
    world.update(world.ego.s, 0.0, world.ego.speed)
    assert world._x[1, 1] == 3.5
    assert world.lead_gap == math.inf or world.lead_gap > 30.0 - 16.5
    twin = _twin(world)
    twin._x[:] = world._x
    twin.update(world.ego.s, 0.0, world.ego.speed)
    assert repr(_state(world)) == repr(_state(twin))
    alone = Truck(10.0, 20.0, idm=IdmParams(20.0))     # a road user of its own keeps its own row
    alone.advance(0.05, 0.05, [alone, RoadUser("car", 40.0, 0.0, 10.0, 4.5, 1.8)])
    assert alone.s > 10.0 and alone.speed < 20.0


def test_pickled_and_copied_worlds_keep_their_buffers_bound() -> None:
    env = gym.make("sharedenv/Evasive-v1", arbitration="manual").unwrapped
    env.reset(seed=1)
    for _ in range(40):
        env.step(np.zeros(1, np.float32))
    for clone in (pickle.loads(pickle.dumps(env.world)), copy.deepcopy(env.world)):
        assert clone.users[0]._x is clone._x
        assert np.shares_memory(clone.perception, clone._out)
        clone.step(0.05, clone.ego.s + 1.0, 0.0, 25.0)
        ref = copy.deepcopy(env.world)
        ref.compiled = False
        ref.step(0.05, ref.ego.s + 1.0, 0.0, 25.0)
        assert repr(_state(clone)) == repr(_state(ref))


_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-40]))


@settings(max_examples=500, deadline=None)
@given(st.lists(_value, min_size=10, max_size=10), st.lists(st.floats(-2e3, 2e3), min_size=18, max_size=18))
def test_assembled_observation_is_the_clamped_float32_vector(head: list[float], slots: list[float]) -> None:
    """ob.assemble (compiled) = the ego part clamped element-wise in Python (NaN passes, -0.0 kept), then the
    slots, converted to float32 by numpy."""
    low, high = (b[:ob.N_EGO].astype(np.float64) for b in ob.observation_bounds())
    vehicles = np.array(slots)
    ours = ob.assemble(*head, vehicles, low, high)
    clamped = [lo if v < lo else (hi if v > hi else v) for v, lo, hi in zip(head, low.tolist(), high.tolist(),
                                                                             strict=True)]
    expected = np.array(clamped + slots, dtype=np.float32)
    assert ours.dtype == np.float32 and ours.shape == (ob.OBS_SIZE,)
    assert ours.tobytes() == expected.tobytes()


@pytest.mark.parametrize("env_id", ["sharedenv/Corrective-v1", "sharedenv/Evasive-v1"])
def test_parameter_rows_are_those_of_the_road_users(env_id: str) -> None:
    """World.reset fills the kernel's parameter rows from the scenario's row of each kind plus the episode's drawn
    values: they equal the rows read off the road user objects, episode after episode."""
    from sharedenv.world.world import _parameters

    env = gym.make(env_id, arbitration="manual").unwrapped
    for seed in range(30):
        env.reset(seed=seed)
        world = env.world
        expected = np.array([_parameters(u) for u in world.users]).reshape(len(world.users), -1)
        assert world._p.tobytes() == expected.tobytes(), seed
