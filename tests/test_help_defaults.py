"""Every ``--help`` shows the defaults (issue 15, item 16): each option that takes a value says
what it is when not given, and no default prints as a Python value (``[]``, ``None``)."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from benchmarks.__main__ import build_parser as benchmarks_parser
from cosim.cli import build_parser


def _parsers() -> dict[str, argparse.ArgumentParser]:
    root = build_parser()
    commands = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    parsers = {f"cosim {name}": parser for name, parser in commands.choices.items()}
    parsers["benchmarks"] = benchmarks_parser()
    return parsers


def _help_texts(parser: argparse.ArgumentParser) -> dict[str, str]:
    """Option -> its help text as --help prints it (with the formatter's default appended)."""
    formatter = parser._get_formatter()
    texts = {}
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        texts[action.option_strings[-1]] = (formatter._expand_help(action) if action.help else "",
                                            action)
    return texts


PARSERS = _parsers()


def test_every_command_is_checked():
    assert {"cosim build", "cosim run", "cosim validate", "cosim robustness", "cosim sweep",
            "cosim export-ssp", "cosim omsimulator", "cosim other-master", "benchmarks"} <= set(PARSERS)


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_option_with_a_value_shows_its_default(name):
    missing, unreadable = [], []
    for option, (text, action) in _help_texts(PARSERS[name]).items():
        if "(default: [])" in text or "(default: None)" in text:
            unreadable.append(option)
        if action.nargs == 0 or action.required:   # flags; a required option has no default
            continue
        if "default" not in text:
            missing.append(option)
    assert not missing and not unreadable, (missing, unreadable)


def test_the_report_names_its_default_file():
    done = subprocess.run([sys.executable, "-m", "benchmarks.report", "--help"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and "default: the committed" in done.stdout
