"""The README's command-line table as the parser reads it: every row parses (each choice of a
``{a,b}``, optional ``[...]`` parts included) and uses no old spelling."""

from __future__ import annotations

import itertools
import re
import shlex
from pathlib import Path

import pytest

from vsensor_env.cli import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"
#: Placeholders of the table that a typed option reads.
VALUES = {"N": "10"}


def _rows() -> list[str]:
    return re.findall(r"^\| `(vsensor [^`]+)` \|", README.read_text(), flags=re.M)


def _command_lines(row: str) -> list[list[str]]:
    """Every command line a row stands for: optional parts kept, each brace choice."""
    text = row.replace("[", "").replace("]", "").replace(" ...", "")
    braces = re.findall(r"\{([^}]+)\}", text)
    lines = []
    for choice in itertools.product(*(b.split(",") for b in braces)):
        line = text
        for value in choice:
            line = re.sub(r"\{[^}]+\}", value, line, count=1)
        lines.append([VALUES.get(w, w) for w in shlex.split(line)[1:]])
    return lines


def test_the_table_lists_every_command() -> None:
    commands = {row.split()[1] for row in _rows()}
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert commands == {a.dest for a in sub._choices_actions}


@pytest.mark.parametrize("row", _rows())
def test_each_row_parses_in_its_one_spelling(row, capsys) -> None:
    for argv in _command_lines(row):
        args = build_parser().parse_args(argv)
        if args.command == "perf":  # the target parses its own options
            import importlib

            from vsensor_env.commands.perf import TARGETS

            importlib.import_module(TARGETS[args.target]).build_parser().parse_args(args.options)
        assert "deprecated" not in capsys.readouterr().err, argv
