"""``sharedenv questionnaire``: score questionnaire responses from a CSV file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sharedenv.files import check_output_path
from sharedenv.study.questionnaire import (
    QuestionnaireError,
    format_table,
    read_responses,
    write_questionnaire_report,
)

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    try:
        responses = read_responses(args.responses)
        out = Path(args.out) if args.out else Path(args.responses).resolve().parent
        pair = [c.strip() for c in args.conditions.split(",")] if args.conditions is not None else None
        if pair is not None and (len(pair) != 2 or not all(pair)):
            raise QuestionnaireError(f"--conditions needs two names A,B; got {args.conditions!r}")
        check_output_path(out / "questionnaire.json", "--out")
        written = write_questionnaire_report(responses, out, pair)
    except QuestionnaireError as exc:
        print(f"sharedenv questionnaire: error: {exc}", file=sys.stderr)
        return 2
    print(format_table(written["scores"], written["tests"]))
    print(f"\nwrote {out / 'acceptance.png'} and {out / 'questionnaire.json'}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv questionnaire responses.csv [--out DIR] [--conditions A,B]``."""
    p = subparsers.add_parser("questionnaire", help="score Van der Laan + ad-hoc questionnaires (CSV)",
                              description=__doc__.splitlines()[0])
    p.add_argument("responses", help="responses CSV (participant,condition,vdl1..vdl9[,adhoc1..adhoc4])")
    p.add_argument("--out", default=None, help="output folder (default: the CSV's folder)")
    p.add_argument("--conditions", default=None,
                   help="the two conditions to compare, A,B (default: the first two in the file)")
    p.set_defaults(func=_run)
    return p
