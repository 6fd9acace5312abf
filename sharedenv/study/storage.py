"""Per-episode files of a study: written atomically, validated on load (so an interrupted study resumes).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sharedenv.episode_log import EpisodeLog, LogFormatError
from sharedenv.files import check_output_path, load_json, write_atomic
from sharedenv.kpi import EpisodeKpis, KpiConfig, episode_kpis
from sharedenv.study.jobs import _FORMAT, EpisodeResult, Job, StudyConfigError
from sharedenv.validation import ConfigError

STUDY_MARKER = ".sharedenv-study"
"""The file that marks a folder as a study's output folder (written by the study, checked before writing)."""


def claim_study_folder(out: Path) -> None:
    """Make ``out`` a study folder, refusing one that holds somebody else's files.

    ``out`` may be missing (created), empty, or a folder a study wrote before (it holds :data:`STUDY_MARKER`,
    or ``study.json`` for folders written before the marker existed); anything else — a file, a folder with
    other content, a folder that cannot be written — raises :class:`StudyConfigError` for ``out``, before
    anything is simulated or written.
    """
    if out.exists() and not out.is_dir():
        raise StudyConfigError("out", f"{out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not ((out / STUDY_MARKER).is_file() or (out / "study.json").is_file()):
        raise StudyConfigError("out", f"{out} holds files that no study wrote (no {STUDY_MARKER}); a study "
                                      "writes only into a new, an empty or its own folder")
    try:
        check_output_path(out / STUDY_MARKER, "study folder")
        write_atomic(out / STUDY_MARKER, "written by sharedenv study: this folder's files may be replaced\n")
    except (ConfigError, OSError) as exc:
        raise StudyConfigError("out", str(exc)) from None


def _store(result: EpisodeResult, root: Path, fingerprint: str) -> None:
    """Write the episode log, then its JSON record (the record's presence marks the episode finished)."""
    job = result.job
    npz = root / f"{job.stem}.npz"
    result.log.save(npz)
    record = {"format": _FORMAT, "fingerprint": fingerprint, "condition": job.condition,
              "arbitration": job.arbitration, "driver": job.driver.name, "driver_index": job.driver_index,
              "event": job.event, "seed": job.seed, "exposure": job.exposure, "log_digest": result.log.digest(),
              "kpis": result.kpis.as_dict(), "wall_time_s": result.wall_time}
    text = json.dumps(record, sort_keys=True, indent=1, allow_nan=False) + "\n"
    write_atomic(root / f"{job.stem}.json", text)


def _load(job: Job, root: Path, fingerprint: str, use_case: str,
          config: KpiConfig = KpiConfig()) -> tuple[EpisodeLog, EpisodeKpis, float] | None:
    """A stored episode if its files exist and validate (fingerprint, log digest); else None. The KPIs are
    recomputed from the log, so a change of the KPI definitions never re-simulates an episode. A record that is
    unreadable or of the wrong shape is reported on stderr and the episode is re-run."""
    js, npz = root / f"{job.stem}.json", root / f"{job.stem}.npz"
    if not js.is_file():
        return None
    try:
        record = load_json(js)
        if not isinstance(record, dict):
            raise ValueError(f"{js}: expected a JSON object, got a JSON {type(record).__name__}")
        if record.get("format") != _FORMAT or record.get("fingerprint") != fingerprint:
            return None
        log = EpisodeLog.load(npz)
        if log.digest() != record["log_digest"]:
            raise LogFormatError(f"{npz}: digest differs from {js.name}")
        kpis = episode_kpis(log, use_case, config)
        return log, kpis, float(record["wall_time_s"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"study: recomputing {job.stem} ({type(exc).__name__}: {exc})", file=sys.stderr)
        return None
