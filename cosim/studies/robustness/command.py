"""``python -m cosim robustness [--out DIR] [--quick] [--configuration NAME] [--no-fmu]
[--fmu-dir DIR]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from controller.configurations import variants
from cosim.arguments import DefaultsHelpFormatter
from cosim.defaults import FMU_DIR
from cosim.errors import UserError
from cosim.export.pythonfmu import build_all
from cosim.files import output_folder
from cosim.master import Interrupted
from cosim.studies.robustness.report import format_report, write_report
from cosim.studies.robustness.study import run_study


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "robustness", formatter_class=DefaultsHelpFormatter,
        help="robustness study: model mismatch, scenario range, sensor and actuator faults",
        description="Robustness study of the NMPC: model mismatch, scenario range, sensor and "
                    "actuator faults; writes DIR/robustness.md and DIR/robustness.json.")
    parser.add_argument("--out", type=Path, default=Path("results/robustness"),
                        help="output folder (default results/robustness)")
    parser.add_argument("--quick", action="store_true", help="a subset of the cases, 3 hops each")
    parser.add_argument("--configuration", choices=variants.CONFIGURATIONS,
                        default=variants.DEFAULT_CONFIGURATION,
                        help="the NMPC's configuration (default: the library's, "
                             f"{variants.DEFAULT_CONFIGURATION})")
    parser.add_argument("--no-fmu", action="store_true",
                        help="skip the cross-check through the FMUs")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR,
                        help=f"where the project's FMUs are built (default {FMU_DIR})")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    """``python -m cosim robustness [--out DIR] [--quick] [--configuration NAME] [--no-fmu]
    [--fmu-dir DIR]``."""
    output_folder(args.out)      # before the build and the study
    fmu_dir = None
    if not args.no_fmu:
        try:
            build_all(args.fmu_dir, force=False)
        except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
            raise UserError(f"building the FMUs in {args.fmu_dir} failed: {exc}") from None
        fmu_dir = args.fmu_dir

    def progress(entry: dict[str, Any]) -> None:
        print(f"{entry['group']:>16} | {entry['name']:<28} worst peak "
              f"{entry['worst_peak_after_first_hop_N']:7.1f} N ({entry['verdict']})",
              file=sys.stderr)

    report = run_study(args.quick, fmu_dir, progress, args.configuration)
    md_path, json_path = write_report(report, args.out)
    if report.get("interrupted"):
        raise Interrupted(f"{report['interrupted']}; the cases done are in {md_path} and "
                          f"{json_path}")
    print(format_report(report))
    print(f"wrote {md_path}, {json_path}")
    return 0


__all__ = ["add_parser", "execute"]
