"""``sharedenv experiment PROTOCOL.toml``: run participants through a protocol (counterbalanced conditions,
practice, events, breaks, instructions, questionnaires in the window), resume an interrupted session, report.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sharedenv.cli.main import int_at_least
from sharedenv.cli.play import Devices, add_device_arguments
from sharedenv.config import ConfigError
from sharedenv.study.experiment import (
    Protocol,
    Session,
    Step,
    condition_blocks,
    drive,
    experiment_report,
    load_protocol,
    plan,
    run_participant,
)
from sharedenv.study.questionnaire import ADHOC_ITEMS, VDL_ADJECTIVES, QuestionnaireError

__all__ = ["add_parser", "WindowUI", "VDL_FORM", "ADHOC_FORM"]

VDL_FORM = tuple(("", left, right) for left, right in VDL_ADJECTIVES)
"""The Van der Laan items as rating-form rows (5 boxes between the adjectives)."""
ADHOC_FORM = tuple((f"{text[0].upper()}{text[1:]}", "not appropriate at all", "very appropriate")
                   for text in ADHOC_ITEMS.values())
"""The ad-hoc items as rating-form rows (9 boxes)."""
_TITLES = {"instructions": "Instructions", "break": "Break"}


class WindowUI:
    """The participant's window: instruction and break screens, drives in the driver's view with the KPI
    screen after each, the questionnaires as rating forms (``sharedenv.study.experiment.ExperimentUI``)."""

    def __init__(self, devices: Any, screens: Any, end_screen: float = 0.0) -> None:
        self.devices = devices
        self.screens = screens
        self.end_screen = end_screen

    def show(self, step: Step) -> bool | None:
        return self.screens.message(_TITLES.get(step.kind, "Instructions"), step.text, min_duration=step.duration)

    def drive(self, step: Step, protocol: Protocol, participant: str) -> Any:
        from sharedenv.drivers.human import RealTimePacer, format_kpis, session_kpis

        what = "Practice drive" if step.kind == "practice" else f"System {step.label}: drive"
        if not self.screens.message(f"{what} {step.event + 1}", "Press ENTER (or button A) to start driving."):
            return None
        d = self.devices
        log = drive(protocol, step, d.driver(), view=d.view(), pacer=RealTimePacer(0.05), feedback=d.feedback())
        if log.meta.get("completed") and self.end_screen > 0:
            lines = format_kpis(session_kpis(log), len(log))
            self.screens.message("End of the drive", "\n".join(lines), timeout=self.end_screen)
        return log

    def questionnaire(self, step: Step) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
        title = f"System {step.label}"
        vdl = self.screens.rating(title, VDL_FORM, 5, intro=step.text)
        if vdl is None:
            return None
        adhoc = self.screens.rating(title, ADHOC_FORM, 9, intro="How appropriate was ...")
        return None if adhoc is None else (vdl, adhoc)


def _orders(protocol: Protocol, n: int) -> str:
    lines = []
    for i in range(n):
        blocks = condition_blocks(protocol, i)
        lines.append(f"P{i + 1:02d}: " + " -> ".join(f"{c}({len(r)})" for c, r in blocks))
    return "\n".join(lines)


def _status(session: Session) -> str:
    lines = []
    for pid, entry in session.participants().items():
        steps = plan(session.protocol, int(entry["index"]))
        done = sum(session.is_done(pid, s) for s in steps)
        lines.append(f"{pid}: {' -> '.join(entry['order'])}  {done}/{len(steps)} steps done")
    return "\n".join(lines) or "no participant enrolled yet"


def _run(args: argparse.Namespace) -> int:
    try:
        protocol = load_protocol(args.protocol)
        if args.plan is not None:
            print(_orders(protocol, args.plan))
            return 0
        out = Path(args.out) if args.out else Path("runs") / "experiment" / Path(args.protocol).stem
        if (args.status or args.report) and not (out / "protocol.toml").is_file():
            raise ConfigError(f"{out}: not a session folder (no protocol.toml); run a participant first")
        session = Session(out, protocol, Path(args.protocol).read_text(encoding="utf-8"))
        if args.status:
            print(_status(session))
            return 0
        if args.report:
            paths = experiment_report(session, args.report_out)
            print(f"report: {paths['report']}")
            return 0
        pid = args.participant or session.enrol()
        session.index(pid)
    except (ConfigError, QuestionnaireError, OSError) as exc:
        print(f"sharedenv experiment: error: {exc}", file=sys.stderr)
        return 2
    try:
        devices = Devices(args, protocol.action_mode)
    except (RuntimeError, ValueError, ImportError, ConfigError) as exc:
        print(f"sharedenv experiment: error: {exc}", file=sys.stderr)
        return 2
    from sharedenv.envs.screens import Screens

    print(f"participant {pid} ({' -> '.join(session.participants()[pid]['order'])}), session folder {out}")
    ui = WindowUI(devices, Screens(devices.window.canvas, devices.window.present), args.end_screen)
    try:
        complete = run_participant(session, pid, ui)
    except KeyboardInterrupt:
        complete = False
    except (ConfigError, QuestionnaireError, OSError) as exc:   # e.g. a hand-edited questionnaire.csv
        print(f"sharedenv experiment: error: {exc}", file=sys.stderr)
        return 2
    finally:
        devices.close()
    if complete:
        print(f"participant {pid}: session complete")
        return 0
    print(f"participant {pid}: stopped; resume with: sharedenv experiment {args.protocol} --out {out} "
          f"--participant {pid}")
    return 130


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv experiment PROTOCOL.toml``."""
    p = subparsers.add_parser(
        "experiment", help="run participants through a protocol (conditions, practice, questionnaires)",
        description="Run a participant through the protocol's counterbalanced conditions in a window (practice, "
                    "events, breaks, instructions, Van der Laan + ad-hoc questionnaires); resume an interrupted "
                    "session; write the study report of the recorded sessions.")
    p.add_argument("protocol", help="protocol TOML (see examples/protocol_corrective.toml)")
    p.add_argument("--out", default=None, help="session folder (default: runs/experiment/<protocol name>)")
    p.add_argument("--participant", default=None, metavar="ID",
                   help="resume this enrolled participant (default: enrol a new one, P01, P02, ...)")
    p.add_argument("--plan", type=int_at_least(1), default=None, metavar="N", help="print the orders of N participants")
    p.add_argument("--status", action="store_true", help="print the participants and their progress")
    p.add_argument("--report", action="store_true",
                   help="write the study report of the recorded sessions and the questionnaires")
    p.add_argument("--report-out", default=None, metavar="DIR", help="report folder (default: <out>/report)")
    p.add_argument("--end-screen", type=float, default=0.0, metavar="S",
                   help="show the participant the KPI screen after each drive for at most S seconds (default 0: "
                        "none, results seen in one condition can change the driving in the next)")
    add_device_arguments(p)
    p.set_defaults(func=_run)
    return p
