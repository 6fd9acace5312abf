"""Scenarios: validated configuration (scenarios/*.toml) and its loading.

A :class:`ScenarioConfig` describes a maneuver (paper Sec. V-VI) with randomisation ranges. Scenario files are
found by name in the package data (``sharedenv/_data/scenarios``) or by path. Ranges are ``[low, high]``
arrays in TOML, drawn uniformly; ``[x, x]`` fixes a value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from sharedenv.config import USE_CASES, from_mapping, load_toml, merge_mappings
from sharedenv.files import is_explicit_path
from sharedenv.validation import ConfigError, check_fields, check_name, interval, one_of, ranged
from sharedenv.world.acc import AccParams
from sharedenv.world.road import RoadConfig

__all__ = [
    "EgoConfig", "TruckConfig", "OncomingConfig", "MotorcycleConfig", "DriverConfig", "AutomationConfig",
    "ScenarioConfig",
    "load_scenario", "scenario_names"
]

Range = tuple[float, float]
"""[low, high], low ≤ high, drawn uniformly."""


# ------------------------------------------------------------------------------------------- configuration


@dataclasses.dataclass(frozen=True)
class EgoConfig:
    """The ego vehicle's initial state (its body and dynamics are the plant's VehicleParams)."""

    speed: Range = interval((25.0, 25.0), 0.0, 60.0)
    """Initial speed [m/s] (corrective: 90 km/h = 25 m/s; evasive: 105 km/h ≈ 29.17 m/s)."""
    s0: float = ranged(50.0, 0.0, 10_000.0)
    """Initial arc length of the ego centre along the right lane [m]; it starts centred (l = 0)."""

    def __post_init__(self) -> None:
        check_fields(self)

@dataclasses.dataclass(frozen=True)
class TruckConfig:
    """The slow truck ahead in the ego lane."""

    enabled: bool = True
    """Whether the episode has a truck."""
    model: str = one_of("idm", ("constant", "idm"))
    """"constant" (constant speed) or "idm" (IDM following only same-direction users in its lane)."""
    speed: Range = interval((18.5, 20.5), 0.5, 50.0)
    """Truck speed (IDM desired speed) [m/s] (paper: 70 km/h ≈ 19.4 m/s)."""
    gap: Range = interval((70.0, 120.0), 1.0, 2000.0)
    """Initial bumper-to-bumper gap from the ego's front to the truck's rear [m]."""
    length: float = ranged(16.5, 2.0, 30.0)
    """Body length [m]."""
    width: float = ranged(2.55, 1.0, 3.5)
    """Body width [m]."""
    idm_time_gap: float = ranged(1.5, 0.1, 10.0)
    """IDM time gap T [s]."""
    idm_standstill: float = ranged(5.0, 0.0, 50.0)
    """IDM standstill gap s0 [m]."""
    idm_a_max: float = ranged(1.0, 0.0, 10.0, low_open=True)
    """IDM maximum acceleration [m/s²]."""
    idm_b_comf: float = ranged(2.0, 0.0, 10.0, low_open=True)
    """IDM comfortable deceleration [m/s²]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class OncomingConfig:
    """Oncoming cars in the left lane (constant speed, direction −1), scheduled by when they meet the ego."""

    count: int = 2
    """Number of oncoming cars [-]."""
    speed: Range = interval((22.0, 27.0), 0.5, 60.0)
    """Speed of each car [m/s] (drawn per car)."""
    first_meet: Range = interval((2.0, 30.0), -100.0, 600.0)
    """Nominal time at which the first car's front reaches the ego's front, after the driver's intended
    overtake start ``DriverConfig.overtake_time`` [s] (inside the overtake window → an unsafe overtake)."""
    early_share: float = ranged(0.0, 0.0, 1.0)
    """Probability that the first car's meeting time is drawn from ``early_meet`` instead of ``first_meet``
    [-]: a mixture of overtakes a correction can still resolve (the car appears while the ego is still near
    the truck's rear) and later meetings (safe overtakes, or ones caught alongside the truck)."""
    early_meet: Range = interval((4.0, 9.0), -100.0, 600.0)
    """Meeting time of the first car after ``DriverConfig.overtake_time`` when drawn early [s]."""
    alongside_share: float = ranged(0.0, 0.0, 1.0)
    """Probability that the first car's meeting time is drawn from ``alongside_meet`` [-]: meetings that catch
    an overtaking ego alongside the truck, the case a lateral correction cannot resolve (the ego can neither
    return nor pass in time). early_share + alongside_share ≤ 1; the rest is drawn from ``first_meet``."""
    alongside_meet: Range = interval((10.0, 18.0), -100.0, 600.0)
    """Meeting time of the first car after ``DriverConfig.overtake_time`` when drawn alongside [s]."""
    headway: Range = interval((3.0, 10.0), 0.0, 600.0)
    """Time between the nominal meeting times of successive cars [s]."""
    length: float = ranged(4.5, 1.0, 20.0)
    """Body length [m]."""
    width: float = ranged(1.8, 0.5, 3.5)
    """Body width [m]."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.count, int) or isinstance(self.count, bool) or not 0 <= self.count <= 20:
            raise ConfigError(
                f"OncomingConfig.count = {self.count!r} is out of range; allowed an integer in [0, 20]")
        if self.early_share + self.alongside_share > 1.0 + 1e-12:
            raise ConfigError(f"OncomingConfig.early_share + alongside_share = {self.early_share} + "
                              f"{self.alongside_share} exceeds 1; allowed a sum in [0, 1]")


@dataclasses.dataclass(frozen=True)
class MotorcycleConfig:
    """An oncoming motorcycle that invades the ego lane (see :class:`sharedenv.world.traffic.Motorcycle`)."""

    enabled: bool = False
    """Whether the episode has the motorcycle."""
    speed: Range = interval((16.7, 25.0), 0.5, 60.0)
    """Speed [m/s] (60-90 km/h)."""
    invasion_time: Range = interval((4.0, 8.0), 0.0, 600.0)
    """Time at which the invasion starts [s]."""
    time_to_meet: Range = interval((2.0, 3.0), 0.1, 60.0)
    """Nominal time from the invasion start until the motorcycle's front reaches the ego's front [s]."""
    depth: Range = interval((0.8, 1.6), 0.0, 3.5)
    """How far the motorcycle's centre crosses the centre line into the ego lane [m]
    (its lateral offset becomes lane_width/2 − depth; a centred ego is hit for depth > ≈ 0.45 m)."""
    ramp_in: Range = interval((0.8, 1.5), 0.05, 20.0)
    """Duration of the move into the ego lane [s]."""
    hold: Range = interval((1.5, 3.0), 0.0, 60.0)
    """Time spent at the invasion depth [s]."""
    ramp_out: Range = interval((1.0, 2.0), 0.05, 20.0)
    """Duration of the move back to its lane centre [s]."""
    length: float = ranged(2.2, 0.5, 5.0)
    """Body length [m]."""
    width: float = ranged(0.8, 0.3, 2.0)
    """Body width [m]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class DriverConfig:
    """What the driver sees and intends (the policy outside the env decides: cues and the schedule)."""

    visibility: Range = interval((80.0, 200.0), 1.0, 5000.0)
    """Driver's visibility distance (fog): vehicles whose body distance exceeds it are not observed [m]."""
    overtake_time: Range = interval((10.0, 16.0), 0.0, 600.0)
    """Intended overtake start [s]: a cue for scripted drivers and the origin of the oncoming schedule
    (the paper's driver tries from ≈ 15 s); use [0, 0] when there is no overtake."""
    lane_change_time: float = ranged(2.5, 0.0, 20.0)
    """Nominal duration of one lane change, used for the overtake window [s]."""
    merge_margin: float = ranged(10.0, 0.0, 200.0)
    """Nominal gap kept from the truck's front when merging back, used for the overtake window [m]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class AutomationConfig:
    """Switchable safety layers of the automation beyond the paper (an ablation of each:
    docs/ablation-neutrality.md)."""

    corridor: bool = True
    """Raise the NMPC's lower lateral bound while the ego is alongside the vehicle it passes
    (``SharedControlEnv._corridor_lower``). It shapes the NMPC's solution, so it acts only while λ > 0 or a
    torque is still ramping down: in practice a part of the shared-control condition."""

    def __post_init__(self) -> None:
        if not isinstance(self.corridor, bool):
            raise ConfigError(f"AutomationConfig.corridor = {self.corridor!r}: expected true or false")


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """One maneuver variant (a scenarios/*.toml file)."""

    name: str = "corrective"
    """Scenario name (logs, file name)."""
    use_case: str = one_of("corrective", USE_CASES)
    """"corrective" (paper Sec. IV.A, V.A) or "evasive" (Sec. IV.B, V.B): NMPC preset and arbitration."""
    description: str = ""
    """One line for humans."""
    duration: float = ranged(40.0, 0.05, 3600.0)
    """Episode length [s] (truncation)."""
    sensor_range: Range = interval((300.0, 300.0), 1.0, 5000.0)
    """Range of the automation's sensors [m]: longer than the driver's visibility, so it reacts earlier."""
    road: RoadConfig = dataclasses.field(default_factory=RoadConfig)
    ego: EgoConfig = dataclasses.field(default_factory=EgoConfig)
    acc: AccParams = dataclasses.field(default_factory=AccParams)
    truck: TruckConfig = dataclasses.field(default_factory=TruckConfig)
    oncoming: OncomingConfig = dataclasses.field(default_factory=OncomingConfig)
    motorcycle: MotorcycleConfig = dataclasses.field(default_factory=MotorcycleConfig)
    driver: DriverConfig = dataclasses.field(default_factory=DriverConfig)
    automation: AutomationConfig = dataclasses.field(default_factory=AutomationConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        check_name(self, "name")
        v_max = max(self.ego.speed[1], self.acc.set_speed, self.acc.overtake_speed)
        reach = self.ego.s0 + v_max * self.duration
        if reach > self.road.length:
            raise ConfigError(f"ScenarioConfig.road.length = {self.road.length!r} m is shorter than the episode: "
                              f"s0 + v_max·duration = {self.ego.s0:g} + {v_max:g}·{self.duration:g} = {reach:g} m "
                              f"(v_max: the largest ego speed, ACC set speed or overtake speed)")


# ------------------------------------------------------------------------------------------- loading


def _scenario_dir() -> Any:
    return resources.files("sharedenv") / "_data" / "scenarios"


def scenario_names() -> list[str]:
    """Names of the scenarios shipped with the package (scenarios/*.toml)."""
    return sorted(p.name[:-5] for p in _scenario_dir().iterdir() if p.name.endswith(".toml"))


def load_scenario(spec: str | Path | Mapping[str, Any] | ScenarioConfig = "corrective",
                  overrides: Mapping[str, Any] | None = None, base: str = "corrective") -> ScenarioConfig:
    """Load a scenario by name ("corrective"), by path (a .toml file), or as a mapping of overrides.

    Args:
        spec: a shipped scenario name, a path to a TOML file, a mapping of (nested) overrides applied to the
            scenario ``base``, or a ScenarioConfig (returned as is, with ``overrides`` applied).
        overrides: nested overrides merged into the file's values before validation, e.g.
            ``{"truck": {"speed": [19.4, 19.4]}}``.
        base: the scenario a bare mapping overrides.

    Raises:
        ConfigError: unknown name or missing file, unknown key, wrong type or out-of-range value (naming the
            file, the key and the allowed range).
    """
    if isinstance(spec, ScenarioConfig):
        if not overrides:
            return spec
        data = merge_mappings(_plain(spec), overrides)
        return from_mapping(ScenarioConfig, data, where=f"scenario {spec.name!r}")
    if isinstance(spec, Mapping):
        merged = merge_mappings(spec, overrides or {})
        return load_scenario(base, overrides=merged)
    path = Path(spec)
    if not is_explicit_path(spec):          # a shipped name: never shadowed by a file in the current folder
        entry = _scenario_dir() / f"{spec}.toml"
        if not entry.is_file():
            raise ConfigError(
                f"unknown scenario {spec!r}; shipped scenarios: {scenario_names()} (or pass a path)")
        with resources.as_file(entry) as p:
            return load_toml(ScenarioConfig, p, overrides)
    return load_toml(ScenarioConfig, path, overrides)


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [_plain(v) for v in obj]
    return obj
