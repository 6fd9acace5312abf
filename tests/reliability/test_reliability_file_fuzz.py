"""Reliability: seeded mutation fuzzing of every file format the suite reads.

Each format starts from a valid file (a shipped one or one the suite writes) and is loaded after random
mutations: byte-level (flip, truncate, delete or duplicate a span or line, insert NUL / 0xFF / a BOM, re-encode
as UTF-16), token-level (a number or word replaced by a hostile value: booleans, strings, NaN, ±inf, 1e308,
non-ASCII digits, NUL inside a string, arrays, tables, 20-digit integers), structure-level (a key renamed, a CSV
column repeated; for .npz archives a member dropped, added, shortened, reshaped, retyped, filled with NaN/inf,
pickled, or its JSON ``meta`` mutated as text). Every outcome must be one of

* a clear error: the format's documented ``ValueError`` subclass, one line, naming the file;
* an acceptance that is faithful: every value the parsed file holds is the value the loaded object holds
  (nothing coerced: no bool taken as a number, no string taken as True) and the object passes its format's
  invariants;

never another exception (a traceback), never a hang (an alarm turns a load running 60 s into a failure).

Extension point: a new format is one :class:`FileFormat` appended to :data:`FORMATS` (a seed file, the loader,
its error types, the invariants of a loaded object, and whether it is text, an .npz archive or a surrogate zip:
the zip's members are mutated one at a time, its JSON description with the text mutations).
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import io
import json
import math
import os
import random
import signal
import tomllib
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sharedenv.config import to_mapping
from sharedenv.drivers.human import SessionLog
from sharedenv.drivers.population import load_population, population_dir
from sharedenv.drivers.surrogate import SurrogateDriver, surrogate_dir
from sharedenv.drivers.train import config_path, load_config
from sharedenv.envs.shared_control import CorrectiveEnv
from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog, LogFormatError
from sharedenv.observation import OBS_SIZE
from sharedenv.study.experiment import Protocol, load_protocol
from sharedenv.study.questionnaire import QuestionnaireError, read_responses
from sharedenv.study.sweep import SweepConfig, SweepError, load_sweep
from sharedenv.validation import ConfigError
from sharedenv.world.scenario import ScenarioConfig, load_scenario

ROOT = Path(__file__).resolve().parents[2]
N_INPUTS = int(os.environ.get("SHAREDENV_FUZZ_N", "40"))
"""Mutated inputs per format (raise with SHAREDENV_FUZZ_N for a longer local run)."""
HANG_GUARD_S = 60
"""A load still running after this long counts as a hang (far above any real load, a few ms)."""

HOSTILE = ["true", "false", '"x"', "-1", "0", "1e308", "-1e308", "nan", "inf", "-inf", "[]", "{}", "[1, 2, 3]",
           '"١٢"', '"a\\u0000b"', "99999999999999999999", '""', "-0.0", '"\\n"', "٣", "1_0", "0x10", "{a = 1}"]


@dataclasses.dataclass(frozen=True)
class FileFormat:
    """One file format the suite reads."""

    name: str
    seed: Callable[[Path], Path]
    """Writes a valid file of this format into the folder and returns its path."""
    load: Callable[[Path], Any]
    errors: tuple[type[ValueError], ...]
    """The documented error types of a bad file."""
    check: Callable[[Any, bytes], None]
    """Invariants of a loaded object (given the mutated bytes); raises AssertionError."""
    kind: str = "text"
    """"text", "npz" or "zip"."""


# ------------------------------------------------------------------------------------------------ invariants

def _faithful(data: Any, plain: Any, where: str = "") -> None:
    """Every value of the parsed file equals the loaded object's value (structures the loader converts into
    something else are not compared)."""
    if isinstance(data, dict):
        if isinstance(plain, dict):
            for k, v in data.items():
                if k in plain:
                    _faithful(v, plain[k], f"{where}.{k}")
    elif isinstance(data, list):
        if isinstance(plain, (list, tuple)) and len(plain) == len(data):
            for i, (a, b) in enumerate(zip(data, plain, strict=True)):
                _faithful(a, b, f"{where}[{i}]")
    elif isinstance(data, bool):
        assert plain is data, f"{where}: file {data!r}, loaded {plain!r}"
    elif isinstance(data, (int, float)):
        assert isinstance(plain, (int, float)) and not isinstance(plain, bool), f"{where}: {data!r} -> {plain!r}"
        assert plain == data, f"{where}: file {data!r}, loaded {plain!r}"
        assert math.isfinite(plain), f"{where}: non-finite {plain!r} accepted"
    elif isinstance(data, str):
        assert plain == data, f"{where}: file {data!r}, loaded {plain!r}"
        assert "\x00" not in plain, f"{where}: NUL accepted"


def _toml_data(raw: bytes) -> dict[str, Any]:
    return tomllib.loads(raw.decode("utf-8-sig"))


def _check_scenario(obj: Any, raw: bytes) -> None:
    assert isinstance(obj, ScenarioConfig)
    _faithful(_toml_data(raw), to_mapping(obj))


def _check_population(obj: Any, raw: bytes) -> None:
    data = _toml_data(raw)
    assert isinstance(obj, list) and len(obj) == len(data["driver"])
    for table, d in zip(data["driver"], obj, strict=True):
        _faithful(table, to_mapping(d))
        assert d.name.isprintable()


def _check_training(obj: Any, raw: bytes) -> None:
    _faithful(_toml_data(raw), to_mapping(obj))


def _check_sweep(obj: Any, raw: bytes) -> None:
    assert isinstance(obj, SweepConfig)
    data = _toml_data(raw)
    plain = {"use_case": obj.use_case, "seed": obj.seed, "events": obj.n_events, "action_mode": obj.action_mode,
             "confidence": obj.confidence, "bootstrap": obj.bootstrap}
    _faithful(data.get("sweep", {}), plain)
    _faithful(data.get("overrides", {}), dict(obj.overrides))


def _check_episode_log(obj: Any, raw: bytes) -> None:
    assert isinstance(obj, EpisodeLog)
    cols = obj.columns
    assert set(cols) == set(LOG_COLUMNS)
    assert len({len(v) for v in cols.values()}) == 1
    assert not any(np.isnan(v).any() for v in cols.values())
    obj.digest()


def _check_session_log(obj: Any, raw: bytes) -> None:
    assert isinstance(obj, SessionLog)
    n = len(obj.t)
    assert len(obj.action) == n and len(obj.obs) == n
    assert all(len(v) == n for v in obj.info.values())
    assert np.isfinite(obj.t).all() and np.isfinite(obj.action).all() and np.isfinite(np.asarray(obj.obs)).all()


def _check_questionnaire(obj: Any, raw: bytes) -> None:
    text = raw.decode("utf-8-sig")
    rows = [r for r in csv.reader(io.StringIO(text)) if r]
    header = [h.strip() for h in rows[0]]
    assert len(set(header)) == len(header), "a repeated column was accepted"
    assert len(obj) == len(rows) - 1
    for resp, row in zip(obj, rows[1:], strict=True):
        cells = dict(zip(header, (c.strip() for c in row), strict=True))
        assert (resp.participant, resp.condition) == (cells["participant"], cells["condition"])
        assert all(str(v) == cells[f"vdl{i + 1}"] for i, v in enumerate(resp.vdl)), (resp, cells)


def _check_protocol(obj: Any, raw: bytes) -> None:
    assert isinstance(obj, Protocol)
    data = _toml_data(raw)
    plain = dataclasses.asdict(obj)
    plain["conditions"], plain["labels"] = list(obj.conditions), list(obj.labels)
    _faithful(data, plain)


def _check_surrogate(obj: Any, raw: bytes) -> None:
    """A loaded surrogate acts: a finite action inside the action space for a neutral observation."""
    assert isinstance(obj, SurrogateDriver)
    obj.reset(0)
    action, _ = obj.predict(np.zeros(OBS_SIZE, dtype=np.float32), deterministic=True)
    action = np.asarray(action, dtype=float)
    assert np.isfinite(action).all() and (np.abs(action) <= 1.0 + 1e-9).all(), action


# ------------------------------------------------------------------------------------------------ seeds

def _copy(src: Path) -> Callable[[Path], Path]:
    def seed(folder: Path) -> Path:
        dst = folder / src.name
        dst.write_bytes(src.read_bytes())
        return dst
    return seed


def _seed_sweep(folder: Path) -> Path:
    """The shipped sweep with a two-driver population next to it (so its paths resolve)."""
    src = ROOT / "scenarios" / "sweeps" / "authority.toml"
    dst = folder / "sweep.toml"
    dst.write_bytes(src.read_bytes())
    return dst


def _episode(folder: Path) -> tuple[CorrectiveEnv, Path]:
    env = CorrectiveEnv(scenario={"duration": 0.5})
    env.reset(seed=1)
    return env, folder


def _seed_episode_log(folder: Path) -> Path:
    env, _ = _episode(folder)
    for _ in range(6):
        env.step(np.zeros(1, dtype=np.float32))
    return env.episode_log.save(folder / "ep.npz")


def _seed_session_log(folder: Path) -> Path:
    env, _ = _episode(folder)
    log = SessionLog({"env_id": "sharedenv/Corrective-v1"})
    for k in range(4):
        obs, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        log.record(0.05 * (k + 1), 0.0, obs, info)
    return log.save(folder / "session.npz")


FORMATS: list[FileFormat] = [
    FileFormat("scenario TOML", _copy(ROOT / "scenarios" / "corrective_curved.toml"), load_scenario,
               (ConfigError,), _check_scenario),
    FileFormat("population TOML", _copy(population_dir() / "default.toml"), load_population, (ConfigError,),
               _check_population),
    FileFormat("training TOML", _copy(config_path("corrective", "ppo")), load_config, (ConfigError,),
               _check_training),
    FileFormat("sweep TOML", _seed_sweep, load_sweep, (SweepError,), _check_sweep),
    FileFormat("episode log", _seed_episode_log, EpisodeLog.load, (LogFormatError,), _check_episode_log, "npz"),
    FileFormat("session log", _seed_session_log, SessionLog.load, (LogFormatError,), _check_session_log, "npz"),
    FileFormat("questionnaire CSV", _copy(ROOT / "examples" / "questionnaire_example.csv"), read_responses,
               (QuestionnaireError,), _check_questionnaire),
    FileFormat("protocol TOML", _copy(ROOT / "examples" / "protocol_corrective.toml"), load_protocol,
               (ConfigError,), _check_protocol),
    FileFormat("surrogate zip", _copy(surrogate_dir() / "evasive-ppo.zip"), SurrogateDriver.load, (ValueError,),
               _check_surrogate, "zip"),
]


# ------------------------------------------------------------------------------------------------ mutations

def _lines(raw: bytes) -> list[bytes]:
    return raw.split(b"\n")


def _mutate_bytes(raw: bytes, rng: random.Random, csv_like: bool) -> tuple[str, bytes]:
    """One random mutation of a text file: (its class name, the mutated bytes)."""
    n = max(len(raw), 1)
    i, j = sorted(rng.randrange(n) for _ in range(2))
    kind = rng.choice(["flip", "truncate", "delete span", "duplicate span", "duplicate line", "delete line",
                       "insert junk", "token", "token", "token", "bom", "utf-16", "rename key",
                       "repeat column" if csv_like else "token"])
    if kind == "flip":
        return kind, raw[:i] + bytes([raw[i] ^ (1 << rng.randrange(8))]) + raw[i + 1:]
    if kind == "truncate":
        return kind, raw[:i]
    if kind == "delete span":
        return kind, raw[:i] + raw[j:]
    if kind == "duplicate span":
        return kind, raw[:j] + raw[i:j] + raw[j:]
    lines = _lines(raw)
    k = rng.randrange(len(lines))
    if kind == "duplicate line":
        return kind, b"\n".join(lines[:k + 1] + lines[k:])
    if kind == "delete line":
        return kind, b"\n".join(lines[:k] + lines[k + 1:])
    if kind == "insert junk":
        junk = rng.choice([b"\x00", b"\xff\xfe", b"\xef\xbb\xbf", b"\x80", b"\r", b"=", b"[", b'"', b"\\"])
        return kind, raw[:i] + junk + raw[i:]
    if kind == "bom":
        return kind, b"\xef\xbb\xbf" + raw
    if kind == "utf-16":
        return kind, raw.decode("utf-8", "replace").encode("utf-16")
    if kind == "rename key":
        line = lines[k]
        if b"=" in line:
            key, _, rest = line.partition(b"=")
            lines[k] = key.rstrip() + b"x = " + rest.lstrip()
        return kind, b"\n".join(lines)
    if kind == "repeat column":
        col = rng.randrange(len(lines[0].split(b",")))
        out = []
        for line in lines:
            cells = line.split(b",")
            if len(cells) > col:
                cells.insert(col, cells[col])
            out.append(b",".join(cells))
        return kind, b"\n".join(out)
    # token: a number or a word (not a key: after '=' or between commas) replaced by a hostile value
    line = lines[k].decode("utf-8", "replace")
    sep = "," if csv_like else "="
    if sep in line:
        head, _, tail = line.partition(sep) if not csv_like else (",".join(line.split(",")[:-1]), ",", "")
        value = rng.choice(HOSTILE)
        if csv_like:
            cells = line.split(",")
            cells[rng.randrange(len(cells))] = value.strip('"')
            line = ",".join(cells)
        else:
            comment = tail.partition("#")[2]
            line = f"{head}= {value}" + (f"  #{comment}" if comment else "")
        lines[k] = line.encode("utf-8")
    return "token", b"\n".join(lines)


def _mutate_npz(path: Path, rng: random.Random, dst: Path) -> str:
    """One random mutation of an .npz archive written to ``dst``; returns its class name."""
    raw = path.read_bytes()
    kind = rng.choice(["bytes", "drop", "add", "shorten", "reshape", "retype", "nan", "inf", "pickle", "meta",
                       "meta", "scalar"])
    if kind == "bytes":
        _, out = _mutate_bytes(raw, rng, csv_like=False)
        dst.write_bytes(out)
        return "npz bytes"
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    names = sorted(k for k in arrays if k != "meta")
    key = rng.choice(names)
    a = arrays[key]
    allow_pickle = False
    if kind == "drop":
        arrays.pop(rng.choice([*names, "meta"]))
    elif kind == "add":
        arrays["bogus"] = np.zeros(3)
    elif kind == "shorten":
        arrays[key] = a[: max(0, len(a) - rng.randrange(1, 3))]
    elif kind == "reshape":
        arrays[key] = np.stack([a, a], axis=-1)
    elif kind == "retype":
        arrays[key] = np.array(["x"] * len(a)) if a.ndim == 1 else a.astype(complex)
    elif kind in ("nan", "inf"):
        b = a.astype(float).copy()
        b.flat[rng.randrange(b.size)] = math.nan if kind == "nan" else math.inf
        arrays[key] = b
    elif kind == "pickle":
        arrays[key] = np.array([{"x": 1}] * max(len(a), 1), dtype=object)
        allow_pickle = True
    elif kind == "scalar":
        arrays[key] = np.array(1.0)
    else:
        _, text = _mutate_bytes(str(arrays["meta"]).encode(), rng, csv_like=False)
        arrays["meta"] = np.array(text.decode("utf-8", "replace"))
    with open(dst, "wb") as fh:
        np.savez(fh, allow_pickle=allow_pickle, **arrays)
    return f"npz {kind}"


def _mutate_zip(path: Path, rng: random.Random, dst: Path) -> str:
    """One random mutation of a surrogate zip written to ``dst``: the whole file's bytes, or one member (the
    JSON description with the text mutations, the weights with byte mutations, dropped or duplicated)."""
    raw = path.read_bytes()
    kind = rng.choice(["bytes", "member", "member", "member", "drop", "extra"])
    if kind == "bytes":
        _, out = _mutate_bytes(raw, rng, csv_like=False)
        dst.write_bytes(out)
        return "zip bytes"
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    name = rng.choice(sorted(members))
    if kind == "drop":
        members.pop(name)
    elif kind == "extra":
        members["data"] = b"\x80\x04cos\nsystem\n."        # a pickle an SB3 loader would run
    else:
        _, members[name] = _mutate_bytes(members[name], rng, csv_like=False)
    with zipfile.ZipFile(dst, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    return f"zip {kind} {name if kind in ('member', 'drop') else ''}".strip()


# ------------------------------------------------------------------------------------------------ the test

class _Hang(Exception):
    pass


def _alarm(signum: int, frame: Any) -> None:
    raise _Hang


OUTCOMES: collections.Counter[tuple[str, str]] = collections.Counter()
"""(format, outcome) counts of this session: "refused" / "accepted" (printed with -s)."""
CLASSES: set[tuple[str, str]] = set()
"""(format, mutation class) pairs tried."""


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS, ids=[f.name for f in FORMATS])
def test_mutated_files_give_a_clear_error_or_a_faithful_load(fmt: FileFormat, tmp_path: Path) -> None:
    good = fmt.seed(tmp_path)
    fmt.check(fmt.load(good), good.read_bytes())            # the seed itself is valid
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for i in range(N_INPUTS):
            rng = random.Random(f"{fmt.name}/{i}")
            bad = good.with_name(f"m{i:04d}{good.suffix}")
            if fmt.kind == "npz":
                kind = _mutate_npz(good, rng, bad)
            elif fmt.kind == "zip":
                kind = _mutate_zip(good, rng, bad)
            else:
                kind, raw = _mutate_bytes(good.read_bytes(), rng, csv_like=good.suffix == ".csv")
                bad.write_bytes(raw)
            CLASSES.add((fmt.name, kind))
            signal.alarm(HANG_GUARD_S)
            try:
                obj = fmt.load(bad)
            except fmt.errors as exc:
                message = str(exc)
                assert str(bad) in message, f"{kind}: the error does not name the file: {message}"
                assert message.strip() and "Traceback" not in message
                OUTCOMES[(fmt.name, "refused")] += 1
            except _Hang:
                pytest.fail(f"{fmt.name} input {i} ({kind}): the load hangs")
            else:
                fmt.check(obj, bad.read_bytes())
                OUTCOMES[(fmt.name, "accepted")] += 1
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)
    print(f"\n{fmt.name}: {N_INPUTS} inputs, {OUTCOMES[(fmt.name, 'refused')]} refused with a clear error, "
          f"{OUTCOMES[(fmt.name, 'accepted')]} accepted faithfully; mutation classes "
          f"{sorted(k for f, k in CLASSES if f == fmt.name)}")


def test_the_mutators_reach_every_class() -> None:
    """The seeded mutators draw every mutation class of text files within a few dozen inputs."""
    raw = (ROOT / "examples" / "questionnaire_example.csv").read_bytes()
    kinds = {_mutate_bytes(raw, random.Random(i), csv_like=True)[0] for i in range(200)}
    assert kinds == {"flip", "truncate", "delete span", "duplicate span", "duplicate line", "delete line",
                     "insert junk", "token", "bom", "utf-16", "rename key", "repeat column"}


def test_hostile_values_are_refused_in_a_scenario(tmp_path: Path) -> None:
    """Each hostile value in a numeric scenario field gives ConfigError naming the file and the key (TOML's own
    integer spellings 0x10 and 1_0 are valid durations)."""
    src = (ROOT / "scenarios" / "corrective.toml").read_text(encoding="utf-8")
    for i, value in enumerate(v for v in HOSTILE if v not in ("0x10", "1_0")):
        bad = tmp_path / f"h{i}.toml"
        bad.write_text(src.replace("duration = 40.0", f"duration = {value}", 1), encoding="utf-8")
        with pytest.raises(ConfigError) as err:
            load_scenario(bad)
        assert str(bad) in str(err.value), value
        if "invalid TOML" not in str(err.value):
            assert "duration" in str(err.value), (value, str(err.value))


def test_json_meta_of_the_wrong_shape_is_refused(tmp_path: Path) -> None:
    src = _seed_episode_log(tmp_path)
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    for i, meta in enumerate(["[1, 2]", "3", '"text"', "null"]):
        arrays["meta"] = np.array(meta)
        bad = tmp_path / f"meta{i}.npz"
        np.savez(bad, **arrays)
        with pytest.raises(LogFormatError, match="meta"):
            EpisodeLog.load(bad)
    assert json.loads("[1, 2]") == [1, 2]
