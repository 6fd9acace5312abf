"""The sharedenv command: one entry point, one module of this package per subcommand.

Each subcommand module exposes ``add_parser(subparsers)`` which registers its parser and sets
``func`` (called with the parsed namespace, returning an exit code). Errors in arguments give argparse's
message and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Callable, Sequence

# subcommand name -> (module that implements it, one-line help). Only the chosen subcommand's module is imported,
# so `sharedenv --help` stays fast.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "study": ("sharedenv.cli.study", "run an in-silico study (drivers × events × conditions) and write its KPI report"),
    "sweep": ("sharedenv.cli.sweep", "run a grid of studies (arbitration variants × populations × scenarios)"),
    "trace": ("sharedenv.cli.trace", "run one episode and draw its time traces (Figs. 8/9)"),
    "play": ("sharedenv.cli.play", "drive a scenario yourself in real time (keyboard, gamepad, wheel)"),
    "train": ("sharedenv.cli.train", "train an RL surrogate driver (stable-baselines3 PPO/SAC)"),
    "train-arbitration": ("sharedenv.cli.train_arbitration", "train a learned arbitration (the tactical level, PPO)"),
    "questionnaire": ("sharedenv.cli.questionnaire", "score Van der Laan + ad-hoc questionnaires (CSV)"),
    "bench": ("sharedenv.cli.bench", "quick speed check (steps/s, real-time factor)"),
    "reference": ("sharedenv.cli.reference", "recompute the reference episode digests; compare or update them"),
    "validate-drivers": ("sharedenv.cli.validate_drivers",
                         "compare the scripted driver population with published human statistics"),
}


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer ≥ ``minimum`` (argparse turns the error into its exit-code-2 message)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is not ≥ {minimum}")
        return value
    return parse


def _available(module_name: str) -> bool:
    try:
        return importlib.util.find_spec(module_name) is not None
    except ModuleNotFoundError:
        return False


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; the full sub-parser is built only for ``command`` (all of them when None)."""
    parser = argparse.ArgumentParser(prog="sharedenv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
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
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
