"""``python -m cosim field [--quick] [--seeds tune|report] [--out DIR]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cosim.arguments import DefaultsHelpFormatter
from cosim.files import output_folder
from cosim.studies.field.cases import SEED_SETS
from cosim.studies.field.report import format_report, write_report
from cosim.studies.field.study import run_study


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "field", formatter_class=DefaultsHelpFormatter,
        help="field conditions: irregular hops, sensor noise, rate limit, body weight",
        description="The robust NMPC in field conditions (issue 26 item 4) on the Python closed "
                    "loop; writes DIR/field.md and DIR/field.json.")
    parser.add_argument("--quick", action="store_true",
                        help="a subset of the classes, 6 hops, the first seed")
    parser.add_argument("--seeds", choices=tuple(SEED_SETS), default="tune",
                        help="tune: the seeds the controller was tuned on; report: held out")
    parser.add_argument("--out", type=Path, default=Path("results/field"),
                        help="output folder (default results/field)")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    """``python -m cosim field [--quick] [--seeds tune|report] [--out DIR]``."""
    output_folder(args.out)

    def progress(e: dict[str, Any]) -> None:
        print(f"{e['name']:<44} seed {e['seed']:>3}: unassisted "
              f"{e['unassisted_worst_peak_N']:6.0f} N, robust {e['worst_peak_N']:7.1f} N"
              f"{'' if e['held'] else ' NOT HELD'}{' HARM' if e['harm'] else ''}",
              file=sys.stderr)

    report = run_study(args.seeds, SEED_SETS[args.seeds], args.quick, progress)
    md, js = write_report(report, args.out)
    print(format_report(report))
    print(f"wrote {md}, {js}")
    return 0


__all__ = ["add_parser", "execute"]
