"""Reliability: long runs without memory growth, and interrupted studies that leave no broken file behind.

- A few hundred short episodes (both envs, scripted drivers, fresh seeds) in one process: the resident set
  size after warm-up stays within a few MB (the 2,000-episode figure is benchmarks/bench_longrun.py's).
- ``sharedenv study`` interrupted by SIGINT (Ctrl-C to the whole process group, 1 and 2 workers) exits with
  130, leaves every file in the output folder loadable (no ``*.tmp``, every episode record matches its log),
  and a rerun resumes the finished episodes and writes a kpis.json byte-identical to an uninterrupted run.
"""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import pytest

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.drivers import load_population
from sharedenv.episode_log import EpisodeLog
from sharedenv.study.run import run_episode

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.xdist_group("reliability_longrun")     # one worker: the study fixture runs once


def rss_mb() -> float:
    """Current resident set size of this process [MB] (Linux /proc; not the peak)."""
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs Linux /proc")
def test_few_hundred_episodes_rss_bounded() -> None:
    drivers = load_population("default")
    envs = [gym.make("sharedenv/Corrective-v1", scenario={"duration": 2.0}),
            gym.make("sharedenv/Evasive-v1", scenario={"duration": 2.0, "motorcycle": {"invasion_time": [0.5, 1.0]}})]
    warmup, total = 40, 280
    samples = []
    for k in range(total):
        log = run_episode(envs[k % 2], drivers[k % len(drivers)], seed=10_000 + k)
        assert len(log) == 40 or log["crashed"][-1] or log["road_departure"][-1]
        if k + 1 == warmup or (k + 1) % 40 == 0:
            gc.collect()
            samples.append(rss_mb())
    growth = samples[-1] - samples[0]
    assert growth < 8.0, f"RSS grew {growth:.1f} MB over {total - warmup} episodes after warm-up: {samples}"


# ------------------------------------------------------------------------------------------------ SIGINT

EPISODES = 48
"""4 drivers × 6 events × 2 conditions: enough episodes that a loaded machine still interrupts mid-study."""
STUDY = ["study", "corrective", "--drivers", "4", "--events", "6", "--set", "duration=6.0",
         "--set", "driver.overtake_time=[2.0,3.0]", "--no-progress"]


def _run_study(out: Path, workers: int) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sharedenv.cli", *STUDY, "--workers", str(workers),
                           "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=600)


def _check_every_file_loads(out: Path) -> int:
    """Every file in ``out`` is complete and valid, and no temporary file is left (not even right after a
    Ctrl-C: sharedenv.files.write_atomic removes its own); return the number of finished episode records."""
    leftovers = [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers, f"partial files left behind: {leftovers}"
    records = 0
    for path in out.rglob("*"):
        if path.suffix == ".json":
            doc = json.loads(path.read_text(encoding="utf-8"))
            if path.parent.parent.name == "episodes":
                records += 1
                assert EpisodeLog.load(path.with_suffix(".npz")).digest() == doc["log_digest"], path
        elif path.suffix == ".npz":
            EpisodeLog.load(path)
        elif path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000, path
        elif path.suffix in (".md", ".csv"):
            assert path.read_text(encoding="utf-8").strip(), path
    return records


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    out = tmp_path_factory.mktemp("study") / "ref"
    p = _run_study(out, 2)
    assert p.returncode == 0, p.stderr
    assert f"{EPISODES} episodes run, 0 resumed" in p.stdout
    return (out / "kpis.json").read_bytes()


def _default_sigint() -> None:
    """In the study's process before it starts: Ctrl-C at its default, unblocked, whatever this test process
    passes on (an ignored or blocked SIGINT is inherited through fork and exec; once, in a full-suite run, the
    interrupted study ran to its end)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize(("workers", "after"), [(1, 4), (2, 6)])
def test_study_interrupted_by_sigint_leaves_valid_files_and_resumes(tmp_path: Path, workers: int, after: int,
                                                                    uninterrupted: bytes) -> None:
    out = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, "-m", "sharedenv.cli", *STUDY, "--workers", str(workers),
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO, start_new_session=True, preexec_fn=_default_sigint)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(out.glob("episodes/*/*.json"))) >= after:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the study finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)           # Ctrl-C: the whole process group (workers included)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err, err
    if workers == 1:      # (spawned workers print their own KeyboardInterrupt tracebacks: reported)
        assert "Traceback" not in err, err
    done = _check_every_file_loads(out)
    assert after <= done < EPISODES
    assert not (out / "kpis.json").exists()

    p = _run_study(out, workers)                  # rerun: resumes, completes, same result
    assert p.returncode == 0, p.stderr
    assert f"{EPISODES - done} episodes run, {done} resumed" in p.stdout
    assert _check_every_file_loads(out) == EPISODES
    assert (out / "kpis.json").read_bytes() == uninterrupted


SWEEP = ["sweep", "scenarios/sweeps/authority.toml", "--workers", "2", "--no-progress"]
"""The example sweep: 7 rows of 8 episodes, run concurrently on one pool."""


@pytest.mark.slow
def test_a_sweep_interrupted_by_sigint_stops_at_once_and_resumes(tmp_path: Path) -> None:
    """Ctrl-C to a sweep whose rows run concurrently: the command stops (the rows stop at their next result or
    before their first batch, instead of being waited for), leaves valid files, and a rerun completes with the
    uninterrupted bytes."""
    ref = subprocess.run([sys.executable, "-m", "sharedenv.cli", *SWEEP, "--out", str(tmp_path / "ref")],
                         capture_output=True, text=True, cwd=REPO, timeout=600)
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "sharedenv.cli", *SWEEP, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            start_new_session=True, preexec_fn=_default_sigint)
    time.sleep(3.0)       # the rows start together and are still preparing or running (the sweep takes ≈ 10 s)
    assert proc.poll() is None, "the sweep finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err, err
    done = _check_every_file_loads(out)
    assert done < 56 and not (out / "sweep.json").exists()      # it stopped: the rows did not all run to the end
    again = subprocess.run([sys.executable, "-m", "sharedenv.cli", *SWEEP, "--out", str(out)], capture_output=True,
                           text=True, cwd=REPO, timeout=600)
    assert again.returncode == 0, again.stderr
    assert (out / "sweep.json").read_bytes() == (tmp_path / "ref" / "sweep.json").read_bytes()

