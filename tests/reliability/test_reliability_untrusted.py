"""Reliability: untrusted inputs and lost results, one test per class of problem (README, Reliability).

Numerical failures are their own terminal status; user decisions are validated whatever their type; configs
take only values they can mean; file names are injective; output folders and paths are checked before any work
and a study never overwrites somebody else's files; stored records of the wrong shape are re-run; CLI errors are
one line with exit code 2; requests that would run for days are refused; shipped names are never shadowed.
"""

from __future__ import annotations

import math
import stat
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.cli.main import main
from sharedenv.config import PlantConfig, VehicleParams
from sharedenv.control.arbitration.base import ArbitrationDecision
from sharedenv.drivers.scripted import DriverParams
from sharedenv.envs.shared_control import CorrectiveEnv
from sharedenv.episode_log import EpisodeLog
from sharedenv.files import check_output_path, load_toml, safe_file_name, save_with_fallback, write_atomic
from sharedenv.study.jobs import Job, StudyConfig, StudyConfigError
from sharedenv.study.stats import EXACT_MAX_PAIRS, paired_wilcoxon
from sharedenv.study.storage import STUDY_MARKER, _load, claim_study_folder
from sharedenv.validation import ConfigError
from sharedenv.world.scenario import load_scenario

N = 30      # the corrective NMPC horizon


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


# ------------------------------------------------------------------------------------------ numerical health

def test_a_non_finite_plant_state_ends_the_episode_as_a_numerical_failure_not_a_crash(tmp_path: Path) -> None:
    env = CorrectiveEnv(scenario={"duration": 2.0})
    env.reset(seed=3)
    for _ in range(4):
        env.step(np.zeros(1, dtype=np.float32))
    advance = env.plant.advance

    def poisoned(*args: Any) -> Any:
        out = advance(*args)
        env.plant.state[4] = np.nan          # v_y: what m = 1e-3 kg or C = 1e9 N/rad used to produce
        return out
    env.plant.advance = poisoned              # type: ignore[method-assign]
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert terminated and not truncated and reward == 0.0
    assert "numerical failure at t = 0.250 s" in info["numerical_failure"]
    assert info["kpis"]["diverged"] is True and info["kpis"]["crashed"] is False
    assert np.isfinite(obs).all() and info["kpis"]["l"] == 4     # the log stops at the last finite step
    saved = EpisodeLog.load(env.episode_log.save(tmp_path / "ep.npz"))
    assert saved.meta["numerical_failure"] == info["numerical_failure"]
    env.plant.advance = advance               # type: ignore[method-assign]
    env.reset(seed=3)                         # the env is usable again
    assert np.isfinite(env.step(np.zeros(1, dtype=np.float32))[0]).all()


def test_the_health_pre_test_never_disagrees_with_the_squared_norm() -> None:
    """``math.hypot`` below _HEALTHY_NORM passes a state only when the dot product does; near the limit, at it and
    beyond (NaN, inf) the dot product decides, so the episode ends exactly where it always did."""
    from sharedenv.envs import shared_control as sc

    rng = np.random.default_rng(0)
    for scale in (1.0, 1e3, 2.7e5, sc._DIVERGED * (1.0 - 1e-9), sc._DIVERGED, sc._DIVERGED * (1.0 + 1e-15), 1e300):
        for _ in range(200):
            x = rng.standard_normal(13)
            x *= scale / np.linalg.norm(x)
            pre = math.hypot(*x.tolist()) < sc._HEALTHY_NORM
            dot = bool(x.dot(x) < sc._DIVERGED_SQ)
            assert (pre or dot) == dot, scale      # the step's test: the pre-test passes only what the dot does
    for bad in (math.nan, math.inf):
        x = np.zeros(13)
        x[4] = bad
        assert not math.hypot(*x.tolist()) < sc._HEALTHY_NORM


def test_a_healthy_episode_is_not_diverged() -> None:
    env = CorrectiveEnv(scenario={"duration": 0.3})
    env.reset(seed=1)
    done, info = False, {}
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
        done = term or trunc
    assert info["kpis"]["diverged"] is False and "numerical_failure" not in info


@pytest.mark.parametrize("vehicle", [{"m": 1e-3}, {"Cf": 1e9}, {"Cr": 1.0}, {"J": 1e-9}, {"kr": 0.5},
                                     {"lf": 50.0}])
def test_implausible_plant_parameters_are_refused(vehicle: dict[str, float]) -> None:
    key = next(iter(vehicle))
    with pytest.raises(ConfigError, match=rf"VehicleParams\.{key} = .* allowed \["):
        CorrectiveEnv(plant={"vehicle": vehicle})


def test_a_boolean_seed_is_refused() -> None:
    env = CorrectiveEnv(scenario={"duration": 0.2})
    with pytest.raises(ValueError, match="seed = True"):
        env.reset(seed=True)


def test_config_keywords_take_an_instance_or_a_table_only() -> None:
    assert CorrectiveEnv(plant={"vehicle": {"m": 1500.0}}).plant_config.vehicle.m == 1500.0
    assert CorrectiveEnv(plant=PlantConfig(vehicle=VehicleParams(m=1600.0))).plant_config.vehicle.m == 1600.0
    for kwargs in ({"plant": 5}, {"plant": {"vehicle": {"mass": 1.0}}}, {"reward": "high"}, {"kpi": [1]},
                   {"measure_time": "no"}, {"measure_time": 1}):
        with pytest.raises(ConfigError):
            CorrectiveEnv(**kwargs)


# ------------------------------------------------------------------------------------------ user decisions

class _Duck:
    """A user arbitration returning any object with the decision's attributes."""

    uses_predictions = False

    def __init__(self, **fields: Any) -> None:
        self.fields = {"authority": 3.0, "ey_lower": np.full(N + 1, -1.0), "ey_upper": np.full(N + 1, 4.0),
                       "mode": "assist", **fields}

    def reset(self) -> None:
        pass

    def decide(self, ctx: Any) -> Any:
        return SimpleNamespace(**self.fields)


def test_a_duck_typed_decision_is_accepted_when_valid() -> None:
    env = CorrectiveEnv(arbitration=_Duck(), scenario={"duration": 0.2})
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["authority"] == 3.0


@pytest.mark.parametrize(("fields", "named"), [
    ({"authority": float("nan")}, "authority"), ({"authority": True}, "authority"), ({"authority": "3"}, "authority"),
    ({"ey_lower": np.full(N + 1, np.nan)}, "ey_lower"), ({"ey_upper": [1.0, 2.0]}, "ey_upper"),
    ({"ey_upper": ["a"] * (N + 1)}, "ey_upper"), ({"mode": 3}, "mode"), ({"mode": "fly"}, "mode"),
])
def test_a_bad_duck_typed_decision_raises_before_the_plant_moves(fields: dict[str, Any], named: str) -> None:
    env = CorrectiveEnv(arbitration=_Duck(**fields), scenario={"duration": 0.2})
    env.reset(seed=0)
    state = env.plant.state.copy()
    with pytest.raises(ValueError, match=named):
        env.step(np.zeros(1, dtype=np.float32))
    assert np.array_equal(env.plant.state, state)


def test_a_decision_without_the_attributes_is_refused() -> None:
    class Bare(_Duck):
        def decide(self, ctx: Any) -> Any:
            return 3.0
    env = CorrectiveEnv(arbitration=Bare(), scenario={"duration": 0.2})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="ArbitrationDecision"):
        env.step(np.zeros(1, dtype=np.float32))
    assert isinstance(ArbitrationDecision(1.0, np.zeros(N + 1), np.ones(N + 1), "assist").authority, float)


# ------------------------------------------------------------------------------------------ names and values

@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.text(max_size=12), st.text(max_size=12))
def test_the_file_name_mapping_is_injective_and_stays_in_its_folder(a: str, b: str) -> None:
    fa, fb = safe_file_name(a), safe_file_name(b)
    assert (fa == fb) == (a == b)
    for f in (fa, fb):
        assert f and "/" not in f and "\\" not in f and not f.startswith(".") and f.isascii()


def test_drivers_differing_in_replaced_characters_do_not_share_files() -> None:
    stems = {Job("shared", "fuzzy", 0, DriverParams(name=n), 0, 1).stem for n in ("D 1", "D_1", "D/1", "D1")}
    assert len(stems) == 4


@pytest.mark.parametrize("name", ["a\x00b", "", "   ", "new\nline", "x" * 201])
def test_unusable_names_are_refused(name: str) -> None:
    with pytest.raises(ConfigError, match="DriverParams.name"):
        DriverParams(name=name)
    with pytest.raises(StudyConfigError):
        StudyConfig(conditions=("baseline", name))


@pytest.mark.parametrize(("field", "value"), [("seed", True), ("n_events", True), ("workers", False),
                                              ("n_events", 10**9), ("seed", -1), ("repeated_exposure", "yes")])
def test_study_fields_take_only_what_they_can_mean(field: str, value: Any) -> None:
    with pytest.raises(StudyConfigError, match=field):
        StudyConfig(**{field: value})


def test_a_road_shorter_than_the_episode_is_refused() -> None:
    with pytest.raises(ConfigError, match="road.length = 500.0 m is shorter than the episode"):
        load_scenario("corrective", overrides={"road": {"length": 500.0}})
    assert load_scenario("corrective", overrides={"road": {"length": 1250.0}}).road.length == 1250.0


@pytest.mark.parametrize("argv", [
    ["study", "corrective", "--seed", "١٢"], ["study", "corrective", "--events", "٣"],
    ["study", "corrective", "--events", "1000000000"], ["study", "corrective", "--drivers", "1e3"],
    ["play", "corrective", "--gain", "nan"], ["play", "corrective", "--deadzone", "inf"],
    ["train", "corrective", "--seed", "True"], ["train", "corrective", "--reaction-time", "nan"],
])
def test_cli_numbers_are_ascii_finite_and_bounded(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _cli(argv, capsys)
    assert rc == 2 and "error:" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------------ safe files

def test_toml_with_a_bom_loads_and_non_utf8_is_one_error(tmp_path: Path) -> None:
    good = tmp_path / "bom.toml"
    good.write_bytes(b"\xef\xbb\xbfduration = 20.0\n")
    assert load_scenario(good).duration == 20.0
    bad = tmp_path / "latin1.toml"
    bad.write_bytes("description = 'caf\xe9'\n".encode("latin-1"))
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_toml(bad)
    with pytest.raises(ConfigError, match="is not a regular file"):
        load_toml(tmp_path)


def test_cli_bad_files_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"[[driver]]\nname = '\xe9'\n")
    rc, err = _cli(["study", "corrective", "--population", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "not a UTF-8 text file" in err and "Traceback" not in err
    rc, err = _cli(["trace", "corrective", "--scenario", str(bad)], capsys)
    assert rc == 2 and "Traceback" not in err


def test_the_atomic_writer_sets_the_mode_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    p = write_atomic(tmp_path / "a" / "x.json", "{}")
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    write_atomic(p, b"[]", mode=0o600)
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and p.read_text() == "[]"
    assert sorted(f.name for f in p.parent.iterdir()) == ["x.json"]


def test_an_interrupted_atomic_write_leaves_nothing_behind_even_right_after_creating_its_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C (KeyboardInterrupt) while the data is written, and right after the temporary file was created
    (before the writer knows its descriptor): no file is left; the target keeps its old content."""
    import os

    target = write_atomic(tmp_path / "x.json", "old")

    def interrupted(fh: Any) -> None:
        fh.write(b"partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, interrupted)

    def failing(fh: Any) -> None:          # the writer's own FileExistsError: still our temporary file to remove
        raise FileExistsError("raised by the data callable")

    with pytest.raises(FileExistsError):
        write_atomic(target, failing)
    real_open = os.open

    def created_then_interrupted(*args: Any, **kwargs: Any) -> int:
        real_open(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "open", created_then_interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, "new")
    monkeypatch.undo()
    assert sorted(f.name for f in tmp_path.iterdir()) == ["x.json"] and target.read_text() == "old"


def test_the_atomic_writer_never_touches_a_temporary_file_it_did_not_create(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import os
    import secrets

    monkeypatch.setattr(secrets, "token_hex", lambda n: "same")
    foreign = tmp_path / f".x.json.{os.getpid()}.same.tmp"
    foreign.write_text("another writer's")
    with pytest.raises(FileExistsError):
        write_atomic(tmp_path / "x.json", "mine")
    assert foreign.read_text() == "another writer's" and not (tmp_path / "x.json").exists()


def test_output_paths_are_checked_before_any_work(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    for bad, named in ((tmp_path, "is a folder"), (tmp_path / "file" / "out.npz", "is a file, not a folder")):
        with pytest.raises(ConfigError, match=named):
            check_output_path(bad)
    assert check_output_path(tmp_path / "new" / "deeper" / "out.npz").name == "out.npz"


def test_a_failed_save_goes_to_the_fallback_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    written: list[Path] = []

    def save(path: Path) -> Path:
        if path.parent == tmp_path:
            raise PermissionError(13, "Permission denied")
        written.append(path)
        return path
    out = save_with_fallback(save, tmp_path / "session.npz")
    assert written == [out] and out.name.startswith("session-") and out.suffix == ".npz"
    assert "saving to" in capsys.readouterr().err


def test_play_checks_out_before_driving(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No window is opened (the check comes first): a folder or a path below a file gives exit 2."""
    (tmp_path / "file").write_text("x")
    for out in (tmp_path, tmp_path / "file" / "s.npz"):
        rc, err = _cli(["play", "corrective", "--out", str(out)], capsys)
        assert rc == 2 and "--out" in err and "Traceback" not in err


def test_train_refuses_an_unknown_arbitration_before_training(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("stable_baselines3")
    rc, err = _cli(["train", "corrective", "--arbitration", "no-such", "--out", str(tmp_path / "x.zip")], capsys)
    assert rc == 2 and "no-such" in err and not (tmp_path / "x.zip").exists()


# ------------------------------------------------------------------------------------------ study folders

def test_a_study_writes_only_into_its_own_folder(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("my own report")
    with pytest.raises(StudyConfigError, match="no study wrote"):
        claim_study_folder(mine)
    assert (mine / "report.md").read_text() == "my own report"
    (tmp_path / "afile").write_text("x")
    with pytest.raises(StudyConfigError, match="is a file"):
        claim_study_folder(tmp_path / "afile")
    for ok in (tmp_path / "new", tmp_path / "empty"):
        if ok.name == "empty":
            ok.mkdir()
        claim_study_folder(ok)
        assert (ok / STUDY_MARKER).is_file()
        claim_study_folder(ok)                     # its own folder again (a rerun resumes)


def test_study_cli_refuses_a_foreign_out_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "kpis.json").write_text('{"mine": 1}')
    rc, err = _cli(["study", "corrective", "--events", "1", "--drivers", "1", "--out", str(tmp_path)], capsys)
    assert rc == 2 and "--out" in err and "no study wrote" in err
    assert (tmp_path / "kpis.json").read_text() == '{"mine": 1}'


@pytest.mark.parametrize("record", ["[1, 2]", '"text"', "null", "{\"format\": [1]}", "{"])
def test_a_stored_record_of_the_wrong_shape_is_rerun(record: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    job = Job("shared", "fuzzy", 0, DriverParams(name="D1"), 0, 1)
    js = tmp_path / f"{job.stem}.json"
    js.parent.mkdir(parents=True)
    js.write_text(record)
    assert _load(job, tmp_path, "fp", "corrective") is None
    if not record.startswith('{"format'):          # a record of another format is skipped silently
        assert "recomputing" in capsys.readouterr().err


def test_corrupt_recorded_sessions_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sessions = tmp_path / "sessions" / "P1"
    sessions.mkdir(parents=True)
    (sessions / "s1.episode.npz").write_bytes(b"PK\x03\x04 not really a zip")
    rc, err = _cli(["study", "corrective", "--population", str(tmp_path / "sessions"), "--out",
                    str(tmp_path / "out")], capsys)
    assert rc == 2 and "s1.episode.npz" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------------ questionnaires

HEADER = "participant,condition," + ",".join(f"vdl{i}" for i in range(1, 10))


def _csv(tmp_path: Path, header: str, rows: list[str]) -> Path:
    p = tmp_path / "r.csv"
    p.write_text("\n".join([header, *rows]) + "\n", encoding="utf-8")
    return p


def test_a_repeated_questionnaire_column_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _csv(tmp_path, HEADER + ",vdl3", ["P1,a,1,2,3,4,5,1,2,3,4,5"])
    rc, err = _cli(["questionnaire", str(p)], capsys)
    assert rc == 2 and "repeats column(s) ['vdl3']" in err


@pytest.mark.parametrize(("conditions", "named"), [("a,a", "named twice"), ("a,zz", "'zz' not in the responses"),
                                                    ("a", "two names"), ("a,", "two names")])
def test_bad_questionnaire_conditions_are_refused(conditions: str, named: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    p = _csv(tmp_path, HEADER, ["P1,a,1,2,3,4,5,1,2,3,4", "P1,b,2,2,3,4,5,1,2,3,4"])
    rc, err = _cli(["questionnaire", str(p), "--conditions", conditions, "--out", str(tmp_path)], capsys)
    assert rc == 2 and named in err


def test_questionnaire_out_is_checked_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _csv(tmp_path, HEADER, ["P1,a,1,2,3,4,5,1,2,3,4", "P1,b,2,2,3,4,5,1,2,3,4"])
    (tmp_path / "afile").write_text("x")
    rc, err = _cli(["questionnaire", str(p), "--out", str(tmp_path / "afile")], capsys)
    assert rc == 2 and "is a file, not a folder" in err and not (tmp_path / "acceptance.png").exists()


def test_the_wilcoxon_test_stays_bounded_on_large_inputs() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=EXACT_MAX_PAIRS)
    b = a + rng.normal(0.1, 1.0, size=EXACT_MAX_PAIRS)
    exact = paired_wilcoxon(a, b)
    approx = paired_wilcoxon(np.r_[a, a], np.r_[b, b])            # 2n pairs: the normal approximation
    assert exact.note.startswith("exact") and approx.note.startswith("normal approximation")
    assert exact.p_value is not None and approx.p_value is not None
    assert approx.p_value < exact.p_value                         # the same effect on twice the data
    big = paired_wilcoxon(rng.normal(size=200_000), rng.normal(0.01, 1.0, size=200_000))
    assert big.p_value is not None and 0.0 <= big.p_value <= 1.0


def test_shipped_scenarios_win_over_files_in_the_current_folder(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "corrective").write_text("garbage [")
    (tmp_path / "corrective.toml").write_text("duration = 7.0\n")
    assert load_scenario("corrective").duration == 40.0
    assert load_scenario("./corrective.toml").duration == 7.0
    sessions = tmp_path / "default" / "P1"
    sessions.mkdir(parents=True)
    (sessions / "s.episode.npz").write_bytes(b"")
    assert not StudyConfig(drivers="default").recorded           # the shipped population, not the folder
    assert StudyConfig(drivers="./default").recorded
