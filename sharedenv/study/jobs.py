"""A study's configuration and its jobs: drivers × events × conditions with common random numbers.

The event seed of (driver i, event k) is derived from the study seed, i and k only (:func:`event_seed`), so
every condition sees the very same events (traffic, timing, fog) with the very same drivers; conditions
differ only in the automation.

Repeated exposure (``StudyConfig.repeated_exposure``, on by default): as in the paper's protocol, where each
participant meets the scenario's critical event several times, episode k of a driver is its (k+1)-th encounter:
the scripted driver runs with prior exposure k (:class:`sharedenv.drivers.ScriptedDriver` ``exposure``), so only
its first evasion is a surprise (Green 2000, Transportation Human Factors 2(3):195-216: ≈1.5 s surprise against
≈1.25 s unexpected but common perception-brake times). The exposure depends on k only, so it is the same in
every condition; off, every episode is a first exposure (a surprise).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import ACTION_MODES
from sharedenv.drivers import DriverParams, load_population
from sharedenv.drivers.population import DriverSpec, RecordedSpec, SurrogateSpec, population_dir
from sharedenv.episode_log import EpisodeLog
from sharedenv.files import is_explicit_path, safe_file_name
from sharedenv.kpi import USE_CASES, EpisodeKpis, KpiConfig
from sharedenv.validation import MAX_NAME_LENGTH, ConfigError
from sharedenv.world.scenario import ScenarioConfig, load_scenario

__all__ = [
    "PAPER_CONDITIONS", "StudyConfigError", "StudyConfig", "Job", "Batch", "EpisodeResult", "arbitration_for",
    "event_seed", "make_jobs"
]

PAPER_CONDITIONS: dict[str, dict[str, str]] = {
    "corrective": {"baseline": "baseline", "shared": "fuzzy"},
    "evasive": {"baseline": "manual", "shared": "rules"},
}
"""Condition name -> arbitration variant of the paper's two conditions per use case."""

_FORMAT = 2
"""Version of the per-episode files; bump when their layout changes (old files are then recomputed).
2: the log meta carries the driver's tactical events (``driver_events``) and, in studies, the driver's prior
exposure (``exposure``)."""

DEFAULT_EPISODES: dict[str, int] = {"corrective": 10, "evasive": 8}
"""Episodes per driver and condition of the default study: the smallest round numbers that give at least 40
events per condition with the shipped population and scenarios (corrective: 0-2 correction events per
episode; evasive: one invasion per episode), see README "Studies"."""


class StudyConfigError(ConfigError):
    """An invalid :class:`StudyConfig` field; ``field`` names it (the CLI maps it to its argument)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"StudyConfig.{field}: {message}")
        self.field = field
        self.detail = message


def arbitration_for(condition: str, use_case: str) -> str:
    """The arbitration spec of a condition name (``baseline`` / ``shared`` aliases, else the name itself)."""
    return PAPER_CONDITIONS[use_case].get(condition, condition)


MAX_EVENTS = 10_000
"""Largest number of episodes per driver and condition a study accepts (≈ 1 day of simulation per driver and
condition on one core; a larger request is refused rather than left running for weeks)."""


def event_seed(study_seed: int, driver_index: int, event_index: int) -> int:
    """The env (and driver) seed of event ``event_index`` of driver ``driver_index``: the same in every
    condition (common random numbers); a 32-bit integer from numpy's SeedSequence."""
    return int(np.random.SeedSequence([study_seed, driver_index, event_index]).generate_state(1)[0])


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=str, allow_nan=True, separators=(",", ":"))


# ------------------------------------------------------------------------------------------------ config

@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """One study: who drives, how often, under which conditions, where the results go."""

    use_case: str = "corrective"
    """"corrective" (Table 3) or "evasive" (Table 4)."""
    drivers: str = "default"
    """Driver population: a shipped name (agents/populations/NAME.toml) or a TOML path, with scripted,
    surrogate and recorded drivers in any mixture (:mod:`sharedenv.drivers.population`); or a folder of
    recorded sessions ``<driver>/*.episode.npz`` (scored, not simulated)."""
    trusted: bool = False
    """Let the population's surrogate zips fall back to SB3's unpickling loader (foreign SB3 zips; CLI
    ``--trust``). Off: a zip the safe loader cannot read is an error."""
    n_drivers: int | None = None
    """Use the first n drivers of the population (None: all) [-]."""
    n_events: int | None = None
    """Episodes per driver and condition [-] (None: :data:`DEFAULT_EPISODES` of the use case)."""
    conditions: tuple[str, ...] = ("baseline", "shared")
    """Condition names (see the module docstring); the first is the reference of the statistical tests
    unless ``baseline`` is present."""
    seed: int = 0
    """Study seed: event seeds derive from it, the driver index and the event index [-]."""
    workers: int = 2
    """Processes of the local backend (1: in-process) [-]."""
    out: str = "runs/study"
    """Output folder."""
    scenario: str | None = None
    """Scenario name or TOML path (None: the use case's default scenario)."""
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Nested scenario overrides, e.g. {"duration": 20.0, "driver": {"visibility": [150.0, 150.0]}}."""
    action_mode: str = "angle+pedal"
    """Env action mode of the drivers: "angle" (intended wheel angle, env arm model) or "torque"; with
    "+pedal" (the default) the scripted drivers also control their speed (kick-down, abort braking: see
    README, Drivers), so the ACC only acts when the driver does not intervene; without it the env's lane
    kick-down stands in for the driver's speed choice."""
    repeated_exposure: bool = True
    """Episode k of a driver runs with prior exposure k (module docstring): its evasions from the second
    episode on are "unexpected but common" rather than surprises (Green 2000); False: every episode is a first
    exposure. The same in every condition."""
    kpi: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Overrides of the KPI thresholds (:class:`sharedenv.kpi.KpiConfig` fields), e.g. {"off_road_evasive":
    1.0}; they change the scoring, never the episodes."""

    def __post_init__(self) -> None:
        if self.use_case not in USE_CASES:
            raise StudyConfigError("use_case", f"{self.use_case!r}; allowed one of {USE_CASES}")
        if self.n_events is None:
            object.__setattr__(self, "n_events", DEFAULT_EPISODES[self.use_case])
        for name, low, high in (("n_events", 1, MAX_EVENTS), ("seed", 0, 2**63 - 1), ("workers", 1, 1024)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise StudyConfigError(name, f"{v!r}; allowed an integer in [{low}, {high}]")
        nd = self.n_drivers
        if nd is not None and (isinstance(nd, bool) or not isinstance(nd, int) or nd < 1):
            raise StudyConfigError("n_drivers", f"{self.n_drivers!r}; allowed None or an integer ≥ 1")
        if not isinstance(self.repeated_exposure, bool):
            raise StudyConfigError("repeated_exposure", f"{self.repeated_exposure!r}; allowed True or False")
        if self.action_mode not in ACTION_MODES:
            raise StudyConfigError("action_mode", f"{self.action_mode!r}; allowed one of {ACTION_MODES}")
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if not self.conditions or not all(isinstance(c, str) and c.strip() and c.isprintable()
                                          and len(c) <= MAX_NAME_LENGTH for c in self.conditions):
            raise StudyConfigError("conditions", f"{self.conditions!r}; expected at least one non-empty name of "
                                                 f"at most {MAX_NAME_LENGTH} printable characters")
        if len(set(self.conditions)) != len(self.conditions):
            raise StudyConfigError("conditions", f"{self.conditions!r}: names must be unique")
        from sharedenv.control.arbitration import make_arbitration

        for c in self.conditions:
            try:
                make_arbitration(arbitration_for(c, self.use_case), self.use_case)
            except (ValueError, TypeError) as exc:
                raise StudyConfigError("conditions", f"condition {c!r}: {exc}; allowed 'baseline', 'shared' "
                                       "or an arbitration variant (manual, baseline, fixed:<λ>, fuzzy, rules, "
                                       "learned:<name>)"
                                       ) from None
        if not isinstance(self.overrides, Mapping):
            raise StudyConfigError("overrides", f"{self.overrides!r}; expected a mapping")
        object.__setattr__(self, "overrides", json.loads(json.dumps(dict(self.overrides))))
        if not isinstance(self.kpi, Mapping):
            raise StudyConfigError("kpi", f"{self.kpi!r}; expected a mapping of KpiConfig fields")
        object.__setattr__(self, "kpi", dict(self.kpi))
        self.kpi_config()
        try:
            sc = self.scenario_config()
        except ConfigError as exc:
            raise StudyConfigError("scenario", str(exc)) from None
        if sc.use_case != self.use_case:
            raise StudyConfigError("scenario", f"{sc.name!r} is a {sc.use_case!r} scenario; the study is "
                                   f"{self.use_case!r}")
        if not isinstance(self.trusted, bool):
            raise StudyConfigError("trusted", f"{self.trusted!r}; allowed True or False")
        available = len(self.recorded_sessions()) if self.recorded else len(self.population())
        if self.n_drivers is not None and self.n_drivers > available:
            raise StudyConfigError("n_drivers", f"{self.n_drivers}; {self.drivers!r} has {available} drivers "
                                   f"(allowed 1..{available})")
        for spec in self.selected_drivers():
            if isinstance(spec, SurrogateSpec):
                if spec.action_mode != self.action_mode:
                    raise StudyConfigError("action_mode", f"{self.action_mode!r}: surrogate {spec.name!r} "
                                           f"({spec.surrogate}) acts in {spec.action_mode!r}; run the study in "
                                           "that action mode")
                if spec.use_case and spec.use_case != self.use_case:
                    raise StudyConfigError("drivers", f"surrogate {spec.name!r} ({spec.surrogate}) was trained "
                                           f"on {spec.use_case!r}, the study is {self.use_case!r}")
            elif isinstance(spec, RecordedSpec) and not set(spec.sessions) & set(self.conditions):
                raise StudyConfigError("conditions", f"{list(self.conditions)}: recorded driver {spec.name!r} "
                                       f"has sessions of {sorted(spec.sessions)} only")

    @property
    def recorded(self) -> bool:
        """True when ``drivers`` is a folder of recorded sessions (scored, not simulated); a shipped population
        name always means the population, even if a folder of that name exists in the current folder."""
        shipped = not is_explicit_path(self.drivers) and (population_dir() / f"{self.drivers}.toml").is_file()
        return not shipped and Path(self.drivers).is_dir()

    def recorded_sessions(self) -> dict[str, list[Path]]:
        """Recorded episode logs per driver: ``DRIVERS/<driver>/*.episode.npz`` (the episode logs that
        ``sharedenv play --out`` writes next to its session files), drivers and files sorted by name."""
        root = Path(self.drivers)
        found = {d.name: sorted(d.glob("*.episode.npz")) for d in sorted(root.iterdir()) if d.is_dir()}
        found = {k: v for k, v in found.items() if v}
        if not found:
            raise StudyConfigError("drivers", f"{root}: a recorded-sessions folder needs "
                                   "<driver>/<name>.episode.npz files; found none")
        return found

    def kpi_config(self) -> KpiConfig:
        """The validated KPI thresholds (the paper's defaults with ``kpi`` applied)."""
        fields = {f.name for f in dataclasses.fields(KpiConfig)}
        unknown = sorted(set(self.kpi) - fields)
        if unknown:
            raise StudyConfigError("kpi", f"unknown KPI threshold(s) {unknown}; allowed {sorted(fields)}")
        try:
            return KpiConfig(**self.kpi)
        except (ConfigError, TypeError) as exc:
            raise StudyConfigError("kpi", str(exc)) from None

    def scenario_config(self) -> ScenarioConfig:
        """The validated scenario with the overrides applied."""
        return load_scenario(self.scenario or self.use_case, overrides=self.overrides or None)

    def population(self) -> list[DriverSpec]:
        """All drivers of the population (validated)."""
        try:
            return load_population(self.drivers, trusted=self.trusted)
        except ConfigError as exc:
            raise StudyConfigError("drivers", str(exc)) from None

    def selected_drivers(self) -> list[DriverSpec]:
        """The drivers of this study (the first ``n_drivers`` of the population file; none for a
        recorded-sessions folder): scripted and surrogate specs are simulated, recorded ones scored."""
        if self.recorded:
            return []
        pop = self.population()
        return pop[: self.n_drivers] if self.n_drivers is not None else pop

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the configuration (for study.json)."""
        d = dataclasses.asdict(self)
        d["conditions"] = list(self.conditions)
        d["arbitration"] = {c: arbitration_for(c, self.use_case) for c in self.conditions}
        return d


# ------------------------------------------------------------------------------------------------ jobs

@dataclasses.dataclass(frozen=True)
class Job:
    """One episode: a condition (with its arbitration spec), a driver, an event seed and the driver's prior
    exposure (lane invasions met before: the event index with ``StudyConfig.repeated_exposure``, else 0)."""

    condition: str
    arbitration: str
    driver_index: int
    driver: DriverParams | SurrogateSpec
    event: int
    seed: int
    exposure: int = 0

    @property
    def stem(self) -> str:
        """Relative path stem of the episode's files under out/episodes/."""
        return f"{safe_file_name(self.condition)}/{safe_file_name(self.driver.name)}_e{self.event:03d}"


@dataclasses.dataclass(frozen=True)
class Batch:
    """Jobs that share the env settings (the unit of work a backend ships to a worker)."""

    use_case: str
    scenario: ScenarioConfig
    action_mode: str
    jobs: tuple[Job, ...]
    kpi: KpiConfig = KpiConfig()
    """The thresholds the worker scores the episodes with."""


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """What a worker returns for one job: the episode log, its KPIs and the episode's wall time [s]."""

    job: Job
    log: EpisodeLog
    kpis: EpisodeKpis
    wall_time: float


def make_jobs(config: StudyConfig) -> list[Job]:
    """All jobs of a study (its scripted and surrogate drivers), ordered by (driver, event, condition);
    conditions share the event seeds and the exposures. The driver index is the position in the population
    file, so adding a recorded participant does not change the other drivers' events."""
    jobs = []
    for i, params in enumerate(config.selected_drivers()):
        if isinstance(params, RecordedSpec):
            continue
        for k in range(int(config.n_events or 0)):
            seed = event_seed(config.seed, i, k)
            exposure = k if config.repeated_exposure else 0
            for c in config.conditions:
                jobs.append(Job(c, arbitration_for(c, config.use_case), i, params, k, seed, exposure))
    return jobs
