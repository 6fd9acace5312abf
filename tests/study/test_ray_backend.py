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
