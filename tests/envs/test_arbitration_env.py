"""The learned-arbitration envs: checkers, seeding of the driver draw, the hard limits in the loop, the reward."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sharedenv  # noqa: F401  (registers the ids)
from sharedenv.config import ARBITRATION_ENV_IDS
from sharedenv.control.arbitration.learned import FEATURES
from sharedenv.envs.arbitration_env import ArbitrationReward, load_reward
from sharedenv.validation import ConfigError

IDS = tuple(ARBITRATION_ENV_IDS.values())
SHORT = {"duration": 3.0}


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers(env_id):
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id, scenario=SHORT).unwrapped
    gym_check_env(env, skip_render_check=True)
    sb3_env_checker.check_env(gym.make(env_id, scenario=SHORT).unwrapped, warn=True)


@pytest.mark.parametrize("env_id", IDS)
def test_spaces_and_the_seeded_driver_draw(env_id):
    env = gym.make(env_id, scenario=SHORT)
    assert env.observation_space.shape == (len(FEATURES),)
    assert env.action_space.shape == ((1,) if "Corrective" in env_id else (2,))
    obs_a, info_a = env.reset(seed=5)
    obs_b, info_b = env.reset(seed=5)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert info_a == info_b
    drawn = {env.reset(seed=s)[1]["driver"] for s in range(12)}
    assert len(drawn) > 3                      # the population is sampled, not a fixed driver
    with pytest.raises(ValueError, match="unknown option"):
        env.reset(seed=0, options={"driver": 1})


def _rollout(env, seed, actions):
    env.reset(seed=seed)
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(np.asarray(a, dtype=np.float32))
        out.append((obs, r, info))
        if term or trunc:
            break
    return out


def test_episodes_are_reproducible_and_end_with_kpis():
    env = gym.make(IDS[1], scenario={"duration": 6.0})
    actions = np.random.default_rng(0).uniform(-1, 1, size=(200, 2))
    a, b = _rollout(env, 3, actions), _rollout(env, 3, actions)
    assert len(a) == len(b) == 120
    for (oa, ra, _), (ob, rb, _) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
    info = a[-1][2]
    assert {"counts", "events", "r", "l"} <= set(info["kpis"])
    assert info["kpis"]["r"] == pytest.approx(sum(r for _, r, _ in a))
    assert set(info["reward_terms"]) == {"ttc_margin", "deviation", "conflict", "effort", "authority", "events"}


_EVASIVE: list = []


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions=st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=3, max_size=20),
       seed=st.integers(0, 2**16))
def test_the_agent_never_commands_beyond_the_hard_limits(actions, seed):
    if not _EVASIVE:                                       # one env for every example (reset(seed) per example)
        _EVASIVE.append(gym.make(IDS[1], scenario={"duration": 2.0}).unwrapped)
    env = _EVASIVE[0]
    lim = env.limits
    env.reset(seed=seed)
    prev = 0.0
    for a in actions:
        _, _, term, trunc, info = env.step(np.asarray(a, dtype=np.float32))
        lam = info["authority"]
        assert 0.0 <= lam <= lim.authority_max
        assert abs(lam - prev) <= lim.authority_rate_max * lim.dt + 1e-9
        assert lim.ey_upper_min <= info["ey_upper"] <= lim.ey_upper_max
        prev = lam
        if term or trunc:
            break
    log = env.env.episode_log
    assert (log["authority"] <= lim.authority_max).all()
    assert (log["ey_upper_min"] >= lim.ey_upper_min - 1e-12).all()


def test_bad_actions_and_step_before_reset_raise():
    env = gym.make(IDS[0], scenario=SHORT).unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    for bad in (np.array([np.nan], np.float32), np.zeros(2, np.float32)):
        with pytest.raises(ValueError, match="finite number"):
            env.step(bad)


def test_reward_weights_are_data(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text("w_crash = 80.0\nw_authority = 0.0\n")
    assert load_reward(path) == ArbitrationReward(w_crash=80.0, w_authority=0.0)
    assert load_reward({"w_effort": 1.0}).w_effort == 1.0
    with pytest.raises(ConfigError, match="w_crash"):
        load_reward({"w_crash": -1.0})
    with pytest.raises(ConfigError, match="w_unknown"):
        load_reward({"w_unknown": 1.0})
    env = gym.make(IDS[0], scenario=SHORT, reward={"w_authority": 0.0, "w_effort": 0.0, "w_conflict": 0.0,
                                                    "w_ttc_margin": 0.0, "w_deviation": 0.0})
    env.reset(seed=1)
    _, r, _, _, info = env.step(np.ones(1, np.float32))
    assert r == 0.0 and info["authority"] == 5.0            # rate-limited first step: 0 → 5 N·m


def test_a_surrogate_population_drives_the_arbitration_env():
    pytest.importorskip("stable_baselines3")
    from sharedenv.drivers.arbitration import make_arbitration_env
    from sharedenv.drivers.population import load_population

    specs = load_population("surrogates-evasive")
    env = make_arbitration_env("evasive", "surrogates-evasive", action_mode=specs[0].action_mode, scenario=SHORT)
    _, info = env.reset(seed=0)
    assert info["driver"] in {spec.name for spec in specs}
    steps = _rollout(env, 0, np.zeros((100, 2)))
    assert len(steps) == 60 and "kpis" in steps[-1][2]
    assert env.env.episode_log.meta["driver_kind"] == "surrogate"
