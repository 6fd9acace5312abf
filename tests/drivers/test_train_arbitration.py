"""Training a learned arbitration: a short PPO run beats random actions on fixed seeds; the CLI's errors."""

from __future__ import annotations

import pytest

from sharedenv.cli.main import main
from sharedenv.drivers.train import PpoParams
from sharedenv.drivers.train_arbitration import ArbitrationTrainConfig, train_arbitration
from sharedenv.validation import ConfigError


@pytest.mark.slow
def test_a_short_training_run_beats_random_actions(tmp_path):
    pytest.importorskip("stable_baselines3")
    # the dense KPI terms only (TTC margin, deviation, conflict, effort, authority): the event penalties need far
    # longer runs to move (docs/learned-arbitration.md), a few thousand steps must already improve on these
    dense = {"w_crash": 0.0, "w_near_miss": 0.0, "w_off_road": 0.0}
    config = ArbitrationTrainConfig(use_case="evasive", timesteps=3072, eval_episodes=6, seed=1, reward=dense,
                                    ppo=PpoParams(n_steps=1024, batch_size=128, n_epochs=5, log_std_init=-0.5,
                                                  net_arch=(32, 32)))
    record = train_arbitration(config, tmp_path / "a", command="test")
    trained, random = record["evaluation"]["trained"], record["evaluation"]["random"]
    assert trained["first_seed"] == random["first_seed"] == config.eval_seed       # the same fixed seeds
    assert trained["mean_return"] > random["mean_return"] + 0.1      # ≈ −1.57 vs −1.79 with these seeds
    assert (tmp_path / "a.pt").is_file() and (tmp_path / "a.json").is_file()


def test_config_and_cli_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="use_case"):
        ArbitrationTrainConfig(use_case="parking")
    with pytest.raises(ConfigError, match="w_nope"):
        ArbitrationTrainConfig(reward={"w_nope": 1.0})
    assert main(["train-arbitration", "evasive", "--population", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: file not found" in capsys.readouterr().err
    bad = tmp_path / "r.toml"
    bad.write_text("w_crash = -3.0\n")
    assert main(["train-arbitration", "evasive", "--reward", str(bad)]) == 2
    assert "w_crash" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["train-arbitration", "evasive", "--timesteps", "0"])
    assert exc.value.code == 2
