"""In-silico studies: the paper's protocol (drivers × events × conditions) run on the envs and reported.

A study (:class:`StudyConfig`) crosses a driver population with ``n_events`` episodes per driver and a list
of conditions (arbitration variants). Common random numbers: the event seed of (driver i, event k) is derived
from the study seed, i and k only (:func:`event_seed`), so every condition sees the very same events (traffic,
timing, fog) with the very same drivers; conditions differ only in the automation.

Conditions: ``"shared"`` is the paper's shared control (``fuzzy`` for corrective, ``rules`` for evasive);
``"baseline"`` is the paper's baseline (the arbitration variant ``baseline`` for corrective, ``manual``
driving for evasive); any other name is an arbitration spec for
:func:`sharedenv.arbitration.make_arbitration` (e.g. ``fixed:4``, ``fuzzy:mamdani``).

Execution. The jobs (condition, driver, event seed) are grouped into batches; :func:`run_batch` is a pure
function of one batch (no files, no global state that changes results) returning one :class:`EpisodeResult`
per job. A *backend* maps :func:`run_batch` over batches and yields results as they complete:
:func:`local_backend` (a ``spawn`` process pool; in-process for one worker) is the default; a Ray backend
(issue 8) has the same signature. The main process writes each result atomically under ``out/episodes/``
(``<condition>/<driver>_e<k>.npz`` episode log, then ``.json`` with the job fingerprint, the log digest and
the KPIs); a rerun with the same configuration and code (:func:`code_digest`) skips every episode whose
stored files validate and recomputes the others, so an interrupted study resumes.

Outputs in ``out``: ``kpis.json`` (:func:`sharedenv.report.build_kpis`; byte-identical for any worker count,
batching and rerun: records are sorted and KPIs are recomputed from the stored logs), ``events.csv``,
``report.md``, ``safety.png``, ``distributions.png``, ``trace.png`` (the first episode of ``shared`` with an
event), ``study.json`` (the configuration) and ``timing.json`` (wall-clock numbers: run time, episode times,
NMPC solve times; never in kpis.json).

The scripted drivers get the scenario's overtake cue: ``DriverParams.overtake_delay`` is set to the sampled
``EpisodeSpec.overtake_time`` (the scenario places the oncoming cars relative to it).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import hashlib
import json
import multiprocessing
import os
import re
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.cli import int_at_least
from sharedenv.config import ConfigError
from sharedenv.drivers import DriverParams, ScriptedDriver, load_population
from sharedenv.episode_log import EpisodeLog, LogFormatError
from sharedenv.kpi import USE_CASES, EpisodeKpis, episode_kpis
from sharedenv.report import EpisodeRecord, write_report
from sharedenv.scenario import ScenarioConfig, load_scenario

__all__ = [
    "ENV_IDS", "PAPER_CONDITIONS", "StudyConfigError", "StudyConfig", "Job", "Batch", "EpisodeResult",
    "StudyResult", "Backend", "arbitration_for", "code_digest", "simulation_sources", "event_seed",
    "make_jobs", "run_episode", "run_batch", "local_backend", "run_study", "kpi_table", "add_parser",
]

ENV_IDS: dict[str, str] = {"corrective": "sharedenv/Corrective-v0", "evasive": "sharedenv/Evasive-v0"}

PAPER_CONDITIONS: dict[str, dict[str, str]] = {
    "corrective": {"baseline": "baseline", "shared": "fuzzy"},
    "evasive": {"baseline": "manual", "shared": "rules"},
}
"""Condition name -> arbitration variant of the paper's two conditions per use case."""

_FORMAT = 1
"""Version of the per-episode files; bump when their layout changes (old files are then recomputed)."""


class StudyConfigError(ConfigError):
    """An invalid :class:`StudyConfig` field; ``field`` names it (the CLI maps it to its argument)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"StudyConfig.{field}: {message}")
        self.field = field
        self.detail = message


def arbitration_for(condition: str, use_case: str) -> str:
    """The arbitration spec of a condition name (``baseline`` / ``shared`` aliases, else the name itself)."""
    return PAPER_CONDITIONS[use_case].get(condition, condition)


def event_seed(study_seed: int, driver_index: int, event_index: int) -> int:
    """The env (and driver) seed of event ``event_index`` of driver ``driver_index``: the same in every
    condition (common random numbers); a 32-bit integer from numpy's SeedSequence."""
    return int(np.random.SeedSequence([study_seed, driver_index, event_index]).generate_state(1)[0])


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=str, allow_nan=True, separators=(",", ":"))


# ------------------------------------------------------------------------------------------------ config

@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """One study: who drives, how often, under which conditions, where the results go."""

    use_case: str = "corrective"
    """"corrective" (Table 3) or "evasive" (Table 4)."""
    drivers: str = "default"
    """Driver population: a shipped name (agents/populations/NAME.toml) or a TOML path; or a folder of
    recorded sessions ``<driver>/*.episode.npz`` (scored, not simulated). ("surrogate:<name>" is reserved for
    RL surrogates, not available yet.)"""
    n_drivers: int | None = None
    """Use the first n drivers of the population (None: all) [-]."""
    n_events: int = 2
    """Episodes per driver and condition [-]."""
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
    action_mode: str = "angle"
    """Env action mode of the drivers: "angle" (intended wheel angle, env arm model) or "torque"."""

    def __post_init__(self) -> None:
        if self.use_case not in USE_CASES:
            raise StudyConfigError("use_case", f"{self.use_case!r}; allowed one of {USE_CASES}")
        for name, low in (("n_events", 1), ("seed", 0), ("workers", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise StudyConfigError(name, f"{v!r}; allowed an integer ≥ {low}")
        nd = self.n_drivers
        if nd is not None and (isinstance(nd, bool) or not isinstance(nd, int) or nd < 1):
            raise StudyConfigError("n_drivers", f"{self.n_drivers!r}; allowed None or an integer ≥ 1")
        if self.action_mode not in ("angle", "torque"):
            raise StudyConfigError("action_mode", f"{self.action_mode!r}; allowed 'angle' or 'torque'")
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if not self.conditions or not all(isinstance(c, str) and c.strip() for c in self.conditions):
            raise StudyConfigError("conditions", f"{self.conditions!r}; expected at least one non-empty name")
        if len(set(self.conditions)) != len(self.conditions):
            raise StudyConfigError("conditions", f"{self.conditions!r}: names must be unique")
        from sharedenv.arbitration import make_arbitration

        for c in self.conditions:
            try:
                make_arbitration(arbitration_for(c, self.use_case), self.use_case)
            except (ValueError, TypeError) as exc:
                raise StudyConfigError("conditions", f"condition {c!r}: {exc}; allowed 'baseline', 'shared' "
                                       "or an arbitration variant (manual, baseline, fixed:<λ>, fuzzy, rules)"
                                       ) from None
        if not isinstance(self.overrides, Mapping):
            raise StudyConfigError("overrides", f"{self.overrides!r}; expected a mapping")
        object.__setattr__(self, "overrides", json.loads(json.dumps(dict(self.overrides))))
        try:
            sc = self.scenario_config()
        except ConfigError as exc:
            raise StudyConfigError("scenario", str(exc)) from None
        if sc.use_case != self.use_case:
            raise StudyConfigError("scenario", f"{sc.name!r} is a {sc.use_case!r} scenario; the study is "
                                   f"{self.use_case!r}")
        available = len(self.recorded_sessions()) if self.recorded else len(self.population())
        if self.n_drivers is not None and self.n_drivers > available:
            raise StudyConfigError("n_drivers", f"{self.n_drivers}; {self.drivers!r} has {available} drivers "
                                   f"(allowed 1..{available})")

    @property
    def recorded(self) -> bool:
        """True when ``drivers`` is a folder of recorded sessions (scored, not simulated)."""
        return Path(self.drivers).is_dir()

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

    def scenario_config(self) -> ScenarioConfig:
        """The validated scenario with the overrides applied."""
        return load_scenario(self.scenario or self.use_case, overrides=self.overrides or None)

    def population(self) -> list[DriverParams]:
        """All drivers of the population (validated)."""
        if self.drivers.startswith("surrogate:"):
            raise StudyConfigError("drivers", f"{self.drivers!r}: surrogate drivers are not available yet; "
                                   "use a scripted population name or TOML path")
        try:
            return load_population(self.drivers)
        except ConfigError as exc:
            raise StudyConfigError("drivers", str(exc)) from None

    def selected_drivers(self) -> list[DriverParams]:
        """The simulated drivers of this study (the first ``n_drivers``; none for recorded sessions)."""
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
    """One episode: a condition (with its arbitration spec), a driver, an event seed."""

    condition: str
    arbitration: str
    driver_index: int
    driver: DriverParams
    event: int
    seed: int

    @property
    def stem(self) -> str:
        """Relative path stem of the episode's files under out/episodes/."""
        return f"{_safe_name(self.condition)}/{_safe_name(self.driver.name)}_e{self.event:03d}"


@dataclasses.dataclass(frozen=True)
class Batch:
    """Jobs that share the env settings (the unit of work a backend ships to a worker)."""

    use_case: str
    scenario: ScenarioConfig
    action_mode: str
    jobs: tuple[Job, ...]


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """What a worker returns for one job: the episode log, its KPIs and the episode's wall time [s]."""

    job: Job
    log: EpisodeLog
    kpis: EpisodeKpis
    wall_time: float


def make_jobs(config: StudyConfig) -> list[Job]:
    """All jobs of a study, ordered by (driver, event, condition); conditions share the event seeds."""
    jobs = []
    for i, params in enumerate(config.selected_drivers()):
        for k in range(config.n_events):
            seed = event_seed(config.seed, i, k)
            for c in config.conditions:
                jobs.append(Job(c, arbitration_for(c, config.use_case), i, params, k, seed))
    return jobs


_SIMULATION_ROOTS = ("sharedenv", "sharedenv.env", "sharedenv.drivers", "sharedenv.drivers.scripted")
"""The modules that simulate an episode; :func:`code_digest` follows their sharedenv imports."""


def _module_file(root: Path, name: str) -> Path | None:
    """The source file of sharedenv module ``name`` (package ``root``), None if it is not a module."""
    parts = name.split(".")[1:]
    package = root.joinpath(*parts, "__init__.py")
    if package.is_file():
        return package
    module = root.joinpath(*parts[:-1], f"{parts[-1]}.py") if parts else None
    return module if module is not None and module.is_file() else None


def _sharedenv_imports(path: Path) -> set[str]:
    """Names of the sharedenv modules (and their parent packages) that a source file imports anywhere."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_bytes())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    mods = {n for n in names if n == "sharedenv" or n.startswith("sharedenv.")}
    return mods | {".".join(n.split(".")[:k]) for n in mods for k in range(1, n.count(".") + 1)}


def simulation_sources() -> dict[str, Path]:
    """Module name -> source file of the env, the scripted driver and every sharedenv module they import
    (transitively, found by parsing the sources, so lazy imports count too)."""
    root = Path(__file__).resolve().parent
    seen: dict[str, Path] = {}
    todo = list(_SIMULATION_ROOTS)
    while todo:
        name = todo.pop()
        path = None if name in seen else _module_file(root, name)
        if path is not None:
            seen[name] = path
            todo.extend(_sharedenv_imports(path) - set(seen))
    return dict(sorted(seen.items()))


@functools.cache
def code_digest() -> str:
    """SHA-256 of :func:`simulation_sources` (read once per process, like the imported code). A stored
    episode simulated by other code is never reused; changes to the report, the statistics, the CLI or this
    module do not invalidate stored episodes (their KPIs are recomputed from the logs)."""
    h = hashlib.sha256()
    for name, path in simulation_sources().items():
        h.update(name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _fingerprint(job: Job, use_case: str, scenario: ScenarioConfig, action_mode: str, code: str) -> str:
    """Hash of everything that determines an episode (a stored episode is reused only if it matches)."""
    from sharedenv.env import ENV_VERSION

    ident = {"format": _FORMAT, "env": ENV_VERSION, "code": code, "use_case": use_case,
             "action_mode": action_mode, "scenario": dataclasses.asdict(scenario),
             "arbitration": job.arbitration, "driver": dataclasses.asdict(job.driver), "seed": job.seed}
    return hashlib.sha256(_canonical(ident).encode()).hexdigest()


# ------------------------------------------------------------------------------------------------ episodes

_ENV_CACHE: dict[tuple[str, str, str, str], Any] = {}
"""Envs of this process, reused across episodes (reset(seed) fixes an episode completely)."""


def _env(use_case: str, scenario: ScenarioConfig, arbitration: str, action_mode: str) -> Any:
    key = (use_case, repr(scenario), arbitration, action_mode)
    env = _ENV_CACHE.get(key)
    if env is None:
        import gymnasium as gym

        import sharedenv  # noqa: F401  (registers the envs)

        env = gym.make(ENV_IDS[use_case], arbitration=arbitration, action_mode=action_mode, scenario=scenario,
                       measure_time=True)
        _ENV_CACHE[key] = env
    return env


def run_episode(env: Any, driver: DriverParams, seed: int) -> EpisodeLog:
    """Drive one episode of ``env`` with a scripted driver; return the env's episode log.

    The driver receives the scenario's overtake cue (``overtake_delay = EpisodeSpec.overtake_time``) and
    overtakes only when the scenario has a truck.
    """
    obs, _ = env.reset(seed=seed, options={"driver_arm": driver.arm})   # the driver's own arm impedance
    spec = env.unwrapped.episode_spec
    params = dataclasses.replace(driver, overtake_delay=spec.overtake_time)
    base = env.unwrapped
    agent = ScriptedDriver(params, action_mode=base.action_mode, dt=base.plant_config.rates.control_dt,
                           driver_input=base.driver_input, overtake=spec.truck_enabled)
    agent.reset(seed)
    done = False
    while not done:
        action, _ = agent.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return env.unwrapped.episode_log


def run_batch(batch: Batch) -> list[EpisodeResult]:
    """Run the jobs of one batch (pure: results depend only on the batch; envs are cached per process)."""
    out = []
    for job in batch.jobs:
        env = _env(batch.use_case, batch.scenario, job.arbitration, batch.action_mode)
        t0 = time.perf_counter()
        log = run_episode(env, job.driver, job.seed)
        wall = time.perf_counter() - t0
        log.meta["condition"] = job.condition
        log.meta["driver"] = job.driver.name
        out.append(EpisodeResult(job, log, episode_kpis(log, batch.use_case), wall))
    return out


Backend = Callable[[Sequence[Batch], int], Iterator[list[EpisodeResult]]]
"""A backend runs :func:`run_batch` on every batch with up to ``workers`` workers and yields each batch's
results as soon as they are done (in any order)."""


def local_backend(batches: Sequence[Batch], workers: int) -> Iterator[list[EpisodeResult]]:
    """Run batches in this process (workers = 1) or in a ``spawn`` process pool."""
    if workers <= 1 or len(batches) <= 1:
        for b in batches:
            yield run_batch(b)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(batches)), mp_context=ctx, initializer=_ignore_sigint)
    try:
        pending = {pool.submit(run_batch, b) for b in batches}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# ------------------------------------------------------------------------------------------------ storage

def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
    except BaseException:       # e.g. Ctrl-C mid-write: leave no partial file behind
        tmp.unlink(missing_ok=True)
        raise


def _ignore_sigint() -> None:
    """Pool-worker initializer: Ctrl-C is the main process's to handle (it stops the pool), not the workers'."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _store(result: EpisodeResult, root: Path, fingerprint: str) -> None:
    """Write the episode log, then its JSON record (the record's presence marks the episode finished)."""
    job = result.job
    npz = root / f"{job.stem}.npz"
    result.log.save(npz)
    record = {"format": _FORMAT, "fingerprint": fingerprint, "condition": job.condition,
              "arbitration": job.arbitration, "driver": job.driver.name, "driver_index": job.driver_index,
              "event": job.event, "seed": job.seed, "log_digest": result.log.digest(),
              "kpis": result.kpis.as_dict(), "wall_time_s": result.wall_time}
    text = json.dumps(record, sort_keys=True, indent=1, allow_nan=False) + "\n"
    _write_atomic(root / f"{job.stem}.json", text)


def _load(job: Job, root: Path, fingerprint: str,
          use_case: str) -> tuple[EpisodeLog, EpisodeKpis, float] | None:
    """A stored episode if its files exist and validate (fingerprint, log digest, KPIs); else None."""
    js, npz = root / f"{job.stem}.json", root / f"{job.stem}.npz"
    if not js.is_file():
        return None
    try:
        record = json.loads(js.read_text(encoding="utf-8"))
        if record.get("format") != _FORMAT or record.get("fingerprint") != fingerprint:
            return None
        log = EpisodeLog.load(npz)
        if log.digest() != record["log_digest"]:
            raise LogFormatError(f"{npz}: digest differs from {js.name}")
        kpis = episode_kpis(log, use_case)
        if _canonical(kpis.as_dict()) != _canonical(record["kpis"]):
            raise LogFormatError(f"{js}: stored KPIs differ from the log's")
        return log, kpis, float(record["wall_time_s"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"study: recomputing {job.stem} ({type(exc).__name__}: {exc})", file=sys.stderr)
        return None


# ------------------------------------------------------------------------------------------------ study

@dataclasses.dataclass(frozen=True)
class StudyResult:
    """A finished study."""

    config: StudyConfig
    records: dict[str, list[EpisodeRecord]]
    """Per condition, the episodes sorted by (driver, seed)."""
    kpis: dict[str, Any]
    """The kpis.json document."""
    paths: dict[str, Path]
    """Written files: kpis, events, report, safety, distributions, trace, study, timing."""
    episodes_run: int
    """Episodes simulated by this call."""
    episodes_resumed: int
    """Episodes taken from valid stored files."""
    timing: dict[str, Any]
    """The timing.json document (wall-clock, not reproducible)."""


def _percentiles(a: Sequence[float]) -> dict[str, float | None]:
    arr = np.asarray(a, dtype=float)
    if len(arr) == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None, "total": 0.0}
    return {"n": int(len(arr)), "p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
            "max": float(arr.max()), "total": float(arr.sum())}


def _trace_job(config: StudyConfig, jobs: Sequence[Job], kpis: Mapping[Job, EpisodeKpis]) -> Job:
    """The first episode (driver, event order) of ``shared`` (else the first condition) with an event."""
    cond = "shared" if "shared" in config.conditions else config.conditions[0]
    mine = [j for j in jobs if j.condition == cond]
    return next((j for j in mine if kpis[j].events), mine[0])


def kpi_table(kpis: Mapping[str, Any]) -> str:
    """The Tables 3/4 part of report.md (counts per condition beside the paper's) for the terminal."""
    from sharedenv.report import render_report

    text = render_report(kpis)
    start = text.index("## Safety assessment")
    end = text.index("\n## ", start + 1)
    return text[start:end].strip()


def run_study(config: StudyConfig, progress: bool = True, backend: Backend | None = None,
              batch_size: int = 1) -> StudyResult:
    """Run (or resume) a study and write its report; see the module docstring.

    Args:
        config: the study.
        progress: show a tqdm progress bar on stderr.
        backend: how batches are executed (default :func:`local_backend`).
        batch_size: jobs per batch (1 for the local pool; larger amortises a remote backend's overhead).
    """
    if config.recorded:
        return _score_recorded(config)
    t_start = time.perf_counter()
    out = Path(config.out)
    root = out / "episodes"
    scenario = config.scenario_config()
    jobs = make_jobs(config)
    code = code_digest()
    prints = {j: _fingerprint(j, config.use_case, scenario, config.action_mode, code) for j in jobs}
    kpis_of: dict[Job, EpisodeKpis] = {}
    wall: dict[Job, float] = {}
    solve_ms: list[np.ndarray] = []
    todo = []
    for j in jobs:
        stored = _load(j, root, prints[j], config.use_case)
        if stored is None:
            todo.append(j)
        else:
            log, kpis_of[j], wall[j] = stored
            solve_ms.append(log["nmpc_ms"][log["nmpc_status"] >= 0])
    resumed = len(jobs) - len(todo)
    out.mkdir(parents=True, exist_ok=True)
    _write_atomic(out / "study.json", json.dumps({"config": config.as_dict(), "episodes": len(jobs)},
                                                 sort_keys=True, indent=2) + "\n")
    batches = [Batch(config.use_case, scenario, config.action_mode, tuple(todo[i:i + batch_size]))
               for i in range(0, len(todo), max(1, batch_size))]
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), initial=resumed, desc=f"{config.use_case} study", unit="ep",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        for results in (backend or local_backend)(batches, config.workers):
            for r in results:
                _store(r, root, prints[r.job])
                kpis_of[r.job], wall[r.job] = r.kpis, r.wall_time
                solve_ms.append(r.log["nmpc_ms"][r.log["nmpc_status"] >= 0])
                bar.update(1)
    finally:
        bar.close()
    records = {c: [EpisodeRecord(j.driver.name, j.seed, kpis_of[j]) for j in jobs if j.condition == c]
               for c in config.conditions}
    trace_job = _trace_job(config, jobs, kpis_of)
    trace = EpisodeLog.load(root / f"{trace_job.stem}.npz")
    paths = write_report(records, config.use_case, out, trace=trace)
    kpis = json.loads(paths["kpis"].read_text(encoding="utf-8"))
    paths["study"] = out / "study.json"
    ms = np.concatenate(solve_ms) if solve_ms else np.zeros(0)
    timing = {
        "note": "wall-clock numbers of this machine and run: not reproducible (kept out of kpis.json)",
        "run_time_s": time.perf_counter() - t_start, "workers": config.workers, "episodes": len(jobs),
        "episodes_run": len(todo), "episodes_resumed": resumed,
        "episode_wall_time_s": _percentiles([wall[j] for j in jobs]),
        "episode_wall_time_s_per_condition": {c: _percentiles([wall[j] for j in jobs if j.condition == c])
                                              for c in config.conditions},
        "nmpc_solve_ms": _percentiles(ms.tolist()),
        "trace": {"condition": trace_job.condition, "driver": trace_job.driver.name, "seed": trace_job.seed},
    }
    paths["timing"] = out / "timing.json"
    _write_atomic(paths["timing"], json.dumps(timing, sort_keys=True, indent=2) + "\n")
    return StudyResult(config, records, kpis, paths, len(todo), resumed, timing)


def _score_recorded(config: StudyConfig) -> StudyResult:
    """A study of recorded sessions: every log of the selected drivers whose condition is in the study.

    A log's condition is ``meta["condition"]`` if present, else the study condition whose arbitration is
    ``meta["arbitration"]``; its seed is ``meta["seed"]`` (or its file index). ``n_events`` does not apply.
    """
    t_start = time.perf_counter()
    sessions = config.recorded_sessions()
    drivers = sorted(sessions)[: config.n_drivers] if config.n_drivers is not None else sorted(sessions)
    by_arbitration = {arbitration_for(c, config.use_case): c for c in config.conditions}
    records: dict[str, list[EpisodeRecord]] = {c: [] for c in config.conditions}
    first: dict[str, tuple[EpisodeKpis, Path]] = {}
    for name in drivers:
        for i, path in enumerate(sessions[name]):
            log = EpisodeLog.load(path)
            if log.meta.get("use_case", config.use_case) != config.use_case:
                continue
            cond = log.meta.get("condition") or by_arbitration.get(str(log.meta.get("arbitration")))
            if cond not in records:
                continue
            seed = log.meta.get("seed")
            kpis = episode_kpis(log, config.use_case)
            records[cond].append(EpisodeRecord(name, int(seed) if seed is not None else i, kpis))
            if cond not in first or (kpis.events and not first[cond][0].events):
                first[cond] = (kpis, path)
    empty = [c for c, r in records.items() if not r]
    if empty:
        raise StudyConfigError("conditions", f"no recorded session of condition(s) {empty} in "
                               f"{config.drivers}")
    cond = "shared" if "shared" in records else config.conditions[0]
    out = Path(config.out)
    paths = write_report(records, config.use_case, out, trace=EpisodeLog.load(first[cond][1]))
    kpis_doc = json.loads(paths["kpis"].read_text(encoding="utf-8"))
    paths["study"], paths["timing"] = out / "study.json", out / "timing.json"
    _write_atomic(paths["study"], json.dumps({"config": config.as_dict(), "recorded": True,
                                              "episodes": sum(map(len, records.values()))},
                                             sort_keys=True, indent=2) + "\n")
    timing = {"note": "wall-clock numbers of this machine and run: not reproducible (kept out of kpis.json)",
              "run_time_s": time.perf_counter() - t_start, "recorded": True,
              "trace": {"condition": cond, "file": str(first[cond][1])}}
    _write_atomic(paths["timing"], json.dumps(timing, sort_keys=True, indent=2) + "\n")
    return StudyResult(config, {c: sorted(r, key=lambda x: (x.driver, x.seed)) for c, r in records.items()},
                       kpis_doc, paths, 0, sum(map(len, records.values())), timing)


# ------------------------------------------------------------------------------------------------ CLI

_FLAGS = {"use_case": "use_case", "drivers": "--population", "n_drivers": "--drivers",
          "n_events": "--events", "conditions": "--conditions", "seed": "--seed", "workers": "--workers",
          "scenario": "--scenario/--set", "overrides": "--set", "action_mode": "--action-mode",
          "out": "--out"}


positive_int = int_at_least(1)
"""argparse type: an integer ≥ 1."""
nonnegative_int = int_at_least(0)
"""argparse type: an integer ≥ 0."""


def condition_list(text: str) -> tuple[str, ...]:
    """argparse type: comma-separated condition names (at least one)."""
    names = tuple(s.strip() for s in text.split(","))
    if not names or any(not n for n in names):
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated names, e.g. baseline,shared")
    return names


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (dotted keys, TOML values: 20.0, [150.0, 150.0], true) -> nested overrides."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{item!r}: expected KEY=VALUE, e.g. duration=20.0 or "
                             "driver.visibility=[150.0,150.0]")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = parsed
    return out


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by ``study`` and ``trace``: use case, population, scenario, overrides, action mode."""
    p.add_argument("use_case", choices=USE_CASES)
    p.add_argument("--population", default="default", metavar="NAME|PATH",
                   help="driver population: shipped name or TOML path (default: default)")
    p.add_argument("--scenario", default=None, metavar="NAME|PATH", help="scenario (default: the use case's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="scenario override, TOML value, dotted key (repeatable), e.g. --set duration=20.0")
    p.add_argument("--action-mode", choices=("angle", "torque"), default="angle")


def _study_cli(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    if args.address is not None and args.backend != "ray":
        parser.error("argument --address: needs --backend ray")
    try:
        overrides = parse_overrides(args.overrides)
    except ValueError as exc:
        parser.error(f"argument --set: {exc}")
    try:
        config = StudyConfig(use_case=args.use_case, drivers=args.population, n_drivers=args.drivers,
                             n_events=args.events, conditions=args.conditions, seed=args.seed,
                             workers=args.workers, out=args.out or f"runs/{args.use_case}",
                             scenario=args.scenario, overrides=overrides, action_mode=args.action_mode)
    except StudyConfigError as exc:
        parser.error(f"argument {_FLAGS.get(exc.field, exc.field)}: {exc.detail}")
    if config.recorded:
        print(f"{config.use_case} study of the recorded sessions in {config.drivers} -> {config.out}",
              file=sys.stderr)
    else:
        print(f"{config.use_case} study: {len(config.selected_drivers())} drivers × {config.n_events} "
              f"events × {len(config.conditions)} conditions = {len(make_jobs(config))} episodes, "
              f"{config.workers} workers -> {config.out}", file=sys.stderr)
    try:
        if args.backend == "local":
            result = run_study(config, progress=not args.no_progress)
        else:  # issue 8: Ray tasks (sharedenv/ray_backend.py), local instance or --address
            from sharedenv.ray_backend import select_backend

            n_jobs = len(make_jobs(config))
            with select_backend(args.backend, args.address, config.workers, n_jobs) as (be, n):
                result = run_study(config, progress=not args.no_progress, backend=be, batch_size=n)
    except StudyConfigError as exc:
        parser.error(f"argument {_FLAGS.get(exc.field, exc.field)}: {exc.detail}")
    except KeyboardInterrupt:
        print(f"interrupted: finished episodes are kept in {config.out}/episodes; rerun the same command to "
              "resume", file=sys.stderr)
        return 130
    print(kpi_table(result.kpis))
    print()
    for c, recs in result.records.items():
        n_ev = sum(len(r.kpis.events) for r in recs)
        if n_ev == 0:
            label = "correction" if config.use_case == "corrective" else "evasion"
            print(f"WARNING: condition {c!r}: no {label} events in {len(recs)} episodes: the drivers never "
                  "produced the situation this study measures", file=sys.stderr)
    t = result.timing
    print(f"{result.episodes_run} episodes run, {result.episodes_resumed} resumed, {t['run_time_s']:.1f} s "
          f"wall time; report: {result.paths['report']}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv study corrective|evasive``."""
    p = subparsers.add_parser(
        "study", help="run an in-silico study (drivers × events × conditions) and write its KPI report",
        description="Run the paper's protocol in silico: a driver population × events × conditions with "
                    "common random numbers; writes kpis.json, events.csv, report.md, figures and "
                    "timing.json.")
    add_common_arguments(p)
    p.add_argument("--drivers", type=positive_int, default=None, metavar="N",
                   help="use the first N drivers of the population (default: all, 8)")
    p.add_argument("--events", type=positive_int, default=2, metavar="N",
                   help="episodes per driver and condition (default: 2)")
    p.add_argument("--conditions", type=condition_list, default=("baseline", "shared"), metavar="A,B,...",
                   help="conditions: baseline, shared or arbitration variants like fixed:4 (default: "
                        "baseline,shared)")
    p.add_argument("--seed", type=nonnegative_int, default=0, metavar="S", help="study seed (default: 0)")
    p.add_argument("--workers", type=positive_int, default=2, metavar="K",
                   help="worker processes (default: 2)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: runs/<use_case>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray tasks (a local Ray instance with --workers "
                        "CPUs, or the cluster at --address)")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT|ray://HOST:PORT",
                   help="Ray cluster to run on (with --backend ray; default: a private local instance)")
    p.set_defaults(func=_study_cli, parser=p)
    return p
