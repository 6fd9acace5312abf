"""RL surrogate drivers: the reaction-delay wrapper, training configs, reproducible training, shipped surrogates."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import sharedenv  # noqa: E402,F401
from sharedenv.config import ConfigError  # noqa: E402
from sharedenv.drivers.base import Driver  # noqa: E402
from sharedenv.drivers.surrogate import SurrogateDriver, read_metadata, surrogate_dir, surrogate_names  # noqa: E402
from sharedenv.drivers.train import ALGOS, USE_CASES, evaluate, load_config, train  # noqa: E402
from sharedenv.drivers.wrappers import (  # noqa: E402
    OBS_SCALE,
    PROPRIOCEPTIVE,
    ObservationDelay,
    ReactionDelay,
    delay_steps,
)
from sharedenv.observation import OBS_SIZE  # noqa: E402


class CounterEnv(gym.Env[np.ndarray, np.ndarray]):
    """Observation = the step index in every entry (0 after reset)."""

    observation_space = gym.spaces.Box(-1e6, 1e6, (OBS_SIZE,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.k = 0
        return np.zeros(OBS_SIZE, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.k += 1
        return np.full(OBS_SIZE, self.k, np.float32), float(self.k), False, False, {"k": self.k}


# ------------------------------------------------------------------------------------------------ delay
@pytest.mark.parametrize("reaction_time", [0.0, 0.02, 0.05, 0.2, 0.23, 0.26, 1.0, 1.5])
def test_delay_wrapper_delays_by_rounded_steps(reaction_time: float) -> None:
    d = int(round(reaction_time / 0.05))
    assert delay_steps(reaction_time) == d
    env = ReactionDelay(CounterEnv(), reaction_time)
    for _episode in range(2):                     # the second reset must prime the line afresh
        obs, _ = env.reset(seed=0)
        assert np.all(obs == 0.0)
        for k in range(1, 60):
            obs, reward, _, _, info = env.step(np.zeros(1, np.float32))
            assert np.all(obs == max(0, k - d)), (k, d, obs[0])
            assert reward == k and info["k"] == k  # reward and info are not delayed


def test_delay_rejects_negative() -> None:
    with pytest.raises(ValueError, match="reaction_time"):
        delay_steps(-0.1)
    with pytest.raises(ValueError, match="reaction_time"):
        delay_steps(math.nan)


def test_delay_wrapper_on_env_matches_raw_env() -> None:
    """Same seed, same actions: the wrapped observation at step k is the raw one at step k − 4 (0.2 s)."""
    raw = gym.make("sharedenv/Corrective-v1", arbitration="manual")
    wrapped = ReactionDelay(gym.make("sharedenv/Corrective-v1", arbitration="manual"), 0.2)
    history = [raw.reset(seed=3)[0]]
    seen = [wrapped.reset(seed=3)[0]]
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-0.05, 0.05, 1).astype(np.float32)
        history.append(raw.step(a)[0])
        seen.append(wrapped.step(a)[0])
    for k, obs in enumerate(seen):
        np.testing.assert_array_equal(obs, history[max(0, k - 4)])


def test_surrogate_driver_delays_like_the_wrapper() -> None:
    """The driver's internal delay line equals the training wrapper's (fake model: action = first input)."""

    class Echo:
        def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
            return np.array([obs[0]], np.float32), None

    meta = {"action_mode": "angle", "reaction_time": 0.15, "obs_scale": [1.0] * OBS_SIZE, "control_dt": 0.05}
    driver = SurrogateDriver(Echo(), meta)
    assert isinstance(driver, Driver)
    for _episode in range(2):
        driver.reset(0)
        out = [float(driver.predict(np.full(OBS_SIZE, k / 100, np.float32))[0][0]) for k in range(20)]
        np.testing.assert_allclose(out, [max(0, k - 3) / 100 for k in range(20)], rtol=0, atol=1e-7)
    buf = ObservationDelay(0)
    assert buf.push(np.ones(3))[0] == 1.0


def test_proprioceptive_entries_are_felt_at_once_by_the_wrapper_and_the_driver() -> None:
    """With ``undelayed`` the wheel angle, wheel rate and felt torque are the current ones, every other entry
    is the one of 3 steps (0.15 s) ago; the driver's percept equals the training wrapper's."""

    class Seen:
        def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
            self.obs = obs.copy()
            return np.zeros(1, np.float32), None

    env = ReactionDelay(CounterEnv(), 0.15, undelayed=PROPRIOCEPTIVE)
    model = Seen()
    driver = SurrogateDriver(model, {"action_mode": "angle", "reaction_time": 0.15, "obs_scale": [1.0] * OBS_SIZE,
                                     "undelayed": list(PROPRIOCEPTIVE)})
    obs, _ = env.reset(seed=0)
    driver.reset(0)
    raw = np.zeros(OBS_SIZE, np.float32)
    rest = [i for i in range(OBS_SIZE) if i not in PROPRIOCEPTIVE]
    for k in range(1, 12):
        driver.predict(raw)
        np.testing.assert_array_equal(model.obs, obs)
        obs = env.step(np.zeros(1, np.float32))[0]
        raw = np.full(OBS_SIZE, k, np.float32)
        assert np.all(obs[list(PROPRIOCEPTIVE)] == k) and np.all(obs[rest] == max(0, k - 3)), (k, obs)


def test_cloning_weights_each_action_component_by_its_spread() -> None:
    from sharedenv.drivers.imitation import action_weights

    labels = np.array([[0.0, 1.0], [0.2, -1.0], [0.4, 1.0], [0.6, -1.0]], np.float32)
    np.testing.assert_allclose(action_weights(labels), [1.0 / 0.05, 1.0], rtol=1e-5)
    np.testing.assert_array_equal(action_weights(labels, balance=False), [1.0, 1.0])


# ------------------------------------------------------------------------------------------------ configs
@pytest.mark.parametrize("use_case", USE_CASES)
@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_configs_load(use_case: str, algo: str) -> None:
    cfg = load_config(use_case=use_case, algo=algo)
    assert (cfg.use_case, cfg.algo, cfg.arbitration) == (use_case, algo, "manual")
    assert cfg.scenario_config().use_case == use_case
    assert max(cfg.ppo.net_arch) <= 64 and max(cfg.sac.net_arch) <= 64   # shipped zips stay small


@pytest.mark.parametrize(("overrides", "match"), [
    ({"timestep": 10}, r"corrective-ppo\.toml: unknown key 'timestep'"),
    ({"ppo": {"n_stepz": 8}}, r"corrective-ppo\.toml\.ppo: unknown key 'n_stepz'"),
    ({"reaction_time": -0.5}, r"TrainConfig\.reaction_time = -0\.5 is out of range"),
    ({"algo": "dqn"}, r"TrainConfig\.algo = 'dqn'; allowed one of \('ppo', 'sac'\)"),
    ({"ppo": {"net_arch": [64, 0]}}, r"PpoParams\.net_arch"),
    ({"sac": {"gamma": 1.5}}, r"SacParams\.gamma = 1\.5 is out of range"),
    ({"seed": "zero"}, r"seed = 'zero': expected an integer"),
    ({"reward": {"w_offrod": 0.1}}, r"TrainConfig\.reward: unknown key 'w_offrod'"),
    ({"scenario_overrides": {"duration": -1.0}}, r"duration"),
])
def test_bad_config_gives_clear_error(overrides: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config(use_case="corrective", algo="ppo", overrides=overrides)


def test_imitation_situations_must_be_validation_situations_of_the_use_case() -> None:
    assert len(load_config(use_case="corrective").situation_scenarios()) == 3
    with pytest.raises(ConfigError, match=r"imitation\.situations: 'surprise'; allowed for the corrective"):
        load_config(use_case="corrective", overrides={"imitation": {"situations": ["surprise"]}})
    with pytest.raises(ConfigError, match=r"situations"):
        load_config(use_case="corrective", overrides={"imitation": {"situations": "passing"}})


def test_bad_config_file_and_cli_exit_code(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sharedenv.cli.main import main

    bad = tmp_path / "bad.toml"
    bad.write_text('use_case = "corrective"\nlearning_rate = 0.1\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown key 'learning_rate'"):
        load_config(bad)
    assert main(["train", "corrective", "--config", str(bad), "--no-progress"]) == 2
    assert "unknown key 'learning_rate'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "missing.toml")


# ------------------------------------------------------------------------------------------------ training
def _tiny(algo: str, **extra: Any) -> Any:
    params = ({"ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 2}} if algo == "ppo"
              else {"sac": {"learning_starts": 64, "batch_size": 32, "buffer_size": 1000}})
    return load_config(use_case="corrective", algo=algo, overrides={
        "timesteps": 256, "eval_every": 0, "scenario_overrides": {"duration": 5.0}, "imitation": {"population": ""},
        **params, **extra})


def _params(model: Any) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("algo", ALGOS)
def test_training_twice_with_one_seed_gives_identical_parameters(algo: str) -> None:
    a = _params(train(_tiny(algo, seed=7)).model)
    b = _params(train(_tiny(algo, seed=7)).model)
    c = _params(train(_tiny(algo, seed=8)).model)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert any(not np.array_equal(a[k], c[k]) for k in a)   # the seed matters


def _tiny_imitation(seed: int, n_envs: int = 1) -> Any:
    return _tiny("ppo", seed=seed, n_envs=n_envs, action_mode="angle+pedal",
                 imitation={"population": "default", "drivers": 2, "episodes": 1, "dagger_rounds": 1, "epochs": 2,
                            "value_epochs": 1, "situations": ["lane_keeping"]})


def test_imitation_then_ppo_twice_with_one_seed_gives_identical_parameters() -> None:
    a, b = train(_tiny_imitation(5)), train(_tiny_imitation(5))
    pa, pb = _params(a.model), _params(b.model)
    for key in pa:
        np.testing.assert_array_equal(pa[key], pb[key], err_msg=key)
    assert a.imitation == b.imitation and a.imitation is not None
    assert [r["round"] for r in a.imitation["rounds"]] == [0, 1] and a.imitation["drivers"] == ["D1", "D2"]
    assert [r["episodes"] for r in a.imitation["rounds"]] == [4, 4]   # 2 drivers × (1 training + 1 situation)


@pytest.mark.slow
def test_parallel_envs_twice_with_one_seed_give_identical_parameters() -> None:
    """n_envs > 1 (SubprocVecEnv): the documented tolerance is zero, runs are bit-identical among themselves
    (not to n_envs = 1 runs: another rollout order)."""
    a, b = (_params(train(_tiny("ppo", seed=2, n_envs=2, timesteps=128)).model) for _ in range(2))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_cli_trains_saves_and_loads(tmp_path: Path) -> None:
    from sharedenv.cli.main import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text('use_case = "corrective"\nalgo = "ppo"\ntimesteps = 128\neval_every = 128\neval_episodes = 1\n'
                   'scenario_overrides = { duration = 3.0 }\n[ppo]\nn_steps = 64\nbatch_size = 32\nn_epochs = 1\n')
    out = tmp_path / "tiny-ppo.zip"
    assert main(["train", "corrective", "--config", str(cfg), "--seed", "3", "--reaction-time", "0.1",
                 "--out", str(out), "--no-progress"]) == 0
    meta = read_metadata(out)
    assert (meta["algo"], meta["use_case"], meta["seed"], meta["reaction_time"]) == ("ppo", "corrective", 3, 0.1)
    assert meta["final_evaluation"]["episodes"] == 1 and "--seed 3" in meta["command"]
    assert meta["imitation"] is None and meta["imitation_seconds"] == 0.0       # no imitation configured
    driver = SurrogateDriver.load(out)
    assert driver.reaction_time == 0.1 and driver.action_mode == "angle"
    action, state = driver.predict(np.zeros((1, OBS_SIZE), np.float32), deterministic=True)
    assert action.shape == (1, 1) and action.dtype == np.float32 and state is None


def test_cli_progress_bar_ends_at_the_requested_steps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sharedenv.cli.main import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text('use_case = "corrective"\nalgo = "ppo"\ntimesteps = 100\neval_every = 0\n'
                   'scenario_overrides = { duration = 3.0 }\n[ppo]\nn_steps = 64\nbatch_size = 32\nn_epochs = 1\n')
    assert main(["train", "corrective", "--config", str(cfg), "--out", str(tmp_path / "t.zip")]) == 0
    out, err = capsys.readouterr()
    assert "100/100" in err and "128/" not in err and "/128" not in err     # PPO's two 64-step rollouts: 128
    assert "after 128 env steps (100 requested; the last rollout completed)" in out


@pytest.mark.slow
def test_short_ppo_training_learns_to_correct_a_policy_that_steers_off_the_road() -> None:
    """RL alone (no imitation) learns: a policy whose steering mean is biased (+0.3) leaves the road after 46
    steps in every evaluation episode; 6144 PPO steps keep the car on the road ≥ 1.5× longer (seeds 1-5 gave
    1.7-3.9× on the development machine) without a worse return. A comparison with an untrained policy of
    small random weights was fragile: those drive almost straight, and 6144 steps moved their return by ±20
    depending on the CPU's rounding."""
    import torch

    cfg = load_config(use_case="corrective", algo="ppo", overrides={
        "timesteps": 6144, "eval_every": 0, "seed": 1, "scenario_overrides": {"duration": 10.0},
        "imitation": {"population": ""}, "action_mode": "angle",
        "ppo": {"n_steps": 512, "learning_rate": 1e-3, "n_epochs": 10, "clip_range": 0.2, "log_std_init": -1.0}})
    from sharedenv.drivers.train import build_model, make_env

    model = build_model(cfg, make_env(cfg))
    with torch.no_grad():
        model.policy.action_net.bias.fill_(0.3)
    before = evaluate(model, cfg, episodes=6, first_seed=500)
    model.learn(total_timesteps=cfg.timesteps)
    after = evaluate(model, cfg, episodes=6, first_seed=500)
    assert before["road_departure_rate"] == 1.0 and before["mean_length"] < 60, before
    assert after["mean_length"] >= 1.5 * before["mean_length"], (before, after)
    assert after["mean_return"] >= before["mean_return"] - 1.0, (before, after)


# ------------------------------------------------------------------------------------------------ shipped
SHIPPED = surrogate_names()


def test_surrogates_are_shipped_small_and_documented() -> None:
    assert {"corrective-ppo", "evasive-ppo"} <= set(SHIPPED)
    readme = (surrogate_dir() / "README.md").read_text()
    for name in SHIPPED:
        path = surrogate_dir() / f"{name}.zip"
        assert path.stat().st_size < 100_000
        meta = read_metadata(path)
        assert name.startswith(f"{meta['use_case']}-{meta['algo']}")
        assert meta["command"] in readme and f"{name}.zip" in readme
        assert meta["obs_scale"] == [float(x) for x in OBS_SCALE]
        assert meta["policy"]["class"] == "ActorCriticPolicy" and meta["imitation"]["rounds"]


def test_load_by_name_and_by_path_agree() -> None:
    by_name = SurrogateDriver.load("corrective-ppo")
    by_path = SurrogateDriver.load(surrogate_dir() / "corrective-ppo.zip")
    by_str = SurrogateDriver.load(str(surrogate_dir() / "corrective-ppo.zip"))
    obs = gym.make("sharedenv/Corrective-v1", arbitration="manual").reset(seed=0)[0]
    for d in (by_name, by_path, by_str):
        d.reset(0)
    acts = [d.predict(obs, deterministic=True)[0] for d in (by_name, by_path, by_str)]
    np.testing.assert_array_equal(acts[0], acts[1])
    np.testing.assert_array_equal(acts[0], acts[2])
    with pytest.raises(FileNotFoundError, match="shipped: "):
        SurrogateDriver.load("no-such-surrogate")


def test_a_file_in_the_current_folder_never_shadows_a_shipped_surrogate(tmp_path, monkeypatch) -> None:
    from sharedenv.drivers.surrogate import resolve

    monkeypatch.chdir(tmp_path)
    (tmp_path / "corrective-ppo").write_bytes(b"planted")
    (tmp_path / "corrective-ppo.zip").write_bytes(b"planted")
    assert resolve("corrective-ppo") == surrogate_dir() / "corrective-ppo.zip"
    assert resolve("./corrective-ppo.zip") == Path("./corrective-ppo.zip")
    with pytest.raises(FileNotFoundError, match="shipped: "):
        resolve("./no-such.zip")
