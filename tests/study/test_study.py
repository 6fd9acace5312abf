"""Studies: determinism (byte-identical kpis.json across reruns and worker counts), resume, report, CLI.

The small study is evasive (events in every episode), 2 drivers × 1 event × 2 conditions, shortened to 12 s
(the motorcycle meets the ego at 6-11 s).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sharedenv.cli.main import main
from sharedenv.cli.study import parse_overrides
from sharedenv.episode_log import EpisodeLog
from sharedenv.study.digest import simulation_sources
from sharedenv.study.jobs import StudyConfig, StudyConfigError, arbitration_for, event_seed, make_jobs
from sharedenv.study.run import kpi_table, local_backend, run_study

SHORT = {"duration": 12.0}


def small(out: Path, workers: int = 1, **kw) -> StudyConfig:
    args = dict(use_case="evasive", n_drivers=2, n_events=1, workers=workers, out=str(out), overrides=SHORT)
    args.update(kw)
    return StudyConfig(**args)


class Counting:
    """A backend wrapping local_backend that counts the episodes it actually ran."""

    def __init__(self) -> None:
        self.jobs: list[str] = []

    def __call__(self, batches, workers):
        for results in local_backend(batches, workers):
            self.jobs.extend(r.job.stem for r in results)
            yield results


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "a"
    counting = Counting()
    result = run_study(small(out), progress=False, backend=counting)
    return out, result, counting


# ------------------------------------------------------------------------------------------------ jobs, seeds

def test_condition_names_map_to_the_papers_arbitrations():
    assert arbitration_for("shared", "corrective") == "fuzzy"
    assert arbitration_for("baseline", "corrective") == "baseline"
    assert arbitration_for("shared", "evasive") == "rules"
    assert arbitration_for("baseline", "evasive") == "manual"
    assert arbitration_for("fixed:4", "evasive") == "fixed:4"


def test_common_random_numbers_same_seeds_in_every_condition(tmp_path):
    cfg = StudyConfig(use_case="corrective", n_drivers=3, n_events=2,
                      conditions=("baseline", "shared", "fixed:4"), out=str(tmp_path), seed=7)
    jobs = make_jobs(cfg)
    assert len(jobs) == 3 * 2 * 3
    by_cond = {c: [(j.driver.name, j.event, j.seed) for j in jobs if j.condition == c]
               for c in cfg.conditions}
    assert by_cond["baseline"] == by_cond["shared"] == by_cond["fixed:4"]
    seeds = [s for _, _, s in by_cond["baseline"]]
    assert len(set(seeds)) == len(seeds)  # distinct events across drivers and event indices
    assert seeds[0] == event_seed(7, 0, 0) == event_seed(7, 0, 0)
    assert event_seed(8, 0, 0) != event_seed(7, 0, 0)
    assert {j.arbitration for j in jobs if j.condition == "shared"} == {"fuzzy"}



def test_repeated_exposure_is_the_event_index_in_every_condition(tmp_path):
    from sharedenv.study.digest import _fingerprint

    on = StudyConfig(use_case="evasive", n_drivers=2, n_events=3, out=str(tmp_path))
    off = StudyConfig(use_case="evasive", n_drivers=2, n_events=3, out=str(tmp_path), repeated_exposure=False)
    assert on.repeated_exposure is True and on.as_dict()["repeated_exposure"] is True
    assert off.as_dict()["repeated_exposure"] is False
    jobs_on, jobs_off = make_jobs(on), make_jobs(off)
    assert [j.exposure for j in jobs_on] == [j.event for j in jobs_on]
    assert {j.exposure for j in jobs_off} == {0}
    assert [(j.condition, j.seed, j.event) for j in jobs_on] == [(j.condition, j.seed, j.event) for j in jobs_off]
    sc = on.scenario_config()
    for a, b in zip(jobs_on, jobs_off, strict=True):
        fa, fb = (_fingerprint(j, "evasive", sc, on.action_mode, "code") for j in (a, b))
        assert (fa == fb) == (a.event == 0)     # exposure 0 either way: the same episode; k ≥ 1 never reused


def test_repeated_exposure_changes_only_later_episodes_is_recorded_and_traced(tmp_path):
    from sharedenv.study.trace import trace_episode
    from sharedenv.world.scenario import load_scenario

    kw = dict(n_drivers=1, n_events=2, conditions=("baseline", "shared"))
    run_study(small(tmp_path / "on", **kw), progress=False)
    assert main(["study", "evasive", "--drivers", "1", "--events", "2", "--workers", "1", "--set",
                 "duration=12.0", "--no-progress", "--no-repeated-exposure", "--out", str(tmp_path / "off")]) == 0
    for name, flag in (("on", True), ("off", False)):
        doc = json.loads((tmp_path / name / "study.json").read_text())
        assert doc["config"]["repeated_exposure"] is flag
    for cond in ("baseline", "shared"):
        logs = {name: [EpisodeLog.load(tmp_path / name / "episodes" / cond / f"D1_e{k:03d}.npz") for k in (0, 1)]
                for name in ("on", "off")}
        assert [lg.meta["exposure"] for lg in logs["on"]] == [0, 1]
        assert [lg.meta["exposure"] for lg in logs["off"]] == [0, 0]
        records = [json.loads((tmp_path / "on" / "episodes" / cond / f"D1_e{k:03d}.json").read_text())
                   for k in (0, 1)]
        assert [r["exposure"] for r in records] == [0, 1]
        for col in ("steering_angle", "e_y", "v_x"):
            np.testing.assert_array_equal(logs["on"][0][col], logs["off"][0][col], err_msg=col)
        assert not np.array_equal(logs["on"][1]["steering_angle"], logs["off"][1]["steering_angle"])
        evade = {name: [t for t, ev in logs[name][1].meta["driver_events"] if ev == "evade"]
                 for name in ("on", "off")}
        assert evade["on"] and evade["off"] and evade["on"][0] < evade["off"][0]   # the earlier reaction
    # the trace reruns episode k = 1 of the repeated-exposure study given its event index
    job = next(j for j in make_jobs(small(tmp_path / "on", **kw)) if j.event == 1 and j.condition == "baseline")
    log = trace_episode("evasive", job.driver, job.seed, "baseline", load_scenario("evasive", SHORT),
                        exposure=1)
    stored = EpisodeLog.load(tmp_path / "on" / "episodes" / f"{job.stem}.npz")
    assert log.meta["exposure"] == stored.meta["exposure"] == 1
    from sharedenv.episode_log import LOG_COLUMNS

    assert len(log) == len(stored) > 0
    for col in LOG_COLUMNS:
        if col != "nmpc_ms":  # wall clock (only measured in studies)
            np.testing.assert_array_equal(log[col], stored[col], err_msg=col)


@pytest.mark.parametrize("kwargs, field", [
    ({"n_events": 0}, "n_events"), ({"n_drivers": 9}, "n_drivers"), ({"workers": 0}, "workers"),
    ({"conditions": ("baseline", "nonsense")}, "conditions"), ({"conditions": ()}, "conditions"),
    ({"conditions": ("shared", "shared")}, "conditions"), ({"drivers": "no_such_population"}, "drivers"),
    ({"drivers": "surrogate:x"}, "drivers"), ({"overrides": {"duration": -1.0}}, "scenario"),
    ({"scenario": "corrective"}, "scenario"), ({"action_mode": "wheel"}, "action_mode"),
    ({"use_case": "parking"}, "use_case"), ({"kpi": {"off_road": 1.0}}, "kpi"),
    ({"kpi": {"near_miss_ttc": -0.2}}, "kpi"), ({"kpi": 3}, "kpi"),
    ({"repeated_exposure": 1}, "repeated_exposure"), ({"repeated_exposure": "no"}, "repeated_exposure"),
])
def test_invalid_config_names_the_field(tmp_path, kwargs, field):
    base = dict(use_case="evasive", out=str(tmp_path))
    base.update(kwargs)
    with pytest.raises(StudyConfigError) as err:
        StudyConfig(**base)
    assert err.value.field == field
    assert f"StudyConfig.{field}" in str(err.value)


def test_parse_overrides_dotted_keys_and_toml_values():
    assert parse_overrides(["duration=20", "driver.visibility=[150.0, 150.0]", "oncoming.count=1"]) == {
        "duration": 20, "driver": {"visibility": [150.0, 150.0]}, "oncoming": {"count": 1}}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["duration"])


def test_the_code_fingerprint_covers_the_simulation_and_nothing_else():
    names = set(simulation_sources())
    assert {"sharedenv.envs.shared_control", "sharedenv.control.nmpc.solver", "sharedenv.physics.steering",
            "sharedenv.control.arbitration.fuzzy", "sharedenv.world.scenario", "sharedenv.world.world",
            "sharedenv.world.traffic", "sharedenv.physics.vehicle", "sharedenv.drivers.scripted",
            "sharedenv.config"} <= names
    assert not names & {"sharedenv.study", "sharedenv.study.report", "sharedenv.study.stats", "sharedenv.study.trace",
                        "sharedenv.cli", "sharedenv.cli.main", "sharedenv.study.questionnaire",
                        "sharedenv.drivers.human", "sharedenv.scenario", "sharedenv.env"}
    assert all(p.is_file() and p.suffix == ".py" for p in simulation_sources().values())


# ------------------------------------------------------------------------------------------------ a study

def test_study_writes_every_output_and_runs_every_episode(study):
    out, result, counting = study
    for name in ("kpis.json", "events.csv", "report.md", "safety.png", "distributions.png", "trace.png",
                 "study.json", "timing.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert sorted(counting.jobs) == sorted(j.stem for j in make_jobs(result.config))
    assert result.episodes_run == 4 and result.episodes_resumed == 0
    kpis = json.loads((out / "kpis.json").read_text())
    assert set(kpis["conditions"]) == {"baseline", "shared"} and kpis["reference"] == "baseline"
    for c in ("baseline", "shared"):
        assert kpis["conditions"][c]["episodes"] == 2
        assert kpis["conditions"][c]["counts"]["overlapping"]["events"] == 2  # one invasion per episode
    assert kpis["tests"]["shared_vs_baseline"]["matched_events"] == 2       # the same situations in both
    # the env got the condition's arbitration
    metas = {c: EpisodeLog.load(next((out / "episodes" / c).glob("*.npz"))).meta
             for c in ("baseline", "shared")}
    assert metas["baseline"]["arbitration"] == "manual" and metas["shared"]["arbitration"] == "rules"


def test_report_renders_all_sections(study):
    out, result, _ = study
    text = (out / "report.md").read_text()
    for section in ("# Evasive study", "## Safety assessment (Table 4 layout)",
                    "## Does the compared condition improve", "## Distributions over events", "## Beyond the paper",
                    "## Statistical tests",
                    "### shared vs baseline", "## Figures", "(safety.png)", "(distributions.png)",
                    "(trace.png)", "## Definitions"):
        assert section in text, section
    table = kpi_table(result.kpis)
    assert table.startswith("## Safety assessment (Table 4 layout), overlapping")
    assert "exclusive" in table and "not enough events (2 matched < 20)" in table
    assert "| 2.1 | # Evasion events |" in table and "paper baseline" in table and "| 72 | 81 |" in table


def _keys(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield f"{prefix}{k}"
            yield from _keys(v, f"{prefix}{k}.")
    elif isinstance(obj, list):
        for v in obj:
            yield from _keys(v, prefix)


def test_timing_json_holds_the_wall_clock_and_kpis_json_none(study):
    out, result, _ = study
    timing = json.loads((out / "timing.json").read_text())
    assert timing["episodes"] == 4 and timing["workers"] == 1 and timing["run_time_s"] > 0
    assert timing["nmpc_solve_ms"]["n"] > 0 and timing["nmpc_solve_ms"]["max"] > 0  # the NMPC ran, measured
    assert timing["episode_wall_time_s"]["n"] == 4
    keys = list(_keys(json.loads((out / "kpis.json").read_text())))
    assert keys
    forbidden = ("wall", "_ms", "solve", "run_time", "elapsed", "seconds")
    assert not [k for k in keys if any(f in k.split(".")[-1] for f in forbidden)]


@pytest.mark.slow
def test_kpis_json_is_byte_identical_across_reruns_and_worker_counts(study, tmp_path, capsys):
    out, _, _ = study
    reference = (out / "kpis.json").read_bytes()
    rerun = run_study(small(tmp_path / "rerun"), progress=False)  # same process: cached envs reused
    assert rerun.episodes_run == 4
    assert (tmp_path / "rerun" / "kpis.json").read_bytes() == reference
    code = main(["study", "evasive", "--drivers", "2", "--events", "1", "--set", "duration=12.0",
                 "--workers", "2", "--out", str(tmp_path / "two"), "--no-progress"])
    assert code == 0
    assert (tmp_path / "two" / "kpis.json").read_bytes() == reference
    assert (tmp_path / "two" / "events.csv").read_bytes() == (out / "events.csv").read_bytes()
    printed = capsys.readouterr().out
    assert "Safety assessment (Table 4 layout)" in printed and "paper SC" in printed
    from sharedenv.study.run import LocalPool

    with LocalPool() as pool:   # 2 workers, tasks of 3 episodes and of 1 (the progress advances per task)
        batched = run_study(small(tmp_path / "batched", workers=2), progress=False, backend=pool, batch_size=3)
    assert batched.episodes_run == 4
    assert (tmp_path / "batched" / "kpis.json").read_bytes() == reference
    other_seed = run_study(small(tmp_path / "seed1", seed=1), progress=False)
    assert (tmp_path / "seed1" / "kpis.json").read_bytes() != reference
    assert other_seed.episodes_run == 4


def test_resume_skips_finished_episodes_and_recomputes_corrupt_ones(study, tmp_path):
    out, _, _ = study
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    reference = (out / "kpis.json").read_bytes()

    def rerun():
        counting = Counting()
        result = run_study(small(copy), progress=False, backend=counting)
        return result, counting.jobs

    result, ran = rerun()  # everything stored: nothing runs
    assert ran == [] and result.episodes_resumed == 4
    assert (copy / "kpis.json").read_bytes() == reference

    episodes = copy / "episodes"
    (episodes / "shared" / "D1_e000.json").unlink()  # interrupted before the record was written
    (episodes / "baseline" / "D2_e000.npz").write_bytes(b"not a zip file")  # corrupt log
    record = json.loads((episodes / "baseline" / "D1_e000.json").read_text())
    record["kpis"]["driver_effort"] = 123.0  # stale KPIs (e.g. older definitions): recomputed from the log,
    (episodes / "baseline" / "D1_e000.json").write_text(json.dumps(record))  # the episode is not re-run
    result, ran = rerun()
    assert sorted(ran) == ["baseline/D2_e000", "shared/D1_e000"]
    assert result.episodes_run == 2 and result.episodes_resumed == 2
    assert (copy / "kpis.json").read_bytes() == reference
    log = EpisodeLog.load(episodes / "baseline" / "D2_e000.npz")
    assert len(log) > 0 and np.isfinite(log["e_y"]).all()

    # another configuration never reuses these files (fingerprint: the scenario changed)
    counting = Counting()
    run_study(small(copy, overrides={"duration": 11.0}), progress=False, backend=counting)
    assert len(counting.jobs) == 4


# ------------------------------------------------------------------------------------------------ CLI errors

@pytest.mark.parametrize("argv, flag", [
    (["--drivers", "0"], "--drivers"), (["--drivers", "x"], "--drivers"), (["--drivers", "99"], "--drivers"),
    (["--events", "-1"], "--events"), (["--workers", "0"], "--workers"), (["--seed", "-3"], "--seed"),
    (["--conditions", "baseline,nonsense"], "--conditions"), (["--conditions", "baseline,"], "--conditions"),
    (["--population", "no_such_population"], "--population"), (["--set", "duration=-1.0"], "--set"),
    (["--set", "duration"], "--set"), (["--scenario", "corrective"], "--scenario"),
    (["--kpi", "nonsense=1"], "--kpi"), (["--kpi", "off_road_evasive=0"], "--kpi"), (["--kpi", "x"], "--kpi"),
])
def test_cli_bad_arguments_exit_2_naming_the_argument(argv, flag, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["study", "evasive", "--out", str(tmp_path), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument " in err and flag in err.split("argument ", 1)[1].split(":")[0], err
    assert not (tmp_path / "kpis.json").exists()


def test_cli_unknown_use_case_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["study", "parking"])
    assert exc.value.code == 2
    assert "use_case" in capsys.readouterr().err


def test_recorded_sessions_are_scored_like_the_simulated_study(study, tmp_path, capsys):
    out, _, _ = study
    sessions = tmp_path / "sessions"
    for npz in sorted((out / "episodes").glob("*/*.npz")):  # the study's logs, laid out as recorded sessions
        driver = npz.stem.split("_")[0]
        (sessions / driver).mkdir(parents=True, exist_ok=True)
        shutil.copy(npz, sessions / driver / f"{npz.parent.name}_{npz.stem}.episode.npz")
    result = run_study(small(tmp_path / "scored", drivers=str(sessions)), progress=False)
    assert result.episodes_run == 0 and result.episodes_resumed == 0 and result.episodes_scored == 4
    assert (tmp_path / "scored" / "kpis.json").read_bytes() == (out / "kpis.json").read_bytes()
    assert (tmp_path / "scored" / "trace.png").is_file()
    with pytest.raises(StudyConfigError, match="episode.npz"):
        small(tmp_path / "x", drivers=str(tmp_path / "scored"))  # a folder without sessions
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:  # no session of that condition
        main(["study", "evasive", "--population", str(sessions), "--conditions", "baseline,fixed:4",
              "--out", str(tmp_path / "y"), "--no-progress"])
    assert exc.value.code == 2 and "argument --conditions" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ events, defaults

def test_kpi_thresholds_are_a_study_option_and_change_the_scoring_only(study, tmp_path):
    out, result, _ = study
    strict = run_study(small(tmp_path / "strict", kpi={"off_road_evasive": 0.01}), progress=False)
    assert strict.kpis["kpi_config"]["off_road_evasive"] == 0.01
    # the same episodes (same logs), scored with another threshold: every evasion that moved is an off-road
    for c in ("baseline", "shared"):
        a = result.kpis["conditions"][c]["counts"]["overlapping"]
        b = strict.kpis["conditions"][c]["counts"]["overlapping"]
        assert b["events"] == a["events"] and b["off_roads"] >= a["off_roads"]
    assert sum(strict.kpis["conditions"][c]["counts"]["overlapping"]["off_roads"] for c in ("baseline", "shared")) \
        > sum(result.kpis["conditions"][c]["counts"]["overlapping"]["off_roads"] for c in ("baseline", "shared"))


def test_the_default_study_size_per_use_case():
    assert StudyConfig(use_case="corrective").n_events == 10
    assert StudyConfig(use_case="evasive").n_events == 8
    assert StudyConfig(use_case="evasive", n_events=3).n_events == 3
    assert len(make_jobs(StudyConfig(use_case="corrective"))) == 8 * 10 * 2


def test_a_real_corrective_event_is_the_same_situation_in_both_conditions():
    """Real episodes (driver D2, first event seed): the driver's intent starts the attempt at the same step
    in both conditions, and the scheduled meetings make the same events, whatever the automation did."""
    import gymnasium as gym

    import sharedenv  # noqa: F401
    from sharedenv.drivers import load_population
    from sharedenv.kpi import events
    from sharedenv.study.run import run_episode

    driver = load_population("default")[1]
    seed = event_seed(0, 1, 0)
    found = {}
    for cond in ("baseline", "shared"):
        env = gym.make("sharedenv/Corrective-v1", arbitration=arbitration_for(cond, "corrective"))
        log = run_episode(env, driver, seed)
        env.close()
        assert any(name == "overtake" for _, name in log.meta["driver_events"])
        found[cond] = {e.key: e for e in events(log, "corrective")}
    assert found["baseline"] and set(found["baseline"]) == set(found["shared"])
    for key in found["baseline"]:
        assert found["baseline"][key].t_start == found["shared"][key].t_start
