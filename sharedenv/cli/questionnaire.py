"""``sharedenv questionnaire``: score questionnaire responses from a CSV file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from sharedenv.files import check_output_path, write_atomic
from sharedenv.study.questionnaire import (
    QuestionnaireError,
    compare,
    format_table,
    plot_acceptance,
    plot_adhoc,
    read_responses,
    score,
)

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    try:
        responses = read_responses(args.responses)
        scores = score(responses)
        conds = list(scores)
        pair = [c.strip() for c in args.conditions.split(",")] if args.conditions is not None else conds[:2]
        if args.conditions is not None and (len(pair) != 2 or not all(pair)):
            raise QuestionnaireError(f"--conditions needs two names A,B; got {args.conditions!r}")
        tests = compare(responses, pair[0], pair[1]) if len(pair) == 2 else {}
    except QuestionnaireError as exc:
        print(f"sharedenv questionnaire: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.responses).resolve().parent
    check_output_path(out / "questionnaire.json", "--out")
    print(format_table(scores, tests))
    plot_acceptance(scores, out / "acceptance.png")
    if any(s.adhoc is not None for s in scores.values()):
        plot_adhoc(scores, out / "adhoc.png")
    doc = {"conditions": {c: s.summary() for c, s in scores.items()},
           "tests": {"compared": pair if tests else None, **{k: t.as_dict() for k, t in tests.items()}}}
    write_atomic(out / "questionnaire.json", json.dumps(doc, sort_keys=True, indent=2) + "\n")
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
