"""``python -m cosim sweep``: parameter sweeps of the closed loop on Dask, laptop to cluster.

Every combination of the grid runs the unassisted loop (plant alone) and the assisted loop
(plant + NMPC), each point one dask task. Rows go to ``OUT/sweep.csv`` as points finish, so an
interrupted sweep keeps what it computed, and a second run of the same command skips the points
already in the table (resumable). A point that fails is a row with ``status = failed`` and its
error; the sweep goes on. ``OUT/sweep_summary.png`` plots the peak tendon force (unassisted and
assisted) and the actuator work against each parameter that varies; ``OUT/sweep.json`` records
the sweep's settings, counts and throughput.

Where it runs: a ``LocalCluster`` of worker *processes* (``--workers N``, one thread each) by
default, or any ``dask.distributed`` scheduler (``--scheduler tcp://HOST:PORT``). PythonFMU FMUs
share one interpreter and one GIL per process, so threads would not run in parallel
(``docs/background.md`` section 3). The FMU files travel to the workers inside a worker
plugin (:class:`cosim.studies.sweep.worker.SweepWorkerPlugin`); each worker instantiates them once and
resets them between points (same section). Workers need this project installed. Use a fresh
cluster after rebuilding the FMUs: the interpreter of a worker keeps the packages the first FMUs
imported (same section).

Grid syntax (``--grid`` takes one or more): ``NAME=START:STOP:COUNT`` (COUNT >= 2 values from
START to STOP, evenly spaced), ``NAME=V1,V2,...`` or ``NAME=V`` (a fixed start value, e.g.
``solve_deadline=0``). NAME is ``threshold`` (the controller's ``force_threshold``),
``actuator_limit`` (``actuator_force_max``) or any parameter of the plant or controller FMU
(``hop_frequency``, ``duty_cycle``, ``body_weight``, ``max_isometric_force``,
``tendon_slack_length``, ``contraction_model``, ...). Plant parameters that the controller also
has are copied to it by the master, so the NMPC's inner model follows the plant.

The table (one row per point): ``point_id``, the inputs (the standard ones always, from the
FMUs' defaults where not swept), ``duration_s``, ``step_s``, ``order``, ``fmu_digest``,
``status``, ``error`` and the figures of :data:`cosim.studies.sweep.worker.FIGURE_COLUMNS`: overall peak
tendon force and the per-hop peaks after the first (space-separated, complete hops only), the
actuator's peak, impulse and positive/negative work, the NMPC solve-time median/p99/max [us],
deadline misses and solver failures, then wall times, ``cpu_time_s`` (the CPU time the point
took: its cost, whatever else the machine runs), the worker and ``instance_run`` (the how-manyth
point on the worker's current FMU instances, 1 = just instantiated).

The NMPC FMU's default ``solve_deadline`` (1 ms of wall clock; a late solve applies the previous
plan) would make the figures depend on the load of whichever machine ran a point, so a sweep
sets ``solve_deadline=0`` (no deadline) unless the grid names it (:data:`SWEEP_DEFAULTS`; it is
then a column of the table). Solve times and deadline misses (solves over one sample) are
measured either way and do depend on the machine.

The command, one job per module: :mod:`.grid` (the ``--grid`` syntax and the FMUs' parameters),
:mod:`.plan` (the points, their ids and the table's columns), :mod:`.table` (``sweep.csv``),
:mod:`.cluster` (Dask: the cluster, submitting the points, Ctrl-C), :mod:`.plot`
(``sweep_summary.png``), :mod:`.worker` (a point on a worker: the runs and their figures);
this module holds the command itself (its options, the sweep, ``sweep.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from cosim.arguments import DefaultsHelpFormatter, number, whole
from cosim.defaults import CONTROLLER_FMU, FMU_DIR, PLANT_FMU, STEP
from cosim.errors import UserError
from cosim.export.pythonfmu import resolve_fmus
from cosim.files import output_folder, write_json
from cosim.master import ORDERS, Interrupted, interrupts
from cosim.studies.sweep.cluster import Cluster, run_points
from cosim.studies.sweep.grid import GridError, fmu_parameters, parse_grid, typed_axes, with_sweep_defaults
from cosim.studies.sweep.plan import fmu_digest, input_columns, plan_points, table_columns
from cosim.studies.sweep.plot import PLOT_FILE, plot_summary
from cosim.studies.sweep.table import TABLE_FILE, Table, table_row

META_FILE = "sweep.json"
#: A grid with more points to run than this is refused unless ``--max-points`` allows them.
MAX_POINTS = 2000


# ---------------------------------------------------------------- the command
def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep", help="parameter sweeps of the closed loop on Dask",
        formatter_class=DefaultsHelpFormatter,
        description="Run every combination of a parameter grid unassisted and assisted on Dask; "
                    "write OUT/sweep.csv (one row per point), OUT/sweep_summary.png and "
                    "OUT/sweep.json. Points already in the table are skipped, so the same command "
                    "resumes a sweep.",
        epilog="GRID items: NAME=START:STOP:COUNT (evenly spaced), NAME=V1,V2,... or NAME=V "
               "(fixed). NAME: threshold, actuator_limit, hop_frequency, duty_cycle, body_weight, "
               "max_isometric_force, tendon_slack_length or any other parameter of the FMUs. The "
               "NMPC's wall-clock solve_deadline is 0 (none) unless given, so that figures do not "
               "depend on the machine's load.")
    parser.add_argument("--grid", nargs="+", required=True, metavar="NAME=SPEC",
                        help="the parameters and their values (see below)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="a dask.distributed scheduler, e.g. tcp://127.0.0.1:8786 (default: "
                             "a local cluster of --workers processes)")
    parser.add_argument("--workers", type=whole(1, 1024), default=None,
                        help=f"worker processes of the local cluster (default {os.cpu_count() or 1},"
                             f" the cores)")
    parser.add_argument("--out", type=Path, default=Path("results/sweep"),
                        help="output folder (default results/sweep)")
    parser.add_argument("--duration", type=number(0, 3600, unit="s"), default=4.0,
                        help="simulated time of each run [s] (default 4)")
    parser.add_argument("--step", type=number(0, 1, unit="s"), default=STEP,
                        help="communication step [s] (default 0.001)")
    parser.add_argument("--order", choices=ORDERS, default="gauss-seidel",
                        help="master step order (default gauss-seidel)")
    parser.add_argument("--plant", type=Path, help=f"plant FMU (default: {FMU_DIR / PLANT_FMU})")
    parser.add_argument("--controller", help=f"controller FMU, or 'none' for unassisted runs only "
                                             f"(default: {FMU_DIR / CONTROLLER_FMU})")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR,
                        help=f"where the project's FMUs are built (default {FMU_DIR})")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run the points that failed before again (default: skip them too)")
    parser.add_argument("--max-points", type=whole(1, 10**9), default=MAX_POINTS,
                        help="refuse a grid with more points to run than this")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")
    parser.set_defaults(execute=execute, interrupted_hint="the points done so far are in the "
                        "table: run the same command again to resume")


def execute(args: argparse.Namespace) -> int:
    """``python -m cosim sweep ARGS``: 0 when every point has a row (UserError otherwise)."""
    sweep(args)
    return 0


@dataclass
class SweepReport:
    """What one invocation did (also written to ``sweep.json``)."""

    points: int
    skipped: int
    ok: int
    failed: int
    elapsed_s: float
    workers: int
    runs_per_point: int
    cpu_s: float = 0.0

    @property
    def cpu_per_run_s(self) -> float:
        return self.cpu_s / (self.ok * self.runs_per_point) if self.ok else math.nan

    @property
    def runs_per_minute(self) -> float:
        ran = (self.ok + self.failed) * self.runs_per_point
        return 60.0 * ran / self.elapsed_s if self.elapsed_s > 0 else math.nan


def _earlier_runs(path: Path) -> list[dict[str, object]]:
    """The invocations an existing ``sweep.json`` records (an older file: its one grid)."""
    try:
        earlier = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    if not isinstance(earlier, dict):
        return []
    runs = earlier.get("runs")
    if isinstance(runs, list):
        return [run for run in runs if isinstance(run, dict)]
    return [{key: earlier[key] for key in RUN_KEYS if key in earlier}]


#: What ``sweep.json`` records of each invocation (in ``runs``, and at the top for the last one).
RUN_KEYS = ("grid", "inputs", "duration_s", "step_s", "order", "plant_fmu", "controller_fmu",
            "fmu_digest", "scheduler", "workers", "points", "skipped", "ok", "failed",
            "interrupted", "elapsed_s", "runs_per_minute", "cpu_per_run_s", "started_utc")


def sweep(args: argparse.Namespace) -> SweepReport:
    """Run the sweep the parsed command line describes (raises UserError for user errors,
    :class:`Interrupted` after a Ctrl-C, with the finished points kept in the table)."""
    axes = parse_grid(args.grid)
    if args.scheduler and args.workers is not None:
        raise UserError("--workers sets the size of the local cluster; with --scheduler the "
                        "cluster's own workers run the sweep")
    workers = args.workers or os.cpu_count() or 1
    steps = round(args.duration / args.step)
    if steps < 1 or not math.isclose(steps * args.step, args.duration, rel_tol=1e-9):
        raise UserError(f"--duration {args.duration:g} is not a multiple of --step {args.step:g}")
    out = output_folder(args.out)
    plant, controller = resolve_fmus(args.plant, args.controller, args.fmu_dir)
    parameters = fmu_parameters(plant, controller)
    axes = with_sweep_defaults(typed_axes(axes, parameters), parameters)
    digest = fmu_digest(plant, controller)
    points = plan_points(axes, parameters, args.duration, args.step, args.order, digest)
    table = Table(out / TABLE_FILE, table_columns(axes))
    ids = {p.task.point_id for p in points}
    done = table.done(args.retry_failed)
    pending = [p for p in points if p.task.point_id not in done]
    if len(pending) > args.max_points:
        raise GridError(f"the grid has {len(points)} points, {len(pending)} of them to run: more "
                        f"than --max-points {args.max_points}; give --max-points {len(pending)} "
                        "to run them")
    if args.retry_failed:
        table.drop_failed(ids)
    report = SweepReport(len(points), len(points) - len(pending), 0, 0, 0.0, workers,
                         2 if controller else 1)
    started_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    interrupted = False
    started = time.perf_counter()
    if pending:
        from tqdm import tqdm

        bar = None
        # Ctrl-C only sets a flag: run_points stops the points between steps and keeps the
        # finished ones (a KeyboardInterrupt inside dask's client would print its traceback)
        with interrupts.deferred():
            try:
                with Cluster(args.scheduler, workers) as client, table.appender() as append:
                    if args.scheduler:
                        report.workers = len(client.scheduler_info(n_workers=-1)["workers"])
                    if not args.quiet:     # what starts, before a long silence
                        where = (f"{report.workers} worker{'s' if report.workers != 1 else ''}"
                                 + (f" of {args.scheduler}" if args.scheduler else ""))
                        print(f"sweep: {len(points)} points, {report.skipped} already in the "
                              f"table, {len(pending)} to run on {where}", file=sys.stderr)
                    # after the cluster: tqdm's monitor thread must not exist before it
                    bar = tqdm(total=len(pending), desc="sweep", unit="point", file=sys.stderr,
                               disable=True if args.quiet else None, mininterval=0.5)
                    started = time.perf_counter()
                    for point, row in run_points(client, pending, plant, controller, digest):
                        append(table_row(point, row, digest))
                        if row.get("status") == "ok":
                            report.ok += 1
                            report.cpu_s += float(row.get("cpu_time_s") or 0.0)
                        else:
                            report.failed += 1
                        bar.update(1)
                        bar.set_postfix(failed=report.failed, refresh=False)
            except Interrupted:
                interrupted = True
            finally:
                if bar is not None:
                    bar.close()
                report.elapsed_s = time.perf_counter() - started
            interrupted = interrupted or interrupts.requested()
            interrupts.clear()
    rows = [row for row in table.rows if row["point_id"] in ids]
    plotted = plot_summary(rows, axes, out / PLOT_FILE)
    this_run = {"grid": [a.spec for a in axes], "inputs": input_columns(axes),
                "duration_s": args.duration, "step_s": args.step, "order": args.order,
                "plant_fmu": str(plant), "controller_fmu": str(controller) if controller else None,
                "fmu_digest": digest, "scheduler": args.scheduler or "local",
                "workers": report.workers, "points": report.points, "skipped": report.skipped,
                "ok": report.ok, "failed": report.failed, "interrupted": interrupted,
                "elapsed_s": report.elapsed_s, "runs_per_minute": report.runs_per_minute,
                "cpu_per_run_s": report.cpu_per_run_s, "started_utc": started_utc}
    runs = [*_earlier_runs(out / META_FILE), this_run]
    # the top level describes this invocation (as before); "runs" every invocation whose rows
    # are in the table, oldest first: a second grid in the same folder adds its rows and its run
    meta = {**this_run, "table": TABLE_FILE, "table_rows": len(table.rows),
            "plot": PLOT_FILE if plotted else None, "runs": runs}
    write_json(out / META_FILE, meta)
    ran = report.ok + report.failed
    if interrupted:
        raise Interrupted(f"interrupted after {ran} of {len(pending)} points ({report.ok} ok, "
                          f"{report.failed} failed; the table {out / TABLE_FILE} keeps them): run "
                          "the same command again to resume")
    if not args.quiet:
        speed = (f" in {report.elapsed_s:.1f} s on {report.workers} worker"
                 f"{'s' if report.workers != 1 else ''}: {report.runs_per_minute:.1f} runs/min, "
                 f"{report.cpu_per_run_s:.2f} s CPU per run" if ran else "")
        print(f"sweep: {report.points} points, {report.skipped} already in the table, "
              f"{report.ok} ok, {report.failed} failed{speed}")
        print(f"wrote {out / TABLE_FILE}" + (f", {out / PLOT_FILE}" if plotted else "")
              + f", {out / META_FILE}")
    failed_rows = [row for row in rows if row["status"] != "ok"]
    if failed_rows and not args.quiet:
        print(f"note: {len(failed_rows)} of {len(rows)} points failed; first: "
              f"{failed_rows[0]['error']}", file=sys.stderr)
    if rows and len(failed_rows) == len(rows):
        raise UserError(f"every point failed; first error: {failed_rows[0]['error']}")
    return report
