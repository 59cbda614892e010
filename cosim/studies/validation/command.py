"""``python -m cosim validate``: the command line of the validation study."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cosim.arguments import DefaultsHelpFormatter
from cosim.files import output_folder
from cosim.studies.validation.study import format_table, run_validation
from cosim.studies.validation.tasks import (
    DATA_ENV,
    PACKAGED_DATA_DIR,
    STUDY_MUSCLES,
    TASK_NAMES,
    default_data_dir,
)


def _names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "validate", help="the model validation study (paper Section III.A)",
        formatter_class=DefaultsHelpFormatter,
        description="Model validation study (paper Section III.A): the undamped, regression and "
                    "linearised closed-form contraction models against the CEINMS-style and De "
                    "Groote reference models on an ankle dynamometer task and on walking/running "
                    "recordings. Writes validation.json, one CSV per task and muscle, figures and "
                    "report.md.")
    parser.add_argument("--data", type=Path, default=None,
                        help=f"CEINMS-RT LowerLimbModel data directory (default: ${DATA_ENV} if "
                             f"set, else the copy shipped with the package, {PACKAGED_DATA_DIR})")
    parser.add_argument("--out", type=Path, default=Path("results/validation"),
                        help="output directory (default results/validation)")
    parser.add_argument("--tasks", type=_names, default=None,
                        help=f"comma-separated tasks (default all: {','.join(TASK_NAMES)})")
    parser.add_argument("--muscles", type=_names, default=None,
                        help=f"comma-separated muscles (default {','.join(STUDY_MUSCLES)})")
    parser.add_argument("--quick", action="store_true",
                        help="short tasks (5 s dynamometer, 3 s gait) for a fast check")
    parser.add_argument("--quiet", action="store_true", help="print no table")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    """Run the study; ValidationInputError (a UserError) for bad input."""
    output_folder(args.out)      # before the study: a bad folder costs nothing
    data_dir = args.data if args.data is not None else default_data_dir()
    started = time.perf_counter()
    summary = run_validation(data_dir, args.out, tasks=args.tasks, muscles=args.muscles,
                             quick=args.quick)
    if not args.quiet:
        print(format_table(summary))
        print(f"wrote {args.out / 'validation.json'}, {args.out / 'report.md'} "
              f"({time.perf_counter() - started:.1f} s)")
    return 0
