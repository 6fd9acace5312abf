"""The paper's protocol with people: a protocol file, counterbalanced orders, one session folder, resume.

Marcano et al. ran 8 participants through two conditions per use case, with practice before, several critical
events per condition and the Van der Laan and ad-hoc questionnaires after each condition (Sec. VI). A
:class:`Protocol` (TOML, ``sharedenv experiment PROTOCOL.toml``) says which conditions, how they are ordered
across participants, how many practice drives and events, how long the breaks are and what the on-screen
instructions say. This module is the logic only (no pygame): :func:`plan` lists a participant's steps and
:func:`run_participant` walks them through an injected user interface (``ExperimentUI``: the pygame one is in
``sharedenv/cli/experiment.py``, tests use a scripted one).

Counterbalancing (``counterbalance``):

- ``"latin"``: a balanced Latin square (Williams 1949, Aust. J. Sci. Res. A 2:149-168): for n conditions, row r
  is ``r, r+1, r−1, r+2, r−2, …`` (mod n); with an even n every condition follows every other exactly once
  across n participants, with an odd n the rows are followed by their reversals (2n rows). Participant i
  drives row ``i mod rows``; with two conditions that is AB, BA, AB, BA, …
- ``"abba"``: each participant drives A B B A (half of the events of each condition per block; ``events``
  must be even), every second participant B A A B: order effects that are linear in time cancel within a
  participant (Box, Hunter & Hunter 2005, Statistics for Experimenters, Sec. 3.1). Two conditions only.
- ``"fixed"``: everyone in the listed order (pilots only: order and condition are confounded).

Common random numbers as in the simulated studies: event k of participant i has the env seed
``event_seed(seed, i, k)`` (:func:`sharedenv.study.jobs.event_seed`) in every condition, so the conditions
see the same traffic, timing and fog; practice drives use event indices from :data:`PRACTICE_EVENT_BASE` on.

Session folder (``out``)::

    protocol.toml                  copy of the protocol (a resumed session must use the same one)
    participants.json              anonymised id -> enrolment index, condition order, created (UTC)
    questionnaire.csv              the responses CSV of sharedenv.study.questionnaire (one row per
                                   participant × condition)
    recordings/<id>/<cond>_e<k>.npz  session logs + .episode.npz (the recorded-sessions folder of a study)
    practice/<id>/practice_e<k>.npz  practice drives (kept, never scored)
    interrupted/<id>/<stem>_<n>.npz  drives stopped before their end (kept, never scored; the drive is redone)
    progress/<id>.json             finished steps (instructions, breaks), the per-drive frame timing
    report/                        ``sharedenv experiment PROTOCOL.toml --report``

Participant ids are ``P01``, ``P02``, … in enrolment order: no name or other personal datum is asked or stored
(the experimenter keeps any link to a person outside the session folder). A step counts as done only once its
output is on disk (drives: the recording, questionnaires: the CSV row, both written atomically), so an
interrupted session resumes at the first missing step and loses nothing that was finished.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from typing import Protocol as _Protocol

from sharedenv.config import ACTION_MODES, ConfigError, from_mapping
from sharedenv.files import load_toml, write_atomic
from sharedenv.kpi import USE_CASES
from sharedenv.study.jobs import arbitration_for, event_seed
from sharedenv.study.questionnaire import ADHOC_ITEMS, VDL_ITEMS, Response, append_response, read_responses
from sharedenv.validation import check_fields, one_of, ranged

__all__ = ["COUNTERBALANCING", "PRACTICE_EVENT_BASE", "Instructions", "Protocol", "Step", "Session",
           "ExperimentUI", "load_protocol", "balanced_latin_square", "condition_blocks", "plan",
           "run_participant", "make_env", "drive", "experiment_report"]

COUNTERBALANCING = ("latin", "abba", "fixed")
PRACTICE_EVENT_BASE = 1_000_000
"""Event index of the first practice drive (event seeds of practice drives never equal a scored one's)."""


@dataclasses.dataclass(frozen=True)
class Instructions:
    """On-screen texts; ``{label}`` is replaced by the condition's participant-facing label, ``{events}`` by
    the number of drives of the block, ``{break_s}`` by the break length [s]."""

    welcome: str = ("Welcome. You will drive on a two-lane rural road with a driver-assistance system that "
                    "acts on the steering wheel. Steer with the wheel (or the arrow keys). "
                    "Drive as you normally would.")
    practice: str = "Practice drives: get used to the car and the steering. These drives are not scored."
    condition: str = "System {label}: {events} drives. Drive as you normally would."
    questionnaire: str = "Please rate system {label}: one line per item, choose a box and confirm."
    rest: str = "Break: please rest for {break_s:.0f} s. Continue when you are ready."
    end: str = "Thank you. The session is complete."


@dataclasses.dataclass(frozen=True)
class Protocol:
    """One experiment protocol (a TOML file; field names are the TOML keys)."""

    use_case: str = one_of("corrective", USE_CASES)
    """"corrective" or "evasive"."""
    conditions: tuple[str, ...] = ("baseline", "shared")
    """Condition names: ``baseline`` / ``shared`` (the paper's pair) or arbitration variants (manual,
    fixed:<λ>, fuzzy, rules)."""
    labels: tuple[str, ...] = ()
    """Participant-facing names of the conditions, in the order of ``conditions`` (default "A", "B", …:
    participants are not told which system is which)."""
    counterbalance: str = one_of("latin", COUNTERBALANCING)
    """Order across participants (module docstring)."""
    events: int = 4
    """Scored drives (episodes) per condition and participant [-]."""
    practice: int = 2
    """Practice drives before the first condition [-] (0: none)."""
    practice_condition: str = "manual"
    """Condition (arbitration) of the practice drives."""
    break_s: float = ranged(60.0, 0.0, 3600.0)
    """Minimum break between two condition blocks [s] (0: none)."""
    questionnaire: bool = True
    """Ask the Van der Laan and the ad-hoc items after each condition."""
    scenario: str | None = None
    """Scenario name or TOML path (None: the use case's)."""
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Nested scenario overrides (as ``sharedenv study --set``)."""
    action_mode: str = one_of("angle", ACTION_MODES)
    """Env action mode of the participant's input device."""
    seed: int = 0
    """Protocol seed: the event seeds derive from it, the enrolment index and the event index."""
    max_steps: int | None = None
    """Cut every drive after this many steps (None: the scenario's duration)."""
    instructions: Instructions = Instructions()

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if len(self.conditions) < 1 or len(set(self.conditions)) != len(self.conditions):
            raise ConfigError(f"Protocol.conditions = {list(self.conditions)!r}; expected unique names")
        from sharedenv.control.arbitration import make_arbitration

        for name, cond in [("conditions", c) for c in self.conditions] + [("practice_condition",
                                                                            self.practice_condition)]:
            try:
                make_arbitration(arbitration_for(cond, self.use_case), self.use_case)
            except (ValueError, TypeError) as exc:
                raise ConfigError(f"Protocol.{name}: {cond!r}: {exc}; allowed baseline, shared or an "
                                  "arbitration variant (manual, fixed:<λ>, fuzzy, rules)") from None
        labels = tuple(self.labels) or tuple(chr(ord("A") + i) for i in range(len(self.conditions)))
        if len(labels) != len(self.conditions) or len(set(labels)) != len(labels):
            raise ConfigError(f"Protocol.labels = {list(self.labels)!r}; expected {len(self.conditions)} unique "
                              "labels, one per condition")
        object.__setattr__(self, "labels", labels)
        for name, low in (("events", 1), ("practice", 0), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ConfigError(f"Protocol.{name} = {v!r}; allowed an integer ≥ {low}")
        if self.max_steps is not None and (not isinstance(self.max_steps, int) or self.max_steps < 1):
            raise ConfigError(f"Protocol.max_steps = {self.max_steps!r}; allowed an integer ≥ 1 or absent")
        if self.counterbalance == "abba":
            if len(self.conditions) != 2:
                raise ConfigError(f"Protocol.counterbalance = 'abba' needs exactly 2 conditions; got "
                                  f"{list(self.conditions)}")
            if self.events % 2:
                raise ConfigError(f"Protocol.events = {self.events}; 'abba' splits each condition in two "
                                  "halves: allowed an even number")

    def label(self, condition: str) -> str:
        return self.labels[self.conditions.index(condition)] if condition in self.conditions else "practice"


def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol TOML; errors name the file and the key (ConfigError)."""
    path = Path(path)
    data = load_toml(path)          # the one safe reader: bounded, UTF-8 (BOM allowed), errors name the file
    protocol = from_mapping(Protocol, data, where=str(path))
    try:
        from sharedenv.world.scenario import load_scenario

        sc = load_scenario(protocol.scenario or protocol.use_case, overrides=protocol.overrides or None)
    except ConfigError as exc:
        raise ConfigError(f"{path}: scenario: {exc}") from None
    if sc.use_case != protocol.use_case:
        raise ConfigError(f"{path}: scenario {sc.name!r} is a {sc.use_case!r} scenario; use_case = "
                          f"{protocol.use_case!r}")
    return protocol


# ------------------------------------------------------------------------------------------------ order

def balanced_latin_square(n: int) -> list[list[int]]:
    """Williams' balanced Latin square of n conditions: n rows (even n) or 2n rows (odd n, reversals added)."""
    if n < 1:
        raise ValueError(f"n = {n}; allowed ≥ 1")
    first = [0]
    for j in range(1, n):
        first.append((j + 1) // 2 if j % 2 else n - j // 2)
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2:
        rows += [list(reversed(row)) for row in rows]
    return rows


def condition_blocks(protocol: Protocol, participant_index: int) -> list[tuple[str, range]]:
    """The condition blocks of a participant: (condition, event indices) in driving order."""
    conds, n = protocol.conditions, protocol.events
    if protocol.counterbalance == "fixed":
        return [(c, range(n)) for c in conds]
    if protocol.counterbalance == "abba":
        a, b = conds if participant_index % 2 == 0 else conds[::-1]
        h = n // 2
        return [(a, range(h)), (b, range(h)), (b, range(h, n)), (a, range(h, n))]
    rows = balanced_latin_square(len(conds))
    return [(conds[k], range(n)) for k in rows[participant_index % len(rows)]]


@dataclasses.dataclass(frozen=True)
class Step:
    """One step of a participant's session."""

    key: str
    """Unique within the session, e.g. ``drive:shared:e003``."""
    kind: str
    """"instructions", "practice", "drive", "questionnaire" or "break"."""
    text: str = ""
    condition: str = ""
    label: str = ""
    event: int = -1
    seed: int = -1
    duration: float = 0.0
    """Minimum duration of a break [s]."""

    @property
    def stem(self) -> str:
        """File stem of a drive: ``<condition>_e<k>`` (practice: ``practice_e<k>``)."""
        name = "practice" if self.kind == "practice" else self.condition.replace(":", "_")
        return f"{name}_e{self.event:03d}"


def plan(protocol: Protocol, participant_index: int) -> list[Step]:
    """All steps of participant ``participant_index`` (0-based enrolment order)."""
    ins = protocol.instructions
    steps = [Step("instructions:welcome", "instructions", ins.welcome)]
    if protocol.practice:
        steps.append(Step("instructions:practice", "instructions", ins.practice))
        steps += [Step(f"practice:e{k:03d}", "practice", condition=protocol.practice_condition, label="practice",
                       event=k, seed=event_seed(protocol.seed, participant_index, PRACTICE_EVENT_BASE + k))
                  for k in range(protocol.practice)]
    blocks = condition_blocks(protocol, participant_index)
    last_block = {c: i for i, (c, _) in enumerate(blocks)}
    for i, (cond, events) in enumerate(blocks):
        label = protocol.label(cond)
        steps.append(Step(f"instructions:block{i}", "instructions",
                          ins.condition.format(label=label, events=len(events)), cond, label))
        steps += [Step(f"drive:{cond}:e{k:03d}", "drive", condition=cond, label=label, event=k,
                       seed=event_seed(protocol.seed, participant_index, k)) for k in events]
        if protocol.questionnaire and last_block[cond] == i:
            steps.append(Step(f"questionnaire:{cond}", "questionnaire", ins.questionnaire.format(label=label),
                              cond, label))
        if i < len(blocks) - 1 and protocol.break_s > 0:
            steps.append(Step(f"break:{i}", "break", ins.rest.format(break_s=protocol.break_s),
                              duration=protocol.break_s))
    steps.append(Step("instructions:end", "instructions", ins.end))
    return steps


# ------------------------------------------------------------------------------------------------ session

class ExperimentUI(_Protocol):
    """What :func:`run_participant` needs from a user interface; each call returns None when the session is
    to stop (the experimenter pressed ESC, the window was closed)."""

    def show(self, step: Step) -> bool | None:
        """Instructions / break screen; a break lasts at least ``step.duration`` seconds."""

    def drive(self, step: Step, protocol: Protocol, participant: str) -> Any:
        """One drive: a :class:`sharedenv.drivers.human.SessionLog` with its episode log attached, with
        ``meta["completed"]`` False when the drive was stopped before its end."""

    def questionnaire(self, step: Step) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
        """The Van der Laan boxes (9 integers 1-5) and the ad-hoc answers (4 integers 1-9)."""


class Session:
    """A session folder (module docstring): enrolment, the done-ness of steps, the outputs."""

    def __init__(self, out: str | Path, protocol: Protocol, protocol_text: str | None = None) -> None:
        self.root = Path(out)
        self.protocol = protocol
        stored = self.root / "protocol.toml"
        if stored.is_file():
            if protocol_text is not None and stored.read_text(encoding="utf-8") != protocol_text:
                raise ConfigError(f"{stored}: this session folder was started with another protocol; use a new "
                                  "--out folder (or the original protocol file)")
        elif protocol_text is not None:
            write_atomic(stored, protocol_text)

    # -- participants
    @property
    def participants_path(self) -> Path:
        return self.root / "participants.json"

    def participants(self) -> dict[str, dict[str, Any]]:
        if not self.participants_path.is_file():
            return {}
        return dict(json.loads(self.participants_path.read_text(encoding="utf-8")))

    def enrol(self) -> str:
        """A new anonymised participant id (P01, P02, …) with the next enrolment index."""
        known = self.participants()
        index = len(known)
        pid = f"P{index + 1:02d}"
        order = [c for c, _ in condition_blocks(self.protocol, index)]
        known[pid] = {"index": index, "order": order,
                      "created": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}
        write_atomic(self.participants_path, json.dumps(known, indent=2, sort_keys=True) + "\n")
        return pid

    def index(self, participant: str) -> int:
        known = self.participants()
        if participant not in known:
            raise ConfigError(f"participant {participant!r} is not enrolled in {self.root} "
                              f"(enrolled: {sorted(known)})")
        return int(known[participant]["index"])

    # -- outputs
    @property
    def questionnaire_path(self) -> Path:
        return self.root / "questionnaire.csv"

    @property
    def recordings(self) -> Path:
        """The recorded-sessions folder (``<id>/*.episode.npz``) a study scores."""
        return self.root / "recordings"

    def drive_path(self, participant: str, step: Step) -> Path:
        folder = "practice" if step.kind == "practice" else "recordings"
        return self.root / folder / participant / f"{step.stem}.npz"

    def _progress_path(self, participant: str) -> Path:
        return self.root / "progress" / f"{participant}.json"

    def progress(self, participant: str) -> dict[str, Any]:
        path = self._progress_path(participant)
        if not path.is_file():
            return {"done": [], "drives": {}, "interruptions": 0}
        return dict(json.loads(path.read_text(encoding="utf-8")))

    def _save_progress(self, participant: str, progress: Mapping[str, Any]) -> None:
        write_atomic(self._progress_path(participant), json.dumps(progress, indent=2, sort_keys=True) + "\n")

    def answered(self, participant: str, condition: str) -> bool:
        if not self.questionnaire_path.is_file():
            return False
        return any(r.participant == participant and r.condition == condition
                   for r in read_responses(self.questionnaire_path))

    def is_done(self, participant: str, step: Step) -> bool:
        """Drives: the recording and its episode log exist; questionnaires: the CSV row exists; others: in
        the progress file."""
        if step.kind in ("drive", "practice"):
            path = self.drive_path(participant, step)
            return path.is_file() and path.with_name(path.stem + ".episode.npz").is_file()
        if step.kind == "questionnaire":
            return self.answered(participant, step.condition)
        return step.key in self.progress(participant)["done"]

    def mark_done(self, participant: str, step: Step, extra: Mapping[str, Any] | None = None) -> None:
        progress = self.progress(participant)
        if step.key not in progress["done"]:
            progress["done"].append(step.key)
        if extra:
            progress["drives"][step.key] = dict(extra)
        self._save_progress(participant, progress)

    def keep_interrupted(self, participant: str, step: Step, log: Any) -> Path | None:
        """Save a drive stopped before its end under interrupted/ (never scored); None if it has no step."""
        progress = self.progress(participant)
        progress["interruptions"] = int(progress.get("interruptions", 0)) + 1
        self._save_progress(participant, progress)
        if not len(log):
            return None
        folder = self.root / "interrupted" / participant
        n = len(list(folder.glob(f"{step.stem}_*.npz"))) if folder.is_dir() else 0
        return Path(log.save(folder / f"{step.stem}_{n}.npz"))


def run_participant(session: Session, participant: str, ui: ExperimentUI) -> bool:
    """Walk the participant's plan from the first step not yet done; True when the session is complete.

    A drive whose log says ``meta["completed"] is False`` (stopped early) is kept under interrupted/ and the
    session stops there: the next run repeats that drive from its start, with the same seed.
    """
    protocol = session.protocol
    index = session.index(participant)
    for step in plan(protocol, index):
        if session.is_done(participant, step):
            continue
        if step.kind in ("instructions", "break"):
            if not ui.show(step):
                return False
            session.mark_done(participant, step)
        elif step.kind in ("drive", "practice"):
            log = ui.drive(step, protocol, participant)
            if log is None:
                return False
            meta = {"participant": participant, "condition": step.condition, "label": step.label,
                    "arbitration": arbitration_for(step.condition, protocol.use_case), "event": step.event,
                    "seed": step.seed, "use_case": protocol.use_case, "practice": step.kind == "practice"}
            log.meta.update(meta)
            if log.episode is not None:
                log.episode.meta.update(meta)
            if not log.meta.get("completed", True) or log.episode is None:
                session.keep_interrupted(participant, step, log)
                return False
            log.save(session.drive_path(participant, step))
            session.mark_done(participant, step, {"frame_timing": log.meta.get("frame_timing"),
                                                  "steps": len(log)})
        elif step.kind == "questionnaire":
            answers = ui.questionnaire(step)
            if answers is None:
                return False
            vdl, adhoc = (tuple(int(v) for v in a) for a in answers)
            if len(vdl) != VDL_ITEMS or len(adhoc) != len(ADHOC_ITEMS):
                raise ValueError(f"questionnaire answers {answers!r}; expected {VDL_ITEMS} + {len(ADHOC_ITEMS)}")
            append_response(session.questionnaire_path, Response(participant, step.condition, vdl, adhoc))
            session.mark_done(participant, step)
    return True


def make_env(protocol: Protocol, step: Step) -> Any:
    """The env of a drive: the protocol's use case, scenario (with overrides) and action mode, the step's
    condition as the arbitration."""
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)
    from sharedenv.config import ENV_IDS

    scenario: Any = protocol.scenario or protocol.use_case
    if protocol.overrides:
        from sharedenv.world.scenario import load_scenario

        scenario = load_scenario(scenario, overrides=protocol.overrides)
    return gym.make(ENV_IDS[protocol.use_case], arbitration=arbitration_for(step.condition, protocol.use_case),
                    action_mode=protocol.action_mode, scenario=scenario)


def drive(protocol: Protocol, step: Step, driver: Any, view: Any = None, pacer: Any = None,
          feedback: Any = None) -> Any:
    """One drive of ``step`` with a (human) driver: :func:`sharedenv.drivers.human.run_session` on
    :func:`make_env` with the step's seed; returns the session log (episode log attached)."""
    from sharedenv.drivers.human import SessionLog, run_session

    env = make_env(protocol, step)
    try:
        log = SessionLog({"env_id": env.spec.id if env.spec else None, "action_mode": protocol.action_mode})
        return run_session(env, driver, pacer, max_steps=protocol.max_steps, seed=step.seed, log=log, view=view,
                           feedback=feedback)
    finally:
        env.close()


def experiment_report(session: Session, out: str | Path | None = None, conditions: Sequence[str] | None = None
                      ) -> dict[str, Path]:
    """The study report of the session's recordings (:func:`sharedenv.study.run.run_study` on the
    recorded-sessions folder: kpis.json, events.csv, report.md, figures) plus the questionnaire scores and the
    acceptance plots (Figs. 13, 17: acceptance.png, adhoc.png, questionnaire.json) in the same folder."""
    from sharedenv.study.jobs import StudyConfig
    from sharedenv.study.questionnaire import format_table, write_questionnaire_report
    from sharedenv.study.run import run_study

    p = session.protocol
    if not any(session.recordings.glob("*/*.episode.npz")):
        raise ConfigError(f"{session.recordings}: no recorded drive yet; nothing to report")
    out = Path(out) if out is not None else session.root / "report"
    config = StudyConfig(use_case=p.use_case, drivers=str(session.recordings), conditions=tuple(conditions or
                         p.conditions), out=str(out), scenario=p.scenario, overrides=p.overrides,
                         action_mode=p.action_mode, workers=1)
    result = run_study(config, progress=False)
    paths = dict(result.paths)
    if session.questionnaire_path.is_file():
        written = write_questionnaire_report(read_responses(session.questionnaire_path), out,
                                             [c for c in config.conditions][:2])
        paths.update(written["paths"])
        figures = "".join(f"\n![{k}]({v.name})\n" for k, v in written["paths"].items() if v.suffix == ".png")
        section = ("\n## Questionnaires (Van der Laan acceptance, ad-hoc items)\n\n```\n"
                   + format_table(written["scores"], written["tests"]) + "\n```\n" + figures)
        report = paths["report"]
        write_atomic(report, report.read_text(encoding="utf-8") + section)
    return paths
