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
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import logging
import math
import os
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from cosim.arguments import DefaultsHelpFormatter, number, whole
from cosim.defaults import CONTROLLER_FMU, EXIT_USAGE, FMU_DIR, PLANT_FMU, STEP
from cosim.errors import UserError
from cosim.export.pythonfmu import resolve_fmus
from cosim.files import output_folder, write_json
from cosim.master import ORDERS, Interrupted, MasterError, interrupts, typed_value
from fmu_src.fmi.slave import read_build_info

if TYPE_CHECKING:  # the worker module imports dask and fmpy: not needed to check a grid
    from cosim.studies.sweep.worker import SweepPoint

TABLE_FILE = "sweep.csv"
PLOT_FILE = "sweep_summary.png"
META_FILE = "sweep.json"

#: Grid names that differ from the FMU variable they set.
ALIASES = {"threshold": "force_threshold", "actuator_limit": "actuator_force_max"}

#: Inputs every row has (swept or the FMUs' default), in table order.
STANDARD_INPUTS = ("threshold", "actuator_limit", "hop_frequency", "duty_cycle", "body_weight",
                   "max_isometric_force", "tendon_slack_length")

#: Units of the standard inputs, for plot labels.
UNITS = {"threshold": "N", "actuator_limit": "N", "hop_frequency": "Hz", "duty_cycle": "1",
         "body_weight": "N", "max_isometric_force": "N", "tendon_slack_length": "m"}

#: Start values a sweep sets unless its grid names them: the NMPC's wall-clock deadline would
#: make the figures depend on the load of whichever machine ran a point (a late solve applies
#: the previous plan), so by default there is none. ``solve_deadline=0.001`` brings it back.
SWEEP_DEFAULTS: dict[str, object] = {"solve_deadline": 0.0}

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
CONNECT_TIMEOUT_S = 30.0
#: A grid with more points to run than this is refused unless ``--max-points`` allows them.
MAX_POINTS = 2000
WORKER_WAIT_S = 60.0


class GridError(UserError):
    exit_code = EXIT_USAGE

    """Bad ``--grid`` syntax or values (a usage error: exit code 2)."""


@dataclass(frozen=True)
class Axis:
    """One swept (or fixed) parameter: its table column, FMU variable and values as typed."""

    column: str
    variable: str
    values: tuple[object, ...]
    spec: str


# ---------------------------------------------------------------- grid syntax
def parse_axis(text: str) -> Axis:
    """``NAME=START:STOP:COUNT``, ``NAME=V1,V2,...`` or ``NAME=V``; values stay text for lists
    (their FMU type decides later) and become floats for ranges."""
    name, sep, spec = text.partition("=")
    name, spec = name.strip(), spec.strip()
    if not sep or not name or not spec:
        raise GridError(f"--grid {text!r}: expected NAME=START:STOP:COUNT, NAME=V1,V2,... or NAME=V")
    if not _NAME.match(name):
        raise GridError(f"--grid {text!r}: {name!r} is not a parameter name")
    variable = ALIASES.get(name, name)
    column = next((alias for alias, fmu in ALIASES.items() if fmu == name), name)
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise GridError(f"--grid {text!r}: a range is START:STOP:COUNT")
        try:
            start, stop = float(parts[0]), float(parts[1])
        except ValueError:
            raise GridError(f"--grid {text!r}: START and STOP must be numbers") from None
        try:
            count = int(parts[2])
        except ValueError:
            raise GridError(f"--grid {text!r}: COUNT must be a whole number") from None
        if count < 2:
            raise GridError(f"--grid {text!r}: COUNT must be at least 2 (use {name}=V for one value)")
        if count > 100_000:
            raise GridError(f"--grid {text!r}: COUNT {count} is too large (at most 100000)")
        if not (math.isfinite(start) and math.isfinite(stop)) or start == stop:
            raise GridError(f"--grid {text!r}: START and STOP must be finite and differ")
        values: tuple[object, ...] = tuple(
            float(f"{start + (stop - start) * i / (count - 1):.12g}") for i in range(count))
        return Axis(column, variable, values, text)
    items = [item.strip() for item in spec.split(",")]
    if any(not item for item in items):
        raise GridError(f"--grid {text!r}: empty value in the list")
    if len(set(items)) != len(items):
        raise GridError(f"--grid {text!r}: a value is listed twice")
    return Axis(column, variable, tuple(items), text)


def parse_grid(specs: Sequence[str]) -> list[Axis]:
    axes = [parse_axis(spec) for spec in specs]
    seen: dict[str, str] = {}
    for axis in axes:
        if axis.variable in seen:
            raise GridError(f"--grid: {axis.column} is given twice ({seen[axis.variable]!r} and "
                            f"{axis.spec!r})")
        seen[axis.variable] = axis.spec
    return axes


# ---------------------------------------------------------------- FMU variables
@dataclass(frozen=True)
class Parameter:
    """A settable start value of the plant or the controller.

    ``bounds``: (FMU file name, min, max) of every FMU that has the parameter, from the
    ``min``/``max`` its modelDescription.xml declares (None where it declares none); a grid value
    goes to every FMU that has the parameter, so it must lie inside all of them.
    """

    name: str
    type: str
    default: object
    bounds: tuple[tuple[str, float | None, float | None], ...] = ()

    def check(self, value: object, what: str) -> None:
        """A :class:`GridError` if ``value`` lies outside an FMU's declared [min, max]."""
        if self.type not in ("Real", "Integer") or isinstance(value, bool):
            return
        number = float(value)
        for fmu, low, high in self.bounds:
            if (low is not None and number < low) or (high is not None and number > high):
                allowed = f"[{'-inf' if low is None else repr(low)}, " \
                          f"{'inf' if high is None else repr(high)}]"
                raise GridError(f"{what}: {self.name} = {value!r} is out of range (allowed: "
                                f"{allowed}, the min/max of {fmu})")


def _bound(text: object) -> float | None:
    try:
        value = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def fmu_parameters(plant: Path, controller: Path | None) -> dict[str, Parameter]:
    """Parameters of both FMUs by name (the plant's default wins where both have one), with the
    bounds every FMU that has them declares."""
    from fmpy import read_model_description

    found: dict[str, Parameter] = {}
    for path in (plant, controller):
        if path is None:
            continue
        try:
            description = read_model_description(str(path))
        except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a broken archive
            raise UserError(f"cannot read {path}: {exc}") from None
        for variable in description.modelVariables:
            if variable.causality != "parameter":
                continue
            bound = (Path(path).name, _bound(variable.min), _bound(variable.max))
            known = found.get(variable.name)
            if known is None:
                found[variable.name] = Parameter(
                    variable.name, variable.type,
                    _convert(variable.type, variable.start, variable.name), (bound,))
            else:
                found[variable.name] = replace(known, bounds=(*known.bounds, bound))
    return found


def _convert(kind: str, value: object, what: str) -> object:
    """A start value as the FMU type wants it (grid values are text until here); a value that
    does not fit is a usage error."""
    if value is None:
        return ""
    try:
        return typed_value(kind, str(value).strip() if isinstance(value, str) else value, what)
    except MasterError as exc:
        raise GridError(str(exc)) from None


def typed_axes(axes: list[Axis], parameters: dict[str, Parameter]) -> list[Axis]:
    """The axes with values of their FMU variable's type; unknown names are an error."""
    typed = []
    for axis in axes:
        parameter = parameters.get(axis.variable)
        if parameter is None:
            known = sorted(set(STANDARD_INPUTS) | (set(parameters) - set(ALIASES.values())))
            raise GridError(f"--grid {axis.spec!r}: no FMU has a parameter {axis.variable!r} "
                            f"(known: {', '.join(known)})")
        values = tuple(_convert(parameter.type, v, f"--grid {axis.spec!r}") for v in axis.values)
        for value in values:
            parameter.check(value, f"--grid {axis.spec!r}")
        if len(set(values)) != len(values):
            raise GridError(f"--grid {axis.spec!r}: two values are the same")
        typed.append(Axis(axis.column, axis.variable, values, axis.spec))
    return typed


def with_sweep_defaults(axes: list[Axis], parameters: dict[str, Parameter]) -> list[Axis]:
    """``axes`` plus a one-value axis for each :data:`SWEEP_DEFAULTS` entry the grid does not
    name and an FMU has (so it is a column of the table and part of each point's key)."""
    named = {a.variable for a in axes}
    extra = [Axis(name, name, (_convert(parameters[name].type, value, name),),
                  f"{name}={value} (sweep default)")
             for name, value in SWEEP_DEFAULTS.items() if name in parameters and name not in named]
    return [*axes, *extra]


# ---------------------------------------------------------------- points and the table
def fmu_digest(plant: Path, controller: Path | None) -> str:
    """A short digest of the FMUs' sources (their build digest, else the files' bytes)."""
    parts = []
    for path in (plant, controller):
        if path is None:
            parts.append("none")
            continue
        info = read_build_info(path) or {}
        parts.append(str(info.get("digest") or hashlib.sha256(path.read_bytes()).hexdigest()))
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def input_columns(axes: list[Axis]) -> list[str]:
    return [*STANDARD_INPUTS, *(a.column for a in axes if a.column not in STANDARD_INPUTS)]


def table_columns(axes: list[Axis]) -> list[str]:
    from cosim.studies.sweep.worker import FIGURE_COLUMNS, RUN_COLUMNS

    return ["point_id", *input_columns(axes), "duration_s", "step_s", "order", "fmu_digest",
            "status", "error", *FIGURE_COLUMNS, *RUN_COLUMNS]


def point_id(inputs: dict[str, object], duration: float, step: float, order: str,
             digest: str) -> str:
    record = {"inputs": inputs, "duration": duration, "step": step, "order": order,
              "fmus": digest}
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PlannedPoint:
    """A grid point: its table inputs and the task that computes it."""

    inputs: dict[str, object]
    task: SweepPoint


def plan_points(axes: list[Axis], parameters: dict[str, Parameter], duration: float,
                step: float, order: str, digest: str) -> list[PlannedPoint]:
    """Every combination of the axes (first axis slowest), with the standard inputs filled in."""
    from cosim.studies.sweep.worker import SweepPoint

    defaults = {}
    for column in input_columns(axes):
        parameter = parameters.get(ALIASES.get(column, column))
        defaults[column] = parameter.default if parameter is not None else ""
    points = []
    for values in itertools.product(*(a.values for a in axes)):
        inputs = dict(defaults)
        start_values = {}
        for axis, value in zip(axes, values, strict=True):
            inputs[axis.column] = value
            start_values[axis.variable] = value
        key = point_id(inputs, duration, step, order, digest)
        points.append(PlannedPoint(inputs, SweepPoint(key, start_values, duration, step, order)))
    return points


def _cell(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return "" if value is None else str(value)


class Table:
    """``sweep.csv``: the header is fixed when the file is made; rows are appended and flushed."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = path
        self.columns = columns
        self.rows: list[dict[str, str]] = []
        if path.exists():
            with open(path, newline="", encoding="utf-8") as handle:
                reader = csv.DictReader(handle)
                if reader.fieldnames != columns:
                    raise UserError(f"{path} has other columns (a sweep over other parameters or "
                                    f"by another version); choose another --out")
                rows = list(reader)
            # a sweep killed while writing leaves a cut last line: drop it (the point runs again)
            complete = [row for row in rows if None not in row and None not in row.values()]
            if rows and not path.read_bytes().endswith(b"\n"):
                complete = [row for row in complete if row is not rows[-1]]
            self.rows = rows
            if len(complete) != len(rows):
                self._rewrite(complete)

    def done(self, retry_failed: bool) -> set[str]:
        return {row["point_id"] for row in self.rows
                if row["status"] == "ok" or not retry_failed}

    def drop_failed(self, ids: set[str]) -> None:
        """Remove the failed rows of these points (they are run again)."""
        kept = [row for row in self.rows if not (row["status"] != "ok" and row["point_id"] in ids)]
        if len(kept) != len(self.rows):
            self._rewrite(kept)

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        self.rows = rows
        temporary = self.path.with_suffix(".csv.tmp")
        with open(temporary, "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, self.columns)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(temporary, self.path)

    @contextmanager
    def appender(self) -> Iterator[Callable[[dict[str, object]], None]]:
        """Yields ``append(row)``, which writes and flushes one row (header first if new)."""
        new = not self.path.exists()
        with open(self.path, "a", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, self.columns, extrasaction="ignore")
            if new:
                writer.writeheader()
                handle.flush()

            def append(row: dict[str, object]) -> None:
                cells = {name: _cell(row.get(name)) for name in self.columns}
                writer.writerow(cells)
                handle.flush()
                self.rows.append(cells)

            yield append


def table_row(point: PlannedPoint, result: dict[str, object], digest: str) -> dict[str, object]:
    task = point.task
    return {**result, **point.inputs, "point_id": task.point_id, "duration_s": task.duration,
            "step_s": task.step, "order": task.order, "fmu_digest": digest}


# ---------------------------------------------------------------- running on dask
class _Cluster:
    """A client on a new LocalCluster of processes, or on the scheduler at ``address``."""

    def __init__(self, address: str | None, workers: int) -> None:
        self.address = address
        self.workers = workers
        self.cluster = None
        self.client = None

    def __enter__(self):
        from distributed import Client, LocalCluster

        if self.address is None:
            # the worker processes never get SIGINT (it is blocked in them): a Ctrl-C (sent to
            # the whole process group) is this process's to handle, which stops the workers'
            # points itself (cosim.studies.sweep.worker.stop_points) and closes the cluster
            with interrupts.kept_from_new_processes():
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                            processes=True, host="127.0.0.1",
                                            dashboard_address=None, silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(self.address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise UserError(f"cannot connect to the dask scheduler at {self.address}: "
                                f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
            try:
                self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                self.client.close()
                raise UserError(f"no dask worker joined the scheduler at {self.address} within "
                                f"{WORKER_WAIT_S:.0f} s") from None
        return self.client

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


#: How often the client looks for finished points and for a Ctrl-C [s].
POLL_S = 0.05


def run_points(client, points: list[PlannedPoint], plant: Path, controller: Path | None,
               digest: str) -> Iterator[tuple[PlannedPoint, dict[str, object]]]:
    """Submit every point and yield (point, worker row) as they finish (any order).

    Between finished points it looks for a Ctrl-C (:mod:`cosim.master.interrupts`, deferred by
    the caller): then the points still running stop between two steps, the others are
    cancelled, and :class:`Interrupted` is raised. Rows of points stopped so are not yielded
    (status "interrupted": a resumed sweep runs them again)."""
    from distributed import as_completed

    from cosim.studies.sweep.worker import INTERRUPTED, SweepWorkerPlugin, error_line, run_point

    name = f"cosim-sweep-{digest}"
    plugin = SweepWorkerPlugin(name, (plant.name, plant.read_bytes()),
                               (controller.name, controller.read_bytes()) if controller else None)
    try:
        client.register_plugin(plugin, name=name)
    except Exception as exc:  # noqa: BLE001 - e.g. a worker without this project installed
        raise UserError(f"the dask workers cannot run the sweep: {error_line(exc)}") from None
    futures = {client.submit(run_point, name, p.task, pure=False): p for p in points}
    finished = as_completed(list(futures))
    try:
        while not finished.is_empty():
            if interrupts.requested():
                raise Interrupted("interrupted")
            if not finished.has_ready():
                time.sleep(POLL_S)
                continue
            future = next(finished)
            point = futures.pop(future)
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the point failed
                row = {"status": "failed", "error": f"the task failed on the cluster: {error_line(exc)}"}
            if row.get("status") != INTERRUPTED:
                yield point, row
        if interrupts.requested():     # after the last point: still the user's request
            raise Interrupted("interrupted")
    finally:
        if futures:
            _stop_workers(client, name, list(futures))


def _stop_workers(client, plugin_name: str, futures: list) -> None:
    """Cancel ``futures`` and stop the points running on the workers (between two steps)."""
    from cosim.studies.sweep.worker import stop_points

    try:
        client.cancel(futures)
        client.run(stop_points, plugin_name, on_error="ignore")
    except Exception:  # noqa: BLE001 - a worker that is gone has nothing left to stop
        pass


# ---------------------------------------------------------------- plots
def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def plot_summary(rows: list[dict[str, str]], axes: list[Axis], path: Path) -> bool:
    """Peak tendon force and actuator work against each parameter that varies; False if none
    varies (or no point succeeded) and nothing was drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [row for row in rows if row["status"] == "ok"]
    varying = [a for a in axes if len(a.values) > 1
               and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in a.values)]
    if not ok or not varying:
        return False
    # at least 6.4 in wide: one varying parameter's panels must still hold the whole title
    fig, grid = plt.subplots(2, len(varying), figsize=(max(4.2 * len(varying), 6.4), 7),
                             squeeze=False)
    series = (("unassisted_peak_tendon_force_N", "unassisted", "r", 0),
              ("assisted_peak_tendon_force_N", "assisted", "b", 0),
              ("actuator_positive_work_J", "positive (delivered)", "g", 1),
              ("actuator_negative_work_J", "negative (absorbed), magnitude", "m", 1))
    thresholds = {row["threshold"] for row in ok}
    for j, axis in enumerate(varying):
        x_all = np.array([_float(row[axis.column]) for row in ok])
        xs = np.array(sorted(set(x_all[np.isfinite(x_all)])))
        for column, label, color, panel in series:
            y_all = np.abs(np.array([_float(row[column]) for row in ok]))
            if not np.any(np.isfinite(y_all)):
                continue
            ax = grid[panel][j]
            stats = []
            for x in xs:
                y = y_all[(x_all == x) & np.isfinite(y_all)]
                stats.append((np.mean(y), np.min(y), np.max(y)) if y.size else (np.nan,) * 3)
            mean, low, high = (np.array(s) for s in zip(*stats, strict=True))
            ax.plot(x_all, y_all, ".", color=color, alpha=0.25, ms=4)
            ax.plot(xs, mean, "-o", color=color, lw=1.4, ms=3, label=label)
            if np.any(high > low):
                ax.fill_between(xs, low, high, color=color, alpha=0.12, lw=0)
        unit = UNITS.get(axis.column, "")
        for panel in (0, 1):
            grid[panel][j].set_xlabel(f"{axis.column} [{unit}]" if unit else axis.column)
            grid[panel][j].grid(alpha=0.3)
        if axis.column == "threshold":
            grid[0][j].plot(xs, xs, "k--", lw=0.9, label="threshold")
        elif len(thresholds) == 1 and math.isfinite(_float(next(iter(thresholds)))):
            grid[0][j].axhline(_float(next(iter(thresholds))), color="k", ls="--", lw=0.9,
                               label="threshold")
        grid[0][j].set_title(f"peak tendon force vs {axis.column}", fontsize=10)
        grid[1][j].set_title(f"actuator work vs {axis.column}", fontsize=10)
    grid[0][0].set_ylabel("peak tendon force [N]")
    grid[1][0].set_ylabel("actuator work per run [J]")
    for panel in (0, 1):
        if grid[panel][0].get_legend_handles_labels()[0]:
            grid[panel][0].legend(fontsize=8)
        else:
            grid[panel][0].text(0.5, 0.5, "no assisted runs", ha="center",
                                transform=grid[panel][0].transAxes)
    fig.suptitle(f"{len(ok)} points\nline: mean over the other parameters, band: min..max, "
                 "dots: each point", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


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
                with _Cluster(args.scheduler, workers) as client, table.appender() as append:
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
