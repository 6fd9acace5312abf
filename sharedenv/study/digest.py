"""What determines a stored episode: the digest of the simulating code and the job fingerprint.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
from pathlib import Path

from sharedenv.drivers.population import spec_identity
from sharedenv.study.jobs import _FORMAT, Job, _canonical
from sharedenv.world.scenario import ScenarioConfig

__all__ = ["code_digest", "simulation_sources"]

_SIMULATION_ROOTS = ("sharedenv", "sharedenv.envs.shared_control", "sharedenv.drivers", "sharedenv.drivers.scripted",
                     "sharedenv.drivers.surrogate")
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
    root = Path(__file__).resolve().parents[1]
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
    """Hash of everything that determines an episode (a stored episode is reused only if it matches): the
    driver's prior exposure included, so switching ``StudyConfig.repeated_exposure`` recomputes every episode
    it changes (k ≥ 1; the first episodes, exposure 0 either way, are the same episodes and are reused)."""
    from sharedenv.envs.shared_control import ENV_VERSION

    ident = {"format": _FORMAT, "env": ENV_VERSION, "code": code, "use_case": use_case,
             "action_mode": action_mode, "scenario": dataclasses.asdict(scenario),
             "arbitration": job.arbitration, "driver": spec_identity(job.driver), "seed": job.seed,
             "exposure": job.exposure}
    name, _, arg = job.arbitration.partition(":")
    if name.strip().lower() == "learned":      # the trained weights determine the episode too
        from sharedenv.control.learned_io import learned_digest

        ident["weights"] = learned_digest(arg.strip())
    return hashlib.sha256(_canonical(ident).encode()).hexdigest()
