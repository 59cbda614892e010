"""The command line: ``python -m cosim build | run | validate | robustness | compare | mismatch |
field | population | sweep | export-ssp``.

Each command lives in the module that does its work and offers ``add_parser(subparsers)`` (its
options, with ``set_defaults(execute=...)``) and ``execute(args) -> int``. This module builds the
parser tree and is the only error boundary: a :class:`cosim.errors.UserError` prints one line
``error: ...`` and exits with the error's code, Ctrl-C prints ``error: interrupted ...`` and exits
130, a bad option prints one line and exits 2. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

from cosim import run
from cosim.arguments import DefaultsHelpFormatter, OneLineParser
from cosim.defaults import EXIT_INTERRUPTED, EXIT_OK
from cosim.errors import UserError
from cosim.export import omsimulator, other_masters, pythonfmu, ssp
from cosim.master import interrupts
from cosim.studies import robustness
from cosim.studies.compare import command as compare
from cosim.studies.field import command as field
from cosim.studies.mismatch import command as mismatch
from cosim.studies.population import command as population
from cosim.studies.sweep import runner as sweep
from cosim.studies.validation import command as validate

#: The command modules, in the order ``--help`` lists them.
COMMANDS = (pythonfmu, run, validate, robustness, compare, mismatch, field, population, sweep,
            ssp, omsimulator, other_masters)


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog="python -m cosim", formatter_class=DefaultsHelpFormatter,
                           description="Tendon-force NMPC co-simulation: plant and controller FMUs "
                                       "with an fmpy master.")
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for module in COMMANDS:
        module.add_parser(subparsers)
    return parser


def guarded(function: Callable[..., int | None], *args: Any, interrupted: str = "") -> int:
    """``function(*args)`` behind the error boundary: its exit code (0 for None), or one line on
    stderr and the code of the UserError or of the interrupt."""
    try:
        with interrupts.raising():   # a Ctrl-C that a library swallows still stops the command
            return function(*args) or EXIT_OK
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("error: interrupted" + (f"; {interrupted}" if interrupted else ""), file=sys.stderr)
        return EXIT_INTERRUPTED


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the command; returns the exit code."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    code = guarded(args.execute, args, interrupted=getattr(args, "interrupted_hint", ""))
    sys.stdout.flush()
    return code


__all__ = ["COMMANDS", "build_parser", "guarded", "main"]
