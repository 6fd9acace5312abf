"""Shared fixtures of the test suite (the folders mirror the package: physics, control, world, envs, drivers,
study, reliability, contracts)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]
"""The source checkout."""

settings.register_profile("reproducible", derandomize=True, database=None)
"""The default: every run draws the same examples (a property test fails or passes the same way on every machine
and every run of the suite; `make test` and CI use it)."""
settings.register_profile("explore", derandomize=False)
"""``pytest --hypothesis-profile=explore``: new random examples each run, with hypothesis's example database."""
settings.load_profile("reproducible")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The source checkout (README, scenarios/, agents/, examples/)."""
    return REPO


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """Stored test data: reference digests and golden NMPC runs."""
    return REPO / "tests" / "data"


@pytest.fixture(scope="session")
def reference_file(data_dir: Path) -> Path:
    """The stored reference episode digests (``sharedenv reference`` checks and updates them)."""
    return data_dir / "reference_episodes.json"
