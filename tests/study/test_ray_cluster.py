"""Ray backend on a simulated multi-node cluster on loopback: a study spread over the nodes, and one whose worker
node is removed mid-study, both give the local backend's kpis.json and events.csv byte for byte.

The cluster (``ray.cluster_utils.Cluster``, all in this machine): a head node (the GCS and this driver's raylet)
and a worker node, one CPU each, both advertising the loopback address (a sandbox's own interface address may not
be reachable from its other nodes), small object stores, no dashboard, no token authentication (nothing is
written to ``~/.ray``). The study is the small evasive one of test_ray_backend.py (2 drivers × 1 event × 2
conditions of 12 s) in four one-episode tasks.
"""

from __future__ import annotations

import functools
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

from sharedenv.study.jobs import Batch, EpisodeResult, StudyConfig  # noqa: E402
from sharedenv.study.ray_backend import RayBackend  # noqa: E402
from sharedenv.study.run import run_batch, run_study  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]  # one Ray connection per process (loadgroup)

LOOPBACK = "127.0.0.1"
NODE = {"num_cpus": 1, "node_ip_address": LOOPBACK, "object_store_memory": 80 * 2**20}
"""Every node: one CPU, the loopback address, an 80 MiB object store (a result is ≈ 0.1 MiB)."""


def small(out: Path, workers: int = 2) -> StudyConfig:
    return StudyConfig(use_case="evasive", n_drivers=2, n_events=1, workers=workers, out=str(out),
                       overrides={"duration": 12.0})


@pytest.fixture(scope="module")
def cluster():
    """Head + one worker node (1 CPU each) on loopback; this process connected as the driver."""
    saved = os.environ.pop("RAY_ADDRESS", None)
    temp = tempfile.mkdtemp(prefix="se_rc_")  # short: Ray's socket paths have a length limit
    with pytest.MonkeyPatch.context() as mp:
        # cluster_utils writes the head's address to <RAY_TMPDIR>/ray/ray_current_cluster whatever temp_dir is,
        # and fails where that folder does not exist yet (a fresh machine): keep it inside this test's folder
        mp.setenv("RAY_TMPDIR", temp)
        os.makedirs(os.path.join(temp, "ray"), exist_ok=True)
        # ray.init resolves a loopback address to this host's outward one (services.resolve_ip_for_localhost),
        # on which a loopback-only GCS does not listen; with the flag behind RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER
        # off (read by this driver only, after ray is imported) the loopback address stays as it is
        mp.setattr(ray._private.ray_constants, "ENABLE_RAY_CLUSTER", False)
        c = cluster_utils.Cluster(initialize_head=True, enable_token_auth=False,
                                  head_node_args={**NODE, "include_dashboard": False, "temp_dir": temp})
        backend = RayBackend(address=c.address, log_to_driver=False)
        try:
            worker = c.add_node(**NODE)
            c.wait_for_nodes()
            backend.start()
            assert backend.cpus() == 2
            assert {n["NodeManagerAddress"] for n in ray.nodes()} == {LOOPBACK}
            yield c, worker
        finally:
            backend.close()
            c.shutdown()
            shutil.rmtree(temp, ignore_errors=True)
            if saved is not None:
                os.environ["RAY_ADDRESS"] = saved


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """kpis.json and events.csv bytes of the study on the local backend (in-process)."""
    out = tmp_path_factory.mktemp("ref") / "local"
    run_study(small(out, workers=1), progress=False)
    return (out / "kpis.json").read_bytes(), (out / "events.csv").read_bytes()


def _same(out: Path, reference: tuple[bytes, bytes]) -> None:
    assert (out / "kpis.json").read_bytes() == reference[0]
    assert (out / "events.csv").read_bytes() == reference[1]


def marking_run_batch(batch: Batch, marks: str, stall_on: str = "") -> list[EpisodeResult]:
    """run_batch that records where each attempt ran: ``<stem>.<node>.<pid>.start`` before, ``.done`` after.
    On node ``stall_on`` it stalls (the node is removed meanwhile, so the attempt never finishes there)."""
    node = ray.get_runtime_context().get_node_id()
    name = f"{batch.jobs[0].stem.replace('/', '__')}.{node}.{os.getpid()}"
    (Path(marks) / f"{name}.start").touch()
    if node == stall_on:
        time.sleep(120.0)
    results = run_batch(batch)
    (Path(marks) / f"{name}.done").touch()
    return results


ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module


def _attempts(marks: Path, kind: str) -> list[tuple[str, str]]:
    """(batch, node) of every attempt that reached ``kind`` ("start" or "done")."""
    return [(batch, node) for batch, node, _, _ in (p.name.rsplit(".", 3) for p in marks.glob(f"*.{kind}"))]


def test_a_study_spread_over_two_nodes_gives_the_local_bytes(cluster, reference, tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    backend = RayBackend(task=functools.partial(marking_run_batch, marks=str(marks)))
    result = run_study(small(tmp_path / "ray"), progress=False, backend=backend, batch_size=1)
    assert result.episodes_run == 4
    done = _attempts(marks, "done")
    assert len(done) == 4 and len({b for b, _ in done}) == 4  # every batch ran once
    assert len({n for _, n in done}) == 2                      # on both nodes
    _same(tmp_path / "ray", reference)


def test_a_worker_node_removed_mid_study_gives_the_local_bytes(cluster, reference, tmp_path):
    """The worker node's first task stalls; once it has started, the node is removed (its raylet and workers
    killed): the lost task is re-run on the head node and the study's files are the local ones."""
    c, victim = cluster
    marks = tmp_path / "marks"
    marks.mkdir()
    task = functools.partial(marking_run_batch, marks=str(marks), stall_on=victim.node_id)
    backend = RayBackend(max_retries=3, task=task)
    removed = threading.Event()

    def remove_the_victim_once_it_runs_a_task() -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            if any(n == victim.node_id for _, n in _attempts(marks, "start")):
                c.remove_node(victim)
                removed.set()
                return
            time.sleep(0.05)

    killer = threading.Thread(target=remove_the_victim_once_it_runs_a_task, daemon=True)
    killer.start()
    result = run_study(small(tmp_path / "ray"), progress=False, backend=backend, batch_size=1)
    killer.join(timeout=60.0)
    assert removed.is_set()
    assert result.episodes_run == 4
    started_on_victim = {b for b, n in _attempts(marks, "start") if n == victim.node_id}
    done = _attempts(marks, "done")
    assert started_on_victim and victim.node_id not in {n for _, n in done}
    assert {b for b, _ in done} >= started_on_victim  # the lost batches were re-run elsewhere
    assert len({b for b, _ in done}) == 4
    _same(tmp_path / "ray", reference)
