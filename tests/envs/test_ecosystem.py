"""Standard Gymnasium and stable-baselines3 tools over natural episode ends: the env's KPIs survive.

The env writes its KPIs into ``info["kpis"]`` at the last step; ``info["episode"]`` belongs to the wrappers
(RecordEpisodeStatistics, SB3's Monitor; RecordVideo is in ``tests/envs/test_env.py``). Short scenarios
(``duration`` 1 s = 20 steps of 50 ms) end by the env's own truncation, the natural end of every episode that
does not crash.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sharedenv
from sharedenv.config import ENV_IDS, RateParams
from sharedenv.world.scenario import load_scenario

SHORT = {"duration": 1.0}
STEPS = 20                                   # 1.0 s / 50 ms
KPI_KEYS = {"r", "l", "crashed", "road_departure", "duration"}


def _zero(space: gym.Space) -> np.ndarray:
    return np.zeros(space.shape, dtype=np.float32)


def _run_episode(env: gym.Env, seed: int) -> tuple[list[float], dict, bool, bool]:
    env.reset(seed=seed)
    rewards = []
    while True:
        _, r, term, trunc, info = env.step(_zero(env.action_space))
        rewards.append(float(r))
        if term or trunc:
            return rewards, info, term, trunc


def _check_kpis(kpis: dict, length: int, rewards: list[float]) -> None:
    assert KPI_KEYS <= set(kpis)
    assert kpis["l"] == length and kpis["r"] == pytest.approx(sum(rewards), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("use_case", ["corrective", "evasive"])
def test_declared_max_episode_steps_is_the_default_scenarios_truncation_step(use_case: str) -> None:
    spec = gym.spec(ENV_IDS[use_case])
    duration = load_scenario(use_case).duration
    assert spec.max_episode_steps == sharedenv.declared_episode_steps(use_case)
    assert spec.max_episode_steps == round(duration / RateParams().control_dt)
    env = gym.make(ENV_IDS[use_case])        # TimeLimit(max_episode_steps) outside the env's own truncation
    assert isinstance(env, gym.wrappers.TimeLimit)
    env.reset(seed=11)
    n, info = 0, {}
    inner = env.unwrapped
    while True:
        _, _, term, trunc, info = env.step(_zero(env.action_space))
        n += 1
        if term or trunc:
            break
    # both the env (its duration) and TimeLimit end the episode on the declared step, with the env's KPIs
    assert trunc and not term and n == spec.max_episode_steps and inner._t == pytest.approx(duration)
    assert info["kpis"]["l"] == n
    env.close()


@pytest.mark.parametrize("use_case", ["corrective", "evasive"])
def test_every_shipped_scenario_of_a_use_case_matches_the_declared_horizon(use_case: str) -> None:
    from sharedenv.world.scenario import scenario_names

    steps = gym.spec(ENV_IDS[use_case]).max_episode_steps
    for name in scenario_names():
        sc = load_scenario(name)
        if sc.use_case == use_case:
            assert round(sc.duration / RateParams().control_dt) == steps, (
                f"scenario {name!r} ({sc.duration} s) differs from {ENV_IDS[use_case]}'s max_episode_steps {steps}: "
                "gym.make would cut it short (pass max_episode_steps) or register another id")


def test_make_without_import_through_the_module_prefix() -> None:
    env = gym.make("sharedenv:sharedenv/Evasive-v1", scenario=SHORT)
    rewards, info, term, trunc = _run_episode(env, 3)
    assert trunc and not term and len(rewards) == STEPS
    _check_kpis(info["kpis"], STEPS, rewards)


def test_record_episode_statistics_keeps_kpis_and_owns_episode() -> None:
    env = gym.wrappers.RecordEpisodeStatistics(gym.make(ENV_IDS["corrective"], scenario=SHORT))
    for seed in (1, 2):                           # two natural ends in a row (the wrapper asserted before)
        rewards, info, _, trunc = _run_episode(env, seed)
        assert trunc
        assert info["episode"]["l"] == STEPS and info["episode"]["r"] == pytest.approx(sum(rewards))
        _check_kpis(info["kpis"], STEPS, rewards)
    env.close()


def test_time_limit_shorter_than_the_scenario_truncates_without_kpis() -> None:
    env = gym.make(ENV_IDS["evasive"], scenario=SHORT, max_episode_steps=7)
    rewards, info, term, trunc = _run_episode(env, 5)
    assert trunc and not term and len(rewards) == 7 and "kpis" not in info   # cut by the wrapper, not the env
    env = gym.wrappers.TimeLimit(gym.make(ENV_IDS["evasive"], scenario=SHORT, max_episode_steps=-1), STEPS)
    rewards, info, _, trunc = _run_episode(env, 5)
    assert trunc and len(rewards) == STEPS
    _check_kpis(info["kpis"], STEPS, rewards)


def _sb3_factory(use_case: str):
    return lambda: gym.make(ENV_IDS[use_case], scenario=SHORT)


def test_sb3_monitor_info_keywords_carries_kpis() -> None:
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(_sb3_factory("corrective")(), info_keywords=("kpis",))
    rewards, info, _, trunc = _run_episode(env, 4)
    assert trunc and set(info["episode"]) == {"r", "l", "t", "kpis"}
    assert info["episode"]["l"] == STEPS
    _check_kpis(info["episode"]["kpis"], STEPS, rewards)
    _check_kpis(info["kpis"], STEPS, rewards)
    env.close()


def test_sb3_make_vec_env_and_vec_normalize_keep_kpis() -> None:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env(_sb3_factory("evasive"), n_envs=2, seed=9,
                                     monitor_kwargs={"info_keywords": ("kpis",)}))
    venv.reset()
    returns = np.zeros(2)
    ended: dict[int, dict] = {}
    for _ in range(STEPS):
        _, _, dones, infos = venv.step(np.zeros((2, 1), dtype=np.float32))
        returns += venv.get_original_reward()
        for i, (done, info) in enumerate(zip(dones, infos, strict=True)):
            if done:
                ended[i] = info
    assert sorted(ended) == [0, 1]
    for i, info in ended.items():
        assert info["episode"]["l"] == STEPS and "terminal_observation" in info
        assert info["episode"]["kpis"] is info["kpis"] and KPI_KEYS <= set(info["kpis"])
        assert info["kpis"]["r"] == pytest.approx(returns[i], rel=1e-6)   # VecNormalize scales only its output
    venv.close()


@pytest.mark.parametrize("mode", ["sync", pytest.param("async", marks=pytest.mark.slow)])
def test_gymnasium_make_vec_reports_kpis_of_each_finished_env(mode: str) -> None:
    venv = gym.make_vec(ENV_IDS["evasive"], num_envs=2, vectorization_mode=mode, scenario=SHORT)
    venv.reset(seed=[1, 2])
    info: dict = {}
    for _ in range(STEPS):
        _, _, term, trunc, info = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert trunc.all() and not term.any()
    assert info["_kpis"].tolist() == [True, True]
    kpis = info["kpis"]
    assert KPI_KEYS <= set(kpis)
    assert kpis["l"].tolist() == [STEPS, STEPS]
    venv.close()
