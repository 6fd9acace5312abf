"""In-silico studies: the paper's protocol (drivers × events × conditions) run on the envs and reported.

A study (:class:`StudyConfig`) crosses a driver population with ``n_events`` episodes per driver and a list
of conditions (arbitration variants). Common random numbers: the event seed of (driver i, event k) is derived
from the study seed, i and k only (:func:`event_seed`), so every condition sees the very same events (traffic,
timing, fog) with the very same drivers; conditions differ only in the automation.

Conditions: ``"shared"`` is the paper's shared control (``fuzzy`` for corrective, ``rules`` for evasive);
``"baseline"`` is the paper's baseline (the arbitration variant ``baseline`` for corrective, ``manual``
driving for evasive); any other name is an arbitration spec for
:func:`sharedenv.control.arbitration.make_arbitration` (e.g. ``fixed:4``, ``fuzzy:mamdani``).

Execution. The jobs (condition, driver, event seed) are grouped into batches; :func:`run_batch` is a pure
function of one batch (no files, no global state that changes results) returning one :class:`EpisodeResult`
per job. A *backend* maps :func:`run_batch` over batches and yields results as they complete:
:class:`LocalPool` (a process pool kept for the whole command, its workers forked from a fork server that
imported the package once; in-process for one worker) is the default; a Ray backend
(:mod:`sharedenv.study.ray_backend`) has the same signature. The main process writes each result atomically
under ``out/episodes/`` (``<condition>/<driver>_e<k>.npz`` episode log, then ``.json`` with the job
fingerprint, the log digest and the KPIs, :mod:`sharedenv.study.storage`); a rerun with the same configuration
and code (:func:`code_digest`) skips every episode whose stored files validate and recomputes the others, so an
interrupted study resumes.

Outputs in ``out``: ``kpis.json`` (:func:`sharedenv.study.report.build_kpis`; byte-identical for any worker count,
batching and rerun: records are sorted and KPIs are recomputed from the stored logs), ``events.csv``,
``report.md``, ``safety.png``, ``distributions.png``, ``trace.png`` (the first episode of ``shared`` with an
event in which the ego left its lane or that was not safe), ``study.json`` (the configuration) and
``timing.json`` (wall-clock numbers: run time, episode times, NMPC solve times; never in kpis.json). The KPIs
use ``StudyConfig.kpi_config()`` (the paper's thresholds unless overridden).

The scripted drivers get the scenario's overtake cue: ``DriverParams.overtake_delay`` is set to the sampled
``EpisodeSpec.overtake_time`` (the scenario places the oncoming cars relative to it).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import multiprocessing.context
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sharedenv.config import ENV_IDS
from sharedenv.drivers import DriverParams
from sharedenv.drivers.population import RecordedSpec, SurrogateSpec, make_driver
from sharedenv.drivers.scripted import drive_episode, driver_events
from sharedenv.episode_log import EpisodeLog, LogFormatError
from sharedenv.files import write_atomic
from sharedenv.kpi import EpisodeKpis, episode_kpis
from sharedenv.study.digest import _fingerprint, code_digest
from sharedenv.study.jobs import Batch, EpisodeResult, Job, StudyConfig, StudyConfigError, arbitration_for, make_jobs
from sharedenv.study.storage import _load, _store, claim_study_folder
from sharedenv.world.scenario import ScenarioConfig

if TYPE_CHECKING:   # the report (statistics, scipy) is imported where it is used: pool workers never need it
    from sharedenv.study.report import EpisodeRecord

__all__ = ["StudyResult", "Backend", "LocalPool", "WorkerLostError", "run_episode", "run_batch", "local_backend",
           "run_study", "kpi_table", "default_batch_size", "local_batch_size", "hang_limit", "simulated_time",
           "episodes_left"]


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


def run_episode(env: Any, driver: DriverParams, seed: int, exposure: int = 0) -> EpisodeLog:
    """Drive one episode of ``env`` with a scripted driver; return the env's episode log.

    The driver receives the scenario's overtake cue (``overtake_delay = EpisodeSpec.overtake_time``) and
    overtakes only when the scenario has a truck. Its tactical events (overtake intents, aborts, evasions)
    are stored in ``log.meta["driver_events"]`` as ``[t, name]`` pairs (t = step index × dt [s]).
    ``exposure``: lane invasions the driver has met before (:class:`sharedenv.drivers.ScriptedDriver`); a
    nonzero one is stored in ``log.meta["exposure"]`` (absent: 0, a first exposure, so first-exposure logs are
    unchanged; :func:`run_batch` always records it).
    """
    log, agent = drive_episode(env, driver, seed, exposure=exposure)
    # the driver's tactical events [t, name]: its overtake intents start the corrective attempts (sharedenv.kpi)
    log.meta["driver_events"] = driver_events(agent)
    if agent.exposure:
        log.meta["exposure"] = agent.exposure
    return log


_SURROGATES: dict[str, Any] = {}
"""Surrogate drivers of this process by zip SHA-256 (loading is slow; ``reset`` restarts one completely)."""


def run_surrogate_episode(env: Any, spec: SurrogateSpec, seed: int) -> EpisodeLog:
    """Drive one episode of ``env`` with a surrogate driver (deterministic policy; env arm model default).

    The log records no driver events: the corrective KPIs find its attempts from ``e_y`` onsets, as for a
    recorded human (:mod:`sharedenv.kpi`)."""
    driver = _SURROGATES.get(spec.sha256)
    if driver is None:
        driver = _SURROGATES[spec.sha256] = make_driver(spec, env.unwrapped.action_mode)
    obs, _ = env.reset(seed=seed)
    driver.reset(seed)
    done = False
    while not done:
        action, _ = driver.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    log: EpisodeLog = env.unwrapped.episode_log
    log.meta["driver_kind"] = "surrogate"
    log.meta["surrogate_sha256"] = spec.sha256
    return log


def run_batch(batch: Batch) -> list[EpisodeResult]:
    """Run the jobs of one batch (pure: results depend only on the batch; envs are cached per process).

    A batch cut short (Ctrl-C in this process, a Ray task cancelled while it runs: an exception at any point of
    a step) drops this process's cached envs: one left mid-step (Gymnasium's checker wrapper included) is never
    used again."""
    out = []
    try:
        for job in batch.jobs:
            env = _env(batch.use_case, batch.scenario, job.arbitration, batch.action_mode)
            t0 = time.perf_counter()
            if isinstance(job.driver, SurrogateSpec):
                log = run_surrogate_episode(env, job.driver, job.seed)
            else:
                log = run_episode(env, job.driver, job.seed, job.exposure)
            wall = time.perf_counter() - t0
            log.meta["condition"] = job.condition
            log.meta["driver"] = job.driver.name
            log.meta["exposure"] = job.exposure
            out.append(EpisodeResult(job, log, episode_kpis(log, batch.use_case, batch.kpi), wall))
    except BaseException:
        envs = list(_ENV_CACHE.values())
        _ENV_CACHE.clear()
        for env in envs:
            env.close()
        raise
    return out


_REPORT_LOCK = threading.Lock()

Backend = Callable[[Sequence[Batch], int], Iterator[list[EpisodeResult]]]
"""A backend runs :func:`run_batch` on every batch with up to ``workers`` workers and yields each batch's
results as soon as they are done (in any order)."""


def default_batch_size(n_jobs: int, cpus: int, per_cpu: int = 4, largest: int = 8) -> int:
    """Episodes per task: about ``per_cpu`` tasks per CPU (load balance), at most ``largest`` each."""
    return max(1, min(largest, n_jobs // max(1, per_cpu * cpus)))


def local_batch_size(n_jobs: int, workers: int) -> int:
    """Episodes per task of the local pool: about 8 tasks per worker, at most 4 episodes each (1 for small
    studies). A task of a few episodes keeps a worker busy for a few tenths of a second without the main
    process, whose storing and reporting then delay the feeding of the workers less; small enough that the
    last tasks leave little imbalance and the progress bar advances every few episodes."""
    return default_batch_size(n_jobs, workers, per_cpu=8, largest=4)


_PRELOAD = ("sharedenv.study.run", "sharedenv.envs.shared_control")
"""Modules the pool's fork server imports once (the worker code and the env with its compiled kernels)."""


def _pool_context() -> multiprocessing.context.BaseContext:
    """The start method of the pool's workers: ``forkserver`` where the platform has it (Linux, macOS), with
    :data:`_PRELOAD` imported once by the fork server, so every worker is forked from an already-imported
    process instead of re-importing everything as a ``spawn`` worker does; else (Windows) ``spawn``.

    The fork server is one per process (:mod:`multiprocessing`): if something else started it before (e.g.
    a stable-baselines3 ``SubprocVecEnv``), its workers import the modules themselves, with the same results.
    As with ``spawn``, a worker runs the main script's top level again (as ``__mp_main__``; not for
    ``python -m`` modules such as ``python -m sharedenv.cli``), so a script that uses the pool imports its
    heavy modules inside its main function.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(_PRELOAD))
    return ctx


class LocalPool:
    """The local backend: one process pool for the whole command (a sweep's studies share it).

    Created on first use (or by :meth:`start`) with ``workers`` processes and kept until :meth:`close` (or
    the ``with`` block ends), so the workers import sharedenv, load the compiled kernels and build their envs
    once per command, not once per study. The workers are forked from a fork server that imported the
    package once (:func:`_pool_context`). ``workers <= 1`` (or a single batch) runs in this process.
    Thread-safe: a sweep's rows run concurrently, their batches interleaved in the one pool (``concurrent``
    = True tells :mod:`sharedenv.study.sweep`).
    """

    concurrent = True

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._size = 0
        self._ready: Any = None
        """Queue on which every worker reports ``(pid, time.time())`` when its initializer has finished."""
        self._started: Any = None
        """Shared count of the workers whose initializer has finished."""
        self._lock = threading.Lock()
        self._progress = time.monotonic()
        """When a batch last finished, batches were last submitted or the pool was created (monotonic) [s]."""
        self._longest = 0.0
        """The most simulated time of any batch submitted to this pool [s] (:func:`simulated_time`)."""
        self._hung: tuple[ProcessPoolExecutor | None, float] = (None, 0.0)
        """The executor last broken up as hung, and the limit it exceeded [s]."""
        self._closed = 0
        """How often :meth:`close` was called: a call in progress that sees it change ends."""

    def _executor(self, workers: int) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                ctx = _pool_context()
                self._ready = ctx.Queue()
                self._started = ctx.Value("i", 0)
                self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                                 initargs=(self._ready, self._started))
                self._size = workers
                self._progress = time.monotonic()
            return self._pool

    def start(self, workers: int) -> None:
        """Create the pool and start its ``workers`` processes now (nothing for ``workers <= 1`` or a pool that
        exists already): they come up in the background while this process does its own work (reading the
        configuration, checking the stored episodes).

        The executor starts a process for a task only while no worker is idle, so each of the ``workers`` start
        tasks holds its worker until every worker has come up (:func:`_wait_for_workers`): none is idle before
        the last one is started, whatever the timing."""
        if workers <= 1 or self._pool is not None:
            return
        pool = self._executor(workers)
        try:
            for _ in range(workers):
                pool.submit(_wait_for_workers, workers)
        except (BrokenProcessPool, OSError):   # a worker died at once: the first call restarts the pool
            pass

    def ready(self, timeout: float = 60.0) -> list[tuple[int, float]]:
        """Wait until every worker of the pool has started; ``(pid, time.time() at which its initializer had
        finished)`` per worker, in that order ([] without a pool). Raises ``queue.Empty`` after ``timeout`` s."""
        if self._pool is None:
            return []
        reports = [self._ready.get(timeout=timeout) for _ in range(self._size)]
        return sorted(reports, key=lambda r: r[1])

    def __call__(self, batches: Sequence[Batch], workers: int) -> Iterator[list[EpisodeResult]]:
        """Run the batches on the pool and yield each one's results as it finishes.

        A worker that dies (killed, out of memory, a crash in compiled code) breaks the whole executor: every
        batch not yet yielded is then run again on a new pool, with a ``RuntimeWarning`` (a batch is a pure
        function of its jobs, so the results are the same). So does a worker that hangs (alive, but its batch
        never ends: stopped, deadlocked, an endless loop): when no batch of the busy pool has finished for
        :func:`hang_limit` s, its workers are killed and the pool restarts. After :data:`RESTARTS` restarts in
        a row with no batch finishing in between, :class:`WorkerLostError` names the batches left. A call in
        progress when the pool is closed (from another thread: an interrupted sweep's rows) raises
        ``concurrent.futures.CancelledError`` within :data:`POLL` s."""
        if workers <= 1 or (len(batches) <= 1 and self._pool is None):
            for b in batches:
                yield run_batch(b)
            return
        todo = dict(enumerate(batches))
        restarts = 0
        self._longest = max([self._longest, *map(simulated_time, batches)])
        closed = self._closed
        while todo:
            pool = self._executor(workers)
            futures: dict[Future[list[EpisodeResult]], int] = {}
            lost: BaseException | None = None
            self._progress = time.monotonic()
            try:
                for i, b in todo.items():
                    fut = pool.submit(run_batch, b)
                    fut.add_done_callback(self._note_progress)
                    futures[fut] = i
            except (BrokenProcessPool, OSError) as exc:   # it broke while starting a worker (its pipes closed)
                lost = exc
            pending = set(futures)
            dead_since: float | None = None
            try:
                while pending:
                    done, pending = wait(pending, timeout=POLL, return_when=FIRST_COMPLETED)
                    if self._closed != closed:          # its cancelled batches would never count as done
                        raise CancelledError("the local pool was closed while it ran the batches")
                    if not done:
                        dead_since = _watch(pool, dead_since)
                        limit = hang_limit(self._longest)
                        if self._hung[0] is not pool and time.monotonic() - self._progress > limit:
                            self._hung = (pool, limit)      # every batch then ends with BrokenProcessPool
                            _break_up(pool)
                        continue
                    for fut in done:
                        try:
                            results = fut.result()
                        except BrokenProcessPool as exc:
                            lost = exc
                            continue
                        del todo[futures[fut]]
                        restarts = 0
                        yield results
            finally:
                for fut in pending:
                    fut.cancel()
            if lost is not None:
                hung = self._hung[1] if self._hung[0] is pool else None   # the limit a hung pool exceeded [s]
                replaced = self._discard(pool)
                restarts += 1
                if restarts > RESTARTS:
                    raise WorkerLostError(_lost_message([batches[i] for i in todo], restarts, hung)) from lost
                if replaced:            # one warning per broken pool, however many sweep rows shared it
                    what = ("a worker of the local pool died" if hung is None else
                            f"the local pool finished no batch for {hung:.0f} s (a worker hung): its workers were "
                            "stopped")
                    warnings.warn(f"sharedenv: {what}; {len(todo)} batch(es) run again on a new pool (restart "
                                  f"{restarts} of at most {RESTARTS} in a row)", RuntimeWarning, stacklevel=2)

    def _note_progress(self, _: Future[list[EpisodeResult]]) -> None:
        """A batch of the pool finished (run by the executor's thread as it happens, whoever waits for it)."""
        self._progress = time.monotonic()

    def _discard(self, pool: ProcessPoolExecutor) -> bool:
        """Drop ``pool`` (broken) so that the next call creates a new one, and end its processes; False (and
        nothing done) if another caller, a concurrent sweep row, did so already.

        The executor terminates its workers when it finds one dead, but a worker it started in the meantime (a
        submit that raced the breakage, e.g. a worker dying at start-up) is missed, and its shutdown would then
        wait for that process forever: the pool is broken up first (:func:`_break_up`)."""
        with self._lock:
            if self._pool is not pool:
                return False
            self._pool, self._ready, self._started = None, None, None
        _break_up(pool)
        pool.shutdown(wait=True, cancel_futures=True)
        return True

    def close(self) -> None:
        """Stop the worker processes (queued batches are cancelled; a call in progress in another thread ends
        with ``CancelledError``). A pool with a dead worker is broken up first (:func:`_break_up`): its executor
        may be waiting for that worker forever. The pool can be used again (a new one is created)."""
        with self._lock:
            self._closed += 1
            if self._pool is not None:
                if _has_dead_worker(self._pool):
                    _break_up(self._pool)
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool, self._ready, self._started = None, None, None

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


RESTARTS = 2
"""Restarts of a broken local pool (or of a hung Ray study's tasks, :mod:`sharedenv.study.ray_backend`) in a row, no
batch finishing in between, before :class:`WorkerLostError`."""

POLL = 1.0
"""How often a waiting :meth:`LocalPool.__call__` looks for a dead worker the executor missed, and a waiting backend
(local or Ray) checks the hang limit [s]."""

_STALL = 5.0
"""How long a dead worker may go unnoticed by the executor before the pool is broken up by force [s]."""

_HANG_MIN = 120.0
"""Time without a finished batch after which a busy pool counts as hung, at least [s]: it covers a new worker's
start-up (imports, compiled kernels, building its envs; a few seconds)."""

_HANG_RATE = 1.0
"""The slowest a running batch can credibly be [simulated s per wall s]: the envs run at ≥ 100× real time on the
machines measured (benchmarks/README.md), so a worker slower than real time is stuck."""


def simulated_time(batch: Batch) -> float:
    """The most simulated time a batch's episodes can take (each at most its scenario's duration) [s]."""
    return len(batch.jobs) * batch.scenario.duration


def hang_limit(longest: float) -> float:
    """How long a busy pool may go without a finished batch before it counts as hung [s]: :data:`_HANG_MIN` plus
    twice the longest batch (``longest``, simulated s) at :data:`_HANG_RATE`. Without a hang some worker is always
    running a batch, so one finishes at least once per longest batch's run time."""
    return _HANG_MIN + 2.0 * longest / _HANG_RATE


def _processes(pool: ProcessPoolExecutor) -> list[Any]:
    """The executor's worker processes (its private table: none once it is shut down)."""
    return list((getattr(pool, "_processes", None) or {}).values())


def _has_dead_worker(pool: ProcessPoolExecutor) -> bool:
    """True if one of the pool's worker processes has exited."""
    return any(p.exitcode is not None for p in _processes(pool))


def _watch(pool: ProcessPoolExecutor, dead_since: float | None) -> float | None:
    """Break ``pool`` up by force when a worker has been dead for :data:`_STALL` s without the executor noticing;
    the new ``dead_since``.

    The executor notices a dead worker at once, except one killed while it was sending its result: the
    executor's thread then waits for the rest of that message, and every other worker for the pipe's lock the
    dead one held, forever (:func:`_break_up` ends that wait)."""
    if not _has_dead_worker(pool):
        return None
    now = time.monotonic()
    if dead_since is None:
        return now
    if now - dead_since >= _STALL:
        _break_up(pool)
    return dead_since


def _break_up(pool: ProcessPoolExecutor) -> None:
    """Kill the pool's workers and close this process's copy of its result pipe's write end: the executor's
    thread, even one waiting for the rest of a message a dead worker began, then reads the end of the file and
    marks the pool broken (its own shutdown would otherwise wait for it forever)."""
    for proc in _processes(pool):
        if proc.is_alive():
            proc.kill()
    writer = getattr(getattr(pool, "_result_queue", None), "_writer", None)
    if writer is not None:
        writer.close()


class WorkerLostError(RuntimeError):
    """The local pool's workers kept dying (or hanging) while running a study's batches
    (:meth:`LocalPool.__call__`), or a Ray study's tasks kept hanging (:mod:`sharedenv.study.ray_backend`)."""


def _lost_message(batches: Sequence[Batch], restarts: int, hung: float | None = None) -> str:
    """The :class:`WorkerLostError` text: how often the pool broke (the last time: a death, or a hang past the
    limit ``hung`` [s]) and the episodes (stems) left to run."""
    what = (f"died {restarts} times in a row (killed, out of memory or a crash)" if hung is None else
            f"broke {restarts} times in a row, the last time hung (no batch finished for {hung:.0f} s)")
    return f"a worker of the local pool {what} {episodes_left(batches)}"


def episodes_left(batches: Sequence[Batch]) -> str:
    """The end of a :class:`WorkerLostError` text (local pool or Ray): the episodes (stems) left to run."""
    jobs = [j for b in batches for j in b.jobs]
    named = ", ".join(j.stem for j in jobs[:4])
    more = f" and {len(jobs) - 4} more" if len(jobs) > 4 else ""
    return (f"while running {len(jobs)} episode(s): {named}{more}; the finished episodes are stored, a rerun "
            "resumes")


def local_backend(batches: Sequence[Batch], workers: int) -> Iterator[list[EpisodeResult]]:
    """Run batches in this process (workers = 1) or in a process pool that lives for this call."""
    with LocalPool() as pool:
        yield from pool(batches, workers)


_STARTED: Any = None
"""In a pool worker: the pool's shared count of started workers (set by :func:`_worker_init`)."""

_START_WAIT = 60.0
"""Longest a start task waits for the other workers [s] (a worker that never comes up does not hold the rest)."""


def _worker_init(ready: Any, started: Any) -> None:
    """Pool-worker initializer: ignore Ctrl-C (the main process stops the pool), load the env code and its
    compiled kernels before the first batch arrives (already loaded in a worker forked from the fork server),
    then count this worker in ``started`` and report ``(pid, time.time())`` on ``ready``."""
    global _STARTED
    _ignore_sigint()
    import sharedenv.envs.shared_control  # noqa: F401
    _STARTED = started
    with started.get_lock():
        started.value += 1
    ready.put((os.getpid(), time.time()))


def _wait_for_workers(workers: int) -> None:
    """A start task (:meth:`LocalPool.start`): return once ``workers`` workers have started, or after
    :data:`_START_WAIT` s."""
    deadline = time.monotonic() + _START_WAIT
    while _STARTED is not None and _STARTED.value < workers and time.monotonic() < deadline:
        time.sleep(0.002)


def _ignore_sigint() -> None:
    """Pool-worker initializer: Ctrl-C is the main process's to handle (it stops the pool), not the workers'."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
    episodes_scored: int = 0
    """Recorded episodes (sessions of recorded drivers) scored, not simulated."""


def _percentiles(a: Sequence[float]) -> dict[str, float | None]:
    arr = np.asarray(a, dtype=float)
    if len(arr) == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None, "total": 0.0}
    return {"n": int(len(arr)), "p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
            "max": float(arr.max()), "total": float(arr.sum())}


class _TraceChoice:
    """The trace episode, chosen as the episodes come in: the first episode (driver, event order) of ``shared``
    (else the first condition) with an event in which the ego left its lane or that was not safe (else any
    event, else the first episode). :meth:`update` names it as soon as every episode before it is known, so
    its figure is drawn while the others still run; None until then."""

    def __init__(self, config: StudyConfig, jobs: Sequence[Job]) -> None:
        cond = "shared" if "shared" in config.conditions else config.conditions[0]
        self._mine = [j for j in jobs if j.condition == cond]
        self._known = 0
        """The episodes before this index are known and not telling."""

    def update(self, kpis: Mapping[Job, EpisodeKpis]) -> Job | None:
        mine = self._mine
        while self._known < len(mine) and mine[self._known] in kpis:
            j = mine[self._known]
            if any(e.entered or e.outcome != "safe" for e in kpis[j].events):
                return j
            self._known += 1
        if self._known < len(mine):
            return None
        return next((j for j in mine if kpis[j].events), mine[0])


def _plot_trace(job: Job, root: Path, config: StudyConfig) -> Path:
    """Draw ``trace.png`` of a stored episode into the study folder (``root`` = its ``episodes/``)."""
    from sharedenv.study.report import plot_trace

    log = EpisodeLog.load(root / f"{job.stem}.npz")
    with _REPORT_LOCK:
        return plot_trace(log, config.use_case, root.parent / "trace.png", config.kpi_config())


def kpi_table(kpis: Mapping[str, Any]) -> str:
    """The Tables 3/4 part of report.md (both counting conventions with Wilson intervals, beside the paper's)
    and the verdicts, for the terminal (:func:`sharedenv.study.report.summary_table`)."""
    from sharedenv.study.report import summary_table

    return summary_table(kpis)


def run_study(config: StudyConfig, progress: bool = True, backend: Backend | None = None,
              batch_size: int | None = None, cancel: threading.Event | None = None) -> StudyResult:
    """Run (or resume) a study and write its report; see the module docstring.

    Args:
        config: the study.
        progress: show a tqdm progress bar on stderr.
        backend: how batches are executed (default: a :class:`LocalPool` for this call).
        batch_size: jobs per batch (None: :func:`local_batch_size` on a :class:`LocalPool`, else 1; larger
            amortises a backend's per-task overhead; the results are the same for any size).
        cancel: set by another thread (an interrupted sweep) to stop this study: ``CancelledError`` before it
            runs its batches or as its next results arrive; the finished episodes are stored.
    """
    from sharedenv.study.report import EpisodeRecord, write_report

    if config.recorded:
        return _score_recorded(config)
    if backend is None:
        with LocalPool() as pool:
            return run_study(config, progress, pool, batch_size)
    t_start = time.perf_counter()
    out = Path(config.out)
    claim_study_folder(out)
    root = out / "episodes"
    scenario = config.scenario_config()
    kpi = config.kpi_config()
    jobs = make_jobs(config)
    if isinstance(backend, LocalPool) and len(jobs) > 1:
        backend.start(config.workers)  # the workers start while this process checks the stored episodes
    code = code_digest()
    prints = {j: _fingerprint(j, config.use_case, scenario, config.action_mode, code) for j in jobs}
    kpis_of: dict[Job, EpisodeKpis] = {}
    wall: dict[Job, float] = {}
    solve_ms: list[np.ndarray] = []
    todo = []
    for j in jobs:
        stored = _load(j, root, prints[j], config.use_case, kpi)
        if stored is None:
            todo.append(j)
        else:
            log, kpis_of[j], wall[j] = stored
            solve_ms.append(log["nmpc_ms"][log["nmpc_status"] >= 0])
    resumed = len(jobs) - len(todo)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "study.json", json.dumps({"config": config.as_dict(), "episodes": len(jobs)},
                                                 sort_keys=True, indent=2) + "\n")
    if batch_size is None:
        batch_size = local_batch_size(len(todo), config.workers) if isinstance(backend, LocalPool) else 1
    size = max(1, batch_size)
    batches = [Batch(config.use_case, scenario, config.action_mode, tuple(todo[i:i + size]), kpi)
               for i in range(0, len(todo), size)]
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), initial=resumed, desc=f"{config.use_case} study", unit="ep",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    choice = _TraceChoice(config, jobs) if jobs else None
    trace_job = choice.update(kpis_of) if choice else None
    trace_figure = _plot_trace(trace_job, root, config) if trace_job else None
    try:
        for results in _unless(cancel, backend(batches, config.workers)):
            for r in results:
                _store(r, root, prints[r.job])
                kpis_of[r.job], wall[r.job] = r.kpis, r.wall_time
                solve_ms.append(r.log["nmpc_ms"][r.log["nmpc_status"] >= 0])
                bar.update(1)
            if choice and trace_figure is None and (trace_job := choice.update(kpis_of)) is not None:
                trace_figure = _plot_trace(trace_job, root, config)  # meanwhile the workers go on
    finally:
        bar.close()
    records = {c: [EpisodeRecord(j.driver.name, j.seed, kpis_of[j]) for j in jobs if j.condition == c]
               for c in config.conditions}
    recorded = _recorded_records(config)
    for c, recs in recorded.items():
        records[c].extend(r for r, _ in recs)
    empty = [c for c, r in records.items() if not r]
    if empty:
        raise StudyConfigError("conditions", f"no episode of condition(s) {empty} in {config.drivers}")
    trace: EpisodeLog | None = None
    if choice is not None:
        trace_job = choice.update(kpis_of)
        assert trace_job is not None  # every episode is known now
        trace_figure = trace_figure or _plot_trace(trace_job, root, config)
        trace_info: dict[str, Any] = {"condition": trace_job.condition, "driver": trace_job.driver.name,
                                      "seed": trace_job.seed}
    else:
        cond, path = _first_recorded(config, recorded)
        trace, trace_info = EpisodeLog.load(path), {"condition": cond, "file": str(path)}
    with _REPORT_LOCK:     # matplotlib is not thread-safe: a sweep's concurrent rows report one at a time
        paths = write_report(records, config.use_case, out, trace=trace, config=kpi, order=config.conditions,
                             trace_figure=trace_figure)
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
        "trace": trace_info,
    }
    paths["timing"] = out / "timing.json"
    write_atomic(paths["timing"], json.dumps(timing, sort_keys=True, indent=2) + "\n")
    return StudyResult(config, records, kpis, paths, len(todo), resumed, timing,
                       sum(len(r) for r in recorded.values()))


def _unless(cancel: threading.Event | None, results: Iterator[list[EpisodeResult]]
            ) -> Iterator[list[EpisodeResult]]:
    """``results`` until ``cancel`` is set (checked before the first batch and after every one)."""
    if cancel is None:
        yield from results
        return
    while not cancel.is_set():
        batch = next(results, None)
        if batch is None:
            return
        yield batch
    close = getattr(results, "close", None)   # a generator: ends the backend's call, its pending batches cancelled
    if close is not None:
        close()
    raise CancelledError("the study was cancelled")


def _recorded_records(config: StudyConfig) -> dict[str, list[tuple[EpisodeRecord, Path]]]:
    """The scored sessions of the population's recorded drivers, per study condition (in file order).

    A session counts for the condition the population file names; its log must have been recorded in this
    use case under that condition's arbitration (``meta["arbitration"]``), else StudyConfigError. Sessions of
    conditions that the study does not run are left out. A log's seed is ``meta["seed"]`` (else its index)."""
    from sharedenv.study.report import EpisodeRecord

    out: dict[str, list[tuple[EpisodeRecord, Path]]] = {c: [] for c in config.conditions}
    kpi = config.kpi_config()
    for spec in config.selected_drivers():
        if not isinstance(spec, RecordedSpec):
            continue
        for cond, files in spec.sessions.items():
            if cond not in out:
                continue
            want = arbitration_for(cond, config.use_case)
            for i, name in enumerate(files):
                path = Path(name)
                try:
                    log = EpisodeLog.load(path)
                except Exception as exc:  # noqa: BLE001  (a corrupt file: any loader error)
                    raise StudyConfigError("drivers", f"{path}: not a readable episode log ({exc})") from None
                got_uc, got_arb = log.meta.get("use_case", config.use_case), log.meta.get("arbitration", want)
                if got_uc != config.use_case or got_arb != want:
                    raise StudyConfigError("drivers", f"{path}: recorded in {got_uc!r} under arbitration "
                                           f"{got_arb!r}; driver {spec.name!r} lists it for condition {cond!r} "
                                           f"({config.use_case!r}, {want!r})")
                seed = log.meta.get("seed")
                rec = EpisodeRecord(spec.name, int(seed) if seed is not None else i,
                                    episode_kpis(log, config.use_case, kpi))
                out[cond].append((rec, path))
    return out


def _first_recorded(config: StudyConfig, recorded: Mapping[str, list[tuple[EpisodeRecord, Path]]]
                    ) -> tuple[str, Path]:
    """The trace episode of a study without simulated drivers: the first session of ``shared`` (else of the
    first condition) with an event."""
    cond = "shared" if recorded.get("shared") else next(c for c in config.conditions if recorded.get(c))
    recs = recorded[cond]
    return cond, next((p for r, p in recs if r.kpis.events), recs[0][1])


def _score_recorded(config: StudyConfig) -> StudyResult:
    """A study of recorded sessions: every log of the selected drivers whose condition is in the study.

    A log's condition is ``meta["condition"]`` if present, else the study condition whose arbitration is
    ``meta["arbitration"]``; its seed is ``meta["seed"]`` (or its file index). ``n_events`` does not apply.
    """
    from sharedenv.study.report import EpisodeRecord, write_report

    t_start = time.perf_counter()
    claim_study_folder(Path(config.out))
    sessions = config.recorded_sessions()
    drivers = sorted(sessions)[: config.n_drivers] if config.n_drivers is not None else sorted(sessions)
    by_arbitration = {arbitration_for(c, config.use_case): c for c in config.conditions}
    records: dict[str, list[EpisodeRecord]] = {c: [] for c in config.conditions}
    first: dict[str, tuple[EpisodeKpis, Path]] = {}
    for name in drivers:
        for i, path in enumerate(sessions[name]):
            try:
                log = EpisodeLog.load(path)
            except LogFormatError as exc:
                raise StudyConfigError("drivers", f"recorded session {exc}") from None
            if log.meta.get("use_case", config.use_case) != config.use_case:
                continue
            cond = log.meta.get("condition") or by_arbitration.get(str(log.meta.get("arbitration")))
            if cond not in records:
                continue
            seed = log.meta.get("seed")
            if isinstance(seed, bool) or not isinstance(seed, int):
                seed = i                            # no usable seed recorded: the file index
            kpis = episode_kpis(log, config.use_case, config.kpi_config())
            records[cond].append(EpisodeRecord(name, seed, kpis))
            if cond not in first or (kpis.events and not first[cond][0].events):
                first[cond] = (kpis, path)
    empty = [c for c, r in records.items() if not r]
    if empty:
        raise StudyConfigError("conditions", f"no recorded session of condition(s) {empty} in "
                               f"{config.drivers}")
    cond = "shared" if "shared" in records else config.conditions[0]
    out = Path(config.out)
    paths = write_report(records, config.use_case, out, trace=EpisodeLog.load(first[cond][1]),
                         config=config.kpi_config(), order=config.conditions)
    kpis_doc = json.loads(paths["kpis"].read_text(encoding="utf-8"))
    paths["study"], paths["timing"] = out / "study.json", out / "timing.json"
    write_atomic(paths["study"], json.dumps({"config": config.as_dict(), "recorded": True,
                                              "episodes": sum(map(len, records.values()))},
                                             sort_keys=True, indent=2) + "\n")
    timing = {"note": "wall-clock numbers of this machine and run: not reproducible (kept out of kpis.json)",
              "run_time_s": time.perf_counter() - t_start, "recorded": True,
              "trace": {"condition": cond, "file": str(first[cond][1])}}
    write_atomic(paths["timing"], json.dumps(timing, sort_keys=True, indent=2) + "\n")
    return StudyResult(config, {c: sorted(r, key=lambda x: (x.driver, x.seed)) for c, r in records.items()},
                       kpis_doc, paths, 0, 0, timing, sum(map(len, records.values())))
