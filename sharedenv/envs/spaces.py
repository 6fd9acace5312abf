"""The envs' Box spaces: seeded at every seeded reset, their generator built only when something samples them.
"""

from __future__ import annotations

import copyreg
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["SeededBox"]


class SeededBox(spaces.Box):
    """A :class:`gymnasium.spaces.Box` whose ``seed(int)`` defers building the generator to the first use of
    ``np_random`` (``sample``): the same draws as ``Box.seed`` with the same seed, without its ≈ 12 µs of
    ``SeedSequence`` and ``PCG64`` set-up at every ``reset(seed=...)`` of an env whose spaces are rarely sampled.

    It pickles and copies as a plain ``Box`` with its generator built, so a saved model (e.g. an SB3 zip that
    holds the env's action space) refers to gymnasium's class only.
    """

    _pending_seed: int | None = None

    def seed(self, seed: int | None = None) -> int | Any:
        """As ``Box.seed``: returns the seed; a non-negative ``int`` is kept and applied when first needed."""
        if type(seed) is int and seed >= 0:
            self._pending_seed = seed
            self._np_random = None  # type: ignore[assignment]
            return seed
        self._pending_seed = None
        return super().seed(seed)

    @property
    def np_random(self) -> np.random.Generator:
        """The generator, built now from the kept seed if there is one (as ``Box.seed`` would have built it)."""
        pending = self._pending_seed
        if pending is not None:
            self._pending_seed = None
            if self._np_random is None:          # nobody set a generator since
                super().seed(pending)
        return super().np_random

    def __reduce_ex__(self, protocol: Any) -> tuple[Any, ...]:
        _ = self.np_random                       # build the kept seed's generator first
        state = dict(self.__dict__)
        state.pop("_pending_seed", None)
        return copyreg._reconstructor, (spaces.Box, object, None), state  # type: ignore[attr-defined]
