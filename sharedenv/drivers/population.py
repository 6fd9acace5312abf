"""Driver populations: one TOML format for every driver kind, and sampling scripted drivers from documented
distributions.

File format (``agents/populations/*.toml``): ``description``, ``seed`` and one ``[[driver]]`` table per driver,
in study order. ``kind`` says what drives (default "scripted"):

- ``kind = "scripted"``: every other key is a :class:`~sharedenv.drivers.scripted.DriverParams` field (nested
  ``[driver.arm]``); missing keys keep their defaults.
- ``kind = "surrogate"``: ``name`` and ``surrogate``, a shipped surrogate name (``agents/surrogates/NAME.zip``)
  or a zip path (relative paths start at the TOML's folder). The zip is loaded without unpickling
  (:mod:`sharedenv.drivers.surrogate`); foreign SB3 zips need ``trusted=True`` from the caller (``--trust``): a
  file cannot grant itself trust.
- ``kind = "recorded"``: ``name`` (the participant) and a ``[driver.sessions]`` table that maps each condition
  name to a list of episode logs (``*.episode.npz``, as ``sharedenv play --out`` writes them) or folders of
  them: the file says which session belongs to which condition. Recorded drivers are scored, not driven.

Kinds may be mixed. :func:`load_population` returns one spec per driver (:data:`DriverSpec`: a
:class:`DriverParams`, a :class:`SurrogateSpec` or a :class:`RecordedSpec`); :func:`make_driver` builds the
driver object of a scripted or surrogate spec.

Scripted distributions

Distributions (one draw per driver, in this order, from ``numpy.random.default_rng(seed)``); the sources are
in the :class:`~sharedenv.drivers.scripted.DriverParams` field docstrings:

- reaction_time [s]: lognormal, median 1.0, σ_ln 0.25, clipped [0.6, 2.0] (Green 2000: ≈1.25 s perception-brake
  time for an unexpected but common event, less ≈0.25 s of movement onset; evasions take × surprise_factor 1.25:
  ≈1.5 s with the onset, a surprise; at a first exposure only: a driver who has met an invasion before
  reacts in reaction_time, see ScriptedDriver ``exposure``).
- visual_delay [s]: uniform [0.1, 0.2] (cybernetic driver models: McRuer & Jex 1967; Salvucci & Gray 2004).
- k_far, k_near, k_int: Salvucci & Gray (2004) values × a lognormal factor each (σ_ln 0.15, clipped
  [0.7, 1.3]); a per-driver factor as in their code, the spread is an assumption.
- lane_change_duration [s]: normal, mean 4.6, sd 0.8, clipped [3, 6.5] (Toledo & Zohar 2007).
- gap_acceptance [s]: lognormal, median 1.6, σ_ln 0.25, clipped [1, 3] (sight-limited gap: the study's
  instruction to overtake in fog, an assumption, see DriverParams.gap_acceptance).
- safety_margin [s]: uniform [0.5, 1.5] (assumption).
- compliance [-]: Beta(2, 2) (assumption: most drivers between yielding and resisting).
- arm.K_arm [N·m/rad]: lognormal, median 10, σ_ln 0.3, clipped [5, 15] (Abbink, Mulder & Boer 2012: relaxed
  arms 5-15).
- arm.B_arm [N·m·s/rad]: uniform [0.5, 2.0] (Abbink et al. 2012; Pick & Cole 2006-2008).
- critical_gap [s]: lognormal, median 10, σ_ln 0.25, clipped [6, 18] (passing literature: Farah et al. 2009;
  Toledo & Farah 2011; Llorca & Farah 2016).
- hold_torque [N·m]: lognormal, median 3, σ_ln 0.3, clipped [1.5, 6] (Pick & Cole 2006-2008; spread assumed).
- yield_torque [N·m]: uniform [2, 6] (Abbink et al. 2012: guidance torques of a few N·m).
- stiffness_torque_gain [1/(N·m)]: uniform [0.3, 0.8]; stiffness_risk_gain [-]: uniform [0.5, 1.5];
  stiffness_max [N·m/rad]: uniform [30, 60] (Tee et al. 2004; Abbink & Mulder 2009; Abbink et al. 2012).
- evade_offset [m]: normal, mean −1.3, sd 0.3, clipped [−2.2, −0.7] (assumption).
- passing_speed_gain [m/s]: normal, mean 7, sd 1.5, clipped [4.2, 11] (AASHTO 2004 assumes 4.2; observed
  larger, Llorca & García 2011).
- kickdown_accel [m/s²]: uniform [1.2, 2.5]; abort_decel [m/s²]: uniform [1.5, 3.5]; evade_decel [m/s²]:
  uniform [0, 6] (assumptions; Glennon 1988; Adams 1994).
- sight_speed_factor [-]: lognormal, median 1.3, σ_ln 0.1, clipped [1.0, 1.7] (Broughton et al. 2007:
  drivers slow down in fog less than the sight distance requires).

Fixed for every driver (``POPULATION_FIXED``): the per-event spreads reaction_time_event_sd 0.15,
evade_offset_sd 0.2 m, critical_gap_event_sd 0.15, the remnant (remnant_std, remnant_time) and
surprise_factor 1.25.

Values are rounded to 3 decimals so the stored TOML reads well and round-trips exactly. The paper's protocol
uses 8 drivers; ``agents/populations/default.toml`` holds ``sample_population(8, 2024)`` (regenerate it with
``python -m sharedenv.drivers.population default 8 2024``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import ArmParams, ConfigError, from_mapping
from sharedenv.drivers.scripted import DriverParams

__all__ = ["sample_population", "load_population", "scripted_population", "population_toml", "population_dir",
           "DEFAULT_SEED", "POPULATION_FIXED", "KINDS", "SurrogateSpec", "RecordedSpec", "DriverSpec", "make_driver",
           "spec_kind", "spec_identity"]

DEFAULT_SEED = 2024
"""Seed of the stored default population."""

POPULATION_FIXED: dict[str, float] = {
    "surprise_factor": 1.25,
    "reaction_time_event_sd": 0.15,
    "evade_offset_sd": 0.2,
    "critical_gap_event_sd": 0.15,
    "remnant_std": 0.023,
    "remnant_time": 1.0,
}
"""Parameters every sampled driver shares (sources in the DriverParams docstrings; remnant_std is the one value
calibrated on a human statistic, the straight-road SDLP: see docs/driver-validation.md)."""

_TOP_KEYS = ("description", "seed", "driver")
KINDS = ("scripted", "surrogate", "recorded")
"""The ``kind`` values of a ``[[driver]]`` table."""


@dataclasses.dataclass(frozen=True)
class SurrogateSpec:
    """An RL surrogate driver of a population (``kind = "surrogate"``)."""

    name: str
    """The driver's name in the study."""
    surrogate: str
    """As written in the file: a shipped name or a zip path."""
    path: str
    """The resolved zip [absolute path]."""
    sha256: str
    """SHA-256 of the zip (a stored study episode is reused only for the very same file)."""
    action_mode: str
    """The action mode the policy was trained in (from its metadata)."""
    use_case: str = ""
    """The use case it was trained on (from its metadata; "" unknown)."""
    trusted: bool = False
    """Load with SB3's unpickling loader if the safe loader cannot (the caller's decision, never the file's)."""


@dataclasses.dataclass(frozen=True)
class RecordedSpec:
    """A recorded participant of a population (``kind = "recorded"``): scored, not driven."""

    name: str
    """The participant's name in the study."""
    sessions: Mapping[str, tuple[str, ...]]
    """Condition name -> its episode log files [absolute paths], sorted."""


DriverSpec = DriverParams | SurrogateSpec | RecordedSpec
"""One entry of a population."""


def spec_kind(spec: DriverSpec) -> str:
    """"scripted", "surrogate" or "recorded"."""
    return "surrogate" if isinstance(spec, SurrogateSpec) else "recorded" if isinstance(spec, RecordedSpec) else (
        "scripted")


def spec_identity(spec: DriverSpec) -> dict[str, Any]:
    """What determines a driver's behaviour, independent of where its files are (for stored-episode digests)."""
    if isinstance(spec, SurrogateSpec):
        return {"kind": "surrogate", "name": spec.name, "sha256": spec.sha256, "trusted": spec.trusted}
    if isinstance(spec, RecordedSpec):
        return {"kind": "recorded", "name": spec.name}
    return dataclasses.asdict(spec)


def make_driver(spec: DriverSpec, action_mode: str | None = None, **scripted: Any) -> Any:
    """The driver object of a scripted or surrogate spec.

    Args:
        spec: a population entry.
        action_mode: the env's action mode (scripted: default "angle"; surrogate: must equal the policy's).
        scripted: further :class:`~sharedenv.drivers.scripted.ScriptedDriver` arguments (dt, driver_input,
            overtake, exposure, vehicle).

    Raises:
        TypeError: a recorded spec (its sessions are scored, not driven). ValueError: a surrogate asked to act
        in another action mode than it was trained in.
    """
    if isinstance(spec, RecordedSpec):
        raise TypeError(f"driver {spec.name!r} is a recorded participant: its sessions are scored, not driven")
    if isinstance(spec, SurrogateSpec):
        if action_mode is not None and action_mode != spec.action_mode:
            raise ValueError(f"surrogate {spec.name!r} ({spec.surrogate}) acts in action mode "
                             f"{spec.action_mode!r}, not {action_mode!r}")
        from sharedenv.drivers.surrogate import SurrogateDriver

        driver = SurrogateDriver.load(spec.path, trusted=spec.trusted)
        driver.name = spec.name
        return driver
    from sharedenv.drivers.scripted import ScriptedDriver

    return ScriptedDriver(spec, action_mode=action_mode or "angle", **scripted)


def _lognormal(rng: np.random.Generator, median: float, sigma: float, low: float, high: float) -> float:
    return float(np.clip(median * np.exp(sigma * rng.standard_normal()), low, high))


def _r(x: float) -> float:
    return round(float(x), 3)


def sample_population(n: int, seed: int, base: DriverParams | None = None) -> list[DriverParams]:
    """Sample ``n`` scripted drivers (named D1..Dn) from the distributions in the module docstring.

    Args:
        n: number of drivers (≥ 1).
        seed: seed of the numpy Generator; the same (n, seed) gives the same population, and the first k
            drivers of a larger population equal the k-driver population.
        base: the parameters that are not sampled (default: DriverParams()).
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"sample_population: n = {n!r}; allowed an integer ≥ 1")
    base = base or DriverParams()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        gain = [_lognormal(rng, 1.0, 0.15, 0.7, 1.3) for _ in range(3)]
        values = dict(
            reaction_time=_lognormal(rng, 1.0, 0.25, 0.6, 2.0),
            visual_delay=rng.uniform(0.1, 0.2),
            k_far=base.k_far * gain[0], k_near=base.k_near * gain[1], k_int=base.k_int * gain[2],
            lane_change_duration=float(np.clip(rng.normal(4.6, 0.8), 3.0, 6.5)),
            gap_acceptance=_lognormal(rng, 1.6, 0.25, 1.0, 3.0),
            safety_margin=rng.uniform(0.5, 1.5),
            compliance=rng.beta(2.0, 2.0),
        )
        arm = ArmParams(K_arm=_r(_lognormal(rng, 10.0, 0.3, 5.0, 15.0)), B_arm=_r(rng.uniform(0.5, 2.0)),
                        torque_max=base.arm.torque_max)
        values.update(
            critical_gap=_lognormal(rng, 10.0, 0.25, 6.0, 18.0),
            hold_torque=_lognormal(rng, 3.0, 0.3, 1.5, 6.0),
            yield_torque=rng.uniform(2.0, 6.0),
            stiffness_torque_gain=rng.uniform(0.3, 0.8),
            stiffness_risk_gain=rng.uniform(0.5, 1.5),
            stiffness_max=rng.uniform(30.0, 60.0),
            evade_offset=float(np.clip(rng.normal(-1.3, 0.3), -2.2, -0.7)),
            passing_speed_gain=float(np.clip(rng.normal(7.0, 1.5), 4.2, 11.0)),
            kickdown_accel=rng.uniform(1.2, 2.5),
            abort_decel=rng.uniform(1.5, 3.5),
            evade_decel=rng.uniform(0.0, 6.0),
            sight_speed_factor=_lognormal(rng, 1.3, 0.1, 1.0, 1.7),
        )
        rounded = {k: _r(v) for k, v in values.items()}
        out.append(dataclasses.replace(base, name=f"D{i + 1}", arm=arm, **POPULATION_FIXED, **rounded))
    return out


def population_dir() -> Path:
    """The shipped populations folder (agents/populations, through the package's _data symlink)."""
    return Path(str(importlib.resources.files("sharedenv") / "_data" / "agents" / "populations"))


def _population_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.is_file():
        return path
    candidate = population_dir() / f"{name_or_path}.toml"
    if not candidate.is_file():
        shipped = sorted(p.stem for p in population_dir().glob("*.toml"))
        raise ConfigError(f"{name_or_path}: no such population file or name; shipped: {shipped}")
    return candidate


def _string(where: str, table: Mapping[str, Any], key: str) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where}: {key} = {value!r}; expected a non-empty string")
    return value


def _keys(where: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} for kind {table.get('kind')!r}; allowed keys: "
                          f"{list(allowed)}")


def _surrogate_spec(where: str, table: Mapping[str, Any], folder: Path, trusted: bool) -> SurrogateSpec:
    from sharedenv.drivers.surrogate import read_metadata, resolve

    _keys(where, table, ("kind", "name", "surrogate"))
    name, ref = _string(where, table, "name"), _string(where, table, "surrogate")
    is_path = "/" in ref or "\\" in ref or ref.endswith(".zip")
    try:
        path = resolve(folder / ref if is_path else ref)
        meta = read_metadata(path)
    except (FileNotFoundError, ValueError) as exc:
        if not (trusted and isinstance(exc, ValueError)):
            raise ConfigError(f"{where}: surrogate = {ref!r}: {exc}") from None
        meta = {"action_mode": "angle"}
    return SurrogateSpec(name=name, surrogate=ref, path=str(path.resolve()),
                         sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
                         action_mode=str(meta.get("action_mode", "angle")), use_case=str(meta.get("use_case", "")),
                         trusted=trusted)


def _recorded_spec(where: str, table: Mapping[str, Any], folder: Path) -> RecordedSpec:
    _keys(where, table, ("kind", "name", "sessions"))
    name = _string(where, table, "name")
    sessions = table.get("sessions")
    if not isinstance(sessions, dict) or not sessions:
        raise ConfigError(f"{where}: sessions = {sessions!r}; expected a table condition = [episode logs or "
                          "folders]")
    out: dict[str, tuple[str, ...]] = {}
    for cond, entries in sessions.items():
        entries = [entries] if isinstance(entries, str) else entries
        if not isinstance(entries, list) or not entries or not all(isinstance(e, str) and e for e in entries):
            raise ConfigError(f"{where}: sessions.{cond} = {entries!r}; expected a list of paths")
        files: list[Path] = []
        for entry in entries:
            path = folder / entry
            found = sorted(path.glob("*.episode.npz")) if path.is_dir() else [path] if path.is_file() else []
            if not found:
                raise ConfigError(f"{where}: sessions.{cond}: {entry!r}: no episode log (*.episode.npz) there")
            files.extend(found)
        out[str(cond)] = tuple(str(f.resolve()) for f in files)
    return RecordedSpec(name=name, sessions=out)


def load_population(name_or_path: str | Path, *, trusted: bool = False) -> list[DriverSpec]:
    """Load a population by name (``"default"`` -> agents/populations/default.toml) or by path.

    Args:
        name_or_path: a shipped population name or a TOML path (module docstring: the format).
        trusted: let its surrogate entries fall back to SB3's unpickling loader (foreign SB3 zips).

    Returns:
        One spec per ``[[driver]]`` table, in file order (a scripted-only population: a list of
        :class:`DriverParams`).

    Raises:
        ConfigError: file not found, invalid TOML, an unknown key, a wrong type or an out-of-range value, a
            missing surrogate or session file; the message names the file, the driver and the key.
    """
    path = _population_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r}; allowed keys: {list(_TOP_KEYS)}")
    drivers = data.get("driver")
    if not isinstance(drivers, list) or not drivers:
        raise ConfigError(f"{path}: expected at least one [[driver]] table")
    out: list[DriverSpec] = []
    for i, table in enumerate(drivers):
        where = f"{path}: driver[{i}]"
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: expected a table")
        kind = table.get("kind", "scripted")
        if kind not in KINDS:
            raise ConfigError(f"{where}: kind = {kind!r}; allowed one of {list(KINDS)}")
        if kind == "surrogate":
            out.append(_surrogate_spec(where, table, path.parent, trusted))
        elif kind == "recorded":
            out.append(_recorded_spec(where, table, path.parent))
        else:
            out.append(from_mapping(DriverParams, {k: v for k, v in table.items() if k != "kind"}, where=where))
    names = [d.name for d in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: driver names must be unique, got {names}")
    return out


def scripted_population(name_or_path: str | Path) -> list[DriverParams]:
    """:func:`load_population` for callers that need scripted drivers only (ConfigError naming the first
    other kind)."""
    specs = load_population(name_or_path)
    other = next((s for s in specs if not isinstance(s, DriverParams)), None)
    if other is not None:
        raise ConfigError(f"{name_or_path}: driver {other.name!r} is of kind {spec_kind(other)!r}; only scripted "
                          "drivers are allowed here")
    return [s for s in specs if isinstance(s, DriverParams)]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    raise TypeError(f"cannot write {v!r} to TOML")


def population_toml(drivers: Sequence[DriverParams], seed: int, description: str) -> str:
    """The TOML text of a population (all fields written, nested [driver.arm] tables)."""
    lines = [f"description = {_toml_value(description)}", f"seed = {seed}", ""]
    for d in drivers:
        lines.append("[[driver]]")
        nested = []
        for f in dataclasses.fields(d):
            value = getattr(d, f.name)
            if dataclasses.is_dataclass(value):
                nested.append((f.name, value))
            else:
                lines.append(f"{f.name} = {_toml_value(value)}")
        for name, value in nested:
            lines.append(f"[driver.{name}]")
            lines.extend(f"{g.name} = {_toml_value(getattr(value, g.name))}"
                         for g in dataclasses.fields(value))
        lines.append("")
    return "\n".join(lines)


def _main(argv: Sequence[str]) -> int:
    """``python -m sharedenv.drivers.population NAME N SEED``: (re)write agents/populations/NAME.toml."""
    if len(argv) != 3:
        print("usage: python -m sharedenv.drivers.population NAME N SEED", file=sys.stderr)
        return 2
    name, n, seed = argv[0], int(argv[1]), int(argv[2])
    text = population_toml(
        sample_population(n, seed), seed,
        f"{n} scripted drivers sampled by sharedenv.drivers.population.sample_population({n}, {seed}); "
        f"regenerate: python -m sharedenv.drivers.population {name} {n} {seed}")
    path = population_dir() / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
