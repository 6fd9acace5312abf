"""sharedenv.envs.seeding: the compiled seed words and the generator equal numpy's SeedSequence and Gymnasium's
seeding bit for bit."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from hypothesis import given, settings
from hypothesis import strategies as st

import sharedenv  # noqa: F401
from sharedenv.config import ARBITRATION_ENV_IDS
from sharedenv.envs.seeding import _SeedWords, np_random
from sharedenv.world.sampling import sample_episode

EDGES = [0, 1, 2, 255, 2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**32 + 1, 2**63 - 1, 2**63, 2**64 - 1]


def _same_generator(seed: int) -> None:
    fast, fast_seed = np_random(seed)
    ref, ref_seed = seeding.np_random(seed)
    assert fast_seed == ref_seed == seed
    assert type(fast) is type(ref) and type(fast.bit_generator) is type(ref.bit_generator)
    assert fast.bit_generator.state == ref.bit_generator.state
    assert np.array_equal(fast.random(7), ref.random(7))
    assert np.array_equal(fast.integers(0, 2**62, 5), ref.integers(0, 2**62, 5))


@pytest.mark.parametrize("seed", EDGES)
def test_edge_seeds(seed: int) -> None:
    words = _SeedWords(seed).generate_state(4, np.uint64)
    ref = np.random.SeedSequence(seed).generate_state(4, np.uint64)
    assert words.dtype == ref.dtype == np.uint64 and words.tolist() == ref.tolist()
    _same_generator(seed)


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=0, max_value=2**64 - 1))
def test_any_seed_gives_gymnasiums_generator(seed: int) -> None:
    _same_generator(seed)


def test_many_consecutive_seeds() -> None:
    """The seeds a study uses (0, 1, 2, ... and an offset block): every one's words equal numpy's."""
    for seed in [*range(2000), *range(10_000, 10_500), *range(2**32 - 300, 2**32 + 300)]:
        assert _SeedWords(seed).generate_state(4, np.uint64).tolist() == \
            np.random.SeedSequence(seed).generate_state(4, np.uint64).tolist(), seed


@pytest.mark.parametrize("seed", [2**64, 2**70 + 3, None])
def test_other_seeds_take_gymnasiums_path(seed: int | None) -> None:
    gen, out = np_random(seed)
    assert isinstance(gen.bit_generator.seed_seq, np.random.SeedSequence)
    if seed is not None:
        assert out == seed and gen.bit_generator.state == seeding.np_random(seed)[0].bit_generator.state


@pytest.mark.parametrize("seed", [-1, np.int64(3), 1.0, "3"])
def test_bad_seeds_raise_gymnasiums_error(seed: object) -> None:
    with pytest.raises(gym.error.Error) as ours:
        np_random(seed)  # type: ignore[arg-type]
    with pytest.raises(gym.error.Error) as theirs:
        seeding.np_random(seed)  # type: ignore[arg-type]
    assert str(ours.value) == str(theirs.value)


def test_the_seed_sequence_answers_as_numpys() -> None:
    gen = np_random(12345)[0]
    ours, ref = gen.bit_generator.seed_seq, np.random.SeedSequence(12345)
    assert ours.entropy == ref.entropy == 12345
    assert ours.pool.tolist() == ref.pool.tolist() and ours.spawn_key == ref.spawn_key
    assert ours.generate_state(8).tolist() == ref.generate_state(8).tolist()
    assert ours.generate_state(4, np.uint64).tolist() == ref.generate_state(4, np.uint64).tolist()
    assert repr(ours) == repr(ref)
    # spawning counts children as numpy's does, and the children's draws are the same
    ref_gen = seeding.np_random(12345)[0]
    for _ in range(2):
        assert [g.random() for g in gen.spawn(3)] == [g.random() for g in ref_gen.spawn(3)]
    assert ours.n_children_spawned == ref_gen.bit_generator.seed_seq.n_children_spawned == 6


def test_pickled_and_copied_generators_hold_a_real_seed_sequence() -> None:
    gen = np_random(99)[0]
    gen.random(3)
    for twin in (pickle.loads(pickle.dumps(gen)), copy.deepcopy(gen)):
        assert type(twin.bit_generator.seed_seq) is np.random.SeedSequence
        assert twin.bit_generator.seed_seq.entropy == 99
        assert twin.bit_generator.state == gen.bit_generator.state
        assert twin.random() == copy.deepcopy(gen).random()


@pytest.mark.parametrize("env_id", ["sharedenv/Corrective-v1", "sharedenv/Evasive-v1"])
def test_env_reset_seeds_as_gymnasium(env_id: str) -> None:
    """After reset(seed=s) the env's generator continues exactly as Gymnasium's np_random(s) after the
    episode's draws, its np_random_seed is s, and every reset builds a new generator."""
    env = gym.make(env_id, arbitration="manual")
    seen = []
    for seed in (0, 7, 2**40 + 5):
        env.reset(seed=seed)
        base = env.unwrapped
        assert base.np_random_seed == seed
        seen.append(base.np_random)
        ref = seeding.np_random(seed)[0]
        sample_episode(base.scenario_config, ref, ego_length=base.plant_config.vehicle.length)
        assert base.np_random.bit_generator.state == ref.bit_generator.state
    assert len({id(g) for g in seen}) == 3
    env.close()


def test_the_arbitration_env_seeds_as_gymnasium() -> None:
    """The arbitration env's reset draws (driver, exposure, inner seed) from Gymnasium's generator of the seed."""
    env = gym.make(ARBITRATION_ENV_IDS["corrective"])
    for seed in (0, 3, 2**33):
        _, info = env.reset(seed=seed)
        ref = seeding.np_random(seed)[0]
        index, exposure = int(ref.integers(len(env.unwrapped.drivers.names))), int(ref.integers(
            env.unwrapped.max_exposure + 1))
        assert (info["driver"], info["exposure"], info["inner_seed"]) == (
            env.unwrapped.drivers.names[index], exposure, int(ref.integers(2**31 - 1)))
        assert env.unwrapped.np_random_seed == seed
    env.close()
