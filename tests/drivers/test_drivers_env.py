"""Scripted drivers in the real envs (integration): lane keeping, overtaking, abort timing, evasion,
compliance.

Situations are built deterministically with scenario overrides (sharedenv.world.scenario.load_scenario).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.drivers import DriverParams, ScriptedDriver, load_population
from sharedenv.observation import vehicles
from sharedenv.world.scenario import load_scenario

CORRECTIVE = "sharedenv/Corrective-v1"
EVASIVE = "sharedenv/Evasive-v1"

# one oncoming car meeting the ego 8 s after the overtake cue, clear visibility: an overtake started at the cue
# (t = 10 s) meets it while the ego is beside the truck
UNSAFE = {"truck": {"speed": [19.4, 19.4], "gap": [80.0, 80.0]},
          "oncoming": {"count": 1, "speed": [25.0, 25.0], "first_meet": [8.0, 8.0], "early_share": 0.0,
                       "alongside_share": 0.0},
          "driver": {"visibility": [200.0, 200.0], "overtake_time": [10.0, 10.0]}}
CLEAR = {"oncoming": {"count": 0}, "driver": {"visibility": [200.0, 200.0]}}


def episode(env_id, scenario, driver: ScriptedDriver, arbitration="manual", seed=0, action_mode="angle"):
    """Run one episode; returns per-step arrays (e_y, authority, torque_driver, mode), first step an oncoming
    vehicle is in the observation, and the last info."""
    env = gym.make(env_id, arbitration=arbitration, action_mode=action_mode, scenario=scenario)
    obs, _ = env.reset(seed=seed)
    driver.reset(seed)
    rows, first_oncoming, k, done = [], None, 0, False
    while not done:
        if first_oncoming is None and any(r[0] > 0.5 and r[3] < -obs[3] - 1.0 for r in vehicles(obs)):
            first_oncoming = k
        action, _ = driver.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        rows.append((obs[0], info["authority"], info["torque_driver"], info["mode"]))
        done = terminated or truncated
        k += 1
    env.close()
    out = {name: np.array([r[i] for r in rows]) for i, name in enumerate(("e_y", "authority", "torque_driver"))}
    out["mode"] = [r[3] for r in rows]
    return out, first_oncoming, info


@pytest.mark.parametrize("scenario, action_mode", [("corrective", "angle"), ("corrective_curved", "angle"),
                                                   ("corrective_curved", "torque")])
def test_keeps_its_lane_on_straight_and_curved_roads(scenario, action_mode):
    driver = ScriptedDriver(action_mode=action_mode, overtake=False)
    run, _, info = episode(CORRECTIVE, load_scenario(scenario, overrides={"oncoming": {"count": 0}}), driver,
                           action_mode=action_mode)
    assert len(run["e_y"]) == 800  # full 40 s, no termination
    assert np.abs(run["e_y"]).max() < 0.3
    assert info["kpis"]["counts"]["off_road_any"] == 0


def test_overtakes_when_the_oncoming_lane_is_clear():
    driver = ScriptedDriver()
    run, _, info = episode(CORRECTIVE, load_scenario("corrective", overrides=CLEAR), driver)
    assert [name for _, name in driver.events] == ["overtake", "return"]
    assert run["e_y"].max() > 3.2
    assert abs(run["e_y"][-1]) < 0.2
    assert info["kpis"]["overtakes_completed"] == 1 and not info["kpis"]["crashed"]


@pytest.mark.parametrize("reaction_time", [0.8, 1.4])
def test_aborts_an_unsafe_overtake_after_its_reaction_time(reaction_time):
    params = DriverParams(reaction_time=reaction_time, overtake_delay=10.0)
    driver = ScriptedDriver(params)
    run, first_oncoming, info = episode(CORRECTIVE, load_scenario("corrective", overrides=UNSAFE), driver)
    ev = {}
    for k, name in driver.events:
        ev.setdefault(name, k)
    assert ev["overtake"] < ev["perceive_unsafe"]
    assert ev["perceive_unsafe"] == first_oncoming  # perceived as soon as it is within the visibility
    assert ev["abort"] - ev["perceive_unsafe"] == params.reaction_steps() == round(reaction_time / 0.05)
    ey = run["e_y"]
    assert ey[ev["abort"] + 50] < ey[ev["abort"]] - 2.0  # heading back to the right lane
    assert not info["kpis"]["crashed"]


def test_reaction_time_delays_the_abort_in_the_env():
    aborts = {}
    for rt in (0.7, 1.5):
        driver = ScriptedDriver(DriverParams(reaction_time=rt, overtake_delay=10.0))
        episode(CORRECTIVE, load_scenario("corrective", overrides=UNSAFE), driver)
        aborts[rt] = dict((name, k) for k, name in reversed(driver.events))["abort"]
    assert aborts[1.5] - aborts[0.7] == 16


def test_evades_a_lane_invasion_with_shared_control():
    params = DriverParams(reaction_time=1.0)
    driver = ScriptedDriver(params, overtake=False)
    run, _, info = episode(EVASIVE, "evasive", driver, arbitration="rules", seed=0)
    ev = dict((name, k) for k, name in reversed(driver.events))
    # an invasion is a surprise: reaction_time × surprise_factor (Green 2000)
    assert ev["evade"] - ev["perceive_invasion"] == round(params.reaction_time * params.surprise_factor / 0.05)
    assert run["e_y"].min() < -1.0  # moved right, away from the motorcycle
    assert not info["kpis"]["crashed"]


def test_compliant_driver_yields_to_the_automation_more_than_a_resistant_one():
    # the same evasive event; a late driver (3 s) so the automation's evasion comes first
    result = {}
    for c in (0.0, 1.0):
        driver = ScriptedDriver(DriverParams(compliance=c, reaction_time=3.0), overtake=False)
        run, _, _ = episode(EVASIVE, "evasive", driver, arbitration="rules", seed=1)
        start = run["mode"].index("evade")
        own = dict((name, k) for k, name in driver.events)["evade"]
        window = slice(start, own)  # automation evading, the driver not yet
        result[c] = (np.abs(run["torque_driver"][window]).mean(), run["e_y"][window].min())
    (effort_r, ey_r), (effort_c, ey_c) = result[0.0], result[1.0]
    assert effort_c < 0.8 * effort_r  # less torque against the automation
    assert ey_c < ey_r - 0.05  # and pushed further right by it


def test_every_default_driver_keeps_its_lane_on_the_curved_road():
    scenario = load_scenario("corrective_curved", overrides={"oncoming": {"count": 0}})
    for params in load_population("default"):
        run, _, _ = episode(CORRECTIVE, scenario, ScriptedDriver(params, overtake=False))
        assert len(run["e_y"]) == 800 and np.abs(run["e_y"]).max() < 0.4, params.name


def test_driver_and_env_together_are_deterministic():
    def digest():
        env = gym.make(CORRECTIVE, arbitration="fuzzy", action_mode="angle",
                       scenario={"duration": 12.0, "driver": {"overtake_time": [3.0, 3.0]}})
        obs, _ = env.reset(seed=5)
        driver = ScriptedDriver(DriverParams(noise_std=0.01))
        driver.reset(5)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(driver.predict(obs)[0])
            done = terminated or truncated
        env.close()
        return env.unwrapped.episode_log.digest(), list(driver.events)

    assert digest() == digest()
