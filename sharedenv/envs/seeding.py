"""A seeded reset's generator without numpy's seeding machinery: :func:`np_random` returns what
``gymnasium.utils.seeding.np_random(seed)`` returns (a ``Generator`` over ``PCG64(SeedSequence(seed))``, and the
seed), the same draws bit for bit, in ≈ 3.5 µs instead of ≈ 13-17 µs (≈ 35 µs inside an env's reset, where
``SeedSequence``'s numpy temporaries, its ``errstate`` context and its Python-level cycling run with cold caches).

How: ``PCG64`` accepts any :class:`numpy.random.bit_generator.ISeedSequence` (numpy's documented interface for
custom seed sequences) and seeds itself from its ``generate_state(4, uint64)``. :class:`_SeedWords` is such a
sequence whose four words are computed by :func:`_pcg64_seed_words`, a compiled port of ``SeedSequence``'s
entropy pool and ``generate_state`` (O'Neill's seed_seq hash, as numpy's ``bit_generator.pyx`` implements it;
numpy keeps it fixed, as its stream compatibility promise requires). Everything else a ``SeedSequence`` offers
(``entropy``, ``spawn``, ``pool``, other ``generate_state`` calls, pickling) is answered by the real
``SeedSequence(seed)``, built when first asked for; a pickled or copied generator holds the real one.

Seeds 0 ≤ seed < 2**64 take this path; any other value goes to Gymnasium's own function (and its errors).
The envs' ``reset`` seeds through :func:`seed_env`.
``tests/envs/test_seeding.py`` checks the words against ``SeedSequence`` over the whole range and the draws of
the generators against Gymnasium's.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from gymnasium.utils import seeding
from numpy.random.bit_generator import ISpawnableSeedSequence

__all__ = ["np_random", "seed_env"]

_FAST_LIMIT = 1 << 64
"""Seeds below this fill at most two 32-bit entropy words, the compiled hash's domain."""

# SeedSequence's constants (numpy/random/bit_generator.pyx; O'Neill's seed_seq_fe)
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_MULT_L, _MIX_MULT_R = 0xCA01F9DD, 0x4973F715
_MASK32 = 0xFFFFFFFF
_POOL_SIZE = 4
"""SeedSequence's default pool size [32-bit words]."""


@numba.njit(cache=True, nogil=True)
def _pcg64_seed_words(lo: int, hi: int, n_entropy: int, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``SeedSequence(seed).generate_state(8, uint32)`` into ``out``: the entropy words ``lo`` (and ``hi`` when
    ``n_entropy`` is 2) hashed into the 4-word pool (``mix_entropy``), then 8 output words.

    Products are taken in int64 and masked to 32 bits: their low 32 bits are those of the unsigned product.
    """
    mask = _MASK32
    pool = np.empty(_POOL_SIZE, np.int64)
    h = _INIT_A
    for i in range(_POOL_SIZE):                  # hashmix of the entropy, then of zeros up to the pool size
        v = lo if i == 0 else (hi if (i == 1 and n_entropy == 2) else 0)
        v ^= h
        h = (h * _MULT_A) & mask
        v = (v * h) & mask
        v ^= v >> 16
        pool[i] = v
    for i_src in range(_POOL_SIZE):              # every word mixed into every other one
        for i_dst in range(_POOL_SIZE):
            if i_src != i_dst:
                v = pool[i_src] ^ h
                h = (h * _MULT_A) & mask
                v = (v * h) & mask
                v ^= v >> 16
                r = ((_MIX_MULT_L * pool[i_dst]) - (_MIX_MULT_R * v)) & mask
                r ^= r >> 16
                pool[i_dst] = r
    h = _INIT_B
    for i in range(out.shape[0]):                # generate_state: the pool cycled through hash B
        v = pool[i % _POOL_SIZE] ^ h
        h = (h * _MULT_B) & mask
        v = (v * h) & mask
        v ^= v >> 16
        out[i] = v


class _SeedWords(ISpawnableSeedSequence):
    """The seed sequence of ``SeedSequence(seed)`` (0 ≤ seed < 2**64) whose ``generate_state(4, uint64)`` is
    compiled; every other use goes to the real ``SeedSequence(seed)``, built once when first needed."""

    __slots__ = ("_seed", "_real")

    def __init__(self, seed: int) -> None:
        self._seed = seed
        self._real: np.random.SeedSequence | None = None

    def _sequence(self) -> np.random.SeedSequence:
        real = self._real
        if real is None:
            real = self._real = np.random.SeedSequence(self._seed)
        return real

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        """As ``SeedSequence.generate_state``; the compiled hash for PCG64's request (4 uint64 words)."""
        if n_words == 4 and dtype is np.uint64 and self._real is None:
            words = np.empty(8, np.uint32)
            seed = self._seed
            _pcg64_seed_words(seed & _MASK32, seed >> 32, 2 if seed > _MASK32 else 1, words)
            return words.astype("<u4", copy=False).view("<u8").astype(np.uint64, copy=False)
        return self._sequence().generate_state(n_words, dtype)

    def spawn(self, n_children: int) -> list[Any]:
        """As ``SeedSequence.spawn``: the real sequence's ``SeedSequence`` children (it counts them)."""
        return self._sequence().spawn(n_children)

    @property
    def entropy(self) -> int:
        """The seed, as ``SeedSequence(seed).entropy``."""
        return self._seed

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in _SeedWords.__slots__:
            raise AttributeError(name)
        return getattr(self._sequence(), name)     # pool, spawn_key, pool_size, n_children_spawned, state

    def __reduce__(self) -> Any:
        return self._sequence().__reduce__()       # pickled and copied as the real SeedSequence

    def __repr__(self) -> str:
        return repr(self._sequence())


def np_random(seed: int | None = None) -> tuple[np.random.Generator, Any]:
    """``gymnasium.utils.seeding.np_random(seed)``: the same generator state and the same returned seed."""
    if type(seed) is int and 0 <= seed < _FAST_LIMIT:
        return np.random.Generator(np.random.PCG64(_SeedWords(seed))), seed
    return seeding.np_random(seed)


def seed_env(env: Any, seed: int | None) -> None:
    """What ``gymnasium.Env.reset(seed=seed)`` does to ``env``'s generator, with :func:`np_random`: a seed sets
    ``env.np_random`` (a new generator) and ``env.np_random_seed``; None keeps both."""
    if seed is not None:
        env._np_random, env._np_random_seed = np_random(seed)
