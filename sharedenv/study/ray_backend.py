"""Ray backend for studies and sweeps: :func:`sharedenv.study.run.run_batch` as Ray tasks (extra ``ray``).

A :class:`RayBackend` is a study backend (``backend(batches, workers)`` yielding each batch's results as
they finish, see :data:`sharedenv.study.run.Backend`). Every batch (several episodes, to amortise the per-task
overhead) becomes one task declared with ``ray.remote(max_retries=..., retry_exceptions=True)``: a task
whose worker dies (killed, out of memory, node lost) or that raises is re-run, up to ``max_retries`` times.
A batch is a pure function of its inputs, so a retried task returns the very same results, and the main
process (the only one that writes files) stores each result atomically as it arrives; an interrupted study
resumes from the stored episodes (:func:`sharedenv.study.run.run_study`). A worker that hangs (alive, its task
never ends) is not a failure Ray sees: when the study has finished no batch for the local pool's hang limit
(:func:`sharedenv.study.run.hang_limit`), the pending tasks are cancelled with ``force=True`` (which kills the
workers running them) and submitted again, with a ``RuntimeWarning``; after the local pool's number of restarts
in a row without a finished batch, :class:`sharedenv.study.run.WorkerLostError` names the episodes left.

Where the tasks run:

* ``address=None``: a private local Ray instance with ``num_cpus`` CPUs (``ray.init(address="local",
  include_dashboard=False)``), started on first use and shut down by :meth:`RayBackend.close`; a
  ``RAY_ADDRESS`` in the environment is ignored.
* ``address="auto"`` (the cluster this node belongs to, e.g. after ``ray start --head``), ``"HOST:PORT"``
  (a GCS address) or ``"ray://HOST:10001"`` (Ray Client): an existing cluster; ``close`` only disconnects.
  Every node needs the same sharedenv installed: a worker whose simulation code differs from the driver's
  (:func:`sharedenv.study.digest.code_digest`) is refused with an error, because the episode fingerprints would lie.
"""

from __future__ import annotations

import contextlib
import shutil
import socket
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from typing import Any

from sharedenv.study import run as _run  # the hang limit and its constants, read at call time
from sharedenv.study.digest import code_digest
from sharedenv.study.jobs import Batch, EpisodeResult, StudyConfigError
from sharedenv.study.run import Backend, LocalPool, WorkerLostError, default_batch_size, local_batch_size, run_batch

__all__ = ["RayBackend", "RayAddressError", "default_batch_size", "select_backend"]


class RayAddressError(StudyConfigError):
    """No Ray cluster at ``--address`` (the CLIs report it as an error of that argument, exit code 2)."""

    def __init__(self, message: str) -> None:
        super().__init__("--address", message)
        self.args = (f"--address: {message}",)


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast (``ray.init`` retries for minutes) when nothing listens at ``[ray://]HOST:PORT``."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise RayAddressError(f"{address!r}; expected 'auto', 'HOST:PORT' or 'ray://HOST:PORT'")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise RayAddressError(f"{address}: no Ray cluster answers ({exc}); start one with "
                              "`ray start --head --port=6379` or check the address") from None


def _run_batch_task(task: Callable[[Batch], list[EpisodeResult]],
                    batch: Batch) -> tuple[str, list[EpisodeResult]]:
    """The Ray task: run one batch with ``task``; return the worker's code digest with the results."""
    return code_digest(), task(batch)


class RayBackend:
    """Run study batches as Ray tasks; usable as a context manager (``close`` on exit).

    Args:
        address: None for a private local instance, else ``"auto"``, ``"HOST:PORT"`` or ``"ray://..."``.
        num_cpus: CPUs of the local instance (None: the ``workers`` of the first call); ignored with an
            address.
        max_retries: re-runs of a task whose worker died or that raised (Ray's ``max_retries`` with
            ``retry_exceptions=True``).
        temp_dir: Ray's session folder for the local instance (None: a fresh short folder under /tmp; Ray's
            socket paths must stay short).
        log_to_driver: forward the workers' stdout/stderr to this process.
        task: the function a worker runs on a batch (default :func:`sharedenv.study.run.run_batch`; it must be
            pure, so a retried task returns the very same results).

    If Ray is already initialised in this process, that connection is used (``address`` and ``num_cpus`` are
    then ignored) and left open by :meth:`close`.

    Thread-safe: a sweep's rows run concurrently, their tasks interleaved on the cluster (``concurrent`` = True
    tells :mod:`sharedenv.study.sweep`); the hang clock is the backend's, so a row whose tasks wait behind
    another row's is not taken for hung.
    """

    concurrent = True

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3,
                 temp_dir: str | None = None, log_to_driver: bool = True,
                 task: Callable[[Batch], list[EpisodeResult]] = run_batch) -> None:
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries = {max_retries!r}; allowed an integer ≥ 0")
        bad_cpus = isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1
        if num_cpus is not None and bad_cpus:
            raise ValueError(f"num_cpus = {num_cpus!r}; allowed None or an integer ≥ 1")
        if not callable(task):
            raise TypeError(f"task = {task!r}: expected a function of a Batch")
        self.address = address
        self.num_cpus = num_cpus
        self.max_retries = max_retries
        self.temp_dir = temp_dir
        self.log_to_driver = log_to_driver
        self.task = task
        self._started = False
        self._own_temp: str | None = None
        self._task: Any = None
        self._lock = threading.Lock()
        self._progress = time.monotonic()
        """When a batch of this backend last finished or batches were last submitted (monotonic) [s]."""
        self._closed = 0
        """How often :meth:`close` was called: a call in progress that sees it change ends."""

    # -------------------------------------------------------------------------------------------- lifecycle

    def start(self, workers: int = 2) -> None:
        """Connect to the cluster, or start the local instance (once; ``workers`` CPUs by default).

        Raises:
            RayAddressError: no cluster at ``address``.
        """
        with self._lock:
            if self._task is None:
                self._start(workers)

    def _start(self, workers: int) -> None:
        import ray

        if not ray.is_initialized():
            if self.address is None:
                temp = self.temp_dir or tempfile.mkdtemp(prefix="se_ray_")
                self._own_temp = None if self.temp_dir else temp
                ray.init(address="local", num_cpus=self.num_cpus or max(1, workers), include_dashboard=False,
                         log_to_driver=self.log_to_driver, _temp_dir=temp, configure_logging=False)
            else:
                if self.address != "auto":
                    _check_reachable(self.address)
                try:
                    ray.init(address=self.address, log_to_driver=self.log_to_driver, configure_logging=False)
                except ConnectionError as exc:
                    raise RayAddressError(f"{self.address}: {exc}") from None
            self._started = True
        remote = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=True)
        self._task = remote(_run_batch_task)

    def cpus(self) -> int:
        """CPUs of the connected cluster."""
        import ray

        return int(ray.cluster_resources().get("CPU", 1))

    def close(self) -> None:
        """Shut the local instance down / disconnect from the cluster (only if this backend started it); a call
        in progress in another thread (an interrupted sweep's row) ends with ``CancelledError``."""
        import ray

        self._closed += 1

        if self._started and ray.is_initialized():
            ray.shutdown()
        if self._own_temp is not None:  # the session folder this backend created (logs of the instance)
            shutil.rmtree(self._own_temp, ignore_errors=True)
            self._own_temp = None
        self._started = False
        self._task = None

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------------------------------------- backend

    def __call__(self, batches: Sequence[Batch], workers: int) -> Iterator[list[EpisodeResult]]:
        """Submit every batch as a task and yield each batch's results as it completes (any order).

        Raises:
            RuntimeError: a worker runs other simulation code than this process.
            ray.exceptions.RayError: a task failed after all retries.
            WorkerLostError: no batch finished for the hang limit, again after each of the restarts (module
                docstring).
        """
        if not batches:
            return
        import ray

        self.start(workers)
        mine = code_digest()
        limit = _run.hang_limit(max(map(_run.simulated_time, batches)))
        pending = {self._task.remote(self.task, b): i for i, b in enumerate(batches)}
        restarts = 0
        self._progress = time.monotonic()
        closed = self._closed

        def still_open() -> None:           # before every Ray call: one after the shutdown would start Ray again
            if self._closed != closed:
                raise CancelledError("the Ray backend was closed while it ran the batches")

        try:
            while pending:
                still_open()
                done, _ = ray.wait(list(pending), num_returns=1, timeout=_run.POLL)
                still_open()
                if not done:
                    if time.monotonic() - self._progress > limit:
                        restarts += 1
                        pending = self._restart(pending, batches, restarts, limit)
                        self._progress = time.monotonic()
                    continue
                del pending[done[0]]            # before get: a failed task is never cancelled afterwards
                digest, results = ray.get(done[0])
                if digest != mine:
                    raise RuntimeError(f"a Ray worker runs other sharedenv simulation code (code digest "
                                       f"{digest[:12]}, this process {mine[:12]}): install the same "
                                       "sharedenv on every node, and do not edit the sources while a "
                                       "study runs")
                restarts, self._progress = 0, time.monotonic()
                yield results
        finally:
            if self._closed == closed:
                for ref in pending:
                    ray.cancel(ref)

    def _restart(self, pending: dict[Any, int], batches: Sequence[Batch], restarts: int, limit: float
                 ) -> dict[Any, int]:
        """No batch finished for ``limit`` s: cancel the pending tasks by force (their workers are killed) and
        submit their batches again; raise :class:`WorkerLostError` after too many restarts in a row."""
        import ray

        for ref in pending:
            ray.cancel(ref, force=True)
        left = sorted(pending.values())
        if restarts > _run.RESTARTS:
            raise WorkerLostError(_hung_message([batches[i] for i in left], restarts, limit))
        warnings.warn(f"sharedenv: the Ray cluster finished no batch for {limit:.0f} s (a worker hung, or no CPU "
                      f"is free for the tasks): {len(left)} batch(es) cancelled and submitted again (restart "
                      f"{restarts} of at most {_run.RESTARTS} in a row)", RuntimeWarning, stacklevel=3)
        return {self._task.remote(self.task, batches[i]): i for i in left}


def _hung_message(batches: Sequence[Batch], restarts: int, limit: float) -> str:
    """The :class:`WorkerLostError` text of a Ray study whose tasks kept hanging."""
    return (f"the Ray cluster finished no batch for {limit:.0f} s, {restarts} times in a row (hung workers, or no "
            f"CPU free for the tasks), {_run.episodes_left(batches)}")


@contextlib.contextmanager
def select_backend(name: str, address: str | None, workers: int, n_jobs: int,
                   batch_size: int | None = None) -> Iterator[tuple[Backend | None, int]]:
    """``(backend, batch_size)`` for ``run_study``: ``local`` -> a :class:`sharedenv.study.run.LocalPool` (one
    worker pool for the whole command) and :func:`sharedenv.study.run.local_batch_size` unless given;
    ``ray`` -> a started :class:`RayBackend` (local instance with ``workers`` CPUs, or ``address``) and a
    batch size (:func:`default_batch_size` over the cluster's CPUs unless given), closed on exit."""
    if name == "local":
        if address is not None:
            raise ValueError("--address needs --backend ray")
        with LocalPool() as pool:
            yield pool, batch_size or local_batch_size(n_jobs, workers)
        return
    if name != "ray":
        raise ValueError(f"backend {name!r}; allowed 'local' or 'ray'")
    with RayBackend(address=address, num_cpus=workers if address is None else None) as backend:
        backend.start(workers)
        size = batch_size or default_batch_size(n_jobs, backend.cpus())
        yield backend, size

