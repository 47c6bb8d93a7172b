"""``flexarm --help`` and every command's ``--help`` are plain text.

argparse prints descriptions, help strings and epilogs as they are, so reStructuredText
from a docstring (````flexarm````, ``:mod:`x```) would reach the user's terminal. Each help
is run as a user runs it (a subprocess) and read for markup; the command list comes from
the parser itself, so a new command is checked without editing this file.
"""

import argparse
import re
import subprocess
import sys

import pytest

from flex_cli.main import build_parser

#: reStructuredText that must not reach a terminal: inline literals and roles.
MARKUP = re.compile(r"``|:(?:mod|func|class|meth|attr|data|obj|exc|ref|doc):`?")


def markup_in(text: str) -> list[str]:
    """The lines of ``text`` that carry reStructuredText markup."""
    return [line for line in text.splitlines() if MARKUP.search(line)]


def command_paths(parser: argparse.ArgumentParser, prefix=()) -> list[tuple[str, ...]]:
    """Every command of the parser, groups and their verbs alike (``("topic", "list")``)."""
    paths = []
    for action in parser._actions:  # argparse has no public walk over subparsers
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                paths.append((*prefix, name))
                paths += command_paths(sub, (*prefix, name))
    return paths


COMMANDS = command_paths(build_parser())


def help_of(*words: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flex_cli.main", *words, "--help"],
                          capture_output=True, text=True, timeout=120)


def test_the_command_list_is_complete():
    names = {" ".join(p) for p in COMMANDS}
    assert {"run", "topic", "topic echo", "param set", "bag", "bag play", "study",
            "bench"} <= names, sorted(names)


def test_top_level_help_is_plain_text():
    res = help_of()
    assert res.returncode == 0, res.stderr
    assert "usage: flexarm" in res.stdout and "run" in res.stdout
    assert not markup_in(res.stdout), markup_in(res.stdout)


@pytest.mark.parametrize("words", COMMANDS, ids=" ".join)
def test_command_help_is_plain_text(words):
    res = help_of(*words)
    assert res.returncode == 0, res.stderr
    assert f"usage: flexarm {' '.join(words)}" in res.stdout
    assert not markup_in(res.stdout), markup_in(res.stdout)


@pytest.mark.parametrize("text, found", [
    ("``flexarm``: one command for the experiment", True),
    ("the runner (:mod:`flex_analysis.jobs`)", True),
    ("see :func:`study` and :class:`Runner`", True),
    ("print a live topic as YAML (same as `topic echo`)", False),
    ("ROS domain to use (default: $ROS_DOMAIN_ID, else 0)", False),
])
def test_the_markup_check_sees_rst(text, found):
    assert bool(markup_in(text)) is found
