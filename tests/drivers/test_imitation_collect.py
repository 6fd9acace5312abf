"""Imitation rounds (sharedenv.drivers.imitation): the lean policy call and the lock-step collection."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import sharedenv  # noqa: E402,F401
from sharedenv.drivers.imitation import Demonstrations, LeanPolicy, collect  # noqa: E402
from sharedenv.drivers.population import scripted_population  # noqa: E402
from sharedenv.drivers.train import load_config, make_raw_env, train  # noqa: E402


class _RowWise:
    """A learner whose batched answer is exactly its per-row answer (a fixed linear map, row by row)."""

    def __init__(self, dim: int, actions: int) -> None:
        self.w = np.random.default_rng(1).normal(scale=0.2, size=(actions, dim))
        self.calls = 0

    def predict(self, percept: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.tanh(self.w @ percept.astype(np.float64)).astype(np.float32), None

    def predict_batch(self, percepts: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.stack([self.predict(p)[0] for p in percepts])


def _config() -> Any:
    return load_config(use_case="corrective", overrides={"timesteps": 256, "scenario_overrides": {"duration": 4.0},
                                                         "imitation": {"population": ""}})


def _same(a: Demonstrations, b: Demonstrations) -> None:
    assert a.episodes == b.episodes
    for field in ("obs", "actions", "returns"):
        xs, ys = getattr(a, field), getattr(b, field)
        assert len(xs) == len(ys)
        for x, y in zip(xs, ys, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=field)


def test_lock_step_collection_gives_the_one_env_episodes_in_their_order() -> None:
    """With a batch-invariant learner, episodes run on 3 envs in lock step are the one-env run's, bit for bit,
    in the same (driver, episode) order, with one learner call per step for all running envs."""
    cfg = _config()
    envs = [make_raw_env(cfg) for _ in range(3)]
    drivers = scripted_population("default")[:2]
    learner = _RowWise(envs[0].observation_space.shape[0], envs[0].action_space.shape[0])
    one = collect(envs[0], drivers, 3, 0.2, seed=4, round_=1, learner=learner, stream=2)
    serial_calls = learner.calls
    many = collect(envs[0], drivers, 3, 0.2, seed=4, round_=1, learner=learner, stream=2, lanes=envs[1:])
    _same(one, many)
    assert one.episodes == 6 and len({len(o) for o in one.obs}) >= 1
    assert serial_calls == 0 and 0 < learner.calls < sum(len(a) for a in many.actions)
    demos = collect(envs[0], drivers, 2, 0.2, seed=4), collect(envs[0], drivers, 2, 0.2, seed=4, lanes=envs[1:])
    _same(*demos)                                  # the scripted drivers' own rounds do not use the lanes


def test_lean_policy_call_is_sb3_predict_bit_for_bit() -> None:
    from stable_baselines3 import PPO

    env = make_raw_env(_config())
    policy = PPO("MlpPolicy", env, seed=3, policy_kwargs={"net_arch": [32, 32]}).policy
    policy.set_training_mode(False)
    lean = LeanPolicy(policy)
    rng = np.random.default_rng(0)
    percepts = rng.normal(scale=3.0, size=(40, env.observation_space.shape[0])).astype(np.float32)
    for p in percepts:                               # large inputs: some actions are clipped to the bounds
        want, _ = policy.predict(p, deterministic=True)
        got, _ = lean.predict(p)
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    batch = lean.predict_batch(percepts)
    assert batch.shape == (40, *env.action_space.shape)
    np.testing.assert_allclose(batch, np.stack([lean.predict(p)[0] for p in percepts]), atol=1e-5)


def test_training_evaluation_through_the_lean_policy_is_that_of_the_model() -> None:
    """The training command evaluates ``LeanPolicy(model.policy)``: the same returns, lengths and KPIs as
    ``evaluate(model)`` on the same seeds."""
    from sharedenv.drivers.train import build_model, evaluate, make_env

    cfg = _config()
    model = build_model(cfg, make_env(cfg))
    assert evaluate(LeanPolicy(model.policy), cfg, episodes=2) == evaluate(model, cfg, episodes=2)


@pytest.mark.slow
def test_native_training_runs_the_imitation_in_lock_step_and_is_deterministic() -> None:
    cfg = load_config(use_case="corrective", overrides={
        "timesteps": 0, "eval_every": 0, "n_envs": 3, "seed": 2, "scenario_overrides": {"duration": 4.0},
        "imitation": {"population": "default", "drivers": 2, "episodes": 2, "dagger_rounds": 1, "epochs": 2,
                      "value_epochs": 1, "situations": ["lane_keeping"], "situation_episodes": 1}})
    a, b = train(cfg, vec="native"), train(cfg, vec="native")
    for (ka, va), (kb, vb) in zip(a.model.policy.state_dict().items(), b.model.policy.state_dict().items(),
                                  strict=True):
        assert ka == kb
        np.testing.assert_array_equal(va.numpy(), vb.numpy(), err_msg=ka)
    assert a.imitation == b.imitation and a.imitation is not None
    assert [r["episodes"] for r in a.imitation["rounds"]] == [6, 6]      # 2 drivers × (2 training + 1 situation)
    assert 0.0 < a.imitation_seconds <= a.seconds


@pytest.mark.slow
def test_the_imitation_shows_its_progress_and_the_bar_changes_nothing(capsys) -> None:
    """``sharedenv train``'s imitation (and its final evaluation) under a progress bar: every episode and pass
    counted, the parameters those of a run without it."""
    cfg = load_config(use_case="corrective", overrides={
        "timesteps": 0, "eval_every": 1, "eval_episodes": 2, "seed": 5, "scenario_overrides": {"duration": 4.0},
        "imitation": {"population": "default", "drivers": 2, "episodes": 2, "dagger_rounds": 1, "epochs": 2,
                      "value_epochs": 1, "situations": ["lane_keeping"], "situation_episodes": 1}})
    quiet = train(cfg)
    assert capsys.readouterr().err == ""
    shown = train(cfg, progress=True)
    err = capsys.readouterr().err
    # 2 rounds × (2 drivers × (2 + 1 situation) episodes + 2 cloning passes) + 1 value pass
    assert "imitation, round 2/2: cloning" in err and "imitation: value pre-fit" in err and "17/17" in err
    assert "evaluation: 100%" in err and "2/2" in err
    for (ka, va), (kb, vb) in zip(quiet.model.policy.state_dict().items(),
                                  shown.model.policy.state_dict().items(), strict=True):
        assert ka == kb
        np.testing.assert_array_equal(va.numpy(), vb.numpy(), err_msg=ka)
    assert quiet.imitation == shown.imitation and quiet.evaluations == shown.evaluations


def test_multi_tensor_adam_is_the_one_tensor_adam_bit_for_bit() -> None:
    """ADAM_FOREACH (every optimizer of the training code) changes the speed, not a bit of the parameters."""
    import torch

    from sharedenv.drivers.imitation import ADAM_FOREACH

    torch.manual_seed(0)
    nets = [torch.nn.Sequential(torch.nn.Linear(7, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    start = {k: v.clone() for k, v in nets[0].state_dict().items()}
    opts = [torch.optim.Adam(nets[0].parameters(), lr=1e-2, weight_decay=1e-3, eps=1e-5, foreach=False),
            torch.optim.Adam(nets[1].parameters(), lr=1e-2, weight_decay=1e-3, eps=1e-5, **ADAM_FOREACH)]
    x, y = torch.randn(64, 7), torch.randn(64, 2)
    for _ in range(50):
        for net, opt in zip(nets, opts, strict=True):
            loss = torch.mean((net(x) - y) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    for (ka, a), (kb, b) in zip(nets[0].state_dict().items(), nets[1].state_dict().items(), strict=True):
        assert ka == kb and not torch.equal(a, start[ka])    # trained
        assert torch.equal(a, b), ka
