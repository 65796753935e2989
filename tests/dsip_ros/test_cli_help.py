"""Every option of every verb has help text that shows its default; ``dsip --help`` lists every
verb on one line of its own; every help page renders."""

from __future__ import annotations

import argparse

import pytest

from dsip_ros import cli

SKIPPED = argparse._HelpAction | argparse._VersionAction | argparse._SubParsersAction


def _parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("dsip",)):
    """(command path, parser) of the top parser and every verb below it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def _verbs(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [verb for action in parser._actions if isinstance(action, argparse._SubParsersAction)
            for verb in action._get_subactions()]


PARSERS = list(_parsers(cli.build_parser()))
IDS = [" ".join(path) for path, _ in PARSERS]


def test_the_walk_reaches_every_verb_and_bench_target():
    names = set(IDS)
    for verb in ("dsip run", "dsip replay", "dsip snapshot", "dsip bag metrics", "dsip bench run",
                 "dsip bench live"):
        assert verb in names


@pytest.mark.parametrize(("path", "parser"), PARSERS, ids=IDS)
def test_every_argument_has_help_and_every_option_shows_its_default(path, parser):
    formatter = parser._get_formatter()
    missing, no_default = [], []
    for action in parser._actions:
        if isinstance(action, SKIPPED):
            continue
        name = "/".join(action.option_strings) or action.dest
        if not (action.help and action.help.strip()) or action.help is argparse.SUPPRESS:
            missing.append(name)
        elif action.option_strings and "default" not in formatter._get_help_string(action).lower():
            no_default.append(name)
    assert not missing, f"{' '.join(path)}: no help for {missing}"
    assert not no_default, f"{' '.join(path)}: help shows no default for {no_default}"
    for verb in _verbs(parser):
        assert verb.help and verb.help.strip(), f"{' '.join(path)} {verb.dest}: no one-line help"


@pytest.mark.parametrize(("path", "parser"), PARSERS, ids=IDS)
def test_every_help_page_renders_and_lists_each_verb_on_one_line(path, parser, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    text = parser.format_help()             # a stray '%' in a help text fails here
    lines = text.splitlines()
    for verb in _verbs(parser):
        (line,) = [ln for ln in lines if ln.strip().startswith(verb.dest + " ")]
        assert verb.help in line, f"{' '.join(path)}: {verb.dest}'s help does not fit on its line:\n{text}"


def test_defaults_are_shown_as_the_user_types_them():
    p = cli.Parser(prog="x")
    p.add_argument("--flag", action="store_true", help="a flag")
    p.add_argument("--many", nargs="+", default=[1, 2], help="several")
    p.add_argument("--none", default=None, help="unset")
    p.add_argument("--share", default=0.5, help="a share of 100%%")
    p.add_argument("--given", default=3, help="three unless told (default 3)")
    text = " ".join(p.format_help().split())
    for shown in ("a flag (default: off)", "several (default: 1 2)", "unset (default: none)",
                  "a share of 100% (default: 0.5)", "three unless told (default 3)"):
        assert shown in text
