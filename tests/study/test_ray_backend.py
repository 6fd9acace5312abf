"""Ray backend: byte-identical kpis.json against the local backend, retries after a killed worker or a raising
task, resume after an interruption, the CLI path.

One local Ray instance (2 CPUs, no dashboard, worker logs not forwarded, a fresh temp dir, RAY_ADDRESS
unset) is shared by the module. The study is the small evasive one of test_study.py (an evasion event in
every episode): 2 drivers × 1 event × 2 conditions, 12 s episodes.
"""

from __future__ import annotations

import functools
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from sharedenv.cli.main import main  # noqa: E402
from sharedenv.study.jobs import (  # noqa: E402
    Batch,
    EpisodeResult,
    StudyConfig,  # noqa: E402
)
from sharedenv.study.ray_backend import RayBackend, default_batch_size, select_backend  # noqa: E402
from sharedenv.study.run import local_batch_size, run_batch, run_study  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]  # one Ray instance (loadgroup)


def small(out: Path, workers: int = 1) -> StudyConfig:
    return StudyConfig(use_case="evasive", n_drivers=2, n_events=1, workers=workers, out=str(out),
                       overrides={"duration": 12.0})


@pytest.fixture(scope="module")
def ray_instance():
    saved = os.environ.pop("RAY_ADDRESS", None)
    temp = tempfile.mkdtemp(prefix="se_rayt_")  # short: Ray's socket paths have a length limit
    backend = RayBackend(num_cpus=2, temp_dir=temp, log_to_driver=False)
    backend.start()
    assert backend.cpus() == 2
    yield backend
    backend.close()
    assert not ray.is_initialized()
    shutil.rmtree(temp, ignore_errors=True)
    if saved is not None:
        os.environ["RAY_ADDRESS"] = saved


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """kpis.json and events.csv bytes of the study on the local backend (in-process)."""
    out = tmp_path_factory.mktemp("ref") / "local"
    result = run_study(small(out), progress=False)
    assert result.episodes_run == 4
    return (out / "kpis.json").read_bytes(), (out / "events.csv").read_bytes()


def _same(out: Path, reference: tuple[bytes, bytes]) -> None:
    assert (out / "kpis.json").read_bytes() == reference[0]
    assert (out / "events.csv").read_bytes() == reference[1]


def test_default_batch_size_amortises_and_balances():
    assert default_batch_size(4, 2) == 1
    assert default_batch_size(64, 2) == 8
    assert default_batch_size(10_000, 100) == 8
    assert default_batch_size(80, 2) == 8 and default_batch_size(40, 2) == 5
    assert local_batch_size(4, 2) == 1 and local_batch_size(48, 2) == 3 and local_batch_size(112, 2) == 4


@pytest.mark.parametrize("batch_size", [1, 3])
def test_ray_gives_the_local_kpis_json_byte_for_byte(ray_instance, reference, tmp_path, batch_size):
    result = run_study(small(tmp_path / "ray", workers=2), progress=False, backend=RayBackend(),
                       batch_size=batch_size)
    assert result.episodes_run == 4 and result.episodes_resumed == 0
    _same(tmp_path / "ray", reference)
    assert ray.is_initialized()  # a backend that did not start the instance leaves it running


class InjectedFault(RuntimeError):
    """The exception of the "raise" fault."""


def faulty_run_batch(batch: Batch, fault: str, fault_dir: str) -> list[EpisodeResult]:
    """run_batch whose first attempt of each batch fails: "exit" kills the worker process, "raise" raises. A
    marker file in ``fault_dir`` (shared by the driver and the workers) records the attempt."""
    marker = Path(fault_dir) / f"{batch.jobs[0].stem.replace('/', '__')}.{fault}"
    if not marker.exists():
        marker.touch()
        if fault == "exit":
            os._exit(1)
        raise InjectedFault(f"injected fault on the first attempt of {marker.name}")
    return run_batch(batch)


ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module


@pytest.mark.parametrize("fault", ["exit", "raise"])
def test_failed_first_attempts_are_retried_with_the_same_result(ray_instance, reference, tmp_path, fault):
    marks = tmp_path / "faults"
    marks.mkdir()
    backend = RayBackend(max_retries=2, task=functools.partial(faulty_run_batch, fault=fault, fault_dir=str(marks)))
    result = run_study(small(tmp_path / "ray", workers=2), progress=False, backend=backend, batch_size=2)
    assert len(list(marks.iterdir())) == 2  # both tasks failed once (killed worker / exception), then re-ran
    assert result.episodes_run == 4
    _same(tmp_path / "ray", reference)


def test_a_task_failing_beyond_its_retries_raises(ray_instance, tmp_path):
    marks = tmp_path / "faults"
    marks.mkdir()
    backend = RayBackend(max_retries=0, task=functools.partial(faulty_run_batch, fault="raise", fault_dir=str(marks)))
    with pytest.raises(ray.exceptions.RayTaskError, match="injected fault"):
        run_study(small(tmp_path / "ray", workers=2), progress=False, backend=backend, batch_size=2)


def test_an_interrupted_study_resumes_from_its_finished_episodes(ray_instance, reference, tmp_path):
    out = tmp_path / "ray"
    backend = RayBackend()

    def interrupted(batches, workers):
        for results in backend(batches, workers):
            yield results
            raise KeyboardInterrupt  # after the first batch was stored

    with pytest.raises(KeyboardInterrupt):
        run_study(small(out, workers=2), progress=False, backend=interrupted, batch_size=2)
    assert len(list((out / "episodes").glob("*/*.json"))) == 2
    result = run_study(small(out, workers=2), progress=False, backend=backend, batch_size=2)
    assert (result.episodes_run, result.episodes_resumed) == (2, 2)
    _same(out, reference)


def test_cli_backend_ray_matches_the_local_backend(ray_instance, reference, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["study", "evasive", "--drivers", "2", "--events", "1", "--set", "duration=12.0", "--workers",
                 "2", "--backend", "ray", "--no-progress", "--out", str(out)])
    assert code == 0
    _same(out, reference)
    assert "4 episodes run, 0 resumed" in capsys.readouterr().out


def test_cli_address_needs_the_ray_backend(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["study", "evasive", "--address", "auto", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "--address" in capsys.readouterr().err


def test_select_backend_local_starts_no_ray_and_rejects_unknown_names():
    from sharedenv.study.run import LocalPool

    with select_backend("local", None, 2, 10) as (backend, size):
        assert isinstance(backend, LocalPool) and size == 1
    with select_backend("local", None, 2, 112) as (_, size):
        assert size == 4
    with pytest.raises(ValueError, match="allowed 'local' or 'ray'"), select_backend("dask", None, 2, 10):
        pass
    with pytest.raises(TypeError, match="task"):
        RayBackend(task="run_batch")


def stopping_run_batch(batch: Batch, fault_dir: str, always: bool = False) -> list[EpisodeResult]:
    """run_batch whose worker stops itself (SIGSTOP: alive, its task never ends): on the first attempt of the batch
    whose first episode is named in ``fault_dir/stop-here``, or on every attempt of every batch (``always``)."""
    import signal

    marker = Path(fault_dir) / f"{batch.jobs[0].stem.replace('/', '__')}.stop"
    if always or (not marker.exists() and (Path(fault_dir) / "stop-here").read_text() == batch.jobs[0].stem):
        marker.touch()
        os.kill(os.getpid(), signal.SIGSTOP)
    return run_batch(batch)


def _short_hang_limit(monkeypatch: pytest.MonkeyPatch, seconds: float) -> None:
    """A hang limit of ``seconds`` whatever the batches' simulated time, polled every 0.1 s."""
    from sharedenv.study import run as run_module

    monkeypatch.setattr(run_module, "POLL", 0.1)
    monkeypatch.setattr(run_module, "_HANG_MIN", seconds)
    monkeypatch.setattr(run_module, "_HANG_RATE", 1e12)


def test_a_hung_ray_worker_costs_a_restart_not_the_study(ray_instance, reference, tmp_path, monkeypatch):
    """The first batch's worker stops; the other batch finishes; after the hang limit the stuck task is cancelled
    by force (its worker killed) and submitted again, and the study gives the local bytes."""
    from sharedenv.study.jobs import make_jobs

    _short_hang_limit(monkeypatch, 3.0)
    marks = tmp_path / "faults"
    marks.mkdir()
    config = small(tmp_path / "ray", workers=2)
    (marks / "stop-here").write_text(make_jobs(config)[0].stem)
    backend = RayBackend(task=functools.partial(stopping_run_batch, fault_dir=str(marks)))
    with pytest.warns(RuntimeWarning, match=r"Ray cluster finished no batch for 3 s .* 1 batch\(es\) cancelled "
                                            r"and submitted again \(restart 1 of at most 2"):
        result = run_study(config, progress=False, backend=backend, batch_size=2)
    assert len(list(marks.glob("*.stop"))) == 1
    assert result.episodes_run == 4
    _same(tmp_path / "ray", reference)


def test_ray_tasks_that_keep_hanging_end_the_study_with_a_clear_error(ray_instance, tmp_path, monkeypatch):
    from sharedenv.study import run as run_module
    from sharedenv.study.run import WorkerLostError

    monkeypatch.setattr(run_module, "RESTARTS", 1)
    _short_hang_limit(monkeypatch, 2.0)
    marks = tmp_path / "faults"
    marks.mkdir()
    backend = RayBackend(task=functools.partial(stopping_run_batch, fault_dir=str(marks), always=True))
    with pytest.warns(RuntimeWarning, match="restart 1 of at most 1"), \
            pytest.raises(WorkerLostError, match=r"finished no batch for 2 s, 2 times in a row .* 4 episode\(s\): "):
        run_study(small(tmp_path / "ray", workers=2), progress=False, backend=backend, batch_size=2)
    assert not (tmp_path / "ray" / "kpis.json").exists()


SWEEP = (Path(__file__).resolve().parents[1] / "data" / "small_sweep.toml").read_text(encoding="utf-8")


def test_a_sweep_runs_its_rows_concurrently_on_ray_with_the_local_bytes(ray_instance, tmp_path, monkeypatch):
    """The rows run at once, their tasks interleaved on the cluster (the backend is asked from two threads);
    sweep.json and every row's kpis.json are byte-identical to the in-process sweep's."""
    import threading

    from sharedenv.study import sweep as sweep_module
    from sharedenv.study.sweep import load_sweep, run_sweep

    path = tmp_path / "s.toml"
    path.write_text(SWEEP, encoding="utf-8")
    run_sweep(load_sweep(path), tmp_path / "local", workers=1, progress=False)
    threads: set[int] = set()
    real = sweep_module.run_study

    def noted(*args, **kwargs):
        threads.add(threading.get_ident())
        return real(*args, **kwargs)
    monkeypatch.setattr(sweep_module, "run_study", noted)
    run_sweep(load_sweep(path), tmp_path / "ray", workers=2, backend=RayBackend(), batch_size=1, progress=False)
    assert len(threads) == 3 and threading.get_ident() not in threads       # one thread per row
    assert (tmp_path / "ray" / "sweep.json").read_bytes() == (tmp_path / "local" / "sweep.json").read_bytes()
    for row in ("baseline", "fixed_0", "fixed_6"):
        assert ((tmp_path / "ray" / "studies" / row / "kpis.json").read_bytes()
                == (tmp_path / "local" / "studies" / row / "kpis.json").read_bytes())
