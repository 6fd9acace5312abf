"""sharedenv: Gymnasium environments for haptic shared steering control (corrective and evasive maneuvers).

Importing the package registers ``sharedenv/Corrective-v1`` and ``sharedenv/Evasive-v1`` with Gymnasium
(entry-point strings: nothing heavy is imported until an env is made). Without an explicit import,
``gymnasium.make("sharedenv:sharedenv/Corrective-v1")`` imports it (Gymnasium >= 1.0 has no plugin entry
points). Each id declares ``max_episode_steps`` = the default scenario's duration / control period (800 and
400 steps of 50 ms), the step at which the env truncates itself, so ``TimeLimit`` ends the episode on the
same step. It also registers the learned-arbitration envs ``sharedenv/CorrectiveArbitration-v0`` and
``sharedenv/EvasiveArbitration-v0`` (the agent is the tactical level; the same step limits).
"""

from __future__ import annotations

from typing import Any

from sharedenv.config import VehicleParams

__version__ = "0.1.0"
__all__ = ["VehicleParams", "__version__", "make_vec"]


def make_vec(env_id: str, num_envs: int, **kwargs: Any) -> Any:
    """``num_envs`` envs of ``env_id`` stepped in batches in one process: the native
    :class:`gymnasium.vector.VectorEnv` of :mod:`sharedenv.envs.vector` (``autoreset_mode`` and the env's
    constructor arguments as keywords), through the ids' registered vector entry point
    (``gymnasium.make_vec(env_id, num_envs)`` makes the same)."""
    import gymnasium as gym

    from sharedenv.config import ENV_IDS

    if env_id not in ENV_IDS.values():
        raise ValueError(f"make_vec: env id {env_id!r}; allowed one of {sorted(ENV_IDS.values())}")
    return gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point", **kwargs)


def declared_episode_steps(use_case: str) -> int:
    """Env steps of the use case's default scenario: ceil(duration / control_dt) (its truncation step)."""
    import math
    import tomllib
    from importlib import resources

    from sharedenv.config import RateParams

    text = (resources.files("sharedenv") / "_data" / "scenarios" / f"{use_case}.toml").read_text(encoding="utf-8")
    return math.ceil(tomllib.loads(text)["duration"] / RateParams().control_dt - 1e-9)


def _register() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # the physics layers work without gymnasium
        return
    from sharedenv.config import ARBITRATION_ENV_IDS, ENV_IDS

    for use_case, env_id in ENV_IDS.items():
        entry = f"sharedenv.envs.shared_control:{use_case.capitalize()}Env"
        if env_id not in registry:
            register(id=env_id, entry_point=entry, disable_env_checker=False,
                     max_episode_steps=declared_episode_steps(use_case),
                     vector_entry_point=f"sharedenv.envs.vector:{use_case}_vector_entry_point")
    for use_case, env_id in ARBITRATION_ENV_IDS.items():      # the agent is the tactical level
        if env_id not in registry:
            register(id=env_id, entry_point=f"sharedenv.drivers.arbitration:make_{use_case}",
                     disable_env_checker=False,
                     max_episode_steps=declared_episode_steps(use_case))


_register()
