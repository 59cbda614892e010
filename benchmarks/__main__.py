"""``python -m benchmarks [--quick] [--out FILE] [--only SECTION ...]``: the performance figures.

Sections (all by default, in this order):

- ``model``: closed-form model evaluation per frame, scalar Python call vs batched (CasADi map,
  compiled) over a 10 000-frame trajectory, against the paper's 6 us per frame;
- ``nmpc``: NMPC solve time per back-end (ipopt reference, rti, converged sqp) over a 4 s closed
  loop, solves over 1 ms, ipopt / rti ratio;
- ``cosim``: the closed loop through the two FMUs with the fmpy master: us per 1 ms step, real-time
  factor, split into plant doStep, controller doStep and master + get/set, with a trivial-FMU
  baseline (and the all-native loop when the C FMUs build);
- ``scaling``: rti solve time against horizon length, plant step cost against RK4 sub-steps;
- ``solvers``: the rti back-end's QP solvers side by side (qrqp baseline, condensed) from C
  (closed loop and random states), from Python, as native FMUs in the C host, callgrind
  instructions per solve, and the acados anchor (SQP_RTI + FULL_CONDENSING_HPIPM, own venv;
  skipped with a message where it cannot be installed, or with ``--no-acados``).

Each figure is median / p99 / max over many repetitions after warm-up, with its baseline measured
in the same run. The process is pinned to one core and the garbage collector is off inside timed
loops. ``--quick`` is a tiny configuration (seconds, for the tests); its numbers are not
meaningful. Results go to ``results/benchmarks/results.json`` under the working directory
(``--out FILE``) with the machine's description and its load average at the start and end: the
machine may be shared. The committed ``benchmarks/results.json`` (the figures of docs/benchmarks.md) changes
only with ``--update-committed``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")   # one core for everything: before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks import report  # noqa: E402
from benchmarks.timing import machine_info, pin_to_one_core  # noqa: E402
from cosim.arguments import DefaultsHelpFormatter  # noqa: E402
from cosim.cli import guarded  # noqa: E402 - the commands' error boundary: one line, the exit code
from cosim.files import output_file_folder  # noqa: E402
from cosim.master import Interrupted, interrupts  # noqa: E402

SECTIONS = ("model", "nmpc", "cosim", "scaling", "solvers")
#: Where a run writes its results unless told otherwise (relative to the working directory).
DEFAULT_OUT = Path("results/benchmarks/results.json")
#: The committed results beside this package: written only with ``--update-committed``.
COMMITTED_RESULTS = Path(__file__).resolve().parent / "results.json"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Configuration:
    """Sizes of one benchmark run."""

    frames: int
    model_scalar_repetitions: int
    model_batched_repetitions: int
    models: tuple[str, ...]
    nmpc_duration: float
    cosim_duration: float
    cosim_warm_up: float
    exchange_repetitions: int
    horizons: tuple[int, ...]
    scaling_duration: float
    substeps: tuple[int, ...]
    plant_scalar_repetitions: int
    plant_batched_repetitions: int
    solvers_duration: float = 4.0
    solvers_random_states: int = 1000
    solvers_passes: int = 3
    solvers_callgrind_solves: int = 200


def configuration(quick: bool) -> Configuration:
    from benchmarks import model_eval, scaling

    if quick:
        return Configuration(frames=2000, model_scalar_repetitions=200, model_batched_repetitions=5,
                             models=model_eval.MODELS, nmpc_duration=0.05, cosim_duration=0.1,
                             cosim_warm_up=0.02, exchange_repetitions=200, horizons=(5, 15),
                             scaling_duration=0.05, substeps=scaling.SUBSTEPS,
                             plant_scalar_repetitions=200, plant_batched_repetitions=3,
                             solvers_duration=0.05, solvers_random_states=20, solvers_passes=1,
                             solvers_callgrind_solves=0)
    return Configuration(frames=10_000, model_scalar_repetitions=10_000,
                         model_batched_repetitions=200, models=model_eval.MODELS,
                         nmpc_duration=4.0, cosim_duration=4.0, cosim_warm_up=0.2,
                         exchange_repetitions=5000, horizons=scaling.HORIZONS,
                         scaling_duration=4.0, substeps=scaling.SUBSTEPS,
                         plant_scalar_repetitions=10_000, plant_batched_repetitions=50)


def run_section(name: str, config: Configuration, args: argparse.Namespace) -> dict:
    if name == "model":
        from benchmarks import model_eval

        return model_eval.run(config.frames, config.model_scalar_repetitions,
                              config.model_batched_repetitions, config.models)
    if name == "nmpc":
        from benchmarks import nmpc

        return nmpc.run(config.nmpc_duration, tuple(args.solvers), args.activation_prediction)
    if name == "cosim":
        from benchmarks import cosim_loop

        return cosim_loop.run(config.cosim_duration, config.cosim_warm_up,
                              config.exchange_repetitions, native=not args.no_native)
    if name == "scaling":
        from benchmarks import model_eval, scaling

        frames = model_eval.trajectory_frames(config.frames)
        return scaling.run(config.horizons, config.scaling_duration, config.substeps,
                           frames["fibre_states"], frames["excitation"],
                           config.plant_scalar_repetitions, config.plant_batched_repetitions)
    if name == "solvers":
        from benchmarks import solvers

        return solvers.run(config.solvers_duration, config.solvers_random_states,
                           config.solvers_passes, config.solvers_callgrind_solves,
                           acados=not (args.no_acados or args.quick),
                           native=not (args.no_native or args.quick))
    raise ValueError(f"section {name!r} is unknown (allowed: {', '.join(SECTIONS)})")


def _serialisable(section: dict) -> dict:
    out = {}
    for key, value in section.items():
        if key in ("figures", "scalars", "goals"):
            out[key] = [item.as_dict() for item in value]
        else:
            out[key] = value
    return out


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    partial.write_text(json.dumps(data, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    partial.replace(path)


def build_parser() -> argparse.ArgumentParser:
    """The command line's options."""
    from benchmarks.nmpc import RUNS
    from controller.nlp.formulation import ACTIVATION_PREDICTIONS

    parser = argparse.ArgumentParser(prog="python -m benchmarks",
                                     formatter_class=DefaultsHelpFormatter,
                                     description="Performance benchmarks: writes a JSON results "
                                     "file and prints a table of median / p99 / max figures.")
    parser.add_argument("--quick", action="store_true",
                        help="tiny configuration (seconds; for tests, numbers not meaningful)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON results file")
    where.add_argument("--update-committed", action="store_true",
                       help=f"write the committed results file instead ({COMMITTED_RESULTS})")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, metavar="SECTION",
                        help=f"run only these sections ({', '.join(SECTIONS)}; default: all)")
    parser.add_argument("--solvers", nargs="+", choices=tuple(RUNS),
                        help="NMPC back-ends of section nmpc (default: ipopt rti rti-qrqp sqp "
                             "rti_aware rti_aware_delay; with "
                             "--quick: ipopt rti, so that no extra solver is compiled)")
    parser.add_argument("--activation-prediction", choices=ACTIVATION_PREDICTIONS,
                        default="excitation", help="NMPC activation prediction of section nmpc")
    parser.add_argument("--no-native", action="store_true",
                        help="skip the all-native FMU loops in sections cosim and solvers")
    parser.add_argument("--no-acados", action="store_true",
                        help="skip the acados anchor of section solvers (its venv is created on "
                             "first use; --quick skips it too)")
    return parser


def parse_arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; ``out`` is the file this run writes (the committed one only with
    ``--update-committed``)."""
    args = build_parser().parse_args(argv)
    if args.update_committed:
        args.out = COMMITTED_RESULTS
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_arguments(argv)
    return guarded(_run, args, argv)


def _run(args: argparse.Namespace, argv: list[str] | None) -> int:
    output_file_folder(args.out, "results file")    # before minutes of measurements
    sections = [s for s in SECTIONS if s in (args.only or SECTIONS)]
    if args.solvers is None:
        args.solvers = ["ipopt", "rti"] if args.quick else ["ipopt", "rti", "rti-qrqp", "sqp",
                                                            "rti_aware", "rti_aware_delay"]
    config = configuration(args.quick)
    core = pin_to_one_core()
    machine = machine_info()
    machine["pinned_core"] = core
    command = "python -m benchmarks " + " ".join(shlex.quote(a) for a in (argv if argv is not None
                                                                          else sys.argv[1:]))
    results: dict = {"schema_version": SCHEMA_VERSION, "command": command.strip(),
                     "quick": args.quick, "configuration": asdict(config),
                     "machine": machine, "sections": {}}
    start = time.perf_counter()
    for name in sections:
        print(f"[benchmarks] {name} ... (load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
        load_start = list(os.getloadavg())
        t0 = time.perf_counter()
        try:
            interrupts.check()      # also a Ctrl-C that CasADi's wrappers swallowed
            section = run_section(name, config, args)
        except (KeyboardInterrupt, Interrupted):    # Ctrl-C: the sections done are kept
            done = list(results["sections"])
            if not done:
                raise Interrupted(f"interrupted in section {name}, the first; nothing written "
                                  f"to {args.out}") from None
            results["interrupted"] = f"in section {name}"
            results["elapsed_s"] = time.perf_counter() - start
            _write_json(args.out, results)
            raise Interrupted(f"interrupted in section {name}; the sections done "
                              f"({', '.join(done)}) are in {args.out}") from None
        data = _serialisable(section)
        data["elapsed_s"] = time.perf_counter() - t0
        data["load_average_start"] = load_start
        data["load_average_end"] = list(os.getloadavg())
        results["sections"][name] = data
    machine["load_average_end"] = list(os.getloadavg())
    machine["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results["elapsed_s"] = time.perf_counter() - start
    results["goals"] = [g for s in results["sections"].values() for g in s["goals"]]
    _write_json(args.out, results)
    print(report.table(results))
    print("\n### Summary\n")
    print(report.summary(results))
    print(f"\nwritten to {args.out}")
    bad = [f["id"] for s in results["sections"].values() for f in s["figures"]
           if not all(math.isfinite(f[k]) and f[k] > 0 for k in ("median", "p99", "max"))]
    if bad:
        print("warning: non-finite or non-positive figures: " + ", ".join(bad), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
