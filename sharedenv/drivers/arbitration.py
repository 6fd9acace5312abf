"""The drivers of the learned-arbitration envs: a population (:func:`load_population`) as a driver source.

The registered ids ``sharedenv/CorrectiveArbitration-v0`` and ``sharedenv/EvasiveArbitration-v0`` are made by
:func:`make_arbitration_env`: the env (:class:`sharedenv.envs.arbitration_env.ArbitrationEnv`) with a
:class:`PopulationDrivers` source. Each episode's driver runs exactly as in a study (its own arm, the scenario's
overtake cue, its prior exposure; :func:`sharedenv.drivers.scripted.start_episode`), and its tactical events go
into the log for the KPIs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import USE_CASES
from sharedenv.drivers.population import SurrogateSpec, load_population, make_driver
from sharedenv.drivers.scripted import DriverParams, ScriptedDriver, driver_events, start_episode
from sharedenv.envs.arbitration_env import ArbitrationEnv
from sharedenv.envs.shared_control import SharedControlEnv
from sharedenv.episode_log import EpisodeLog
from sharedenv.validation import ConfigError

__all__ = ["PopulationDrivers", "make_arbitration_env", "make_corrective", "make_evasive", "TRAIN_POPULATION"]

TRAIN_POPULATION = "arbitration-train"
"""The population the shipped learned arbitrations were trained with (16 drivers sampled with another seed than
the default population's, so a study with the default population evaluates on drivers not seen in training)."""


class PopulationDrivers:
    """A driver population as the arbitration env's driver source.

    Args:
        population: a population name or TOML path (:func:`load_population`: scripted drivers and surrogates;
            a surrogate must act in the env's action mode), or a list of its entries.
        subset: indices of the drivers to use (None: all), e.g. to hold drivers out of training.
    """

    def __init__(self, population: str | Path | Sequence[DriverParams | SurrogateSpec] = TRAIN_POPULATION,
                 subset: Sequence[int] | None = None) -> None:
        drivers = (load_population(population) if isinstance(population, (str, Path)) else list(population))
        for i, d in enumerate(drivers):
            if not isinstance(d, (DriverParams, SurrogateSpec)):
                raise ConfigError(f"population {population!s}: driver[{i}] is a {type(d).__name__}; the "
                                  "arbitration env drives scripted drivers and surrogates (recorded sessions "
                                  "are scored, not driven)")
        if subset is not None:
            bad = [i for i in subset if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(drivers)]
            if bad or not subset:
                raise ConfigError(f"driver subset {list(subset)!r}: allowed distinct indices in 0..{len(drivers) - 1}")
            drivers = [drivers[i] for i in subset]
        self.params = tuple(drivers)
        self._surrogates: dict[str, Any] = {}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.params)

    def start(self, index: int, env: SharedControlEnv, seed: int, exposure: int) -> tuple[np.ndarray, Any]:
        spec = self.params[index]
        if isinstance(spec, DriverParams):
            return start_episode(env, spec, seed, exposure)
        assert isinstance(spec, SurrogateSpec)
        driver = self._surrogates.get(spec.sha256)       # a surrogate (loading is slow; reset restarts it)
        if driver is None:
            driver = self._surrogates[spec.sha256] = make_driver(spec, env.action_mode)
        obs, _ = env.reset(seed=seed)
        driver.reset(seed)
        return obs, driver

    def finish(self, driver: Any, log: EpisodeLog) -> None:
        if isinstance(driver, ScriptedDriver):
            log.meta["driver_events"] = driver_events(driver)
            log.meta["exposure"] = driver.exposure
        else:
            log.meta["driver_kind"] = "surrogate"


def make_arbitration_env(use_case: str = "corrective", population: str | Path | Sequence[DriverParams] =
                         TRAIN_POPULATION, subset: Sequence[int] | None = None, **kwargs: Any) -> ArbitrationEnv:
    """The learned-arbitration env of ``use_case`` with drivers from ``population`` (further keyword
    arguments: :class:`ArbitrationEnv`)."""
    if use_case not in USE_CASES:
        raise ValueError(f"use_case = {use_case!r}; allowed one of {USE_CASES}")
    return ArbitrationEnv(use_case, PopulationDrivers(population, subset), **kwargs)


def make_corrective(**kwargs: Any) -> ArbitrationEnv:
    """Entry point of ``sharedenv/CorrectiveArbitration-v0``."""
    return make_arbitration_env("corrective", **kwargs)


def make_evasive(**kwargs: Any) -> ArbitrationEnv:
    """Entry point of ``sharedenv/EvasiveArbitration-v0``."""
    return make_arbitration_env("evasive", **kwargs)
