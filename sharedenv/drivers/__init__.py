"""Drivers: one interface (SB3's policy protocol + reset) for scripted, surrogate and human drivers.

- :mod:`sharedenv.drivers.base`: the :class:`Driver` protocol and :class:`BaseDriver`.
- :mod:`sharedenv.drivers.scripted`: :class:`ScriptedDriver` and its :class:`DriverParams`.
- :mod:`sharedenv.drivers.surrogate`: :class:`SurrogateDriver` (trained RL policies, loaded without
  unpickling).
- :mod:`sharedenv.drivers.population`: one TOML format for every driver kind (agents/populations):
  :func:`load_population`, :func:`make_driver`, :func:`sample_population`.
- :mod:`sharedenv.drivers.imitation`, :mod:`sharedenv.drivers.train`: training surrogates (``sharedenv
  train``; import stable-baselines3 lazily: not re-exported here).
- :mod:`sharedenv.drivers.human`: keyboard / joystick drivers, real-time pacing, session logs, ``sharedenv
  play`` (imports pygame lazily: not re-exported here).
"""

from __future__ import annotations

from sharedenv.drivers.base import ACTION_MODES, BaseDriver, Driver
from sharedenv.drivers.population import (
    DriverSpec,
    RecordedSpec,
    SurrogateSpec,
    load_population,
    make_driver,
    sample_population,
)
from sharedenv.drivers.scripted import DriverParams, ScriptedDriver
from sharedenv.drivers.surrogate import SurrogateDriver

__all__ = ["ACTION_MODES", "BaseDriver", "Driver", "DriverParams", "DriverSpec", "RecordedSpec", "ScriptedDriver",
           "SurrogateDriver", "SurrogateSpec", "load_population", "make_driver", "sample_population"]
