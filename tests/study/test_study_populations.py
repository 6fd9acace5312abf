"""Studies over populations of every driver kind: surrogates, and scripted + surrogate + recorded mixed."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from sharedenv.study.jobs import StudyConfig, StudyConfigError, make_jobs  # noqa: E402
from sharedenv.study.run import StudyResult, run_study  # noqa: E402

SHORT = {"duration": 12.0}


def _run(tmp_path: Path, population: str, workers: int, name: str, **kw: object) -> StudyResult:
    cfg = StudyConfig(use_case="corrective", drivers=population, n_events=1, workers=workers,
                      out=str(tmp_path / name), overrides=SHORT, **kw)  # type: ignore[arg-type]
    return run_study(cfg, progress=False)


@pytest.mark.slow
def test_surrogate_population_study_is_byte_identical_across_worker_counts(tmp_path: Path) -> None:
    one = _run(tmp_path, "surrogates-corrective", 1, "w1", n_drivers=2)
    two = _run(tmp_path, "surrogates-corrective", 2, "w2", n_drivers=2)
    assert one.episodes_run == two.episodes_run == 2 * 1 * 2
    assert one.paths["kpis"].read_bytes() == two.paths["kpis"].read_bytes()
    assert sorted({r.driver for recs in one.records.values() for r in recs}) == ["S1", "S2"]
    # a rerun resumes every episode (the fingerprint includes the zip's digest) and writes the same bytes
    again = _run(tmp_path, "surrogates-corrective", 1, "w1", n_drivers=2)
    assert again.episodes_resumed == 4 and again.paths["kpis"].read_bytes() == one.paths["kpis"].read_bytes()


def _mixed(tmp_path: Path, sessions_shared: str, sessions_baseline: str) -> Path:
    text = f'''description = "a scripted driver, a surrogate and a recorded participant in one study"
[[driver]]
name = "D1"

[[driver]]
kind = "surrogate"
name = "S1"
surrogate = "corrective-ppo"

[[driver]]
kind = "recorded"
name = "P01"
[driver.sessions]
shared = ["{sessions_shared}"]
baseline = ["{sessions_baseline}"]
'''
    path = tmp_path / "mixed.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.slow
def test_mixed_population_runs_in_one_study(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Scripted + surrogate drivers are simulated with common random numbers, the recorded participant's
    sessions are scored under the conditions the file names; one report over all three."""
    from sharedenv.cli.main import main

    source = _run(tmp_path, "default", 1, "source", n_drivers=1)     # episodes to stand in for recorded ones
    for cond in ("baseline", "shared"):
        folder = tmp_path / "P01" / cond
        folder.mkdir(parents=True)
        for npz in sorted((Path(source.paths["kpis"]).parent / "episodes" / cond).glob("*.npz")):
            shutil.copy(npz, folder / f"{npz.stem}.episode.npz")
    pop = _mixed(tmp_path, "P01/shared", "P01/baseline")
    cfg = StudyConfig(use_case="corrective", drivers=str(pop), n_events=1, workers=1, out=str(tmp_path / "mixed"),
                      overrides=SHORT)
    assert sorted({j.driver.name for j in make_jobs(cfg)}) == ["D1", "S1"]         # P01 is scored, not driven
    assert main(["study", "corrective", "--population", str(pop), "--events", "1", "--workers", "1",
                 "--set", "duration=12.0", "--out", str(tmp_path / "mixed"), "--no-progress"]) == 0
    assert "4 episodes run, 0 resumed, 2 recorded scored" in capsys.readouterr().out
    result = run_study(cfg, progress=False)                       # resumes the CLI's episodes
    for cond in ("baseline", "shared"):
        drivers = [r.driver for r in result.records[cond]]
        assert drivers.count("D1") == drivers.count("S1") == drivers.count("P01") == 1, drivers
    # the recorded participant's sessions are the source study's, scored the same way
    src = {(r.seed, r.kpis.as_dict()["events"].__repr__()) for r in source.records["shared"]}
    got = {(r.seed, r.kpis.as_dict()["events"].__repr__()) for r in result.records["shared"] if r.driver == "P01"}
    assert got == src
    assert (tmp_path / "mixed" / "report.md").is_file()


def test_recorded_session_under_the_wrong_arbitration_is_refused(tmp_path: Path) -> None:
    from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog
    from sharedenv.study.run import _recorded_records

    log = EpisodeLog(meta={"use_case": "corrective", "arbitration": "baseline", "seed": 1})
    log.append({k: 0.0 for k in LOG_COLUMNS})
    (tmp_path / "P01").mkdir()
    log.save(tmp_path / "P01" / "a.episode.npz")
    pop = _mixed(tmp_path, "P01", "P01")           # the baseline session listed under "shared" too
    cfg = StudyConfig(use_case="corrective", drivers=str(pop), n_events=1, workers=1, out=str(tmp_path / "o"),
                      overrides=SHORT)
    with pytest.raises(StudyConfigError, match=r"a\.episode\.npz: recorded in 'corrective' under arbitration "
                                               r"'baseline'; driver 'P01' lists it for condition 'shared'"):
        _recorded_records(cfg)


def test_surrogate_in_the_wrong_action_mode_or_use_case_is_a_config_error() -> None:
    with pytest.raises(StudyConfigError, match=r"surrogate 'S1' .* acts in 'angle\+pedal'"):
        StudyConfig(use_case="corrective", drivers="surrogates-corrective", action_mode="angle")
    with pytest.raises(StudyConfigError, match=r"trained on 'corrective', the study is 'evasive'"):
        StudyConfig(use_case="evasive", drivers="surrogates-corrective")
