"""The native vector env: N sharedenv envs stepped together in one process (``sharedenv.make_vec``).

:class:`SharedControlVectorEnv` is a :class:`gymnasium.vector.VectorEnv` (a :class:`gymnasium.vector.SyncVectorEnv`
whose ``step`` is batched). One ``step`` runs every env's tactical level (the arbitration) and world in Python,
but the operational level and the plant of all N envs in one call each: the N NMPC solves in ONE C call
(:func:`sharedenv.control.nmpc.solver.solve_many`, the compiled backend) and the N 1 kHz loops in ONE numba call
(:class:`sharedenv.physics.steering.ExecutionLoopBatch`). Both run per env exactly the code of a single env, so
the results are those of N single envs bit for bit (observations, rewards, terminations, truncations, infos and
episode logs; tested against gymnasium's SyncVectorEnv of the same envs).

Autoreset follows :class:`gymnasium.vector.AutoresetMode` (gymnasium >= 1.0): ``NEXT_STEP`` (default: the step
after an episode ended resets that env, reward 0, not terminated), ``SAME_STEP`` (the env is reset in the step
that ended it; ``infos["final_obs"]`` / ``infos["final_info"]`` hold the last observation and info) or
``DISABLED`` (reset with ``reset(options={"reset_mask": ...})``). A registered ``max_episode_steps`` truncates as
gymnasium's TimeLimit would.

:class:`sharedenv.envs.sb3_vec.SB3VecEnv` (also importable from here) adapts it to stable-baselines3's ``VecEnv``
(auto-reset in the same step, ``infos[i]["terminal_observation"]``, ``"TimeLimit.truncated"`` and Monitor's
``infos[i]["episode"]``); this module imports neither stable-baselines3 nor torch.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from sharedenv.config import ENV_IDS
from sharedenv.control.nmpc.solver import solve_many
from sharedenv.envs.shared_control import CorrectiveEnv, EvasiveEnv, SharedControlEnv
from sharedenv.physics.steering import ExecutionLoopBatch

__all__ = ["SharedControlVectorEnv", "make_vec"]

_ENV_CLASSES: dict[str, type[SharedControlEnv]] = {ENV_IDS["corrective"]: CorrectiveEnv,
                                                   ENV_IDS["evasive"]: EvasiveEnv}


class SharedControlVectorEnv(SyncVectorEnv):
    """``num_envs`` envs of one id with the same constructor arguments, stepped in batches (module docstring).

    Args:
        env_id: ``sharedenv/Corrective-v1`` or ``sharedenv/Evasive-v1``.
        num_envs: number of envs (≥ 1).
        autoreset_mode: :class:`gymnasium.vector.AutoresetMode` or its value.
        copy: return copies of the batched observations (as SyncVectorEnv).
        max_episode_steps: truncate an episode after this many steps, as gymnasium's TimeLimit (default: the
            registered spec's; None there: the scenario's duration alone ends episodes).
        **kwargs: the env's constructor arguments (``arbitration``, ``action_mode``, ``scenario``, ...).
    """

    def __init__(self, env_id: str, num_envs: int, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 copy: bool = True, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        if env_id not in _ENV_CLASSES:
            raise ValueError(f"make_vec: env id {env_id!r}; allowed one of {sorted(_ENV_CLASSES)}")
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"make_vec: num_envs = {num_envs!r}; expected an integer >= 1")
        if kwargs.get("render_mode") == "human":
            raise ValueError("make_vec: render_mode='human' opens one window per env; use 'rgb_array' or None")
        cls = _ENV_CLASSES[env_id]
        super().__init__([lambda: cls(**kwargs) for _ in range(num_envs)], copy=copy,
                         autoreset_mode=autoreset_mode)
        self.env_id = env_id
        self.base_envs: list[SharedControlEnv] = self.envs  # type: ignore[assignment]
        self._plants = ExecutionLoopBatch([env.plant for env in self.base_envs])
        self._max_steps = max_episode_steps if max_episode_steps is not None else gym.spec(env_id).max_episode_steps
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        shape = self.single_action_space.shape
        assert shape is not None
        self._dim = int(np.prod(shape))
        self._obs_list: list[Any] = self._env_obs
        self._all_true = np.ones(num_envs, dtype=np.bool_)

    # -------------------------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        mask = options.get("reset_mask") if options else None
        obs, infos = super().reset(seed=seed, options=options)
        for i in range(self.num_envs):
            if mask is None or mask[i]:
                self._rebind(i)
        return obs, infos

    def _rebind(self, i: int) -> None:
        """After env i's reset (which may rebuild its plant for a new driver arm)."""
        self._elapsed[i] = 0
        self._plants.bind(i, self.base_envs[i].plant)

    # -------------------------------------------------------------------------------------------- step
    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of every env (autoreset per ``autoreset_mode``); the batched results and infos."""
        results, _, finals = self._step_all(actions)
        stacked = self._stack_infos(results[4]) if all(f is None for f in finals) else None
        if stacked is not None:
            return results[0], results[1], results[2], results[3], stacked
        infos: dict[str, Any] = {}
        for i, (info, final) in enumerate(zip(results[4], finals, strict=True)):
            if final is not None:
                infos = self._add_info(infos, {"final_obs": final[0], "final_info": final[1]}, i)
            infos = self._add_info(infos, info, i)
        return results[0], results[1], results[2], results[3], infos

    def _stack_infos(self, dicts: list[dict[str, Any]]) -> dict[str, Any] | None:
        """The batched infos of gymnasium's ``_add_info`` applied to every env in turn (same dtypes and masks),
        built column by column when all envs report the same keys in the same order; None otherwise (then
        ``_add_info`` does it)."""
        keys = tuple(dicts[0])
        if any(tuple(d) != keys for d in dicts):
            return None
        ones = self._all_true
        out: dict[str, Any] = {}
        for key, values in zip(keys, zip(*[d.values() for d in dicts], strict=True), strict=True):
            value = values[0]
            kind = type(value)
            if kind is float or kind is int or kind is bool or issubclass(kind, np.number):
                arr: Any = np.array(values, dtype=kind)
            elif kind is dict:
                arr = self._stack_infos(list(values))
                if arr is None:
                    return None
            elif kind is np.ndarray:
                arr = np.array(values, dtype=value.dtype)
            else:
                arr = np.empty(self.num_envs, dtype=object)      # filled with None
                if all(type(v) is str for v in values):
                    arr[:] = values
                else:
                    for i, v in enumerate(values):
                        arr[i] = v
            out[key] = arr
            out[f"_{key}"] = ones.copy()
        return out

    def _step_all(self, actions: Any) -> tuple[tuple[Any, ...], list[int], list[tuple[Any, Any] | None]]:
        """(obs, rewards, terminations, truncations, per-env infos), the envs reset, and per env the
        (final observation, final info) of an episode that ended in this step under SAME_STEP (else None)."""
        n = self.num_envs
        acts = np.asarray(actions)
        if acts.shape != (n, self._dim) and not (self._dim == 1 and acts.shape == (n,)):
            raise ValueError(f"actions: expected shape ({n}, {self._dim}), got {acts.shape}")
        acts = acts.reshape(n, self._dim)
        if acts.dtype.kind not in "fiu" or not np.isfinite(acts).all():
            raise ValueError(f"actions: expected finite numbers in [-1, 1], got {actions!r}")
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset_envs.any():
            raise gym.error.ResetNeeded(f"envs {np.flatnonzero(self._autoreset_envs).tolist()} ended: reset them "
                                        "with reset(options={'reset_mask': ...}) (autoreset_mode DISABLED)")
        envs = self.base_envs
        infos: list[dict[str, Any]] = [{}] * n
        finals: list[tuple[Any, Any] | None] = [None] * n
        resets: list[int] = []
        stepping: list[int] = []
        for i in range(n):
            if mode == AutoresetMode.NEXT_STEP and self._autoreset_envs[i]:
                self._obs_list[i], infos[i] = envs[i].reset()
                self._rebind(i)
                self._rewards[i] = 0.0
                self._terminations[i] = False
                self._truncations[i] = False
                resets.append(i)
            else:
                stepping.append(i)
        begins = {i: envs[i]._step_begin(acts[i]) for i in stepping}
        solving = [i for i in stepping if begins[i][-1] is not None]
        sols = dict(zip(solving, solve_many([envs[i].nmpc for i in solving], [begins[i][-1] for i in solving]),
                        strict=True))
        ops = {i: envs[i]._operational(begins[i], sols.get(i)) for i in stepping}
        if stepping:
            rows = np.array(stepping, dtype=np.int64)
            inputs = np.array([envs[i]._plant_inputs(begins[i], ops[i]) for i in stepping], dtype=np.float64)
            outs = self._plants.advance(rows, inputs).tolist()
        for k, i in enumerate(stepping):
            obs, reward, term, trunc, info = envs[i]._step_end(begins[i], ops[i], tuple(outs[k]))
            self._elapsed[i] += 1
            if self._max_steps is not None and self._elapsed[i] >= self._max_steps:
                trunc = True
            self._obs_list[i], self._rewards[i], self._terminations[i], self._truncations[i] = obs, reward, term, trunc
            infos[i] = info
            if mode == AutoresetMode.SAME_STEP and (term or trunc):
                finals[i] = (obs, info)
                self._obs_list[i], infos[i] = envs[i].reset()
                self._rebind(i)
                resets.append(i)
        self._observations = np.stack(self._obs_list, out=self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        obs_out = self._observations.copy() if self.copy else self._observations
        results = (obs_out, self._rewards.copy(), self._terminations.copy(), self._truncations.copy(), infos)
        return results, resets, finals


def make_vec(env_id: str, num_envs: int, *, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
             **kwargs: Any) -> SharedControlVectorEnv:
    """``num_envs`` envs of ``env_id`` stepped in batches in this process (:class:`SharedControlVectorEnv`)."""
    return SharedControlVectorEnv(env_id, num_envs, autoreset_mode=autoreset_mode, **kwargs)


def corrective_vector_entry_point(num_envs: int, **kwargs: Any) -> SharedControlVectorEnv:
    """Gymnasium's ``vector_entry_point`` of ``sharedenv/Corrective-v1`` (``gym.make_vec``)."""
    return SharedControlVectorEnv(ENV_IDS["corrective"], num_envs, **kwargs)


def evasive_vector_entry_point(num_envs: int, **kwargs: Any) -> SharedControlVectorEnv:
    """Gymnasium's ``vector_entry_point`` of ``sharedenv/Evasive-v1`` (``gym.make_vec``)."""
    return SharedControlVectorEnv(ENV_IDS["evasive"], num_envs, **kwargs)


def __getattr__(name: str) -> Any:
    """``SB3VecEnv`` and ``ObservationHook`` live in :mod:`sharedenv.envs.sb3_vec` (importing it imports
    stable-baselines3 and torch, which a Gymnasium user of the vector env does not need); they are still found
    here, on first use."""
    if name in ("SB3VecEnv", "ObservationHook"):
        from sharedenv.envs import sb3_vec

        return getattr(sb3_vec, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
