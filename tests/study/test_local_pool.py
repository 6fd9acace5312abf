"""The local backend's pool (start-up in the background, workers forked from a fork server) and the trace episode
chosen while a study's episodes come in."""

from __future__ import annotations

import multiprocessing
import os
import queue
from types import SimpleNamespace

import pytest

from sharedenv.study.jobs import StudyConfig, make_jobs
from sharedenv.study.run import LocalPool, _pool_context, _TraceChoice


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
