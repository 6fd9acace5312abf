"""Drivers: one interface (SB3's policy protocol + reset) for scripted, surrogate and human drivers.

- :mod:`sharedenv.drivers.base`: the :class:`Driver` protocol and :class:`BaseDriver`.
- :mod:`sharedenv.drivers.scripted`: :class:`ScriptedDriver` and its :class:`DriverParams`.
- :mod:`sharedenv.drivers.population`: :func:`sample_population`, :func:`load_population`
  (agents/populations).
- :mod:`sharedenv.drivers.human`: keyboard / joystick drivers, real-time pacing, session logs, ``sharedenv
  play`` (imports pygame lazily: not re-exported here).
"""

from __future__ import annotations

from sharedenv.drivers.base import ACTION_MODES, BaseDriver, Driver
from sharedenv.drivers.population import load_population, sample_population
from sharedenv.drivers.scripted import DriverParams, ScriptedDriver

__all__ = ["ACTION_MODES", "BaseDriver", "Driver", "DriverParams", "ScriptedDriver", "load_population",
           "sample_population"]
