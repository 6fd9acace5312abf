"""The participant protocol: counterbalanced orders, the plan, resume after interruption, the report."""

import itertools
import json

import numpy as np
import pytest

from sharedenv.config import ConfigError
from sharedenv.drivers.base import BaseDriver
from sharedenv.study.experiment import (
    Protocol,
    Session,
    balanced_latin_square,
    condition_blocks,
    drive,
    experiment_report,
    load_protocol,
    plan,
    run_participant,
)
from sharedenv.study.questionnaire import read_responses


def test_balanced_latin_square_is_a_latin_square_with_balanced_carry_over() -> None:
    for n in (2, 3, 4, 5, 6):
        rows = balanced_latin_square(n)
        assert len(rows) == (n if n % 2 == 0 else 2 * n)
        for row in rows:
            assert sorted(row) == list(range(n))
        for pos in range(n):              # every condition equally often at every position
            col = [r[pos] for r in rows]
            assert all(col.count(c) == len(rows) // n for c in range(n))
        pairs = [p for r in rows for p in zip(r, r[1:], strict=False)]   # every ordered pair equally often
        expected = len(pairs) // (n * (n - 1)) if n > 1 else 0
        assert all(pairs.count(p) == expected for p in itertools.permutations(range(n), 2))


def test_four_participants_are_counterbalanced_as_specified() -> None:
    latin = Protocol(conditions=("baseline", "shared"), events=2, practice=0)
    orders = [[c for c, _ in condition_blocks(latin, i)] for i in range(4)]
    assert orders == [["baseline", "shared"], ["shared", "baseline"]] * 2
    abba = Protocol(conditions=("baseline", "shared"), counterbalance="abba", events=4, practice=0)
    blocks = [condition_blocks(abba, i) for i in range(4)]
    assert [[c for c, _ in b] for b in blocks] == [["baseline", "shared", "shared", "baseline"],
                                                    ["shared", "baseline", "baseline", "shared"]] * 2
    assert [list(r) for _, r in blocks[0]] == [[0, 1], [0, 1], [2, 3], [2, 3]]
    three = Protocol(conditions=("manual", "baseline", "shared"), events=1, practice=0)
    firsts = [condition_blocks(three, i)[0][0] for i in range(6)]
    assert sorted(firsts) == sorted(["manual", "baseline", "shared"] * 2)


def test_plan_has_practice_events_questionnaires_breaks_and_common_seeds() -> None:
    p = Protocol(conditions=("baseline", "shared"), events=3, practice=2, break_s=30.0)
    steps = plan(p, 1)
    kinds = [s.kind for s in steps]
    assert kinds == (["instructions", "instructions", "practice", "practice"]
                     + ["instructions"] + ["drive"] * 3 + ["questionnaire", "break"]
                     + ["instructions"] + ["drive"] * 3 + ["questionnaire", "instructions"])
    assert len({s.key for s in steps}) == len(steps)
    drives = [s for s in steps if s.kind == "drive"]
    assert [s.condition for s in drives] == ["shared"] * 3 + ["baseline"] * 3      # participant 1: BA
    seeds = {c: [s.seed for s in drives if s.condition == c] for c in p.conditions}
    assert seeds["baseline"] == seeds["shared"] and len(set(seeds["shared"])) == 3  # same events per condition
    practice = {s.seed for s in steps if s.kind == "practice"}
    assert not practice & set(seeds["shared"])
    assert plan(p, 3)[5].seed != drives[0].seed                                    # other participant, other events
    assert "System B" in steps[4].text and "30 s" in next(s.text for s in steps if s.kind == "break")


@pytest.mark.parametrize(("text", "field"), [
    ('events = 0', "events"),
    ('counterbalance = "random"', "counterbalance"),
    ('conditions = ["baseline", "nonsense"]', "conditions.*nonsense"),
    ('counterbalance = "abba"\nevents = 3', "events"),
    ('bogus = 1', "bogus"),
    ('[instructions]\nwelcom = "x"', "welcom"),
    ('use_case = "evasive"\nscenario = "corrective"', "scenario"),
    ('labels = ["A", "A"]', "labels"),
    ('break_s = -5.0', "break_s"),
])
def test_protocol_file_errors_name_file_and_field(tmp_path, text: str, field: str) -> None:
    path = tmp_path / "p.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError, match=rf"p\.toml.*{field}"):
        load_protocol(path)


def test_shipped_example_protocols_load() -> None:
    from pathlib import Path

    examples = sorted((Path(__file__).resolve().parents[2] / "examples").glob("protocol_*.toml"))
    assert examples
    for path in examples:
        load_protocol(path)


class _Straight(BaseDriver):
    """Holds the wheel straight (a stand-in for a person)."""

    def reset(self, seed=None):
        pass

    def act(self, obs, deterministic):
        return 0.0


class ScriptedUI:
    """Answers every screen; drives with a scripted driver; can stop the session at a given drive."""

    def __init__(self, stop_at_drive: int | None = None, answers=None) -> None:
        self.stop_at_drive = stop_at_drive
        self.drives: list[str] = []
        self.shown: list[str] = []
        self.answers = answers or (lambda step: ((1, 2, 4, 2, 1, 4, 2, 5, 3), (5, 6, 7, 8)))

    def show(self, step):
        self.shown.append(step.key)
        return True

    def drive(self, step, protocol, participant):
        self.drives.append(step.key)
        if self.stop_at_drive is not None and len(self.drives) == self.stop_at_drive:
            log = drive(protocol, step, _Straight(protocol.action_mode))
            log.meta["completed"] = False       # the experimenter pressed ESC mid-drive
            return log
        return drive(protocol, step, _Straight(protocol.action_mode))

    def questionnaire(self, step):
        return self.answers(step)


PROTOCOL = Protocol(conditions=("baseline", "shared"), events=2, practice=1, break_s=1.0, max_steps=25)


def test_an_interrupted_session_resumes_without_loss(tmp_path) -> None:
    session = Session(tmp_path / "s", PROTOCOL, protocol_text="x")
    pid = session.enrol()
    assert pid == "P01" and session.participants()["P01"]["order"] == ["baseline", "shared"]
    ui = ScriptedUI(stop_at_drive=4)           # practice, baseline e0, e1, then stop in shared e0
    assert run_participant(session, pid, ui) is False
    done_before = sorted(p.name for p in (session.recordings / pid).glob("*.npz"))
    assert done_before == ["baseline_e000.episode.npz", "baseline_e000.npz", "baseline_e001.episode.npz",
                           "baseline_e001.npz"]
    assert read_responses(session.questionnaire_path)[0].condition == "baseline"
    interrupted = sorted((tmp_path / "s" / "interrupted" / pid).glob("*.npz"))
    assert [p.name for p in interrupted] == ["shared_e000_0.episode.npz", "shared_e000_0.npz"]
    first_recording = (session.recordings / pid / "baseline_e000.npz").read_bytes()
    # a new process: the same folder, a new UI
    again = Session(tmp_path / "s", PROTOCOL, protocol_text="x")
    ui2 = ScriptedUI()
    assert run_participant(again, pid, ui2) is True
    assert ui2.drives == ["drive:shared:e000", "drive:shared:e001"]          # resumes at the interrupted drive
    assert "instructions:welcome" not in ui2.shown and "break:0" not in ui2.shown
    assert (session.recordings / pid / "baseline_e000.npz").read_bytes() == first_recording  # nothing redone
    responses = read_responses(session.questionnaire_path)
    assert [(r.participant, r.condition) for r in responses] == [("P01", "baseline"), ("P01", "shared")]
    progress = json.loads((tmp_path / "s" / "progress" / "P01.json").read_text())
    assert progress["interruptions"] == 1
    assert run_participant(again, pid, ScriptedUI()) is True                 # complete: nothing left to do
    assert len(read_responses(session.questionnaire_path)) == 2
    with pytest.raises(ConfigError, match="another protocol"):
        Session(tmp_path / "s", PROTOCOL, protocol_text="y")


def test_recorded_sessions_give_the_study_report_and_acceptance_plots(tmp_path) -> None:
    p = Protocol(conditions=("baseline", "shared"), events=1, practice=0, break_s=0.0, max_steps=20)
    session = Session(tmp_path / "s", p)
    rng = np.random.default_rng(0)

    def answers(step):
        return tuple(int(v) for v in rng.integers(1, 6, 9)), tuple(int(v) for v in rng.integers(1, 10, 4))

    for _ in range(2):
        assert run_participant(session, session.enrol(), ScriptedUI(answers=answers))
    paths = experiment_report(session)
    kpis = json.loads(paths["kpis"].read_text())
    assert set(kpis["conditions"]) == {"baseline", "shared"}
    assert all(kpis["conditions"][c]["episodes"] == 2 for c in ("baseline", "shared"))
    for key in ("report", "safety", "acceptance", "adhoc", "questionnaire"):
        assert paths[key].is_file()
    report = paths["report"].read_text()
    assert "Questionnaires" in report and "acceptance.png" in report
    q = json.loads(paths["questionnaire"].read_text())
    assert q["conditions"]["baseline"]["n"] == 2
    assert not (tmp_path / "s" / "report" / "practice").exists()
