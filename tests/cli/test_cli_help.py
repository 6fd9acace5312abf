"""The command line: help with defaults for every option of every subcommand, errors that name the flag."""

from __future__ import annotations

import argparse

import pytest

from sharedenv.cli.main import SUBCOMMANDS, HelpFormatter, Parser, build_parser, main, plain_text


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser(name)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in p._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]


def test_top_level_help_is_plain_text_and_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "`" not in out and "Marcano" in out and "--help" in out
    for name in SUBCOMMANDS:
        assert name in out


@pytest.mark.parametrize("name", list(SUBCOMMANDS))
def test_every_option_has_help_and_states_its_default(name: str) -> None:
    p = _subparser(name)
    text = p.format_help()
    assert "`" not in text, f"{name}: reStructuredText backticks in --help"
    undocumented = [a.option_strings[0] for a in _options(p) if not (a.help or "").strip()]
    assert not undocumented, f"sharedenv {name}: options without help text: {undocumented}"
    formatter = HelpFormatter(prog="x")
    for a in _options(p):
        shown = formatter._expand_help(a) if a.help else ""
        d = a.default
        if d not in (None, False, [], ()) and d is not argparse.SUPPRESS:
            assert "default" in shown.lower(), f"sharedenv {name} {a.option_strings[0]}: default {d!r} not shown"


def test_formatter_appends_defaults_once_and_shows_them_without_help() -> None:
    p = Parser(prog="demo", description="``demo``: a `test` parser")
    p.add_argument("--n", type=int, default=3, help="count")
    p.add_argument("--m", type=int, default=4)
    p.add_argument("--k", type=int, default=5, help="width (default: five)")
    p.add_argument("--names", default=("a", "b"), help="names")
    p.add_argument("--flag", action="store_true", help="a switch")
    text = " ".join(p.format_help().split())
    assert "demo: a test parser" in text
    assert "--n N count (default: 3)" in text and "--m M (default: 4)" in text
    assert "width (default: five)" in text and "(default: 5)" not in text
    assert "names (default: a,b)" in text and "a switch (default" not in text
    assert plain_text("``sharedenv trace``: one `x`") == "sharedenv trace: one x"


@pytest.mark.parametrize("command", ["study", "trace"])
@pytest.mark.parametrize(("args", "flag", "words"), [
    (["--set", "foo=1"], "--set", "unknown key 'foo'"),
    (["--set", "duration=-1"], "--set", "duration = -1.0"),
    (["--set", "nokey"], "--set", "expected KEY=VALUE"),
    (["--scenario", "nope"], "--scenario", "unknown scenario 'nope'"),
    (["--scenario", "evasive"], "--scenario", "'evasive' scenario"),
])
def test_scenario_errors_name_the_flag_at_fault(command: str, args: list[str], flag: str, words: str,
                                                capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    extra = ["--driver", "1", "--seed", "1"] if command == "trace" else ["--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exc:
        main([command, "corrective", *args, *extra])
    assert exc.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"sharedenv {command}: error: argument {flag}: ") and words in last
    assert ".toml" not in last          # the shipped file is not blamed for a flag's value
