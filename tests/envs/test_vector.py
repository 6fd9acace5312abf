"""The native vector env (sharedenv.envs.vector): the same results as N single envs, bit for bit."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import sharedenv
from sharedenv.config import ENV_IDS
from sharedenv.envs.sb3_vec import SB3VecEnv
from sharedenv.envs.vector import SharedControlVectorEnv

SHORT = {"duration": 3.0}     # 60 steps: the runs below cross two or three autoresets


def _same(a: Any, b: Any, where: str = "") -> None:
    """Exact equality of nested dicts / arrays / scalars (NaN == NaN)."""
    if isinstance(a, dict):
        assert set(a) == set(b), (where, set(a) ^ set(b))
        for k in a:
            _same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype == object:
            for x, y in zip(a, b, strict=True):
                _same(x, y, where + "[]")
        else:
            assert np.array_equal(a, b, equal_nan=True), where
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), (where, a, b)


def _pair(env_id: str, n: int, mode: AutoresetMode, **kw: Any) -> tuple[SyncVectorEnv, SharedControlVectorEnv]:
    ref = SyncVectorEnv([lambda: gym.make(env_id, **kw) for _ in range(n)], autoreset_mode=mode)
    return ref, sharedenv.make_vec(env_id, n, autoreset_mode=mode, **kw)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(("use_case", "action_mode"), [("corrective", "angle"), ("evasive", "angle"),
                                                       ("corrective", "torque+pedal")])
def test_vector_env_is_bitwise_n_single_envs(use_case: str, action_mode: str, mode: AutoresetMode) -> None:
    env_id = ENV_IDS[use_case]
    n = 3
    ref, vec = _pair(env_id, n, mode, scenario=SHORT, action_mode=action_mode)
    _same(ref.reset(seed=11), vec.reset(seed=11))
    rng = np.random.default_rng(3)
    dim = vec.single_action_space.shape[0]
    ended = 0
    for _ in range(150):
        actions = rng.uniform(-0.4, 0.4, (n, dim)).astype(np.float32)
        r_ref, r_vec = ref.step(actions), vec.step(actions)
        for x, y in zip(r_ref, r_vec, strict=True):
            _same(x, y)
        ended += int(np.sum(r_vec[2] | r_vec[3]))
    assert ended >= n * 2               # autoresets happened (and matched)
    for single, batched in zip(ref.envs, vec.envs, strict=True):
        assert single.unwrapped.episode_log.digest() == batched.episode_log.digest()
    assert any(e.nmpc.failures == 0 and len(e.episode_log) > 0 for e in vec.base_envs)


def test_disabled_autoreset_and_reset_mask() -> None:
    env_id = ENV_IDS["corrective"]
    ref, vec = _pair(env_id, 2, AutoresetMode.DISABLED, scenario={"duration": 1.0}, arbitration="fixed:4")
    _same(ref.reset(seed=[1, 2]), vec.reset(seed=[1, 2]))
    actions = np.zeros((2, 1), dtype=np.float32)
    for _ in range(20):
        _same(ref.step(actions), vec.step(actions))
    with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
        vec.step(actions)
    mask = np.array([True, False])
    _same(ref.reset(options={"reset_mask": mask.copy()}), vec.reset(options={"reset_mask": mask.copy()}))


def test_gym_make_vec_uses_the_native_env_and_bad_input_is_rejected() -> None:
    vec = gym.make_vec(ENV_IDS["evasive"], 2)
    assert isinstance(vec, SharedControlVectorEnv)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match="num_envs"):
        sharedenv.make_vec(ENV_IDS["evasive"], 0)
    with pytest.raises(ValueError, match="env id"):
        sharedenv.make_vec("CartPole-v1", 2)


def test_sb3_adapter_matches_dummy_vec_env() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sharedenv.drivers.wrappers import ObservationDelay, ReactionDelay, ScaledObservation

    env_id = ENV_IDS["corrective"]
    kw: dict[str, Any] = {"scenario": SHORT}
    dummy = DummyVecEnv([lambda: ScaledObservation(ReactionDelay(Monitor(gym.make(env_id, **kw)), 0.2))
                         for _ in range(2)])
    delays = [ObservationDelay(4) for _ in range(2)]
    scale = ScaledObservation(gym.make(env_id, **kw))

    def hook(i: int, obs: np.ndarray, reset: bool) -> np.ndarray:
        return scale.observation(delays[i].reset(obs) if reset else delays[i].push(obs))

    native = SB3VecEnv(sharedenv.make_vec(env_id, 2, autoreset_mode=AutoresetMode.SAME_STEP, **kw), hook,
                       scale.observation_space)
    dummy.seed(4)
    native.seed(4)
    assert np.array_equal(dummy.reset(), native.reset())
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(130):
        actions = rng.uniform(-0.3, 0.3, (2, 1)).astype(np.float32)
        dummy.step_async(actions)
        native.step_async(actions)
        (o1, r1, d1, i1), (o2, r2, d2, i2) = dummy.step_wait(), native.step_wait()
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)
        for a, b in zip(i1, i2, strict=True):
            if "episode" in a:
                episodes += 1
                assert (a["episode"]["r"], a["episode"]["l"]) == (b["episode"]["r"], b["episode"]["l"])
                assert np.array_equal(a["terminal_observation"], b["terminal_observation"])
                assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
            assert a["e_y"] == b["e_y"] and a["torque_mpc"] == b["torque_mpc"]
    assert episodes >= 4
    assert native.get_attr("use_case") == ["corrective", "corrective"]


def test_the_vector_env_imports_no_torch():
    """A Gymnasium user of the vector env (make_vec, gym.make_vec) does not pay stable-baselines3's and torch's
    imports; the SB3 adapter is still found under its documented name."""
    import subprocess
    import sys

    code = ("import sys, gymnasium as gym, sharedenv\n"
            "v = sharedenv.make_vec('sharedenv/Evasive-v1', 2)\n"
            "w = gym.make_vec('sharedenv/Corrective-v1', num_envs=2, vectorization_mode='vector_entry_point')\n"
            "v.reset(seed=[0, 1]); w.reset(seed=[0, 1])\n"
            "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    import sharedenv.envs.vector as vector
    assert vector.SB3VecEnv is SB3VecEnv
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        vector.nothing  # noqa: B018
