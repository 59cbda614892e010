"""``python -m cosim run``: the seed scenario unassisted and assisted through the FMUs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cosim import results, scenario
from cosim.arguments import DefaultsHelpFormatter, add_sensor_noise_options, number, parse_assignment
from cosim.defaults import CONTROLLER_FMU, FMU_DIR, PLANT_FMU, RESULTS_DIR, STEP
from cosim.errors import UserError
from cosim.export.pythonfmu import resolve_fmus
from cosim.files import output_folder
from cosim.master import ORDERS, CoSimulation, RunResult, describe_system
from cosim.master.noise import MeasurementNoise

#: CLI option -> FMU variable name; each is set on whichever FMU has it.
PLANT_OPTIONS = {"hop_frequency": "hop_frequency", "duty_cycle": "duty_cycle",
                 "body_weight": "body_weight", "contraction_model": "contraction_model"}
CONTROLLER_OPTIONS = {"threshold": "force_threshold", "actuator_limit": "actuator_force_max",
                      "solver": "solver", "activation_prediction": "activation_prediction",
                      "deadline": "solve_deadline", "configuration": "configuration"}
#: Values of the scenario that are set on every FMU that has the parameter, given or not (the
#: summary is measured against them); the other options leave the FMU's own value when not given.
SCENARIO_DEFAULTS = {"threshold": 1500.0, "actuator_limit": 1000.0}


def add_parser(subparsers) -> None:
    run = subparsers.add_parser(
        "run", help="run the hopping scenario unassisted and assisted",
        formatter_class=DefaultsHelpFormatter,
        description="Build the FMUs if missing or stale, run the default hopping scenario "
                    "unassisted and assisted, and write result.csv, summary.json and hopping.png.")
    run.add_argument("--plant", type=Path, help=f"plant FMU (default: {FMU_DIR / PLANT_FMU})")
    run.add_argument("--controller", help=f"controller FMU, or 'none' to run the plant alone "
                                          f"(default: {FMU_DIR / CONTROLLER_FMU})")
    run.add_argument("--duration", type=number(0, 3600, unit="s"), default=4.0,
                     help="simulated time [s] (default 4)")
    run.add_argument("--step", type=number(0, 1, unit="s"), default=STEP,
                     help="communication step [s] (default 0.001)")
    run.add_argument("--threshold", type=number(0, 1e5, unit="N"),
                     help=f"tendon force threshold [N] (default {SCENARIO_DEFAULTS['threshold']:g})")
    run.add_argument("--actuator-limit", type=number(0, 1e5, low_inclusive=True, unit="N"),
                     help=f"actuator force limit [N] (default "
                          f"{SCENARIO_DEFAULTS['actuator_limit']:g})")
    run.add_argument("--hop-frequency", type=number(0, 20, unit="Hz"),
                     help="excitation frequency [Hz] (default: the plant's, 2.5)")
    run.add_argument("--duty-cycle", type=number(0, 0.999999),
                     help="excitation duty cycle in (0, 1) (default: the plant's, 0.1)")
    run.add_argument("--body-weight", type=number(0, 1e5, unit="N"),
                     help="body weight W [N] (default: the plant's, 700)")
    run.add_argument("--solver", help="NMPC back-end: rti (real-time, default) or ipopt")
    run.add_argument("--deadline", type=number(0, 10, low_inclusive=True, unit="s"),
                     help="NMPC solve-time budget [s]: a slower solve applies the previous plan "
                          "(default: the controller's, 0.001; 0: none, so that results do not "
                          "depend on the machine's load)")
    run.add_argument("--activation-prediction", help="NMPC activation over the horizon: "
                                                     "excitation (default) or held")
    run.add_argument("--contraction-model",
                     help="plant contraction model: linearised (default), regression, undamped, "
                          "full_range, ceinms, degroote")
    run.add_argument("--configuration",
                     help="NMPC configuration: paper, default, actuator_aware, robust (default: "
                          "the controller's, default)")
    run.add_argument("--set", dest="assignments", metavar="NAME=VALUE", action="append",
                     type=parse_assignment, default=[],
                     help="a start value by FMU variable name, on every FMU that has a parameter "
                          "or input of that name; plant.NAME=VALUE or controller.NAME=VALUE for "
                          "one FMU only, which wins (repeatable; default: none), e.g. --set "
                          "actuator_time_constant=0.02 --set controller.actuator_time_constant=0")
    run.add_argument("--disconnect", metavar="NAME", action="append", default=[],
                     help="leave an optional controller input unconnected although the plant has "
                          "the output, e.g. applied_actuator_force: no force sensor (repeatable; "
                          "default: none)")
    add_sensor_noise_options(run)
    run.add_argument("--order", choices=ORDERS, default="gauss-seidel",
                     help="master step order (default gauss-seidel)")
    run.add_argument("--out", type=Path, default=RESULTS_DIR,
                     help="output folder (default results/)")
    run.add_argument("--fmu-dir", type=Path, default=FMU_DIR,
                     help=f"where the project's FMUs are built (default {FMU_DIR})")
    run.add_argument("--quiet", action="store_true", help="print no table")
    run.set_defaults(execute=execute)


def _progress(total_steps: int, label: str):
    """A tqdm bar on stderr that appears only for runs longer than a second (and on a terminal)."""
    from tqdm import tqdm

    return tqdm(total=total_steps, desc=label, unit="step", delay=1.0, leave=False,
                disable=None, mininterval=0.25, file=sys.stderr)


def _run_one(cosim: CoSimulation, duration: float, label: str, csv_path: Path | None = None,
             extra=None, hooks=()) -> RunResult:
    steps = int(round(duration / cosim.step)) + 1
    bar = _progress(steps, label)
    try:
        return cosim.run(duration, csv_path=csv_path, progress=lambda _k: bar.update(1),
                         extra_columns=extra, hooks=hooks)
    finally:
        bar.close()


#: What ``run`` writes into ``--out``.
RESULT_CSV, UNASSISTED_CSV, SUMMARY, FIGURE = ("result.csv", "unassisted.csv", "summary.json",
                                               "hopping.png")


def _require_tendon_force(plant: Path, system) -> None:
    if "tendon_force" not in system.plant.names("output"):
        raise UserError(f"{plant}: the plant has no output tendon_force (the run's figures are "
                        "those of the tendon force)")


#: ``--set`` prefixes of a per-component value.
_COMPONENTS = ("plant", "controller")


def _assignments(pairs: list[tuple[str, str]]) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """``--set`` values: (on every FMU that has the name, {"plant"|"controller": values})."""
    shared: dict[str, str] = {}
    own: dict[str, dict[str, str]] = {}
    for name, value in pairs:
        component, dot, rest = name.partition(".")
        if dot and component in _COMPONENTS:
            own.setdefault(component, {})[rest] = value
        else:
            shared[name] = value
    return shared, own


def _refuse_unknown(names, system, what: str = "--set") -> None:
    unknown = [n for n in names if n in system.ignored_parameters]
    if unknown:
        raise UserError(f"{what}: no FMU has a parameter or input named {', '.join(unknown)}")


def execute(args: argparse.Namespace) -> int:
    out = output_folder(args.out)      # before the build and the runs: a bad folder costs nothing
    plant, controller = resolve_fmus(args.plant, args.controller, args.fmu_dir)
    assigned, assigned_own = _assignments(args.assignments)
    options = {fmu_name: option for option, fmu_name in {**PLANT_OPTIONS, **CONTROLLER_OPTIONS}.items()}
    for name in [*assigned, *(n for values in assigned_own.values() for n in values)]:
        if name in options:   # the summary's figures are measured against the option's value
            raise UserError(f"--set {name}: use --{options[name].replace('_', '-')}")
    if controller is None and "controller" in assigned_own:
        raise UserError("--set controller.NAME=VALUE: there is no controller (--controller none)")
    if controller is None and args.disconnect:
        raise UserError("--disconnect: there is no controller (--controller none)")
    if controller is None and args.sensor_noise:
        raise UserError("--sensor-noise: there is no controller (--controller none)")
    plant_params = {fmu_name: getattr(args, option) for option, fmu_name in PLANT_OPTIONS.items()
                    if getattr(args, option) is not None}
    plant_params.update(assigned)
    given = {fmu_name for option, fmu_name in CONTROLLER_OPTIONS.items()
             if getattr(args, option) is not None}
    for option, value in SCENARIO_DEFAULTS.items():
        if getattr(args, option) is None:
            setattr(args, option, value)
    controller_params = {fmu_name: getattr(args, option)
                         for option, fmu_name in CONTROLLER_OPTIONS.items()
                         if getattr(args, option) is not None}
    threshold, actuator_limit = args.threshold, args.actuator_limit
    alone = describe_system(plant, None, plant_params, step=args.step, ignore_missing=True,
                            component_parameters={k: v for k, v in assigned_own.items()
                                                  if k == "plant"})
    if controller is None:
        _refuse_unknown(assigned, alone)
    _require_tendon_force(plant, alone)
    system = alone
    noise = None
    if controller is not None:     # described before the runs: a bad value costs nothing
        system = describe_system(plant, controller, {**plant_params, **controller_params},
                                 step=args.step, ignore_missing=True,
                                 component_parameters=assigned_own,
                                 disconnected=tuple(args.disconnect))
        _refuse_unknown(assigned, system)
        try:     # without noise no input needs a scale (a controller FMU of other inputs)
            noise = MeasurementNoise(args.sensor_noise, args.noise_seed,
                                     names=system.to_controller if args.sensor_noise else ())
        except ValueError as exc:
            raise UserError(f"--sensor-noise: {exc}") from None
    # every row of both runs goes to disk as it is computed: an interrupted or failed run keeps
    # them (the unassisted run in unassisted.csv, the assisted one in result.csv)
    with CoSimulation(alone) as loop:
        unassisted = _run_one(loop, args.duration, "unassisted",
                              csv_path=out / (RESULT_CSV if controller is None else UNASSISTED_CSV))
        record = scenario.record(loop, args.duration) if controller is None else None
    assisted = None
    solver = "none"
    columns = list(unassisted.columns)
    if controller is not None:
        for name in system.ignored_parameters:
            if name in given:   # a default the user's FMU does not have is no news
                print(f"note: no FMU has a parameter {name}; the FMU's own value is used",
                      file=sys.stderr)
        with CoSimulation(system, order=args.order) as loop:
            solver = (str(loop.controller.get_value("solver"))
                      if "solver" in loop.controller.variables else args.solver or "unknown")
            extra = {f"unassisted_{name}": unassisted.columns[name]
                     for name in ("tendon_force", "activation") if name in unassisted.columns}
            assisted = _run_one(loop, args.duration, "assisted", out / RESULT_CSV, extra,
                                hooks=[noise] if noise.fraction > 0.0 else [])
            record = scenario.record(loop, args.duration)
        columns = [*assisted.columns, *extra]
    summary = results.summarise(assisted, unassisted, threshold, actuator_limit, solver,
                                args.step)
    summary["plant_fmu"] = str(plant)
    summary["controller_fmu"] = str(controller) if controller else None
    summary["order"] = args.order
    summary["sensor_noise"] = noise.summary() if noise is not None else None
    summary.update(record)
    summary["column_units"] = results.column_units(system, columns)
    summary["files"] = {"result": RESULT_CSV,
                        "unassisted": UNASSISTED_CSV if controller is not None else RESULT_CSV,
                        "figure": FIGURE}
    results.write_summary(summary, out / SUMMARY)
    results.plot_hopping(assisted, unassisted, threshold, out / FIGURE)
    if not args.quiet:
        print(results.format_table(summary))
        written = [out / RESULT_CSV, *([out / UNASSISTED_CSV] if controller else []),
                   out / SUMMARY, out / FIGURE]
        print(f"wrote {', '.join(str(p) for p in written)}")
    return 0
