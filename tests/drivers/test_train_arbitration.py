"""Training a learned arbitration: teacher-guided training beats random actions on the full return and PPO keeps
the clone; one seed gives one set of weights; the config's and the CLI's defaults and errors."""

from __future__ import annotations

import dataclasses

import pytest

from sharedenv.cli.main import build_parser, main
from sharedenv.drivers.imitation import ImitationParams
from sharedenv.drivers.train import PpoParams
from sharedenv.drivers.train_arbitration import ArbitrationTrainConfig, train_arbitration
from sharedenv.validation import ConfigError

SMALL_PPO = PpoParams(learning_rate=1e-4, n_steps=256, batch_size=64, n_epochs=5, clip_range=0.1, log_std_init=-2.0,
                      net_arch=(32, 32))


@pytest.mark.slow
def test_a_short_teacher_guided_run_beats_random_actions_on_the_full_return(tmp_path):
    pytest.importorskip("stable_baselines3")
    config = ArbitrationTrainConfig(use_case="evasive", timesteps=512, eval_episodes=4, seed=1,
                                    scenario={"duration": 12.0}, ppo=SMALL_PPO,
                                    imitation=ImitationParams(episodes=3, dagger_rounds=1, epochs=20, value_epochs=5))
    record = train_arbitration(config, tmp_path / "a", command="test")
    ev = record["evaluation"]
    assert {ev[k]["first_seed"] for k in ("trained", "clone", "teacher", "random")} == {config.eval_seed}
    # the full return, crash and near-miss penalties included: random actions crash in every episode (≈ −52),
    # the clone of the rules avoids most crashes (≈ −15 with these seeds)
    assert ev["random"]["crashes"] == ev["random"]["episodes"]
    assert ev["trained"]["mean_return"] > ev["random"]["mean_return"] + 20.0
    assert ev["clone"]["crashes"] <= ev["teacher"]["crashes"] + 1           # the clone reproduces the teacher
    assert ev["trained"]["mean_return"] >= ev["clone"]["mean_return"] - 2.0   # PPO does not wreck the clone
    rounds = record["initialisation"]["rounds"]
    assert [r["driver"] for r in rounds] == ["teacher", "policy"] and rounds[1]["samples"] > rounds[0]["samples"]
    assert (tmp_path / "a.pt").is_file() and (tmp_path / "a.json").is_file()


@pytest.mark.slow
def test_teacher_guided_training_twice_with_one_seed_gives_identical_weights(tmp_path, capsys):
    """Also: the second run shows its progress bars (initialisation, PPO, evaluations), which change nothing."""
    pytest.importorskip("stable_baselines3")
    import torch

    config = ArbitrationTrainConfig(use_case="corrective", timesteps=128, eval_episodes=1, seed=3,
                                    scenario={"duration": 4.0},
                                    ppo=dataclasses.replace(SMALL_PPO, n_steps=128, batch_size=32, n_epochs=2),
                                    imitation=ImitationParams(episodes=2, dagger_rounds=1, epochs=3, value_epochs=2))
    records = [train_arbitration(cfg, tmp_path / name, progress=name == "b") for cfg, name in
               ((config, "a"), (config, "b"), (dataclasses.replace(config, seed=4), "c"))]
    err = capsys.readouterr().err
    # 2 rounds × (2 episodes + 3 cloning passes) + 2 value passes; 128 PPO steps; 1 seed × (trained, teacher, random)
    for bar in ("teacher initialisation: value pre-fit", "12/12", "corrective arbitration PPO", "128/128",
                "evaluation of the clone", "evaluation: 100%", "3/3"):
        assert bar in err, bar
    a, b, c = (torch.load(tmp_path / f"{name}.pt", weights_only=True) for name in "abc")
    assert set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)
    assert records[0]["initialisation"] == records[1]["initialisation"]
    assert records[0]["evaluation"] == records[1]["evaluation"]
    assert not all(torch.equal(a[k], c[k]) for k in a)        # the seed matters


def test_config_and_cli_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="use_case"):
        ArbitrationTrainConfig(use_case="parking")
    with pytest.raises(ConfigError, match="w_nope"):
        ArbitrationTrainConfig(reward={"w_nope": 1.0})
    with pytest.raises(ConfigError, match="init"):
        ArbitrationTrainConfig(init="oracle")
    with pytest.raises(ConfigError, match="imitation: population"):
        ArbitrationTrainConfig(imitation=ImitationParams(population="default"))
    assert main(["train-arbitration", "evasive", "--population", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: file not found" in capsys.readouterr().err
    bad = tmp_path / "r.toml"
    bad.write_text("w_crash = -3.0\n")
    assert main(["train-arbitration", "evasive", "--reward", str(bad)]) == 2
    assert "w_crash" in capsys.readouterr().err
    for args in (["--timesteps", "-1"], ["--init", "rules"], ["--dagger-rounds", "x"], ["--log-std-init", "3"],
                 ["--reward-scale", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(["train-arbitration", "evasive", *args])
        assert exc.value.code == 2
        assert args[0] in capsys.readouterr().err


def test_the_cli_defaults_are_the_config_defaults():
    parser = build_parser("train-arbitration")
    args = parser.parse_args(["train-arbitration", "evasive"])
    c = ArbitrationTrainConfig(use_case="evasive")
    assert (args.population, args.init, args.timesteps, args.seed, args.eval_episodes, args.reward_scale) == (
        c.population, c.init, c.timesteps, c.seed, c.eval_episodes, c.reward_scale)
    assert (args.dagger_rounds, args.teacher_episodes, args.bc_epochs, args.value_epochs) == (
        c.imitation.dagger_rounds, c.imitation.episodes, c.imitation.epochs, c.imitation.value_epochs)
    assert (args.learning_rate, args.n_steps, args.n_epochs, args.clip_range, args.log_std_init) == (
        c.ppo.learning_rate, c.ppo.n_steps, c.ppo.n_epochs, c.ppo.clip_range, c.ppo.log_std_init)
