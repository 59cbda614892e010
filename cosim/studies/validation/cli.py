"""``python -m cosim validate``: the command line of the validation study.

User errors (a missing data directory, a malformed file, an unknown task or muscle) print one line
``error: ...`` and return 1; ``--help`` prints the usage and returns 0.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cosim.cli import OneLineParser
from cosim.studies.validation.errors import ValidationInputError

EXIT_FAILURE = 1
EXIT_USAGE = 2




def _names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def build_parser() -> argparse.ArgumentParser:
    from cosim.studies.validation.tasks import DATA_ENV, STUDY_MUSCLES, TASK_NAMES, default_data_dir

    parser = OneLineParser(
        prog="python -m cosim validate",
        description="Model validation study (paper Section III.A): the undamped, regression and "
                    "linearised closed-form contraction models against the CEINMS-style and De "
                    "Groote reference models on an ankle dynamometer task and on walking/running "
                    "recordings. Writes validation.json, one CSV per task and muscle, figures and "
                    "report.md.")
    parser.add_argument("--data", type=Path, default=None,
                        help=f"CEINMS-RT LowerLimbModel data directory (default: ${DATA_ENV} or "
                             f"{default_data_dir()})")
    parser.add_argument("--out", type=Path, default=Path("results/validation"),
                        help="output directory (default results/validation)")
    parser.add_argument("--tasks", type=_names, default=None,
                        help=f"comma-separated tasks (default all: {','.join(TASK_NAMES)})")
    parser.add_argument("--muscles", type=_names, default=None,
                        help=f"comma-separated muscles (default {','.join(STUDY_MUSCLES)})")
    parser.add_argument("--quick", action="store_true",
                        help="short tasks (5 s dynamometer, 3 s gait) for a fast check")
    parser.add_argument("--quiet", action="store_true", help="print no table")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the study from command-line arguments; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    from cosim.studies.validation.study import format_table, run_validation
    from cosim.studies.validation.tasks import default_data_dir

    data_dir = args.data if args.data is not None else default_data_dir()
    started = time.perf_counter()
    try:
        summary = run_validation(data_dir, args.out, tasks=args.tasks, muscles=args.muscles,
                                 quick=args.quick)
    except ValidationInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return EXIT_FAILURE
    if not args.quiet:
        print(format_table(summary))
        print(f"wrote {args.out / 'validation.json'}, {args.out / 'report.md'} "
              f"({time.perf_counter() - started:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
