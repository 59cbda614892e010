"""``python -m cosim population``: the controllers side by side on a virtual population.

Draws the subjects (:mod:`.subjects`), runs each one's task (:mod:`.run`: the leg alone for its
threshold, then the robust NMPC, the predictive PD, the yardstick and on the first ``--oracle``
subjects the oracle) in this process or on a local Dask cluster (``--dask``, the sweep's
:class:`cosim.studies.sweep.cluster.Cluster`: worker processes that never receive the Ctrl-C),
and writes into ``--out``: ``subjects.csv`` (a row per subject and controller, appended and
flushed as subjects finish: :class:`cosim.studies.sweep.table.Table`), ``summary.json``
(:mod:`.summary`), ``report.md`` (:mod:`.report`) and the figures (:mod:`.figures`).

Resumable as the sweep is: the rows already in ``subjects.csv`` (of the same population: its
digest, :attr:`.run.PopulationOptions.digest`) are not run again, so after a Ctrl-C (the finished
subjects kept, exit 130) the same command goes on where it stopped; a larger ``--subjects`` or
``--oracle`` adds the missing rows. A folder that holds another population is refused.

``--native`` builds the native FMUs into ``--fmu-dir`` (:func:`cosim.studies.cases.native.
build_native`) and adds the robust NMPC's native twin "robust_native" (:mod:`.native`): its
rows carry their comparison with the robust NMPC's run (the columns :data:`.run.TWIN_COLUMNS`,
so its ``subjects.csv`` has them too), and the report its section "Native vs PythonFMU".
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from cosim.arguments import DefaultsHelpFormatter, number, whole
from cosim.defaults import FMU_DIR
from cosim.errors import UserError
from cosim.files import output_folder, write_json
from cosim.master import Interrupted, interrupts
from cosim.studies.cases import native
from cosim.studies.population import figures, report, summary
from cosim.studies.population.run import (
    COLUMNS,
    NATIVE,
    TWIN_COLUMNS,
    TWIN_OF,
    PopulationOptions,
    point_id,
    pulses_of,
    subject_rows,
)
from cosim.studies.population.subjects import Subject, draw_subjects
from cosim.studies.sweep.cluster import local_results
from cosim.studies.sweep.table import Table

TABLE_FILE = "subjects.csv"
SUMMARY_FILE = "summary.json"
REPORT_FILE = "report.md"
#: --quick: subjects and hops (at most 5 minutes on 2 cores, measured in the README); the same
#: hops as the full population, so its subjects are the full population's first ones.
QUICK = (24, 6)
#: The full population: subjects and hops.
FULL = (200, 6)


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "population", formatter_class=DefaultsHelpFormatter,
        help="the robust NMPC, the predictive PD and the bang-bang yardstick on a virtual "
             "population of subjects",
        description="Draw virtual subjects (F0 coupled to body mass, l_opt, l_Ts, tendon "
                    "strain, fibre type, pennation, body weight, hop frequency, excitation "
                    "amplitude; docs/population.md), threshold = F x each subject's unassisted "
                    "worst peak after hop 1, and run the controllers side by side; writes "
                    "DIR/subjects.csv, DIR/summary.json, DIR/report.md and figures. The rows "
                    "already in DIR/subjects.csv are kept: the same command resumes.")
    parser.add_argument("--subjects", type=whole(1, 100000), default=None, metavar="N",
                        help=f"how many subjects (default {FULL[0]}, {QUICK[0]} with --quick)")
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK[0]} subjects, {QUICK[1]} hops each (a few minutes)")
    parser.add_argument("--hops", type=whole(3, 100), default=None, metavar="N",
                        help=f"hops simulated per subject after the onset (default {FULL[1]}; "
                             "the goal counts hops 1 .. N-1: hop 0 starts from standing)")
    parser.add_argument("--dask", action="store_true",
                        help="run the subjects on a local Dask cluster (default: in this process)")
    parser.add_argument("--workers", type=whole(1, 64), default=2,
                        help="Dask worker processes with --dask")
    parser.add_argument("--threshold-fraction", type=number(0.0, 2.0), default=0.85, metavar="F",
                        help="threshold = F x each subject's unassisted worst peak after hop 1")
    parser.add_argument("--hop-variability", action="store_true",
                        help="each hop's period (CV 5 %%) and amplitude (CV 10 %%) drawn")
    parser.add_argument("--sensor-noise", type=number(0.0, 1.0, low_inclusive=True), default=0.0,
                        metavar="F", help="white noise on every measurement, sigma = F x the "
                                          "signal's scale (cosim.master.noise; default 0: exact)")
    parser.add_argument("--actuator-lag-max", type=number(0.0, 0.2, low_inclusive=True, unit="s"),
                        default=0.0, metavar="S",
                        help="an unmodelled actuator lag per subject drawn from [0, S] s "
                             "(default 0: an ideal actuator)")
    parser.add_argument("--oracle", type=whole(0, 100000), default=0, metavar="K",
                        help="also run the oracle on the first K subjects (slow; ideal "
                             "actuators only; default 0: none)")
    parser.add_argument("--seed", type=whole(0, 2**31 - 1), default=2026,
                        help="the population's seed (subjects, hops, noise)")
    parser.add_argument("--out", type=Path, default=Path("results/population"), metavar="DIR",
                        help="output folder")
    parser.add_argument("--native", action="store_true",
                        help="also build the native FMUs into --fmu-dir and run the native "
                             f"controller FMU as a column '{NATIVE}' beside the robust NMPC "
                             "(its start values, the same loop); the report compares the two "
                             "subject by subject (default: off)")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR, metavar="DIR",
                        help="where --native builds the native FMUs")
    parser.set_defaults(execute=execute, interrupted_hint="the subjects done so far are in "
                        "subjects.csv: run the same command again to resume")


def options_of(args: argparse.Namespace, native_fmu: str = "") -> PopulationOptions:
    """The study's options (a UserError names a refused value); ``native_fmu``: the native
    controller FMU's path with ``--native``."""
    count, hops = QUICK if args.quick else FULL
    count = args.subjects if args.subjects is not None else count
    hops = args.hops if args.hops is not None else hops
    if args.oracle > count:
        raise UserError(f"--oracle {args.oracle} is more than --subjects {count}")
    try:
        return PopulationOptions(subjects=count, seed=args.seed,
                                 threshold_fraction=args.threshold_fraction,
                                 hop_variability=args.hop_variability,
                                 sensor_noise=args.sensor_noise,
                                 actuator_lag_max=args.actuator_lag_max, oracle=args.oracle,
                                 hops=hops, native_fmu=native_fmu)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def table_columns(path: Path, native_column: bool) -> list[str]:
    """The header of ``subjects.csv``: :data:`.run.COLUMNS`, and :data:`.run.TWIN_COLUMNS` with
    the native column or where the file already has them (a run without ``--native`` resumes a
    folder made with it). A file without them cannot take the native rows: a UserError."""
    with_twin = COLUMNS + TWIN_COLUMNS
    if path.exists():
        with open(path, newline="", encoding="utf-8") as handle:
            header = next(csv.reader(handle), [])
        if header == with_twin:
            return with_twin
        if native_column and header == COLUMNS:
            raise UserError(f"{path} was made without --native: its columns cannot hold the "
                            "native column's rows; choose another --out or leave out --native")
    return with_twin if native_column else COLUMNS


def pending_tasks(subjects: Sequence[Subject], options: PopulationOptions,
                  done: set[str]) -> list[tuple[Subject, tuple[str, ...]]]:
    """(subject, the controllers whose rows are missing) of every subject with any missing."""
    tasks = []
    for s in subjects:
        missing = tuple(c for c in options.controllers_of(s.index)
                        if point_id(options, s.index, c) not in done)
        if missing:
            tasks.append((s, missing))
    return tasks


def run_tasks(tasks: Sequence[tuple[Subject, tuple[str, ...]]], options: PopulationOptions,
              dask: bool, workers: int) -> Iterator[list[dict[str, Any]]]:
    """The rows of each task as it finishes (in this process: in order; on Dask: any order).
    A Ctrl-C raises :class:`Interrupted` between subjects (on Dask, the rest is cancelled)."""
    if not tasks:          # nothing left: no cluster to start
        return
    if not dask:
        for subject, controllers in tasks:
            interrupts.check()
            yield subject_rows(subject, options, controllers)
        return
    work = {s.index: (subject_rows, s, options, c) for s, c in tasks}
    for _subject, rows in local_results(workers, work, "a subject"):
        yield rows


def execute(args: argparse.Namespace, argv: Sequence[str] | None = None) -> int:
    options = options_of(args)
    subjects = draw_subjects(options.subjects, options.seed, options.actuator_lag_max)
    try:
        pulses_of(subjects[0], options)     # the variability's values, refused by name
    except (TypeError, ValueError) as exc:
        raise UserError(f"--hop-variability: {exc}") from None
    out = output_folder(args.out)
    if getattr(args, "native", False):
        try:
            native.build_native(args.fmu_dir)
        except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
            raise UserError(f"building the native FMUs in {args.fmu_dir} failed: {exc}") from None
        options = options_of(args, str((Path(args.fmu_dir) / native.NATIVE_FMU).resolve()))
    # the sweep's table: header fixed, a cut last line dropped, rows flushed as they come
    table = Table(out / TABLE_FILE, table_columns(out / TABLE_FILE, options.native))
    others = {r["population_digest"] for r in table.rows} - {options.digest}
    if others:
        raise UserError(f"{out / TABLE_FILE} holds another population (other seed, hops, "
                        "threshold fraction, variability, noise or lags); choose another --out")
    tasks = pending_tasks(subjects, options, table.done(retry_failed=False))
    command = "python -m cosim " + shlex.join(["population", *(argv or _argv())])
    print(f"population: {options.subjects} subjects, {len(tasks)} to run"
          f"{f' on {args.workers} Dask workers' if args.dask and tasks else ''}", file=sys.stderr)
    started = time.perf_counter()
    interrupted = False
    with interrupts.deferred():
        try:
            with table.appender() as append:
                for rows in run_tasks(tasks, options, args.dask, args.workers):
                    for row in rows:
                        append(row)
                    print(_progress(rows), file=sys.stderr, flush=True)
        except (KeyboardInterrupt, Interrupted):
            interrupted = True
        interrupted = interrupted or interrupts.requested()
        interrupts.clear()
    wall = time.perf_counter() - started
    wanted = {point_id(options, s.index, c) for s in subjects for c in options.controllers_of(s.index)}
    rows = [summary.typed(r) for r in table.rows if r["point_id"] in wanted]
    options_json = {**{k: getattr(options, k) for k in options.__dataclass_fields__},
                    "digest": options.digest}
    result = summary.summarise(rows, options.columns, options_json,
                               twin=(NATIVE, TWIN_OF) if options.native else None)
    result.update(command=command, wall_time_s=wall, subjects_run_now=len(tasks),
                  complete=not interrupted)
    written = figures.plot_all(rows, options.columns, out)
    write_json(out / SUMMARY_FILE, result)
    (out / REPORT_FILE).write_text(report.render(result, command, written, wall),
                                   encoding="utf-8")
    if interrupted:
        raise Interrupted(f"interrupted with {result['subjects']} of {options.subjects} subjects "
                          f"in {out / TABLE_FILE}: run the same command again to resume")
    print(report.summary_table(result))
    print(f"wrote {out / TABLE_FILE}, {out / SUMMARY_FILE}, {out / REPORT_FILE}"
          + "".join(f", {out / f}" for f in written))
    return 0


def _progress(rows: list[dict[str, Any]]) -> str:
    cells = [f"{r['controller']} {r['worst_ratio']:.3f}{' HARM' if r['harm'] else ''}"
             if r["status"] == "ok" else f"{r['controller']} {r['status']}" for r in rows]
    return f"subject {rows[0]['subject']}: " + ", ".join(cells)


def _argv() -> list[str]:
    args = sys.argv[1:]
    return args[1:] if args else []


__all__ = ["FULL", "QUICK", "REPORT_FILE", "SUMMARY_FILE", "TABLE_FILE", "add_parser", "execute",
           "options_of", "pending_tasks", "run_tasks", "table_columns"]
