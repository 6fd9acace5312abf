"""The shipped surrogates perform the manoeuvres: overtake attempts and aborts, evasions (seeded episodes)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import pytest

pytest.importorskip("stable_baselines3")

import sharedenv  # noqa: E402,F401
from sharedenv.config import ENV_IDS  # noqa: E402
from sharedenv.drivers import SurrogateDriver  # noqa: E402
from sharedenv.drivers.maneuvers import ManeuverStats, drive  # noqa: E402


def _episodes(name: str, seeds: range, scenario: dict[str, Any] | None = None) -> list[ManeuverStats]:
    driver = SurrogateDriver.load(name)
    use_case = driver.metadata["use_case"]
    env = gym.make(ENV_IDS[use_case], arbitration="manual", action_mode=driver.action_mode, scenario=scenario)

    def make(seed: int) -> SurrogateDriver:
        assert env.unwrapped.episode_spec.truck_enabled or use_case == "evasive"
        driver.reset(seed)
        return driver
    try:
        return drive(env, make, seeds, use_case)
    finally:
        env.close()


def test_corrective_surrogate_attempts_to_pass_a_slow_truck_when_the_oncoming_lane_is_clear() -> None:
    stats = _episodes("corrective-ppo", range(10), {"oncoming": {"count": 0}})
    attempted = sum(s.attempts > 0 for s in stats)
    assert attempted >= 5, stats
    assert sum(s.completed > 0 for s in stats) >= 1, stats        # and gets past the truck in some of them


def test_corrective_surrogate_aborts_when_an_oncoming_car_appears_in_the_fog() -> None:
    """In the shipped scenario (fog, oncoming cars timed against the overtake) some seeded episode has an
    attempt that ends behind the truck (the surrogate fell back in) without a crash."""
    stats = _episodes("corrective-ppo", range(20))
    assert any(s.aborted > 0 and not s.crashed for s in stats), stats


def test_evasive_surrogate_evades_the_invading_motorcycle_without_leaving_the_road() -> None:
    stats = _episodes("evasive-ppo", range(20))
    evaded = sum(bool(s.evaded) and not s.road_departure for s in stats)
    assert evaded >= 18, stats
