"""``python -m cosim run``: the seed scenario unassisted and assisted through the FMUs."""

from __future__ import annotations

import sys
from pathlib import Path

from cosim import results
from cosim.cli import CONTROLLER_FMU, PLANT_FMU, UserError
from cosim.master.cosimulation import CoSimulation, MasterError, RunResult

#: CLI option -> FMU variable name; each is set on whichever FMU has it.
PLANT_OPTIONS = {"hop_frequency": "hop_frequency", "duty_cycle": "duty_cycle",
                 "body_weight": "body_weight", "contraction_model": "contraction_model"}
CONTROLLER_OPTIONS = {"threshold": "force_threshold", "actuator_limit": "actuator_force_max",
                      "solver": "solver", "activation_prediction": "activation_prediction",
                      "step": "sample_time", "deadline": "solve_deadline"}


def _progress(total_steps: int, label: str):
    """A tqdm bar on stderr that appears only for runs longer than a second (and on a terminal)."""
    from tqdm import tqdm

    bar = tqdm(total=total_steps, desc=label, unit="step", delay=1.0, leave=False,
               disable=None, mininterval=0.25, file=sys.stderr)
    return bar


def _run_one(cosim: CoSimulation, duration: float, label: str, csv_path: Path | None = None,
             extra=None) -> RunResult:
    steps = int(round(duration / cosim.step)) + 1
    bar = _progress(steps, label)
    try:
        return cosim.run(duration, csv_path=csv_path, progress=lambda _k: bar.update(1),
                         extra_columns=extra)
    finally:
        bar.close()


def resolve_fmus(args) -> tuple[Path, Path | None]:
    """The plant and controller FMU paths; the project's own are built if missing or stale."""
    controller_text = args.controller
    use_controller = not (controller_text and controller_text.lower() == "none")
    plant = args.plant
    controller = Path(controller_text) if (use_controller and controller_text) else None
    need_build = plant is None or (use_controller and controller is None)
    if need_build:
        from cosim.export.pythonfmu import build_all

        try:
            build_all(args.fmu_dir, force=False)
        except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
            raise UserError(f"building the FMUs in {args.fmu_dir} failed: {exc}") from None
    plant = plant or args.fmu_dir / PLANT_FMU
    if use_controller:
        controller = controller or args.fmu_dir / CONTROLLER_FMU
    for path in (plant, controller):
        if path is not None and not Path(path).is_file():
            raise UserError(f"FMU not found: {path}")
    return Path(plant), controller


def run_command(args) -> int:
    plant, controller = resolve_fmus(args)
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {out}: {exc.strerror}") from None
    plant_params = {fmu_name: getattr(args, option) for option, fmu_name in PLANT_OPTIONS.items()
                    if getattr(args, option) is not None}
    controller_params = {fmu_name: getattr(args, option)
                         for option, fmu_name in CONTROLLER_OPTIONS.items()
                         if getattr(args, option) is not None}
    threshold, actuator_limit = args.threshold, args.actuator_limit
    try:
        with CoSimulation(plant, None, plant_params, step=args.step, ignore_missing=True) as alone:
            unassisted = _run_one(alone, args.duration, "unassisted",
                                  csv_path=out / "result.csv" if controller is None else None)
        assisted = None
        solver = "none"
        if controller is not None:
            params = {**plant_params, **controller_params}
            with CoSimulation(plant, controller, params, step=args.step, order=args.order,
                              ignore_missing=True) as loop:
                for name in loop.ignored_parameters:
                    print(f"note: no FMU has a parameter {name}; the FMU's own value is used",
                          file=sys.stderr)
                solver = _solver_name(loop, args.solver)
                extra = {f"unassisted_{name}": unassisted.columns[name]
                         for name in ("tendon_force", "activation") if name in unassisted.columns}
                assisted = _run_one(loop, args.duration, "assisted", out / "result.csv", extra)
    except MasterError as exc:
        raise UserError(str(exc)) from None
    summary = results.summarise(assisted, unassisted, threshold, actuator_limit, solver, args.step)
    summary["plant_fmu"] = str(plant)
    summary["controller_fmu"] = str(controller) if controller else None
    summary["order"] = args.order
    results.write_summary(summary, out / "summary.json")
    results.plot_hopping(assisted, unassisted, threshold, out / "hopping.png")
    if not args.quiet:
        print(results.format_table(summary))
        print(f"wrote {out / 'result.csv'}, {out / 'summary.json'}, {out / 'hopping.png'}")
    return 0


def _solver_name(loop: CoSimulation, requested: str | None) -> str:
    """The controller's solver parameter as the FMU holds it (or what was asked)."""
    controller = loop.controller
    variable = controller.variables.get("solver") if controller else None
    if variable is None:
        return requested or "unknown"
    return str(CoSimulation._read(controller, variable))
