"""sharedenv: Gymnasium environments for haptic shared steering control (corrective and evasive maneuvers).

Importing the package registers ``sharedenv/Corrective-v0`` and ``sharedenv/Evasive-v0`` with Gymnasium
(entry-point strings: nothing heavy is imported until an env is made).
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
    for env_id, entry in (("sharedenv/Corrective-v0", "sharedenv.env:CorrectiveEnv"),
                          ("sharedenv/Evasive-v0", "sharedenv.env:EvasiveEnv")):
        if env_id not in registry:
            register(id=env_id, entry_point=entry, disable_env_checker=False)


_register()
