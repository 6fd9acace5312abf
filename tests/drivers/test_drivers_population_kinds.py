"""The population TOML for every driver kind: scripted, surrogate and recorded entries, mixed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sharedenv.drivers import DriverParams, ScriptedDriver, load_population
from sharedenv.drivers.population import (
    RecordedSpec,
    SurrogateSpec,
    make_driver,
    scripted_population,
    spec_identity,
    spec_kind,
)
from sharedenv.drivers.surrogate import surrogate_dir
from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog
from sharedenv.observation import OBS_SIZE
from sharedenv.validation import ConfigError


def _log(path: Path) -> Path:
    log = EpisodeLog(meta={"use_case": "corrective", "arbitration": "fuzzy", "seed": 4})
    log.append({k: 0.0 for k in LOG_COLUMNS})
    return log.save(path)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "pop.toml"
    path.write_text(text, encoding="utf-8")
    return path


MIXED = '''description = "one of each"
[[driver]]
name = "D1"
reaction_time = 1.2

[[driver]]
kind = "surrogate"
name = "S1"
surrogate = "corrective-ppo"

[[driver]]
kind = "surrogate"
name = "S2"
surrogate = "zips/mine.zip"

[[driver]]
kind = "recorded"
name = "P01"
[driver.sessions]
shared = ["sessions/P01"]
baseline = ["one.episode.npz"]
'''


@pytest.fixture
def mixed(tmp_path: Path) -> Path:
    (tmp_path / "zips").mkdir()
    (tmp_path / "zips" / "mine.zip").write_bytes((surrogate_dir() / "corrective-ppo.zip").read_bytes())
    (tmp_path / "sessions" / "P01").mkdir(parents=True)
    for name in ("b.episode.npz", "a.episode.npz"):
        _log(tmp_path / "sessions" / "P01" / name)
    _log(tmp_path / "one.episode.npz")
    return _write(tmp_path, MIXED)


def test_mixed_population_loads_every_kind_in_file_order(mixed: Path) -> None:
    d1, s1, s2, p01 = load_population(mixed)
    assert [spec_kind(s) for s in (d1, s1, s2, p01)] == ["scripted", "surrogate", "surrogate", "recorded"]
    assert d1 == dataclasses.replace(DriverParams(), name="D1", reaction_time=1.2)
    assert isinstance(s1, SurrogateSpec) and isinstance(s2, SurrogateSpec)
    assert Path(s1.path) == (surrogate_dir() / "corrective-ppo.zip").resolve()
    assert Path(s2.path) == (mixed.parent / "zips" / "mine.zip").resolve()      # relative to the TOML
    assert s1.sha256 == s2.sha256 and len(s1.sha256) == 64          # the same file: the same identity
    assert spec_identity(s1) == {**spec_identity(s2), "name": "S1"}
    assert s1.action_mode == "angle+pedal" and s1.use_case == "corrective" and not s1.trusted
    assert isinstance(p01, RecordedSpec)
    assert [Path(p).name for p in p01.sessions["shared"]] == ["a.episode.npz", "b.episode.npz"]   # sorted
    assert [Path(p).name for p in p01.sessions["baseline"]] == ["one.episode.npz"]


def test_make_driver_builds_scripted_and_surrogate_drivers(mixed: Path) -> None:
    d1, s1, _, p01 = load_population(mixed)
    scripted = make_driver(d1, "angle+pedal")
    assert isinstance(scripted, ScriptedDriver) and scripted.params == d1
    surrogate = make_driver(s1, "angle+pedal")
    surrogate.reset(0)
    action, _ = surrogate.predict(np.zeros(OBS_SIZE, np.float32), deterministic=True)
    assert surrogate.name == "S1" and action.shape == (2,)
    with pytest.raises(ValueError, match=r"surrogate 'S1' .* acts in action mode 'angle\+pedal', not 'angle'"):
        make_driver(s1, "angle")
    with pytest.raises(TypeError, match="recorded participant"):
        make_driver(p01)


def test_scripted_population_refuses_other_kinds(mixed: Path) -> None:
    assert scripted_population("default") == load_population("default")
    with pytest.raises(ConfigError, match=r"driver 'S1' is of kind 'surrogate'"):
        scripted_population(mixed)


@pytest.mark.parametrize(("text", "pattern"), [
    ('[[driver]]\nkind = "robot"\nname = "X"\n', r"driver\[0\]: kind = 'robot'; allowed one of"),
    ('[[driver]]\nkind = "surrogate"\nname = "X"\n', r"driver\[0\]: surrogate = None; expected a non-empty"),
    ('[[driver]]\nkind = "surrogate"\nname = "X"\nsurrogate = "nope"\n', r"surrogate = 'nope': .*no shipped"),
    ('[[driver]]\nkind = "surrogate"\nname = "X"\nsurrogate = "corrective-ppo"\nreaction_time = 1.0\n',
     r"unknown key 'reaction_time' for kind 'surrogate'"),
    ('[[driver]]\nkind = "recorded"\nname = "P"\n', r"sessions = None; expected a table"),
    ('[[driver]]\nkind = "recorded"\nname = "P"\n[driver.sessions]\nshared = ["gone"]\n',
     r"sessions\.shared: 'gone': no episode log"),
    ('[[driver]]\nkind = "recorded"\nname = "P"\n[driver.sessions]\nshared = [1]\n',
     r"sessions\.shared = \[1\]; expected a list of paths"),
    ('[[driver]]\nname = "A"\n[[driver]]\nkind = "surrogate"\nname = "A"\nsurrogate = "corrective-ppo"\n',
     r"names must be unique"),
])
def test_bad_entries_name_file_driver_and_key(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=r"pop\.toml: .*" + pattern if "unique" not in pattern else pattern):
        load_population(_write(tmp_path, text))


def test_a_non_sharedenv_zip_needs_trust(tmp_path: Path) -> None:
    import zipfile

    with zipfile.ZipFile(tmp_path / "foreign.zip", "w") as zf:
        zf.writestr("data", "{}")
    path = _write(tmp_path, '[[driver]]\nkind = "surrogate"\nname = "F"\nsurrogate = "foreign.zip"\n')
    with pytest.raises(ConfigError, match=r"trusted=True"):
        load_population(path)
    (spec,) = load_population(path, trusted=True)
    assert isinstance(spec, SurrogateSpec) and spec.trusted
