"""The Gymnasium environments: API conventions, contract keys, determinism, pickling, vector envs, bad input."""

from __future__ import annotations

import copy
import math
import os
import pickle
import zipfile
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import sharedenv  # noqa: F401  (registers the ids)
from sharedenv.envs.shared_control import INFO_KEYS
from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog
from sharedenv.observation import OBS_SIZE

IDS = ("sharedenv/Corrective-v1", "sharedenv/Evasive-v1")
ZERO = np.zeros(1, dtype=np.float32)


def _rollout(env: gym.Env, seed: int, steps: int, policy=None) -> tuple[list, list]:
    obs, info = env.reset(seed=seed)
    observations, infos = [obs], [info]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        action = policy(obs) if policy else rng.uniform(-0.3, 0.3, size=1).astype(np.float32)
        obs, _r, term, trunc, info = env.step(action)
        observations.append(obs)
        infos.append(info)
        if term or trunc:
            break
    return observations, infos


def _reproducible(info: dict) -> dict:
    """The info without wall-clock entries (``nmpc_ms`` and the episode's timing are real but not reproducible)."""
    return {k: v for k, v in info.items() if k != "nmpc_ms"}


@pytest.mark.parametrize("env_id", IDS)
def test_registered_and_lazy_init(env_id: str) -> None:
    env = gym.make(env_id)
    assert env.unwrapped.world is None          # no reset (no episode work) in __init__
    assert env.action_space.shape == (1,)
    assert env.observation_space.shape == (OBS_SIZE,)
    with pytest.raises(gym.error.ResetNeeded):
        env.unwrapped.step(ZERO)


@pytest.mark.parametrize("action_mode", ["torque", "angle"])
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id: str, action_mode: str) -> None:
    env = gym.make(env_id, action_mode=action_mode).unwrapped
    gym_check_env(env, skip_render_check=True)


@pytest.mark.parametrize("action_mode", ["torque", "angle"])
@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id: str, action_mode: str) -> None:
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id, action_mode=action_mode).unwrapped
    sb3_env_checker.check_env(env, warn=True)


@pytest.mark.parametrize("env_id", IDS)
def test_info_contract_and_episode_log(env_id: str) -> None:
    env = gym.make(env_id)
    observations, infos = _rollout(env, seed=3, steps=60)
    for info in infos:
        assert set(INFO_KEYS) <= set(info), set(INFO_KEYS) - set(info)
        assert isinstance(info["mode"], str)
        assert math.isfinite(info["torque_mpc"]) and math.isfinite(info["authority"])
    for obs in observations:
        assert env.observation_space.contains(obs)
    log = env.unwrapped.episode_log
    assert len(log) == len(infos) - 1
    assert set(log.columns) == set(LOG_COLUMNS)
    assert np.allclose(log["authority"], [i["authority"] for i in infos[1:]])
    assert np.allclose(log["torque_mpc"], [i["torque_mpc"] for i in infos[1:]])


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_bit_identical_full_episode(env_id: str) -> None:
    obs_a, infos_a = _rollout(gym.make(env_id), seed=11, steps=10_000)
    obs_b, infos_b = _rollout(gym.make(env_id), seed=11, steps=10_000)
    assert len(obs_a) == len(obs_b) > 100
    for oa, ob_ in zip(obs_a, obs_b, strict=True):
        assert oa.tobytes() == ob_.tobytes()
    for ia, ib in zip(infos_a, infos_b, strict=True):
        ia, ib = _reproducible(ia), _reproducible(ib)
        ea, eb = ia.pop("kpis", None), ib.pop("kpis", None)
        assert ia == ib
        assert ea == eb
    assert "kpis" in infos_a[-1]


def test_reset_seed_reproduces_spaces_and_episode() -> None:
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual")
    env.reset(seed=5)
    a1 = env.action_space.sample()
    spec1 = env.unwrapped.episode_spec
    env.reset(seed=6)
    env.reset(seed=5)
    assert env.action_space.sample().tobytes() == a1.tobytes()
    assert env.unwrapped.episode_spec == spec1


def test_different_seeds_differ() -> None:
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual")
    env.reset(seed=1)
    s1 = env.unwrapped.episode_spec
    env.reset(seed=2)
    assert env.unwrapped.episode_spec != s1


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_and_deepcopy_continue_identically(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    env.reset(seed=4)
    for _ in range(30):
        env.step(np.array([0.1], dtype=np.float32))
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    ref = [env.step(np.array([0.05], dtype=np.float32))[0] for _ in range(40)]
    for clone in clones:
        got = [clone.step(np.array([0.05], dtype=np.float32))[0] for _ in range(40)]
        for r, g in zip(ref, got, strict=True):
            assert r.tobytes() == g.tobytes()


def test_pickled_episode_log_travels_as_the_bytes_save_writes(tmp_path: Path) -> None:
    """What a pool worker sends back: the compressed .npz that ``save`` writes (the worker compresses, the
    main process writes the bytes), read back as the same columns bit for bit, meta, length and digest; one
    column readable without decoding the others; appendable afterwards; a meta change after unpickling reaches
    the saved file and the digest."""
    env = gym.make(IDS[0]).unwrapped
    env.reset(seed=2)
    for _ in range(200):
        _, _, terminated, truncated, _ = env.step(np.array([0.0], dtype=np.float32))
        if terminated or truncated:
            break
    log = env.episode_log
    assert len(log) >= 50
    plain = pickle.dumps(log, protocol=pickle.HIGHEST_PROTOCOL)
    _ = log.columns
    cached = pickle.dumps(log, protocol=pickle.HIGHEST_PROTOCOL)
    log.save(tmp_path / "direct.npz")
    npz = (tmp_path / "direct.npz").read_bytes()
    assert npz in plain and npz in cached and len(plain) < len(npz) + 4096   # the file's bytes, nothing beside
    assert len(npz) < 8 * len(log) * len(LOG_COLUMNS)
    with zipfile.ZipFile(tmp_path / "direct.npz") as zf:        # no time of writing in the bytes
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    for i, blob in enumerate((plain, cached)):
        back = pickle.loads(blob)
        assert np.array_equal(back["t"], log["t"])                             # one column, still packed
        assert len(back) == len(log) and back.meta == log.meta and back.digest() == log.digest()
        back.save(tmp_path / f"back{i}.npz")
        assert (tmp_path / f"back{i}.npz").read_bytes() == npz
        assert all(back[k].tobytes() == log[k].tobytes() for k in LOG_COLUMNS)
        back.append_values(log._rows[-1])
        assert len(back) == len(log) + 1 and back["t"][-1] == log["t"][-1]
    for twin in (copy.copy(log), copy.deepcopy(log), copy.deepcopy(pickle.loads(plain))):  # no packing
        assert twin.digest() == log.digest()
        twin.append_values(log._rows[-1])
        assert len(twin) == len(log) + 1 and twin.digest() != log.digest()
    old = EpisodeLog.__new__(EpisodeLog)             # the state an earlier version pickled still loads
    old.__setstate__({"meta": log.meta, "data": np.column_stack([log[k] for k in LOG_COLUMNS])})
    assert old.digest() == log.digest() and len(old) == len(log)
    back = pickle.loads(plain)
    back.meta["condition"] = "shared"
    assert back.digest() != log.digest()
    back.save(tmp_path / "meta.npz")
    again = EpisodeLog.load(tmp_path / "meta.npz")
    assert again.meta["condition"] == "shared" and again.digest() == back.digest()
    assert again["e_y"].tobytes() == log["e_y"].tobytes()


def test_async_vector_env() -> None:
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make("sharedenv/Corrective-v1", arbitration="fixed:3")] * 2)
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs.shape == (2, OBS_SIZE)
        for _ in range(5):
            obs, rew, term, trunc, infos = envs.step(np.zeros((2, 1), dtype=np.float32))
        assert obs.shape == (2, OBS_SIZE) and np.isfinite(obs).all()
        assert "authority" in infos
    finally:
        envs.close()


@pytest.mark.parametrize("bad", [np.array([np.nan], dtype=np.float32), np.array([np.inf]), np.zeros(2),
                                 np.zeros((1, 1, 1)), np.array(["a"]), None])
def test_bad_actions_raise_and_do_not_corrupt(bad) -> None:
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual").unwrapped
    ref = gym.make("sharedenv/Corrective-v1", arbitration="manual").unwrapped
    env.reset(seed=0)
    ref.reset(seed=0)
    env.step(ZERO)
    ref.step(ZERO)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)
    assert env.step(ZERO)[0].tobytes() == ref.step(ZERO)[0].tobytes()


def test_out_of_range_action_is_clipped_and_flagged() -> None:
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual").unwrapped
    ref = gym.make("sharedenv/Corrective-v1", arbitration="manual").unwrapped
    env.reset(seed=0)
    ref.reset(seed=0)
    obs, _, _, _, info = env.step(np.array([3.0], dtype=np.float32))
    obs_ref, _, _, _, info_ref = ref.step(np.array([1.0], dtype=np.float32))
    assert info["action_clipped"] and not info_ref["action_clipped"]
    assert obs.tobytes() == obs_ref.tobytes()


def test_bad_kwargs_are_clear_errors() -> None:
    with pytest.raises(TypeError):
        gym.make("sharedenv/Corrective-v1", arbitraton="fuzzy")
    with pytest.raises(ValueError, match="action_mode"):
        gym.make("sharedenv/Corrective-v1", action_mode="wheel")
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("sharedenv/Corrective-v1", render_mode="video")
    with pytest.raises(ValueError):
        gym.make("sharedenv/Corrective-v1", arbitration="no-such-variant")
    with pytest.raises(ValueError, match="use_case"):
        gym.make("sharedenv/Corrective-v1", scenario="evasive")


def test_scenario_overrides_reach_the_world() -> None:
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual", scenario={"duration": 2.0})
    _, infos = _rollout(env, seed=0, steps=1000, policy=lambda o: ZERO)
    assert len(infos) == 41           # 2 s at 20 Hz + the reset info
    assert "kpis" in infos[-1]


def test_automation_keeps_the_lane_hands_off() -> None:
    """With the paper's arbitration and a passive driver (θ* = 0 would fight the wheel; torque 0 does not),
    the car stays in its lane behind the truck (ACC) for a whole corrective episode."""
    env = gym.make("sharedenv/Corrective-v1", action_mode="torque")
    _, infos = _rollout(env, seed=2, steps=10_000, policy=lambda o: ZERO)
    log = env.unwrapped.episode_log
    assert not log["crashed"].any() and not log["road_departure"].any()
    assert np.abs(log["e_y"]).max() < 0.2
    assert abs(log["v_x"][-1] - log["lead_speed"][-1]) < 1.0      # ACC follows the truck


def test_render_rgb_array_not_blank() -> None:
    pytest.importorskip("sharedenv.envs.render")
    env = gym.make("sharedenv/Corrective-v1", render_mode="rgb_array", arbitration="manual")
    env.reset(seed=0)
    env.step(ZERO)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 5.0 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 10
    env.close()


def test_log_columns_match_world_and_plant() -> None:
    """The env's fast log path writes LOG_COLUMNS in order: check every column against its source."""
    env = gym.make("sharedenv/Evasive-v1").unwrapped
    env.reset(seed=1)
    for _ in range(120):
        _, reward, term, trunc, info = env.step(np.array([0.05], dtype=np.float32))
        if term or trunc:
            break
    log = env.episode_log
    row = {k: log[k][-1] for k in LOG_COLUMNS}
    for key, value in env.world.row().items():
        assert row[key] == value or (math.isinf(value) and row[key] == value), key
    st = env.plant.state
    from sharedenv.physics.steering import IOMEGA, IR, ITHETA, IVX, IVY
    assert (row["v_x"], row["v_y"], row["yaw_rate"]) == (st[IVX], st[IVY], st[IR])
    assert (row["steering_angle"], row["steering_rate"]) == (st[ITHETA], st[IOMEGA])
    assert row["e_y"] == info["e_y"] and row["reward"] == reward and row["authority"] == info["authority"]
    assert row["torque_motor"] == info["torque_motor"] and row["torque_driver"] == info["torque_driver"]
    assert row["action"] == np.float32(0.05)
    assert row["t"] == pytest.approx(len(log) * 0.05)


def test_reset_option_driver_arm_changes_the_arm_model() -> None:
    from sharedenv.config import ArmParams

    env = gym.make("sharedenv/Corrective-v1", arbitration="manual").unwrapped
    stiff, soft = ArmParams(K_arm=40.0), ArmParams(K_arm=5.0)
    torques = []
    for arm in (stiff, soft):
        env.reset(seed=0, options={"driver_arm": arm})
        assert env.plant_config.arm == arm
        _, _, _, _, info = env.step(np.array([0.2], dtype=np.float32))
        torques.append(info["torque_driver"])
    assert torques[0] > 2.0 * torques[1] > 0.0       # same intended angle, stiffer arm -> more torque
    with pytest.raises(ValueError, match="unknown option"):
        env.reset(seed=0, options={"arm": stiff})
    with pytest.raises(TypeError, match="ArmParams"):
        env.reset(seed=0, options={"driver_arm": {"K_arm": 3.0}})


def test_record_video_writes_an_mp4(tmp_path) -> None:
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = gym.make("sharedenv/Evasive-v1", render_mode="rgb_array", arbitration="manual",
                   scenario={"duration": 2.0})
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda i: True, disable_logger=True)
    env.reset(seed=0)
    done, info = False, {}
    while not done:
        _, _, term, trunc, info = env.step(ZERO)
        done = term or trunc
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000
    assert info["kpis"]["l"] == 40 and trunc          # the KPIs survive the wrapper at the natural end
