"""The command line: ``python -m cosim build | run | validate ...``.

User errors print one line (``error: ...``) and exit non-zero, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from pathlib import Path

DEFAULT_FMU_DIR = Path("build/fmus")
PLANT_FMU = "MtuLegPlant.fmu"
CONTROLLER_FMU = "TendonForceNmpc.fmu"
EXIT_USAGE = 2
EXIT_FAILURE = 1


#: subcommand -> (module whose ``main(argv)`` runs it, help text)
DELEGATED = {
    "validate": ("cosim.validation", "the model validation study (paper Section III.A)"),
    "export-ssp": ("cosim.ssp", "write the SSP 1.0 package and OspSystemStructure.xml"),
    "robustness": ("cosim.robustness", "robustness study: model mismatch, scenario range, sensor "
                                       "and actuator faults"),
    "sweep": ("cosim.sweep", "parameter sweeps of the closed loop on Dask"),
}


class UserError(Exception):
    """A problem with the user's input: reported as one line."""


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports bad options in one line (its default prints the usage too); every
    command of the project uses it."""

    def error(self, message: str):  # noqa: D401 - argparse API
        print(f"error: {self.prog}: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def parse_assignment(text: str) -> tuple[str, str]:
    """``NAME=VALUE`` -> (name, value), for options such as ``--set``."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    return name.strip(), value.strip()


def _number(low: float, high: float, low_inclusive: bool = False, unit: str = ""):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        inside = (value >= low if low_inclusive else value > low) and value <= high
        if not (math.isfinite(value) and inside):
            left = "[" if low_inclusive else "("
            raise argparse.ArgumentTypeError(
                f"{text} is out of range (allowed: {left}{low:g}, {high:g}]{' ' + unit if unit else ''})")
        return value
    return parse


def _fmu_path(text: str) -> Path:
    return Path(text)


def _add_run_parser(sub) -> None:
    run = sub.add_parser("run", help="run the hopping scenario unassisted and assisted",
                         description="Build the FMUs if missing or stale, run the default hopping "
                                     "scenario unassisted and assisted, and write result.csv, "
                                     "summary.json and hopping.png.")
    run.add_argument("--plant", type=_fmu_path, help=f"plant FMU (default: {DEFAULT_FMU_DIR / PLANT_FMU})")
    run.add_argument("--controller", help=f"controller FMU, or 'none' to run the plant alone "
                                          f"(default: {DEFAULT_FMU_DIR / CONTROLLER_FMU})")
    run.add_argument("--duration", type=_number(0, 3600, unit="s"), default=4.0,
                     help="simulated time [s] (default 4)")
    run.add_argument("--step", type=_number(0, 1, unit="s"), default=1e-3,
                     help="communication step [s] (default 0.001)")
    run.add_argument("--threshold", type=_number(0, 1e5, unit="N"), default=1500.0,
                     help="tendon force threshold [N] (default 1500)")
    run.add_argument("--actuator-limit", type=_number(0, 1e5, low_inclusive=True, unit="N"),
                     default=1000.0, help="actuator force limit [N] (default 1000)")
    run.add_argument("--hop-frequency", type=_number(0, 20, unit="Hz"), help="excitation frequency [Hz]")
    run.add_argument("--duty-cycle", type=_number(0, 0.999999), help="excitation duty cycle in (0, 1)")
    run.add_argument("--body-weight", type=_number(0, 1e5, unit="N"), help="body weight W [N]")
    run.add_argument("--solver", help="NMPC back-end: rti (real-time, default) or ipopt")
    run.add_argument("--deadline", type=_number(0, 10, low_inclusive=True, unit="s"),
                     help="NMPC solve-time budget [s]: a slower solve applies the previous plan "
                          "(default: the controller's, 0.001; 0: none, so that results do not "
                          "depend on the machine's load)")
    run.add_argument("--activation-prediction", help="NMPC activation over the horizon: "
                                                     "excitation (default) or held")
    run.add_argument("--contraction-model", help="plant contraction model: linearised, regression, "
                                                 "undamped, ceinms, degroote")
    run.add_argument("--order", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                     help="master step order (default gauss-seidel)")
    run.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results/)")
    run.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR,
                     help=f"where the project's FMUs are built (default {DEFAULT_FMU_DIR})")
    run.add_argument("--quiet", action="store_true", help="print no table")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m cosim",
                     description="Tendon-force NMPC co-simulation: plant and controller FMUs with an "
                                 "fmpy master.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    build = sub.add_parser("build", help="build the FMUs into build/fmus")
    build.add_argument("--out", type=Path, default=DEFAULT_FMU_DIR, help="destination folder")
    build.add_argument("--force", action="store_true", help="rebuild even if up to date")
    build.add_argument("--native", action="store_true",
                       help="also build the Python-free C FMUs MtuLegPlantNative and "
                            "TendonForceNmpcNative")
    _add_run_parser(sub)
    for name, (_, text) in DELEGATED.items():
        # these commands parse their own options (their --help included)
        sub.add_parser(name, help=text, add_help=False).add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] in DELEGATED:
        # argparse's REMAINDER drops leading options: hand the rest over untouched
        args = argparse.Namespace(command=argv[0], rest=argv[1:])
    else:
        args = parser.parse_args(argv)
    try:
        if args.command == "build":
            return _build(args)
        if args.command == "run":
            from cosim.run import run_command

            return run_command(args)
        if args.command in DELEGATED:
            module_name = DELEGATED[args.command][0]
            module = importlib.import_module(module_name)
            return module.main(args.rest)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return EXIT_FAILURE
    parser.error(f"unknown command {args.command}")
    return EXIT_USAGE


def _build(args) -> int:
    from cosim.build import build_all

    paths = build_all(args.out, force=args.force)
    if args.native:
        from cosim.build import build_native

        paths += build_native(args.out, force=args.force)
        from cosim.native.platforms import missing_platforms_note

        note = missing_platforms_note()     # e.g. no MinGW: linux64 only, said in one line
        if note:
            print(note, file=sys.stderr)
    for path in paths:
        print(path)
    return 0
