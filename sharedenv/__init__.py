"""sharedenv: Gymnasium environments for haptic shared steering control (corrective and evasive maneuvers).

Importing the package registers ``sharedenv/Corrective-v1`` and ``sharedenv/Evasive-v1`` (and the learned-arbitration
envs ``sharedenv/CorrectiveArbitration-v0``, ``sharedenv/EvasiveArbitration-v0``) with Gymnasium (entry-point
strings: nothing heavy is imported until an env is made).
"""

from __future__ import annotations

from sharedenv.config import VehicleParams

__version__ = "0.1.0"
__all__ = ["VehicleParams", "__version__"]


def _register() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # the physics layers work without gymnasium
        return
    from sharedenv.config import ARBITRATION_ENV_IDS, ENV_IDS

    for use_case, env_id in ENV_IDS.items():
        entry = f"sharedenv.envs.shared_control:{use_case.capitalize()}Env"
        if env_id not in registry:
            register(id=env_id, entry_point=entry, disable_env_checker=False)
    for use_case, env_id in ARBITRATION_ENV_IDS.items():      # the agent is the tactical level
        if env_id not in registry:
            register(id=env_id, entry_point=f"sharedenv.drivers.arbitration:make_{use_case}",
                     disable_env_checker=False)


_register()
