"""SeededBox: the same draws as gymnasium's Box for the same seed, built lazily; pickles and copies as a Box."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

import sharedenv  # noqa: F401  (registers the ids)
from sharedenv.envs.spaces import SeededBox

BOUNDS = (np.array([-1.0, 0.0, -np.inf], np.float32), np.array([1.0, 5.0, np.inf], np.float32))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**63))
def test_a_seed_draws_what_box_draws(seed: int) -> None:
    lazy, box = SeededBox(*BOUNDS, dtype=np.float32), spaces.Box(*BOUNDS, dtype=np.float32)
    assert lazy.seed(seed) == box.seed(seed) == seed
    assert lazy._np_random is None                                       # nothing built yet
    for _ in range(3):
        assert lazy.sample().tobytes() == box.sample().tobytes()
    assert lazy.np_random.bit_generator.state == box.np_random.bit_generator.state


def test_seed_none_and_a_set_generator_behave_as_box() -> None:
    lazy = SeededBox(-1.0, 1.0, shape=(2,), dtype=np.float32)
    assert isinstance(lazy.seed(None), int) and lazy._np_random is not None   # random seed at once, as Box
    gen = np.random.default_rng(5)
    lazy.seed(3)
    lazy._np_random = gen                               # somebody sets a generator after seeding: it is kept
    assert lazy.np_random is gen
    with pytest.raises(gym.error.Error):
        lazy.seed(-1)


@pytest.mark.parametrize("how", ["pickle", "deepcopy", "copy"])
def test_copies_are_plain_boxes_with_the_seeded_generator(how: str) -> None:
    lazy, box = SeededBox(*BOUNDS, dtype=np.float32), spaces.Box(*BOUNDS, dtype=np.float32)
    lazy.seed(11)
    box.seed(11)
    blob = pickle.dumps(lazy)
    assert b"sharedenv" not in blob                    # a saved model needs gymnasium's class only
    twin = {"pickle": lambda: pickle.loads(blob), "deepcopy": lambda: copy.deepcopy(lazy),
            "copy": lambda: copy.copy(lazy)}[how]()
    assert type(twin) is spaces.Box and twin == box
    assert twin.sample().tobytes() == box.sample().tobytes()


def test_the_envs_spaces_are_seeded_by_reset() -> None:
    env = gym.make("sharedenv/Evasive-v1")
    env.reset(seed=4)
    a = env.action_space.sample(), env.observation_space.sample()
    env.reset(seed=4)
    b = env.action_space.sample(), env.observation_space.sample()
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True))
    ref = spaces.Box(env.action_space.low, env.action_space.high, dtype=np.float32)
    ref.seed(4)
    env.reset(seed=4)
    assert env.action_space.sample().tobytes() == ref.sample().tobytes()
