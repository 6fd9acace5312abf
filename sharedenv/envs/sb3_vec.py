"""The native vector env as a stable-baselines3 ``VecEnv`` (:class:`SB3VecEnv`; needs the ``rl`` extra).

Its own module because importing stable-baselines3 imports torch (≈ 1-2 s), which the Gymnasium vector env
(:mod:`sharedenv.envs.vector`) does not need.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

__all__ = ["SB3VecEnv", "ObservationHook"]

ObservationHook = Callable[[int, np.ndarray, bool], np.ndarray]
"""``hook(i, obs, reset)`` -> the observation env i's agent sees (``reset``: the first of an episode), e.g. a
reaction-time delay line and a scaling per env; applied by :class:`SB3VecEnv`."""

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv as _SB3VecEnv
except ImportError:  # stable-baselines3 is an optional extra
    _SB3VecEnv = object  # type: ignore[misc,assignment]


class SB3VecEnv(_SB3VecEnv):  # type: ignore[misc,valid-type]
    """A :class:`sharedenv.envs.vector.SharedControlVectorEnv` (``venv``, SAME_STEP autoreset) as a
    stable-baselines3 ``VecEnv``. This module does not import :mod:`sharedenv.envs.vector`, which offers this
    class lazily under its own name.

    ``infos[i]`` is env i's info; at an episode's end it also holds ``terminal_observation``,
    ``TimeLimit.truncated`` and ``episode`` = {"r": return, "l": length, "t": wall time since start [s]} as
    SB3's Monitor writes it. ``observation_hook`` (see :data:`ObservationHook`) maps each env's observation,
    e.g. to a delayed and scaled percept, with ``observation_space`` its space.
    """

    def __init__(self, venv: Any, observation_hook: ObservationHook | None = None,
                 observation_space: gym.spaces.Space[Any] | None = None) -> None:
        if _SB3VecEnv is object:
            raise ImportError("SB3VecEnv needs stable-baselines3 (pip install 'sharedenv[rl]')")
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError("SB3VecEnv: the vector env needs autoreset_mode SAME_STEP")
        self.venv = venv
        self._hook = observation_hook
        super().__init__(venv.num_envs, observation_space or venv.single_observation_space,
                         venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(venv.num_envs)
        self._lengths = np.zeros(venv.num_envs, dtype=np.int64)
        self._t0 = time.time()

    def _see(self, i: int, obs: np.ndarray, reset: bool) -> np.ndarray:
        return obs if self._hook is None else self._hook(i, obs, reset)

    def reset(self) -> np.ndarray:
        obs, infos = self.venv.reset(seed=list(self._seeds))
        self._reset_seeds()
        self._reset_options()
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self.reset_infos = [{k: infos[k][i] for k in infos if not k.startswith("_")} for i in range(self.num_envs)]
        return np.stack([self._see(i, obs[i], True) for i in range(self.num_envs)])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        results, resets, finals = self.venv._step_all(self._actions)
        obs, rewards, terms, truncs, infos = results
        self._returns += rewards
        self._lengths += 1
        seen = []
        for i in range(self.num_envs):
            final = finals[i]
            if final is not None:
                info = dict(final[1])
                info["terminal_observation"] = self._see(i, final[0], False)
                info["TimeLimit.truncated"] = bool(truncs[i] and not terms[i])
                info["episode"] = {"r": round(float(self._returns[i]), 6), "l": int(self._lengths[i]),
                                   "t": round(time.time() - self._t0, 6)}
                infos[i] = info
                self._returns[i] = 0.0
                self._lengths[i] = 0
            seen.append(self._see(i, obs[i], i in resets))
        return np.stack(seen), rewards.astype(np.float32), terms | truncs, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.venv.base_envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for i in self._get_indices(indices):
            setattr(self.venv.base_envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
                   ) -> list[Any]:
        return [getattr(self.venv.base_envs[i], method_name)(*method_args, **method_kwargs)
                for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
