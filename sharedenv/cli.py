"""The ``sharedenv`` command: one entry point, subcommands registered by the modules that implement them.

Each subcommand lives in a module exposing ``add_parser(subparsers)`` which registers its parser and sets
``func`` (called with the parsed namespace, returning an exit code). Errors in arguments give argparse's
message and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# subcommand name -> module that implements it (imported lazily so `sharedenv --help` is fast)
SUBCOMMANDS: dict[str, str] = {
    "demo": "sharedenv.cli_demo",
    "study": "sharedenv.study",
    "trace": "sharedenv.trace",
    "play": "sharedenv.drivers.human",
    "train": "sharedenv.drivers.train",
    "questionnaire": "sharedenv.questionnaire",
    "bench": "sharedenv.cli_bench",
    "sweep": "sharedenv.sweep",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sharedenv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module_name in SUBCOMMANDS.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("sharedenv"):
                continue  # subcommand not shipped in this build
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
