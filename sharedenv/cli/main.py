"""The sharedenv command: one entry point, one module of this package per subcommand.

Each subcommand module exposes ``add_parser(subparsers)`` which registers its parser and sets
``func`` (called with the parsed namespace, returning an exit code). Errors in arguments give argparse's
message and exit code 2; so does any bad input found later (a ``ValueError`` such as ``ConfigError`` or
``LogFormatError``, or an ``OSError`` such as an unwritable output path): one ``error:`` line, no traceback.
Every parser is a :class:`Parser` (argparse gives sub-parsers the class of their
parent), so every subcommand's ``--help`` shows each option's default (:class:`HelpFormatter`) and plain-text
descriptions (reStructuredText backticks removed), without code in the subcommand modules.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import importlib.util
import math
import re
import sys
from collections.abc import Callable, Sequence
from typing import Any

DESCRIPTION = ("sharedenv: in-silico studies of haptic shared steering control (Marcano et al., \"Validation of "
               "critical maneuvers based on shared control\"): corrective and evasive maneuvers with an NMPC, "
               "arbitration and driver models.")
EPILOG = ("'sharedenv COMMAND --help' lists a command's options with their defaults. Results go under runs/ in the "
          "current folder unless --out says otherwise.")

# subcommand name -> (module that implements it, one-line help). Only the chosen subcommand's module is imported,
# so `sharedenv --help` stays fast.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "study": ("sharedenv.cli.study", "run an in-silico study (drivers × events × conditions) and write its KPI report"),
    "sweep": ("sharedenv.cli.sweep", "run a grid of studies (arbitration variants × populations × scenarios)"),
    "trace": ("sharedenv.cli.trace", "run one episode and draw its time traces (Figs. 8/9)"),
    "play": ("sharedenv.cli.play", "drive a scenario yourself in real time (keyboard, gamepad, wheel)"),
    "experiment": ("sharedenv.cli.experiment", "run participants through a protocol (conditions, questionnaires)"),
    "train": ("sharedenv.cli.train", "train an RL surrogate driver (stable-baselines3 PPO/SAC)"),
    "train-arbitration": ("sharedenv.cli.train_arbitration", "train a learned arbitration (the tactical level, PPO)"),
    "questionnaire": ("sharedenv.cli.questionnaire", "score Van der Laan + ad-hoc questionnaires (CSV)"),
    "bench": ("sharedenv.cli.bench", "quick speed check (steps/s, real-time factor)"),
    "reference": ("sharedenv.cli.reference", "recompute the reference episode digests; compare or update them"),
    "validate-drivers": ("sharedenv.cli.validate_drivers",
                         "compare the scripted driver population with published human statistics"),
}


def int_at_least(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer ≥ ``minimum`` (and ≤ ``maximum``) written with ASCII digits (argparse turns
    the error into its exit-code-2 message)."""
    def parse(text: str) -> int:
        if re.fullmatch(r"[+-]?[0-9]{1,19}", text.strip()) is None:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer (ASCII digits)")
        value = int(text)
        if value < minimum or (maximum is not None and value > maximum):
            allowed = f"≥ {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
            raise argparse.ArgumentTypeError(f"{value} is not {allowed}")
        return value
    return parse


def float_in(low: float, high: float) -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high]."""
    def parse(text: str) -> float:
        try:
            value = float(text) if text.strip().isascii() else math.nan
        except ValueError:
            value = math.nan
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number in [{low}, {high}]")
        return value
    return parse


_BACKTICKS = re.compile(r"`{1,2}([^`]+?)`{1,2}")


def plain_text(text: str) -> str:
    """``text`` without reStructuredText inline-literal backticks (docstrings reused as --help text)."""
    return _BACKTICKS.sub(r"\1", text)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, plus "(default: X)" after the help of every option whose help does not already
    state its default. Left out: positionals, flags (a store_true's default is off) and None / empty
    defaults (nothing to state)."""

    @staticmethod
    def _default_text(action: argparse.Action) -> str:
        d = action.default
        if not action.option_strings or d is None or d is False or d is argparse.SUPPRESS or d == [] or d == ():
            return ""
        if isinstance(d, (tuple, list)):
            return "(default: " + ",".join(str(v) for v in d).replace("%", "%%") + ")"
        return "(default: %(default)s)"

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        extra = self._default_text(action)
        if not extra or "default" in text.lower():
            return text
        return f"{text} {extra}" if text else extra

    def _format_action(self, action: argparse.Action) -> str:
        if not action.help and self._default_text(action):     # argparse prints no help line without a help text
            action = copy.copy(action)
            action.help = self._default_text(action)
        return super()._format_action(action)


class Parser(argparse.ArgumentParser):
    """The sharedenv parser: :class:`HelpFormatter`, descriptions and epilogs as plain text."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        for key in ("description", "epilog"):
            if kwargs.get(key):
                kwargs[key] = plain_text(kwargs[key])
        super().__init__(*args, **kwargs)


def _available(module_name: str) -> bool:
    try:
        return importlib.util.find_spec(module_name) is not None
    except ModuleNotFoundError:
        return False


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; the full sub-parser is built only for ``command`` (all of them when None)."""
    parser = Parser(prog="sharedenv", description=DESCRIPTION, epilog=EPILOG)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        if not _available(module_name):
            continue  # subcommand not shipped in this build
        if command is None or name == command:
            importlib.import_module(module_name).add_parser(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), "")
    parser = build_parser(command if command in SUBCOMMANDS else "")
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:    # bad input or environment (ConfigError, LogFormatError, ...): one line
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"{parser.prog} {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
