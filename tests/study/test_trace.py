"""``sharedenv trace``: driver selection, the figure, reproducing a study's episode, argument errors."""

from __future__ import annotations

import numpy as np
import pytest

from sharedenv.cli.main import main
from sharedenv.drivers import load_population
from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog
from sharedenv.study.jobs import StudyConfig, make_jobs
from sharedenv.study.run import run_study
from sharedenv.study.trace import pick_driver, trace_episode
from sharedenv.world.scenario import load_scenario

SHORT = ["--set", "duration=12.0"]
SHORT_OVR = {"duration": 12.0}


def test_pick_driver_by_index_or_name():
    pop = load_population("default")
    assert pick_driver(pop, "1") is pop[0]
    assert pick_driver(pop, "8") is pop[7]
    assert pick_driver(pop, "D3") is pop[2]
    for bad in ("0", "9", "D42", "driver"):
        with pytest.raises(ValueError, match="allowed 1..8"):
            pick_driver(pop, bad)


def test_trace_cli_draws_the_figure_and_saves_the_log(tmp_path, capsys):
    png, npz = tmp_path / "trace.png", tmp_path / "ep.npz"
    code = main(["trace", "evasive", "--driver", "D2", "--seed", "5", *SHORT, "--out", str(png),
                 "--log", str(npz)])
    assert code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log = EpisodeLog.load(npz)
    assert log.meta["arbitration"] == "rules" and log.meta["seed"] == 5  # "shared" = the paper's evasive SC
    out = capsys.readouterr().out
    assert "driver D2, seed 5, shared (rules), exposure 0" in out and f"trace: {png}" in out
    assert log.meta["exposure"] == 0


def test_trace_reproduces_the_study_episode(tmp_path):
    cfg = StudyConfig(use_case="evasive", n_drivers=2, n_events=1, conditions=("baseline",), workers=1,
                      out=str(tmp_path / "study"), overrides={"duration": 12.0})
    run_study(cfg, progress=False)
    job = next(j for j in make_jobs(cfg) if j.driver.name == "D2")
    stored = EpisodeLog.load(tmp_path / "study" / "episodes" / f"{job.stem}.npz")
    log = trace_episode("evasive", job.driver, job.seed, "baseline", load_scenario("evasive", SHORT_OVR))
    assert len(log) == len(stored) > 0
    for k in LOG_COLUMNS:
        if k != "nmpc_ms":  # wall clock (only measured in studies)
            np.testing.assert_array_equal(log[k], stored[k], err_msg=k)



@pytest.mark.parametrize("argv, flag", [
    (["--driver", "9", "--seed", "1"], "--driver"), (["--driver", "D1", "--seed", "-1"], "--seed"),
    (["--driver", "D1", "--seed", "1", "--arbitration", "nonsense"], "--arbitration"),
    (["--driver", "D1", "--seed", "1", "--exposure", "-1"], "--exposure"),
    (["--driver", "D1", "--seed", "1", "--population", "no_such_population"], "--population"),
    (["--driver", "D1", "--seed", "1", "--set", "duration=-2"], "--set"),
    (["--seed", "1"], "--driver"),
])
def test_trace_cli_bad_arguments_exit_2(argv, flag, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["trace", "evasive", "--out", str(tmp_path / "t.png"), *argv])
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err
    assert not (tmp_path / "t.png").exists()
