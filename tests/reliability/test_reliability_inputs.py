"""Reliability: bad input at every public entry point gives a clear error naming the problem.

Covers env actions (NaN/inf/shape/dtype; out-of-space clipping), env keyword arguments, scenario files and
overrides, population files, recorded episode logs and session logs, questionnaire CSVs and the CLI of every
shipped subcommand (argparse-style message, exit code 2).
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.cli.main import SUBCOMMANDS, main
from sharedenv.config import ConfigError
from sharedenv.drivers.population import load_population
from sharedenv.envs.shared_control import CorrectiveEnv
from sharedenv.episode_log import EpisodeLog, LogFormatError
from sharedenv.study.questionnaire import QuestionnaireError, read_responses
from sharedenv.world.scenario import load_scenario

SHORT = {"duration": 1.0}


@pytest.fixture(scope="module")
def env() -> gym.Env:
    e = gym.make("sharedenv/Corrective-v1", scenario=SHORT)
    yield e
    e.close()


# ------------------------------------------------------------------------------------------------ actions

BAD_ACTIONS: list[tuple[Any, str]] = [
    (np.array([np.nan], dtype=np.float32), "nan"),
    (np.array([np.inf]), "inf"),
    ([-np.inf], "-inf"),
    (np.zeros(2, dtype=np.float32), "shape (2,)"),
    (np.zeros((1, 1), dtype=np.float32), "shape (1, 1)"),
    (np.zeros(0, dtype=np.float32), "shape (0,)"),
    (np.array(["a"]), "dtype <U1"),
    ("left", "dtype <U4"),
    (None, "dtype object"),
    (np.array([True]), "dtype bool"),
    (np.array([1 + 1j]), "dtype complex128"),
    ({"steer": 0.1}, "dtype object"),
]


@pytest.mark.parametrize(("action", "named"), BAD_ACTIONS, ids=[n for _, n in BAD_ACTIONS])
def test_bad_action_raises_value_error_naming_it(env: gym.Env, action: Any, named: str) -> None:
    env.reset(seed=3)
    with pytest.raises(ValueError, match="action") as err:
        env.step(action)
    assert named in str(err.value)


def _rollout(e: gym.Env, actions: list[float], bad: Any = None, bad_at: int = -1) -> tuple[list, str]:
    obs, _ = e.reset(seed=11)
    out = [obs]
    for k, a in enumerate(actions):
        if k == bad_at:
            with pytest.raises(ValueError):
                e.step(bad)
        obs, r, term, trunc, info = e.step(np.array([a], dtype=np.float32))
        out.append((obs, r, term, trunc, {k: v for k, v in info.items() if k != "kpis"}))
        if term or trunc:
            break
    return out, e.unwrapped.episode_log.digest()


@pytest.mark.parametrize("bad_index", [0, 4, 9])
def test_bad_action_leaves_env_state_untouched(bad_index: int) -> None:
    """An env that rejected bad actions steps exactly like one that never saw them (bit-identical)."""
    actions = [0.0, 0.1, 0.3, 0.3, 0.2, -0.1, 0.0, 0.05, 0.1, 0.0, -0.2, 0.0]
    a = gym.make("sharedenv/Corrective-v1", scenario=SHORT, arbitration="fixed:4.0")
    b = gym.make("sharedenv/Corrective-v1", scenario=SHORT, arbitration="fixed:4.0")
    ref, ref_digest = _rollout(a, actions)
    for bad, _ in BAD_ACTIONS[:6]:
        got, got_digest = _rollout(b, actions, bad=bad, bad_at=bad_index)
        assert got_digest == ref_digest
        for x, y in zip(ref[1:], got[1:], strict=True):
            np.testing.assert_array_equal(x[0], y[0])
            assert x[1:4] == y[1:4]
            assert x[4] == y[4]


@pytest.mark.parametrize("value", [1.5, -7.0, 1e30, np.float32(1.0000001)])
def test_out_of_space_action_is_clipped_and_flagged(env: gym.Env, value: float) -> None:
    env.reset(seed=5)
    _, _, _, _, info = env.step(np.array([value], dtype=np.float64))
    assert info["action_clipped"] is True
    logged = env.unwrapped.episode_log["action"][-1]
    assert logged == float(np.clip(value, -1.0, 1.0))
    _, _, _, _, info = env.step(np.array([0.5], dtype=np.float32))
    assert info["action_clipped"] is False


def test_clipped_action_steps_like_the_bound() -> None:
    a = CorrectiveEnv(scenario=SHORT, arbitration="manual")
    b = CorrectiveEnv(scenario=SHORT, arbitration="manual")
    a.reset(seed=2)
    b.reset(seed=2)
    for _ in range(5):
        oa = a.step(np.array([3.0]))[0]
        ob_ = b.step(np.array([1.0], dtype=np.float32))[0]
        np.testing.assert_array_equal(oa, ob_)


def test_step_before_reset_and_after_episode_end() -> None:
    e = CorrectiveEnv(scenario={"duration": 0.1})
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        e.step(np.zeros(1, dtype=np.float32))
    e.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = e.step(np.zeros(1, dtype=np.float32))
        done = term or trunc
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        e.step(np.zeros(1, dtype=np.float32))


# ------------------------------------------------------------------------------------------------ env kwargs

@pytest.mark.parametrize(("kwargs", "exc", "named"), [
    ({"foo": 1}, TypeError, "foo"),
    ({"action_modes": "angle"}, TypeError, "action_modes"),
    ({"action_mode": "steer"}, ValueError, "steer"),
    ({"arbitration": "nope"}, ValueError, "nope"),
    ({"arbitration": "fixed:-1"}, ValueError, "-1"),
    ({"arbitration": "fixed:abc"}, ValueError, "abc"),
    ({"render_mode": "video"}, ValueError, "video"),
    ({"nmpc": "fast"}, ValueError, "fast"),
    ({"nmpc_solver": "sqp"}, ValueError, "sqp"),
    ({"nmpc_backend": "gpu"}, ValueError, "gpu"),
    ({"reward": {"w_foo": 1.0}}, ConfigError, "w_foo"),
    ({"reward": {"w_lane": -1.0}}, ConfigError, "w_lane"),
    ({"scenario": "nope"}, ConfigError, "nope"),
    ({"scenario": "evasive"}, ConfigError, "evasive"),
])
def test_bad_env_kwargs(kwargs: dict[str, Any], exc: type[Exception], named: str) -> None:
    with pytest.raises(exc) as err:
        gym.make("sharedenv/Corrective-v1", **kwargs)
    assert named in str(err.value)


# ------------------------------------------------------------------------------------------------ scenarios

@pytest.mark.parametrize(("overrides", "named"), [
    ({"durration": 5.0}, "unknown key 'durration'"),
    ({"truck": {"sped": [1.0, 2.0]}}, "unknown key 'sped'"),
    ({"duration": "long"}, "duration = 'long'"),
    ({"duration": True}, "duration = True"),
    ({"duration": -1.0}, "duration = -1.0 is out of range; allowed [0.05, 3600.0]"),
    ({"duration": float("nan")}, "duration = nan"),
    ({"truck": {"speed": [30.0, 20.0]}}, "TruckConfig.speed = (30.0, 20.0) is out of range"),
    ({"truck": {"speed": [1.0, 2.0, 3.0]}}, "truck.speed"),
    ({"truck": 5}, "truck"),
    ({"truck": {"enabled": "yes"}}, "truck.enabled = 'yes'"),
    ({"truck": {"model": "gipps"}}, "model = 'gipps'"),
    ({"oncoming": {"count": 2.5}}, "oncoming.count = 2.5"),
    ({"oncoming": {"count": 50}}, "OncomingConfig.count = 50"),
    ({"ego": {"speed": [70.0, 80.0]}}, "EgoConfig.speed"),
    ({"driver": {"visibility": [0.0, 10.0]}}, "DriverConfig.visibility"),
    ({"motorcycle": {"depth": [-1.0, 1.0]}}, "MotorcycleConfig.depth"),
    ({"use_case": "parking"}, "use_case = 'parking'"),
])
def test_bad_scenario_overrides(overrides: dict[str, Any], named: str) -> None:
    with pytest.raises(ConfigError) as err:
        CorrectiveEnv(scenario=overrides)
    assert named in str(err.value)
    with pytest.raises(ConfigError):
        load_scenario("corrective", overrides=overrides)


@pytest.mark.parametrize(("text", "named"), [
    ("duration = [\n", "invalid TOML"),
    ("use_case = 'corrective'\nfoo = 1\n", "unknown key 'foo'"),
    ("use_case = 'corrective'\nduration = 'x'\n", "duration = 'x'"),
    ("use_case = 'corrective'\n[ego]\nspeed = [70.0, 80.0]\n", "EgoConfig.speed = (70.0, 80.0)"),
    ("use_case = 'corrective'\n[truck]\nlength = 100.0\n", "TruckConfig.length = 100.0"),
    ("use_case = 'corrective'\n[road]\nlane_width = 'wide'\n", "lane_width"),
    ("use_case = 'corrective'\nroad = 3\n", "road"),
    ("\x00\x01binary", "NUL character"),
])
def test_bad_scenario_files(tmp_path: Path, text: str, named: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        CorrectiveEnv(scenario=str(path))
    assert str(path) in str(err.value)
    assert named in str(err.value)


def test_missing_scenario_file(tmp_path: Path) -> None:
    path = tmp_path / "missing.toml"
    with pytest.raises(ConfigError, match="file not found") as err:
        CorrectiveEnv(scenario=str(path))
    assert str(path) in str(err.value)


def test_scenario_of_the_other_use_case(tmp_path: Path) -> None:
    path = tmp_path / "ev.toml"
    path.write_text("name = 'my_evasive'\nuse_case = 'evasive'\n")
    with pytest.raises(ConfigError, match="use_case 'corrective'") as err:
        CorrectiveEnv(scenario=str(path))
    assert "my_evasive" in str(err.value)


# ------------------------------------------------------------------------------------------------ populations

def _population_text(**fields: Any) -> str:
    body = "".join(f"{k} = {json.dumps(v)}\n" for k, v in fields.items())
    return f'seed = 1\n[[driver]]\nname = "A"\n{body}'


@pytest.mark.parametrize(("text", "named"), [
    ("[[driver\n", "invalid TOML"),
    (_population_text(reaction_time="slow"), "reaction_time = 'slow'"),
    (_population_text(reaction_time=9.0), "reaction_time = 9.0 is out of range"),
    (_population_text(k_fra=1.0), "unknown key 'k_fra'"),
    ("seed = 1\npopulation = 3\n[[driver]]\nname = 'A'\n", "unknown key 'population'"),
    ("seed = 1\n", "at least one [[driver]]"),
    ("driver = [1, 2]\n", "driver[0]: expected a table"),
    ("[[driver]]\nname = 'A'\n[[driver]]\nname = 'A'\n", "unique"),
    ("[[driver]]\nname = ''\n", "name"),
    (_population_text(steer_gain=0.0), "steer_gain = 0.0"),
])
def test_bad_population_files(tmp_path: Path, text: str, named: str) -> None:
    path = tmp_path / "pop.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_population(path)
    assert str(path) in str(err.value)
    assert named in str(err.value)


def test_missing_population_names_the_shipped_ones(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such shipped population") as err:
        load_population("nope")
    assert "default" in str(err.value)
    with pytest.raises(ConfigError, match="file not found"):
        load_population(tmp_path / "nope.toml")


def test_a_file_in_the_current_folder_never_shadows_a_shipped_population(tmp_path: Path, monkeypatch) -> None:
    """A file or folder named like a shipped population is used only when named as a path (./default.toml)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "default").write_text("not toml [")
    (tmp_path / "default.toml").write_text('[[driver]]\nname = "mine"\n')
    assert len(load_population("default")) == 8
    assert [d.name for d in load_population("./default.toml")] == ["mine"]
    assert [d.name for d in load_population("default.toml")] == ["mine"]


# ------------------------------------------------------------------------------------------------ episode logs

@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    e = CorrectiveEnv(scenario={"duration": 0.5})
    e.reset(seed=1)
    for _ in range(10):
        e.step(np.zeros(1, dtype=np.float32))
    return e.episode_log.save(tmp_path_factory.mktemp("logs") / "ep.npz")


def _rewrite_npz(src: Path, dst: Path, drop: tuple[str, ...] = (), change: dict[str, Any] | None = None) -> Path:
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in drop}
    arrays.update(change or {})
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return dst


def _corrupt_logs(good: Path, tmp: Path) -> list[tuple[Path, str]]:
    raw = good.read_bytes()
    (tmp / "empty.npz").write_bytes(b"")
    (tmp / "garbage.npz").write_bytes(b"this is not an npz file at all")
    (tmp / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    (tmp / "zeros.npz").write_bytes(bytes(len(raw)))
    n = len(np.load(good)["t"])
    cases = [
        (tmp / "missing.npz", "file not found"),
        (tmp / "empty.npz", "not a readable"),
        (tmp / "garbage.npz", "not a readable"),
        (tmp / "truncated.npz", "not a readable"),
        (tmp / "zeros.npz", "not a readable"),
        (_rewrite_npz(good, tmp / "nometa.npz", drop=("meta",)), "meta"),
        (_rewrite_npz(good, tmp / "badmeta.npz", change={"meta": np.array("{not json")}), "not a readable"),
        (_rewrite_npz(good, tmp / "nocol.npz", drop=("e_y",)), "missing columns ['e_y']"),
        (_rewrite_npz(good, tmp / "extra.npz", change={"bogus": np.zeros(n)}), "unknown columns ['bogus']"),
        (_rewrite_npz(good, tmp / "short.npz", change={"e_y": np.zeros(n - 1)}), "'e_y' has"),
        (_rewrite_npz(good, tmp / "nan.npz", change={"torque_mpc": np.r_[np.zeros(n - 1), np.nan]}),
         "'torque_mpc' holds NaN"),
        (_rewrite_npz(good, tmp / "2d.npz", change={"s": np.zeros((n, 2))}), "'s' must be 1-D"),
        (_rewrite_npz(good, tmp / "inf.npz", change={"t": np.r_[np.zeros(n - 1), np.inf]}), "'t' holds inf"),
        (_rewrite_npz(good, tmp / "text.npz", change={"t": np.array(["a"] * n)}), "'t' must be numeric"),
    ]
    with zipfile.ZipFile(tmp / "pickled.npz", "w") as zf:     # an object array needs pickle: refused
        buf = io.BytesIO()
        np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
        zf.writestr("t.npy", buf.getvalue())
    cases.append((tmp / "pickled.npz", "not a readable"))
    return cases


def test_corrupt_episode_logs(good_log: Path, tmp_path: Path) -> None:
    assert len(EpisodeLog.load(good_log)) == 10
    with np.load(good_log) as data:      # inf is legal where the column means "none" (distances, TTC)
        n = len(data["t"])
    EpisodeLog.load(_rewrite_npz(good_log, tmp_path / "inf_ok.npz", change={"ttc": np.full(n, np.inf)}))
    for path, named in _corrupt_logs(good_log, tmp_path):
        with pytest.raises(LogFormatError) as err:
            EpisodeLog.load(path)
        assert str(path) in str(err.value), path.name
        assert named in str(err.value), (path.name, str(err.value))


def _session_file(tmp: Path) -> Path:
    from sharedenv.drivers.human import SessionLog

    e = CorrectiveEnv(scenario={"duration": 0.5})
    obs, info = e.reset(seed=1)
    log = SessionLog({"env_id": "sharedenv/Corrective-v1"})
    for k in range(5):
        obs, _, _, _, info = e.step(np.zeros(1, dtype=np.float32))
        log.record(0.05 * (k + 1), 0.0, obs, info)
    log.episode = e.episode_log
    return log.save(tmp / "session.npz")


def test_corrupt_session_logs(tmp_path: Path) -> None:
    from sharedenv.drivers.human import SessionLog

    good = _session_file(tmp_path)
    assert len(SessionLog.load(good)) == 5
    raw = good.read_bytes()
    n = 5
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "garbage.npz").write_bytes(b"garbage")
    (bad / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    with np.load(good) as data:
        meta = json.loads(str(data["meta"]))
    no_keys = json.dumps({k: v for k, v in meta.items() if k != "info_keys"})
    cases = [
        (bad / "missing.npz", "file not found"),
        (bad / "garbage.npz", "not a readable session log"),
        (bad / "truncated.npz", "not a readable session log"),
        (_rewrite_npz(good, bad / "nometa.npz", drop=("meta",)), "meta"),
        (_rewrite_npz(good, bad / "badmeta.npz", change={"meta": np.array("{")}), "not a readable session log"),
        (_rewrite_npz(good, bad / "nokeys.npz", change={"meta": np.array(no_keys)}), "info_keys"),
        (_rewrite_npz(good, bad / "not.npz", drop=("t",)), "'t'"),
        (_rewrite_npz(good, bad / "noinfo.npz", drop=("info_authority",)), "info_authority"),
        (_rewrite_npz(good, bad / "short.npz", change={"action": np.zeros(n - 2)}), "action"),
        (_rewrite_npz(good, bad / "obs.npz", change={"obs": np.zeros((n, 3), np.float32)}), "obs"),
    ]
    for path, named in cases:
        with pytest.raises(LogFormatError) as err:
            SessionLog.load(path)
        assert str(path) in str(err.value), path.name
        assert named in str(err.value), (path.name, str(err.value))
    # a corrupt episode log next to a valid session log is named too
    SessionLog.episode_path(good).write_bytes(b"corrupt")
    with pytest.raises(LogFormatError, match="session.episode.npz"):
        SessionLog.load(good)


# ------------------------------------------------------------------------------------------------ questionnaire

HEADER = "participant,condition," + ",".join(f"vdl{i}" for i in range(1, 10))


@pytest.mark.parametrize(("text", "named"), [
    ("", "header is missing"),
    ("participant,condition,vdl1\nP1,a,3\n", "missing column(s) ['vdl2'"),
    (HEADER + "\nP1,a,1,2,3,4,5,1,2,3\n", "column 'vdl9'"),
    (HEADER + "\nP1,a,1,2,3,4,5,1,2,3,9\n", "row 1 (line 2), column 'vdl9'"),
    (HEADER + "\nP1,a,1,2,3,4,5,1,2,3,4\nP2,a,1,2,x,4,5,1,2,3,4\n", "row 2 (line 3), column 'vdl3'"),
    (HEADER + "\nP1,a,1,2,3,4,5,1,2,3,0\n", "out of range"),
    (HEADER + "\nP1,a,1,2,3,4,5,1,2,3,2.5\n", "'2.5' is not an integer"),
    (HEADER + "\nP1,a,1,2,3,4,5,1,2,3,4,5\n", "more cells than header columns"),
    (HEADER + "\n,a,1,2,3,4,5,1,2,3,4\n", "column 'participant'"),
    (HEADER + "\n", "no data rows"),
    (HEADER + ",adhoc1\nP1,a,1,2,3,4,5,1,2,3,4,5\n", "ad-hoc"),
    (HEADER + ",adhoc1,adhoc2,adhoc3,adhoc4\nP1,a,1,2,3,4,5,1,2,3,4,5,5,5,10\n", "column 'adhoc4'"),
])
def test_corrupt_questionnaire_csv(tmp_path: Path, text: str, named: str) -> None:
    path = tmp_path / "responses.csv"
    path.write_text(text)
    with pytest.raises(QuestionnaireError) as err:
        read_responses(path)
    assert str(path.name) in str(err.value)
    assert named in str(err.value), str(err.value)


def test_binary_questionnaire_file(tmp_path: Path) -> None:
    path = tmp_path / "responses.csv"
    path.write_bytes(b"\xff\xfe\x00\x81garbage\x00")
    with pytest.raises(QuestionnaireError, match="responses.csv"):
        read_responses(path)


# ------------------------------------------------------------------------------------------------ CLI

def _run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, err.getvalue()


CLI_CASES: list[tuple[list[str], str]] = [
    ([], "required: COMMAND"),
    (["nope"], "invalid choice: 'nope'"),
    (["study"], "required: use_case"),
    (["study", "parking"], "invalid choice: 'parking'"),
    (["study", "corrective", "--events", "0"], "--events: 0 is not ≥ 1"),
    (["study", "corrective", "--events", "x"], "--events: 'x' is not an integer"),
    (["study", "corrective", "--drivers", "-2"], "--drivers"),
    (["study", "corrective", "--drivers", "99"], "--drivers: 99"),
    (["study", "corrective", "--workers", "0"], "--workers: 0"),
    (["study", "corrective", "--seed", "-1"], "--seed: -1"),
    (["study", "corrective", "--conditions", ","], "--conditions"),
    (["study", "corrective", "--conditions", "baseline,nope"], "'nope'"),
    (["study", "corrective", "--set", "duration"], "--set: 'duration'"),
    (["study", "corrective", "--set", "durr=5"], "unknown key 'durr'"),
    (["study", "corrective", "--set", "duration=-3"], "duration = -3"),
    (["study", "corrective", "--population", "nopop"], "--population: nopop"),
    (["study", "corrective", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["study", "corrective", "--scenario", "evasive"], "evasive"),
    (["study", "corrective", "--action-mode", "x"], "--action-mode: invalid choice: 'x'"),
    (["study", "corrective", "--bogus"], "unrecognized arguments: --bogus"),
    (["trace", "corrective"], "required: --driver, --seed"),
    (["trace", "corrective", "--driver", "D1", "--seed", "x"], "--seed: 'x'"),
    (["trace", "corrective", "--driver", "D99", "--seed", "0"], "--driver: 'D99'"),
    (["trace", "corrective", "--driver", "D1", "--seed", "0", "--arbitration", "nope"], "'nope'"),
    (["play"], "required: use_case"),
    (["play", "corrective", "--device", "pedalboard"], "--device: invalid choice: 'pedalboard'"),
    (["play", "corrective", "--seed", "x"], "--seed"),
    (["play", "corrective", "--seed", "-1"], "--seed"),
    (["play", "corrective", "--max-steps", "-3"], "--max-steps"),
    (["play", "corrective", "--max-steps", "0"], "--max-steps"),
    (["play", "corrective", "--deadzone", "x"], "--deadzone"),
    (["train"], "required: use_case"),
    (["train", "corrective", "--algo", "dqn"], "--algo: invalid choice: 'dqn'"),
    (["train", "corrective", "--timesteps", "x"], "--timesteps"),
    (["train", "corrective", "--timesteps", "-5"], "--timesteps: -5"),
    (["train", "corrective", "--n-envs", "0"], "--n-envs: 0"),
    (["questionnaire"], "required: responses"),
    (["questionnaire", "/nonexistent/responses.csv"], "/nonexistent/responses.csv"),
    (["sweep"], "required: SWEEP.toml"),
    (["sweep", "/nonexistent/sweep.toml"], "/nonexistent/sweep.toml: file not found"),
    (["sweep", "{bad}"], "invalid TOML"),
    (["sweep", "{unknown}"], "foo"),
    (["sweep", "{empty}"], "use_case"),
    (["sweep", "x.toml", "--backend", "spark"], "--backend: invalid choice: 'spark'"),
    (["sweep", "x.toml", "--workers", "0"], "--workers: 0"),
    (["sweep", "x.toml", "--batch-size", "-1"], "--batch-size: -1"),
    (["bench", "--steps", "0"], "--steps"),
    (["bench", "--steps", "x"], "--steps"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["bench", "--bogus"], "unrecognized arguments: --bogus"),
    (["validate-drivers", "--episodes", "0"], "--episodes"),
    (["validate-drivers", "--action-mode", "wheel"], "--action-mode: invalid choice: 'wheel'"),
    (["validate-drivers", "--population", "no-such-population"], "no-such-population"),
]
SWEEP_FILES = {"bad": "[[x\n", "unknown": "foo = 1\n", "empty": ""}


@pytest.mark.parametrize(("argv", "named"), CLI_CASES, ids=[" ".join(a) or "<none>" for a, _ in CLI_CASES])
def test_cli_bad_arguments_exit_2(argv: list[str], named: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                  ) -> None:
    if argv and argv[0] in SUBCOMMANDS:
        entry = SUBCOMMANDS[argv[0]]
        if importlib.util.find_spec(entry[0] if isinstance(entry, tuple) else entry) is None:
            pytest.skip(f"subcommand {argv[0]} not shipped in this build")
    inputs = tmp_path.parent / f"{tmp_path.name}-inputs"
    inputs.mkdir()
    for name, text in SWEEP_FILES.items():
        (inputs / f"{name}.toml").write_text(text)
    argv = [a.format(**{n: inputs / f"{n}.toml" for n in SWEEP_FILES}) if a.startswith("{") else a for a in argv]
    monkeypatch.chdir(tmp_path)      # nothing may be written, but if it were, not into the repo
    rc, err = _run_cli(argv)
    assert rc == 2, err
    assert "error" in err
    assert named in err, err
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_arguments_in_a_subprocess(tmp_path: Path) -> None:
    import subprocess
    import sys

    for argv, named in ((["study", "corrective", "--events", "0"], "--events"),
                        (["questionnaire", str(tmp_path / "x.csv")], "x.csv")):
        p = subprocess.run([sys.executable, "-m", "sharedenv.cli", *argv], capture_output=True, text=True,
                           cwd=tmp_path, timeout=120)
        assert p.returncode == 2, p.stderr
        assert named in p.stderr
        assert "Traceback" not in p.stderr


@pytest.mark.parametrize("command", ["study", "sweep"])
def test_cli_whose_workers_keep_dying_exits_1_with_one_line(command: str, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The local pool gives up after its restarts (sharedenv.study.run.WorkerLostError): one error line naming the
    folder of the stored episodes, exit code 1, no traceback."""
    import importlib

    from sharedenv.study.run import WorkerLostError

    def dying(*args: Any, **kwargs: Any) -> None:
        raise WorkerLostError("a worker of the local pool died 3 times in a row")

    module = importlib.import_module(f"sharedenv.cli.{command}")
    monkeypatch.setattr(module, f"run_{command}", dying)
    out = tmp_path / "s"
    if command == "study":
        argv, folder = ["study", "evasive", "--drivers", "1", "--events", "1", "--out", str(out)], out / "episodes"
    else:
        sweep = tmp_path / "s.toml"
        sweep.write_text('[sweep]\nuse_case = "evasive"\nevents = 1\n\n[[variant]]\narbitration = "baseline"\n\n'
                         '[[population]]\nname = "one"\nn_drivers = 1\n', encoding="utf-8")
        argv, folder = ["sweep", str(sweep), "--out", str(out)], out / "studies"
    rc, err = _run_cli(argv)
    assert rc == 1, err
    assert f"error: a worker of the local pool died 3 times in a row ({'in' if command == 'study' else 'under'} " \
           f"{folder})" in err
    assert "Traceback" not in err



# ------------------------------------------------------------------------------------------------ user arbitration

class _Tampered:
    """A user arbitration: FixedAuthority(4) with some decision fields replaced."""

    def __init__(self, **fields: Any) -> None:
        from sharedenv.control.arbitration.simple import FixedAuthority

        self.fields = fields
        self.inner = FixedAuthority(4.0)

    def reset(self) -> None:
        self.inner.reset()

    def decide(self, ctx: Any) -> Any:
        from sharedenv.control.arbitration.base import ArbitrationDecision

        d = self.inner.decide(ctx)
        values = {"authority": d.authority, "ey_lower": d.ey_lower, "ey_upper": d.ey_upper, "mode": d.mode}
        return ArbitrationDecision(**{**values, **self.fields})


@pytest.mark.parametrize(("fields", "named"), [
    ({"authority": float("nan")}, "authority = nan"),
    ({"authority": -1.0}, "authority = -1.0"),
    ({"authority": float("inf")}, "authority = inf"),
    ({"authority": "4"}, "authority = '4'"),
    ({"mode": "panic"}, "mode = 'panic'"),
    ({"ey_lower": np.zeros(5)}, "ey_lower: expected 31 numbers"),
])
def test_bad_user_arbitration_decision_raises_before_any_state_change(fields: dict[str, Any], named: str) -> None:
    bad = CorrectiveEnv(_Tampered(**fields), scenario=SHORT)
    good = CorrectiveEnv(_Tampered(), scenario=SHORT)
    for e in (bad, good):
        e.reset(seed=4)
    with pytest.raises(ValueError) as err:
        bad.step(np.array([0.2], dtype=np.float32))
    assert named in str(err.value)
    bad.arbitration, good.arbitration = _Tampered(), _Tampered()     # the user fixes it: no harm done
    for _ in range(5):
        np.testing.assert_array_equal(bad.step(np.array([0.2], dtype=np.float32))[0],
                                      good.step(np.array([0.2], dtype=np.float32))[0])


def test_user_arbitration_not_implementing_the_protocol() -> None:
    with pytest.raises(TypeError, match="Arbitration protocol"):
        CorrectiveEnv(arbitration=object())


def test_user_arbitration_authority_above_the_maximum() -> None:
    e = CorrectiveEnv(_Tampered(authority=1e6), scenario=SHORT)
    e.reset(seed=4)
    for _ in range(5):
        obs, *_ = e.step(np.array([0.2], dtype=np.float32))
        assert np.all(np.isfinite(obs))


@pytest.mark.parametrize(("options", "exc", "named"), [
    ({"bogus": 1}, ValueError, "bogus"),
    ({"driver_arm": "stiff"}, TypeError, "driver_arm = 'stiff'"),
    ({"driver_arm": {"K_arm": 1.0}}, TypeError, "driver_arm"),
])
def test_bad_reset_options(options: dict[str, Any], exc: type[Exception], named: str) -> None:
    e = CorrectiveEnv(scenario=SHORT)
    e.reset(seed=1)
    with pytest.raises(exc) as err:
        e.reset(seed=2, options=options)
    assert named in str(err.value)
    fresh = CorrectiveEnv(scenario=SHORT)          # a failed reset leaves nothing behind
    for env in (e, fresh):
        env.reset(seed=3)
        for _ in range(5):
            env.step(np.array([0.1], dtype=np.float32))
    assert e.episode_log.digest() == fresh.episode_log.digest()

