"""The options and the flow that ``python -m cosim compare`` and ``python -m cosim mismatch`` share.

Both take ``--quick`` (a grid small enough for a CI test), ``--medium``, ``--out DIR``,
``--dask`` (a local Dask cluster of ``--workers`` processes), ``--fmu-dir DIR``, ``--native`` (the
native controller FMU as a column beside the controllers :data:`cosim.studies.cases.native.
NATIVE_CONFIGURATIONS` names, compared case by case: :mod:`cosim.studies.cases.twins`); both
build the project's FMUs if they are missing or stale, run their grid through
:mod:`cosim.studies.cases`, and write ``DIR/<study>.json``, ``DIR/report.md`` and
``DIR/heatmaps.png``. A Ctrl-C keeps the groups that finished (written, then exit 130).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from cosim.arguments import add_sensor_noise_options, whole
from cosim.defaults import FMU_DIR
from cosim.errors import UserError
from cosim.export.pythonfmu import build_all
from cosim.files import output_folder, write_json
from cosim.master import Interrupted
from cosim.master.noise import SIGNAL_SCALES, MeasurementNoise, derived_seed
from cosim.studies.cases import native, report, twins
from cosim.studies.cases.parallel import run_all
from cosim.studies.cases.runner import GOAL_TOLERANCE, ControllerSpec, Scenario

#: The signals whose sigma the JSON records (every one a controller FMU can receive).
_SCALED = tuple(SIGNAL_SCALES)


@dataclass(frozen=True)
class Study:
    """What a command runs.

    Attributes:
        name: "compare" or "mismatch" (the JSON's file name).
        title: the report's title.
        groups: the scenario groups of the size asked for (each a list, same plant).
        controllers: the controllers.
        notes: markdown paragraphs of the report (what the grid is, what the oracle is, ...).
        options: the command's own options -> keyword arguments of ``groups``.
    """

    name: str
    title: str
    groups: Callable[..., list[list[Scenario]]]
    controllers: Callable[[str], list[ControllerSpec]]
    notes: Callable[[dict[str, Any]], list[str]]
    options: Callable[[argparse.Namespace], dict[str, Any]] = lambda _args: {}


def add_options(parser: argparse.ArgumentParser, default_out: str) -> None:
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_const", const="quick", dest="size",
                      help="the small grid (a CI test: well under a minute)")
    size.add_argument("--medium", action="store_const", const="medium", dest="size",
                      help="the medium grid (minutes)")
    parser.set_defaults(size="full")
    parser.add_argument("--out", type=Path, default=Path(default_out),
                        help=f"output folder (default {default_out})")
    parser.add_argument("--dask", action="store_true",
                        help="run the scenario groups on a local Dask cluster (default: off, "
                             "in this process)")
    parser.add_argument("--workers", type=whole(1, 64), default=2,
                        help="Dask worker processes with --dask (default 2)")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR,
                        help=f"where the project's FMUs are built (default {FMU_DIR})")
    parser.add_argument("--native", action="store_true",
                        help="also build the native FMUs into the FMU folder and run the native "
                             "controller FMU as a column '<name>_native' beside each NMPC with "
                             f"configuration {' / '.join(native.NATIVE_CONFIGURATIONS)}; the "
                             "report compares the two case by case (default: off)")
    add_sensor_noise_options(parser)


def with_sensor_noise(groups: list[list[Scenario]], fraction: float,
                      seed: int) -> list[list[Scenario]]:
    """Every scenario with the sensor noise ``fraction``; a group's scenarios (one plant and
    excitation, the actuator known or not) share a seed derived from ``seed`` and the group's
    first case, so they differ only in what the controller is told."""
    if fraction == 0.0:
        return groups
    return [[replace(s, sensor_noise=fraction, noise_seed=derived_seed(seed, group[0].name))
             for s in group] for group in groups]


def execute(study: Study, args: argparse.Namespace, argv: Sequence[str] | None = None) -> int:
    out = output_folder(args.out)          # before the build and the study
    native_column = bool(getattr(args, "native", False))
    try:
        build_all(args.fmu_dir, force=False)
        if native_column:
            native.build_native(args.fmu_dir)
    except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
        raise UserError(f"building the FMUs in {args.fmu_dir} failed: {exc}") from None
    options = study.options(args)
    groups = with_sensor_noise(study.groups(args.size, **options), args.sensor_noise,
                               args.noise_seed)
    controllers = study.controllers(args.size)
    if native_column:
        controllers = native.with_native_columns(controllers)
    runs = sum(len(g) for g in groups)
    print(f"{study.name}: {runs} scenarios in {len(groups)} groups x {len(controllers)} "
          f"controllers ({args.size} grid{', on Dask' if args.dask else ''})", file=sys.stderr)

    def progress(entries: list[dict[str, Any]]) -> None:
        for e in entries:
            cells = []
            for name, r in e["controllers"].items():
                if "worst_peak_ratio" in r:
                    cells.append(f"{name} {r['worst_peak_ratio']:.3f}{' HARM' if r['harm'] else ''}")
                else:
                    cells.append(f"{name} {report.not_run(r)}")
            print(f"{e['name']}: " + ", ".join(cells), file=sys.stderr, flush=True)

    started = time.perf_counter()
    done: list[dict[str, Any]] = []
    interrupted = None
    try:
        entries = run_all(groups, controllers, args.fmu_dir, dask=args.dask,
                          workers=args.workers, progress=progress, done=done)
    except (KeyboardInterrupt, Interrupted):
        entries, interrupted = done, "interrupted"
    result = {"study": study.name, "grid": args.size,
              "command": "python -m cosim " + shlex.join([study.name, *(argv or _argv())]),
              "goal_tolerance": GOAL_TOLERANCE, "options": options,
              "sensor_noise": {"fraction": args.sensor_noise, "seed": args.noise_seed,
                               "sigma": MeasurementNoise(args.sensor_noise, names=_SCALED).sigma,
                               "case_seeds": "derived_seed(seed, the group's first case name); "
                                             "the oracle takes the plant's state (no noise)"},
              "controllers": [c.name for c in controllers],
              "controller_specs": [{"name": c.name, "fmu": c.fmu or "none (library-level oracle)",
                                    "parameters": dict(c.parameters),
                                    "told_the_actuator": c.actuator_aware}
                                   | ({"native_twin_of": c.twin_of} if c.twin_of else {})
                                   for c in controllers],
              "scenarios": entries, "wall_time_s": time.perf_counter() - started,
              "dask": bool(args.dask)}
    if native_column:
        result["native_vs_pythonfmu"] = twins.summary(_twin_cases(entries))
    if interrupted:
        result["interrupted"] = f"interrupted after {len(entries)} of {runs} scenarios"
    json_path = write_json(out / f"{study.name}.json", result)
    heatmaps = out / "heatmaps.png"
    plotted = bool(entries) and report.plot_heatmaps(result, heatmaps, study.title)
    text = render(study, result, heatmaps.name if plotted else None)
    md_path = out / "report.md"
    md_path.write_text(text, encoding="utf-8")
    if interrupted:
        raise Interrupted(f"{result['interrupted']}; they are in {md_path} and {json_path}")
    print(report.summary_table(result))
    print(f"wrote {json_path}, {md_path}" + (f", {heatmaps}" if plotted else ""))
    return 0


def _argv() -> list[str]:
    args = sys.argv[1:]
    return args[1:] if args else []


def render(study: Study, result: dict[str, Any], heatmaps: str | None) -> str:
    lines = [f"# {study.title}", "", f"`{result['command']}` ({result['grid']} grid, "
             f"{len(result['scenarios'])} scenarios, {result['wall_time_s']:.0f} s wall"
             f"{', Dask' if result['dask'] else ''}).", ""]
    if result.get("interrupted"):
        lines += [f"**Incomplete**: {result['interrupted']}.", ""]
    noise = result.get("sensor_noise", {})
    if noise.get("fraction"):
        sigma = ", ".join(f"{name} {value:.3g}" for name, value in noise["sigma"].items())
        lines += [f"Sensor noise on every controller input: sigma = {noise['fraction']:g} x each "
                  f"signal's scale ({sigma}; SI units), seed {noise['seed']} (each group its "
                  "own seed derived from it; the oracle takes the plant's state).", ""]
    lines += study.notes(result)
    lines += ["", "## Per controller", "", report.summary_table(result), ""]
    if heatmaps:
        lines += [f"![heatmaps]({heatmaps})", ""]
    lines += ["## Per case", "", report.case_table(result), ""]
    if "native_vs_pythonfmu" in result:
        lines += twins.section(result["native_vs_pythonfmu"], _twin_cases(result["scenarios"]),
                               native.NATIVE_FMU)
    failed = report.failures(result)
    if failed:
        lines += ["## Failed runs", "", *failed, ""]
    return "\n".join(lines)


def _twin_cases(entries: list[dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    """(case name, its native twins' comparisons) of every case that has any."""
    return [(e["name"], e["native_vs_pythonfmu"]) for e in entries if e.get("native_vs_pythonfmu")]


__all__ = ["Study", "add_options", "execute", "render", "with_sensor_noise"]
