"""The local backend's pool (start-up in the background, workers forked from a fork server, a restart when a worker
dies: killed mid-study, mid-sweep, at start-up or while sending its result; or hangs: stopped mid-study) and the
trace episode chosen while a study's episodes come in."""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from sharedenv.study import run as run_module
from sharedenv.study.jobs import StudyConfig, make_jobs
from sharedenv.study.run import LocalPool, WorkerLostError, _pool_context, _TraceChoice, run_study


def test_start_brings_up_every_worker_once_and_ready_names_them():
    with LocalPool() as pool:
        assert pool.ready() == []                  # no pool yet
        pool.start(1)                              # one worker runs in this process: no pool
        assert pool.ready() == []
        pool.start(2)
        try:
            ready = pool.ready(timeout=120.0)
        except queue.Empty:
            pytest.fail(f"the workers did not report within 120 s: {_pool_state(pool)}")
        pids = [pid for pid, _ in ready]
        assert len(set(pids)) == 2 and os.getpid() not in pids
        assert ready[0][1] <= ready[1][1]          # in the order they came up
        pool.start(2)                              # the pool exists: nothing new is started
        assert list(pool([], 2)) == []
    assert pool.ready() == []                      # closed


def test_start_brings_up_every_worker_even_when_the_first_is_idle_before_the_second_is_asked_for(monkeypatch):
    """The executor starts a process for a task only while no worker is idle. Each start task is submitted here
    only after the previous one finished (or 0.5 s passed): a start task that returned at once would leave the
    first worker idle and the pool with one process."""
    import concurrent.futures

    real = LocalPool._executor

    def slow_submits(self: LocalPool, workers: int):  # type: ignore[no-untyped-def]
        executor = real(self, workers)
        previous: list = []

        class Paced:
            def submit(self, fn, *args):  # type: ignore[no-untyped-def]
                if previous:
                    concurrent.futures.wait(previous, timeout=0.5)
                previous[:] = [executor.submit(fn, *args)]
                return previous[0]

        return Paced()

    with LocalPool() as pool:
        monkeypatch.setattr(LocalPool, "_executor", slow_submits)
        pool.start(2)
        monkeypatch.undo()
        assert len(pool._pool._processes) == 2
        assert len(pool.ready(timeout=60.0)) == 2


def _pool_state(pool: LocalPool) -> str:
    """What a hung start-up looks like: each worker process (pid, alive, exit code) and the fork server."""
    from multiprocessing import forkserver

    executor = pool._pool
    procs = [] if executor is None else [(p.pid, p.is_alive(), p.exitcode) for p in executor._processes.values()]
    server = forkserver._forkserver._forkserver_pid
    alive = None
    if server is not None:
        try:
            alive = os.waitpid(server, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            alive = False
    return f"workers (pid, alive, exit code) {procs}; fork server pid {server}, alive {alive}"


def _small_study(out: Path, workers: int) -> StudyConfig:
    """32 evasive episodes of 6 s: 16 batches of 2 on a 2-worker pool."""
    return StudyConfig(use_case="evasive", n_drivers=4, n_events=4, workers=workers, out=str(out),
                       overrides={"duration": 6.0})


def _kill_workers(pool: LocalPool, stop: threading.Event, when: Path | None = None, once: bool = True,
                  sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` (SIGKILL; SIGSTOP: alive, but never finishing its batch) to the pool's current worker
    processes: once the first episode file exists under ``when`` (then one worker, once), or every worker as soon
    as it exists (``once=False``) until ``stop`` is set.

    Each process is signalled once, and only while it is alive: the executor's table keeps dead workers, whose
    pids the system hands out again (pid_max may be 32768), and signalling those could stop or kill an unrelated
    process, e.g. another test's worker."""
    signalled: list[Any] = []
    while not stop.is_set():
        executor = pool._pool
        procs = [] if executor is None else run_module._processes(executor)
        ready = when is None or any(when.rglob("*.json"))
        if procs and ready:
            for p in procs[:1] if once else procs:
                if p.pid is None or any(p is q for q in signalled) or not p.is_alive():
                    continue
                signalled.append(p)
                try:
                    os.kill(p.pid, sig)
                except ProcessLookupError:
                    pass
            if once and signalled:
                return
        time.sleep(0.002)


@pytest.mark.slow
def test_a_killed_worker_costs_a_restart_not_the_study(tmp_path):
    """A worker killed mid-study breaks the executor: the batches not yet done run again on a new pool (with a
    warning), and kpis.json is byte for byte the one-worker study's."""
    reference = run_study(_small_study(tmp_path / "one", 1), progress=False)
    out = tmp_path / "two"
    stop = threading.Event()
    with LocalPool() as pool:
        pool.start(2)
        pool.ready(timeout=120.0)
        killer = threading.Thread(target=_kill_workers, args=(pool, stop, out / "episodes"), daemon=True)
        killer.start()
        with pytest.warns(RuntimeWarning, match="a worker of the local pool died"):
            result = run_study(_small_study(out, 2), progress=False, backend=pool)
        stop.set()
        killer.join()
    assert result.episodes_run == 32
    assert result.paths["kpis"].read_bytes() == reference.paths["kpis"].read_bytes()


def _die_mid_send(pool: LocalPool) -> None:
    """What a worker killed while sending its result leaves: the result pipe's lock taken for good, the header
    of a 1 MB message written without its body, and the worker gone (SIGKILL)."""
    import struct

    executor = pool._pool
    assert executor is not None
    results = executor._result_queue
    results._wlock.acquire()
    results._writer._send(struct.pack("!i", 1 << 20))
    os.kill(run_module._processes(executor)[0].pid, signal.SIGKILL)


def test_closing_a_pool_whose_worker_died_mid_send_returns():
    pool = LocalPool()
    pool.start(2)
    pool.ready(timeout=120.0)
    executor = pool._pool
    _die_mid_send(pool)
    time.sleep(0.2)                                 # the executor's thread is now waiting for the message body
    closing = threading.Thread(target=pool.close, daemon=True)
    closing.start()
    closing.join(timeout=60.0)
    if closing.is_alive():                          # the bug: end the wait here, so that this process can exit
        run_module._break_up(executor)
        pytest.fail("close() waited for the dead worker's message")


@pytest.mark.slow
def test_a_worker_killed_while_sending_its_result_does_not_hang_the_study(tmp_path, monkeypatch):
    """The executor's own detection misses a worker that dies in the middle of sending a result: its thread waits
    for the rest of the message, the other worker for the pipe's lock. Simulated exactly: this test takes the
    result pipe's lock, writes the header of a 1 MB message and kills a worker. The pool's watchdog breaks it up
    after ``_STALL`` s, and the study completes with the one-worker study's bytes."""
    monkeypatch.setattr(run_module, "POLL", 0.1)
    monkeypatch.setattr(run_module, "_STALL", 0.5)
    reference = run_study(_small_study(tmp_path / "one", 1), progress=False)
    out = tmp_path / "two"

    def half_sent() -> None:
        while not any((out / "episodes").rglob("*.json")):
            time.sleep(0.002)
        _die_mid_send(pool)

    with LocalPool() as pool:
        pool.start(2)
        pool.ready(timeout=120.0)
        saboteur = threading.Thread(target=half_sent, daemon=True)
        saboteur.start()
        with pytest.warns(RuntimeWarning, match="a worker of the local pool died"):
            result = run_study(_small_study(out, 2), progress=False, backend=pool)
        saboteur.join()
    assert result.episodes_run == 32
    assert result.paths["kpis"].read_bytes() == reference.paths["kpis"].read_bytes()


def test_workers_that_keep_dying_end_the_study_with_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(run_module, "RESTARTS", 1)
    stop = threading.Event()
    with LocalPool() as pool:
        killer = threading.Thread(target=_kill_workers, args=(pool, stop, None, False), daemon=True)
        killer.start()
        with pytest.warns(RuntimeWarning, match="restart 1 of at most 1"), \
                pytest.raises(WorkerLostError, match=r"died 2 times in a row .* 32 episode\(s\): baseline/"):
            run_study(_small_study(tmp_path, 2), progress=False, backend=pool)
        stop.set()
        killer.join()
    assert (tmp_path / "study.json").exists() and not (tmp_path / "kpis.json").exists()


def _short_hang_limit(monkeypatch: pytest.MonkeyPatch, seconds: float) -> None:
    """A hang limit of ``seconds`` whatever the batches' simulated time, polled every 0.1 s."""
    monkeypatch.setattr(run_module, "POLL", 0.1)
    monkeypatch.setattr(run_module, "_HANG_MIN", seconds)
    monkeypatch.setattr(run_module, "_HANG_RATE", 1e12)


def test_the_hang_limit_scales_with_the_longest_batch():
    """120 s plus twice the longest batch's simulated time at real time: a batch of 4 episodes of 40 s, which runs
    in ≈ 2 s, may take 440 s; one of 4 one-hour episodes 8 h."""
    assert run_module.hang_limit(0.0) == 120.0
    assert run_module.hang_limit(4 * 40.0) == 440.0
    assert run_module.hang_limit(4 * 3600.0) == 120.0 + 8 * 3600.0
    config = _small_study(Path("unused"), 2)
    batch = run_module.Batch(config.use_case, config.scenario_config(), config.action_mode,
                             tuple(make_jobs(config)[:3]), config.kpi_config())
    assert run_module.simulated_time(batch) == 3 * 6.0


@pytest.mark.slow
def test_a_hung_worker_costs_a_restart_not_the_study(tmp_path, monkeypatch):
    """A worker stopped mid-study (alive, its batch never ends): the other worker runs the remaining batches,
    then no batch finishes for the hang limit; the pool's workers are killed and the stopped worker's batch runs
    again on a new pool (with a warning), and kpis.json is byte for byte the one-worker study's."""
    reference = run_study(_small_study(tmp_path / "one", 1), progress=False)
    _short_hang_limit(monkeypatch, 3.0)
    out = tmp_path / "two"
    stop = threading.Event()
    with LocalPool() as pool:
        pool.start(2)
        pool.ready(timeout=120.0)
        stopper = threading.Thread(target=_kill_workers, args=(pool, stop, out / "episodes", True, signal.SIGSTOP),
                                   daemon=True)
        stopper.start()
        with pytest.warns(RuntimeWarning, match=r"finished no batch for 3 s \(a worker hung\)"):
            result = run_study(_small_study(out, 2), progress=False, backend=pool)
        stop.set()
        stopper.join()
    assert result.episodes_run == 32
    assert result.paths["kpis"].read_bytes() == reference.paths["kpis"].read_bytes()


@pytest.mark.slow
def test_workers_that_keep_hanging_end_the_study_with_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(run_module, "RESTARTS", 1)
    _short_hang_limit(monkeypatch, 2.0)
    stop = threading.Event()
    with LocalPool() as pool:
        stopper = threading.Thread(target=_kill_workers, args=(pool, stop, None, False, signal.SIGSTOP),
                                   daemon=True)
        stopper.start()
        with pytest.warns(RuntimeWarning, match="a worker hung.*restart 1 of at most 1"), \
                pytest.raises(WorkerLostError, match=r"broke 2 times in a row, the last time hung \(no batch "
                                                     r"finished for 2 s\) .* 32 episode\(s\): baseline/"):
            run_study(_small_study(tmp_path, 2), progress=False, backend=pool)
        stop.set()
        stopper.join()
    assert (tmp_path / "study.json").exists() and not (tmp_path / "kpis.json").exists()


def test_an_idle_pool_is_not_taken_for_a_hung_one(tmp_path):
    """The hang clock runs while batches are pending only: a pool left idle for longer than the limit between
    two studies (set back here instead of waited for) runs the next study without a restart."""
    import warnings

    with LocalPool() as pool:
        run_study(_small_study(tmp_path / "a", 2), progress=False, backend=pool)
        pool._progress -= 10 * run_module.hang_limit(pool._longest)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            result = run_study(_small_study(tmp_path / "b", 2), progress=False, backend=pool)
    assert result.episodes_run == 32


_SWEEP = """
[sweep]
use_case = "evasive"
seed = 5
events = 2
bootstrap = 200

[overrides]
duration = 6.0

[[variant]]
arbitration = "baseline"

[[variant]]
name = "fixed"
arbitration = "fixed"
lambda = [2, 6]

[[population]]
name = "three"
n_drivers = 3
"""


@pytest.mark.slow
def test_a_killed_worker_in_a_sweep_restarts_the_pool_once_for_its_concurrent_rows(tmp_path):
    """A sweep's rows share the pool and run concurrently: each row finds the executor broken, one of them
    replaces it (and warns, once), all rows go on on the new pool, and every result file is the in-process
    sweep's."""
    from sharedenv.study.sweep import load_sweep, run_sweep

    path = tmp_path / "s.toml"
    path.write_text(_SWEEP, encoding="utf-8")
    run_sweep(load_sweep(path), tmp_path / "one", workers=1, progress=False)
    out = tmp_path / "two"
    stop = threading.Event()
    with LocalPool() as pool:
        pool.start(2)
        pool.ready(timeout=120.0)
        killer = threading.Thread(target=_kill_workers, args=(pool, stop, out), daemon=True)
        killer.start()
        with pytest.warns(RuntimeWarning, match="a worker of the local pool died") as warned:
            run_sweep(load_sweep(path), out, workers=2, backend=pool, progress=False)
        stop.set()
        killer.join()
    assert len([w for w in warned if "local pool died" in str(w.message)]) == 1   # one death, one warning
    assert (out / "sweep.json").read_bytes() == (tmp_path / "one" / "sweep.json").read_bytes()
    for row in ("baseline", "fixed_2", "fixed_6"):
        kpis = Path("studies") / row / "kpis.json"
        assert (out / kpis).read_bytes() == (tmp_path / "one" / kpis).read_bytes()


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(), reason="no fork server here")
def test_workers_fork_from_a_server_that_imported_the_worker_code():
    ctx = _pool_context()
    assert ctx.get_start_method() == "forkserver"
    from multiprocessing import forkserver

    assert {"sharedenv.study.run", "sharedenv.envs.shared_control"} <= set(forkserver._forkserver._preload_modules)


def _kpis(*events: tuple[bool, str]) -> SimpleNamespace:
    """EpisodeKpis stand-in: events with ``entered`` and ``outcome``."""
    return SimpleNamespace(events=[SimpleNamespace(entered=e, outcome=o) for e, o in events])


@pytest.fixture(scope="module")
def shared_jobs():
    config = StudyConfig(use_case="evasive", n_drivers=2, n_events=2, workers=1, out="unused")
    jobs = make_jobs(config)
    return config, jobs, [j for j in jobs if j.condition == "shared"]


def test_the_trace_episode_is_named_once_every_episode_before_it_is_known(shared_jobs):
    config, jobs, mine = shared_jobs
    choice = _TraceChoice(config, jobs)
    calm, telling = _kpis((False, "safe")), _kpis((True, "safe"))
    kpis = {mine[1]: telling}
    assert choice.update(kpis) is None             # mine[0] may still be a telling one
    kpis[mine[0]] = calm
    assert choice.update(kpis) == mine[1]          # the first telling episode, before mine[2:] are known
    assert choice.update(kpis) == mine[1]


def test_without_a_telling_episode_the_choice_waits_for_all_and_falls_back(shared_jobs):
    config, jobs, mine = shared_jobs
    choice = _TraceChoice(config, jobs)
    kpis = {j: _kpis() for j in mine[:-1]}
    assert choice.update(kpis) is None
    kpis[mine[2]] = _kpis((False, "safe"))         # an event, not telling
    kpis[mine[-1]] = _kpis()
    assert choice.update(kpis) == mine[2]          # the first episode with any event
    assert _TraceChoice(config, jobs).update({j: _kpis() for j in mine}) == mine[0]  # no event at all


def test_closing_the_pool_ends_a_call_in_progress_in_another_thread(tmp_path):
    """An interrupted sweep closes the pool while its rows wait for batches: each row's call ends (the executor's
    cancelled batches never count as done, so it would otherwise wait for them until the hang limit)."""
    from concurrent.futures import CancelledError

    config = _small_study(tmp_path, 2)
    batches = [run_module.Batch(config.use_case, config.scenario_config(), config.action_mode, (job,),
                                config.kpi_config()) for job in make_jobs(config)]
    outcome: list[BaseException | int] = []
    with LocalPool() as pool:
        pool.start(2)
        pool.ready(timeout=120.0)

        def row() -> None:
            try:
                outcome.append(sum(len(r) for r in pool(batches, 2)))
            except BaseException as exc:  # noqa: BLE001 - the outcome is what is tested
                outcome.append(exc)
        thread = threading.Thread(target=row, daemon=True)
        thread.start()
        while not pool._progress or pool._pool is None:
            time.sleep(0.01)
        time.sleep(0.3)                               # some batches done, most queued
        pool.close()
        thread.join(timeout=60.0)
        assert not thread.is_alive(), "the call went on after close()"
    assert len(outcome) == 1 and isinstance(outcome[0], CancelledError), outcome


def test_a_batch_cut_short_drops_the_cached_envs(tmp_path, monkeypatch):
    """Ctrl-C (or a cancelled Ray task) in the middle of an episode leaves its env mid-step: the process's next
    batch builds its envs again and gives the results of an untouched process."""
    config = _small_study(tmp_path, 1)
    batch = run_module.Batch(config.use_case, config.scenario_config(), config.action_mode,
                             tuple(make_jobs(config)[:1]), config.kpi_config())
    reference = run_module.run_batch(batch)[0].log.digest()
    real = run_module.drive_episode

    def interrupted(env, *args, **kwargs):
        env.reset(seed=1)
        env.step(env.action_space.sample())
        raise KeyboardInterrupt
    monkeypatch.setattr(run_module, "drive_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_module.run_batch(batch)
    assert run_module._ENV_CACHE == {}
    monkeypatch.setattr(run_module, "drive_episode", real)
    assert run_module.run_batch(batch)[0].log.digest() == reference
