"""Reference episodes: fixed-seed runs whose episode-log digests are stored and checked in CI.

Seven short episodes (corrective with the fuzzy arbitration and manual, evasive with the rules and manual,
one in torque mode), each driven by a scripted driver of the default population from a fixed seed
(the study's episode loop, :func:`sharedenv.study.run.run_episode`). Their :meth:`EpisodeLog.digest` values (SHA-256
over every reproducible log column and the meta, see ``sharedenv.episode_log``) are stored in
``tests/data/reference_episodes.json``; ``tests/test_reliability_reproducibility.py`` recomputes and compares
them, so any change of behaviour — physics, NMPC numerics, arbitration, traffic, drivers, logging — is caught.

Usage (from a source checkout; the command lives in :mod:`sharedenv.cli.reference`)::

    sharedenv reference            # recompute and compare; exit 1 and name the changed episodes
    sharedenv reference --update   # rewrite the stored digests (behaviour changed on purpose)
    sharedenv reference --print    # print the digests as JSON (used by the cross-process test)

Digests are bit-identical for the same NMPC backend ("compiled", the default when gcc or the cache is
available, or "casadi"; they agree to ~1e-14 but not bit for bit): the file records the backend and a check on
the other backend reports "not comparable". When behaviour changes on purpose, update the digests *and* bump
``sharedenv.config.ENV_VERSION`` (the registered ids follow it) so that old results are not mixed with
new ones.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sharedenv.config import ENV_IDS, ENV_VERSION

__all__ = ["REFERENCE_EPISODES", "ReferenceEpisode", "UPDATE_HINT", "run_reference", "compute_digests",
           "load_reference", "compare"]

_FORMAT = 1


@dataclasses.dataclass(frozen=True)
class ReferenceEpisode:
    """One reference run: env id, arbitration, action mode, scenario overrides, driver (by name) and seed."""

    name: str
    env_id: str
    arbitration: str
    action_mode: str
    scenario: dict[str, Any]
    driver: str
    seed: int


# the drivers' overtake cue comes early and oncoming cars meet the ego soon after (or later: _LATE) in fog, so
# the short corrective runs exercise overtake attempts and the automation's corrections; the motorcycle invades
# early in the evasive ones. Names say what is run, not the outcome (which may change with the model).
_CORRECTIVE = {"duration": 15.0, "driver": {"overtake_time": [2.0, 3.0], "visibility": [80.0, 100.0]},
               "oncoming": {"first_meet": [6.0, 9.0]}}
_LATE = {**_CORRECTIVE, "oncoming": {"first_meet": [9.0, 12.0]}}
_EVASIVE = {"duration": 8.0, "motorcycle": {"invasion_time": [1.5, 2.5]}}
_C, _E = ENV_IDS["corrective"], ENV_IDS["evasive"]

REFERENCE_EPISODES: tuple[ReferenceEpisode, ...] = (
    ReferenceEpisode("corrective-fuzzy-D5", _C, "fuzzy", "angle", _CORRECTIVE, "D5", 102),
    ReferenceEpisode("corrective-fuzzy-D1", _C, "fuzzy", "angle", _CORRECTIVE, "D1", 101),
    ReferenceEpisode("corrective-manual-D1", _C, "manual", "angle", _CORRECTIVE, "D1", 101),
    ReferenceEpisode("corrective-fuzzy-torque-D5", _C, "fuzzy", "torque", _CORRECTIVE, "D5", 102),
    ReferenceEpisode("corrective-fuzzy-late-D1", _C, "fuzzy", "angle", _LATE, "D1", 101),
    ReferenceEpisode("corrective-fuzzy-pedal-D3", _C, "fuzzy", "angle+pedal", _CORRECTIVE, "D3", 103),
    ReferenceEpisode("evasive-rules-D2", _E, "rules", "angle", _EVASIVE, "D2", 201),
    ReferenceEpisode("evasive-manual-D2", _E, "manual", "angle", _EVASIVE, "D2", 201),
)
"""The reference runs (short: about 2,000 env steps in total, a few seconds)."""


def run_reference(ref: ReferenceEpisode) -> tuple[Any, str]:
    """Run one reference episode in a fresh env; return its :class:`~sharedenv.episode_log.EpisodeLog` and the
    NMPC backend used ("compiled" or "casadi": they agree to ~1e-14, so digests are per backend)."""
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)
    from sharedenv.drivers.population import scripted_population
    from sharedenv.study.run import run_episode

    drivers = {d.name: d for d in scripted_population("default")}
    env = gym.make(ref.env_id, arbitration=ref.arbitration, action_mode=ref.action_mode, scenario=ref.scenario)
    try:
        log = run_episode(env, drivers[ref.driver], ref.seed)
        base: Any = env.unwrapped
        return log, str(base.nmpc.backend)
    finally:
        env.close()


def _summary(log: Any) -> dict[str, Any]:
    """A few numbers stored beside each digest, to see at a glance *what* changed."""
    return {"steps": len(log), "s_end": round(float(log["s"][-1]), 3),
            "e_y_max": round(float(log["e_y"].max()), 4), "e_y_min": round(float(log["e_y"].min()), 4),
            "authority_max": round(float(log["authority"].max()), 4),
            "nmpc_failures": int((log["nmpc_status"] > 0).sum()), "crashed": bool(log["crashed"].any())}


def compute_digests(refs: Sequence[ReferenceEpisode] = REFERENCE_EPISODES) -> dict[str, Any]:
    """The reference document: env version and, per episode, its definition, digest and summary."""
    episodes = {}
    backends = set()
    for ref in refs:
        log, backend = run_reference(ref)
        backends.add(backend)
        episodes[ref.name] = {"definition": dataclasses.asdict(ref), "digest": log.digest(), **_summary(log)}
    return {"format": _FORMAT, "env_version": ENV_VERSION, "nmpc_backend": "+".join(sorted(backends)),
            "episodes": episodes}


def load_reference(path: str | Path) -> dict[str, Any]:
    """The stored reference document (ValueError naming the file if missing or malformed)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the reference digests ({exc}); regenerate with "
                         "`sharedenv reference --update`") from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT or not isinstance(doc.get("episodes"), dict):
        raise ValueError(f"{path}: not a reference-digest file of format {_FORMAT}")
    return doc


def compare(stored: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """Human-readable differences between two reference documents (empty: identical behaviour)."""
    problems = []
    if stored.get("nmpc_backend") != current["nmpc_backend"]:
        return [f"nmpc_backend: stored {stored.get('nmpc_backend')!r}, here {current['nmpc_backend']!r}: digests "
                "are bit-identical only for the same NMPC backend (the two agree to ~1e-14); not comparable"]
    if stored.get("env_version") != current["env_version"]:
        problems.append(f"env_version: stored {stored.get('env_version')!r}, code {current['env_version']!r} "
                        "(update the digests after bumping ENV_VERSION)")
    for name, cur in current["episodes"].items():
        old = stored["episodes"].get(name)
        if old is None:
            problems.append(f"{name}: no stored digest")
        elif old.get("definition") != cur["definition"]:
            problems.append(f"{name}: the stored definition differs from REFERENCE_EPISODES")
        elif old.get("digest") != cur["digest"]:
            diff = {k: (old.get(k), v) for k, v in cur.items() if k not in ("definition", "digest")
                    and old.get(k) != v}
            problems.append(f"{name}: digest changed; summary (stored, now): {diff or 'same summary'}")
    for name in sorted(set(stored["episodes"]) - set(current["episodes"])):
        problems.append(f"{name}: stored but no longer a reference episode")
    return problems


UPDATE_HINT = ("If the change of behaviour is intended: bump sharedenv.config.ENV_VERSION (the registered env ids "
               "follow it) and run `sharedenv reference --update`, then commit "
               "tests/data/reference_episodes.json. Otherwise find the change that altered the episodes.")
