"""The worker side of ``python -m cosim sweep``: reused FMU instances and the figures of a point.

A sweep runs hundreds of closed loops per worker process. PythonFMU leaks memory on every
``fmi2Instantiate`` (``docs/background.md`` section 3) and all PythonFMU
FMUs of a process share one interpreter and one GIL (same section), so each worker *process*
(never a thread pool) extracts and instantiates the FMUs once (the plant twice: alone and in
the loop) and, for every point, calls ``fmi2Reset`` and initialises them again with the
point's start values. A run after a reset equals one on fresh instances
(tests/test_sweep.py checks the figures for identity).

- :meth:`cosim.master.CoSimulation.reset` resets the instances and initialises them with the
  start values of the point's system description: the master's wiring, start-value phases and
  stepping, with instances kept across runs.
- :class:`PointRunner` holds the unassisted loop (plant alone) and the assisted loop (plant +
  controller) of one process and turns a :class:`SweepPoint` into one table row. A point
  that fails becomes a row with ``status = "failed"`` and the error; the instances are then
  freed (after an FMI error only ``fmi2FreeInstance`` is safe) and made anew for the next one.
- :class:`SweepWorkerPlugin` is the dask worker plugin: it carries the FMU files to every
  worker (no shared file system needed), installs the PythonFMU exit guard (section 1.6) and
  owns the worker's :class:`PointRunner`. :func:`run_point` is the dask task.

Importing this module installs the exit guard too, so any process that runs points has it.
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from distributed import WorkerPlugin, get_worker

from cosim import results
from cosim.master import (
    CoSimulation,
    FmuComponent,
    Interrupted,
    MasterError,
    RunResult,
    describe_system,
    exit_guard,
)
from fmu_src import hopping

exit_guard.install()

#: Figures of a point's runs, in table order (see :func:`run_figures`).
FIGURE_COLUMNS = (
    "unassisted_peak_tendon_force_N",
    "unassisted_peak_after_first_hop_N",
    "unassisted_hop_peaks_N",
    "assisted_peak_tendon_force_N",
    "assisted_peak_after_first_hop_N",
    "assisted_hop_peaks_N",
    "time_over_threshold_s",
    "actuator_peak_N",
    "actuator_min_N",
    "actuator_impulse_Ns",
    "actuator_positive_work_J",
    "actuator_negative_work_J",
    "solver",
    "solve_time_median_us",
    "solve_time_p99_us",
    "solve_time_max_us",
    "deadline_misses",
    "solver_failures",
    "hops",
)

#: Figures that depend on the machine's speed, not on the model: they differ between runs.
TIMING_COLUMNS = ("solve_time_median_us", "solve_time_p99_us", "solve_time_max_us", "deadline_misses",
                  "unassisted_wall_time_s", "assisted_wall_time_s", "assisted_real_time_factor",
                  "cpu_time_s")

#: The status of a point stopped by :func:`stop_points` (the client keeps no row of it).
INTERRUPTED = "interrupted"

#: What the worker adds about the run itself.
RUN_COLUMNS = ("unassisted_wall_time_s", "assisted_wall_time_s", "assisted_real_time_factor",
               "cpu_time_s", "worker", "instance_run")


@dataclass(frozen=True)
class SweepPoint:
    """One combination of start values and how to run it.

    Attributes:
        point_id: the key of the point in the table (see ``cosim.sweep.point_id``).
        parameters: FMU variable name -> start value (set on every FMU that has it; the master
            copies the plant's muscle and body parameters to the controller).
        duration: simulated time of each run [s].
        step: communication step [s].
        order: master step order ("gauss-seidel" or "jacobi").
    """

    point_id: str
    parameters: dict[str, object]
    duration: float
    step: float = 1e-3
    order: str = "gauss-seidel"


def read_variable(component: FmuComponent | None, name: str) -> object | None:
    """The current value of a variable, or None if the FMU (or the variable) is absent."""
    if component is None or name not in component.variables:
        return None
    return component.get_value(name)


def _join(values: list[float]) -> str:
    return " ".join(repr(v) for v in values)


def actuator_work(actuator_force: np.ndarray, mtu_length: np.ndarray) -> tuple[float, float]:
    """(positive, negative) mechanical work of the parallel actuator [J].

    The actuator pulls along the MTU line like the tendon (``DESIGN``: eq. 6/7), and the
    master holds its force u_k over each step, so over step k it does exactly
    ``u_k (L_k - L_{k+1})``: positive while the MTU shortens (it lifts the body), negative
    while the MTU lengthens (it absorbs energy).
    """
    per_step = actuator_force[:-1] * (mtu_length[:-1] - mtu_length[1:])
    return float(np.sum(per_step[per_step > 0])), float(np.sum(per_step[per_step < 0]))


def _hop_peaks(run: RunResult) -> list[float]:
    """The tendon-force peak of each complete hop after hop 0 [N] (hops cut at the recorded
    excitation's pulse onsets, :func:`fmu_src.hopping.hop_peaks`)."""
    cols = run.columns
    if "excitation" not in cols:
        return []
    return [float(p) for p in hopping.hop_peaks(cols["tendon_force"], cols["excitation"])[1:]]


def run_figures(unassisted: RunResult, assisted: RunResult | None, *, threshold: float,
                actuator_limit: float, solver: str, step: float) -> dict[str, object]:
    """The table's figures of one point from its two runs (``assisted`` None: plant only).

    The overall figures are :func:`cosim.results.summarise`'s (the ``run`` command's
    summary.json), so a sweep row and a single run agree by construction of the same code;
    the hops are cut at the excitation's pulse onsets.
    """
    summary = results.summarise(assisted, unassisted, threshold, actuator_limit, solver, step)
    nan = math.nan
    row: dict[str, object] = dict.fromkeys(FIGURE_COLUMNS, nan)
    excitation = unassisted.columns.get("excitation")
    row["hops"] = len(hopping.hop_windows(excitation)) if excitation is not None else 0
    peaks = _hop_peaks(unassisted)
    row["unassisted_peak_tendon_force_N"] = summary["unassisted"]["peak_tendon_force_N"]
    row["unassisted_hop_peaks_N"] = _join(peaks)
    row["unassisted_peak_after_first_hop_N"] = max(peaks) if peaks else nan
    row["unassisted_wall_time_s"] = unassisted.wall_time
    row["solver"] = solver
    if assisted is None:
        row["assisted_hop_peaks_N"] = ""
        return row
    a, c = summary["assisted"], summary["controller"]
    cols = assisted.columns
    peaks = _hop_peaks(assisted)
    row["assisted_peak_tendon_force_N"] = a["peak_tendon_force_N"]
    row["assisted_hop_peaks_N"] = _join(peaks)
    row["assisted_peak_after_first_hop_N"] = max(peaks) if peaks else nan
    row["time_over_threshold_s"] = a["time_over_threshold_s"]
    row["actuator_peak_N"] = a["max_actuator_force_N"]
    row["actuator_min_N"] = a["min_actuator_force_N"]
    row["actuator_impulse_Ns"] = a["actuator_impulse_Ns"]
    if "actuator_force" in cols and "mtu_length" in cols:
        positive, negative = actuator_work(cols["actuator_force"], cols["mtu_length"])
        row["actuator_positive_work_J"] = positive
        row["actuator_negative_work_J"] = negative
    row["solve_time_median_us"] = c["solve_time_us"]["median"]
    row["solve_time_p99_us"] = c["solve_time_us"]["p99"]
    row["solve_time_max_us"] = c["solve_time_us"]["max"]
    row["deadline_misses"] = c["deadline_misses"]
    row["solver_failures"] = c["failures"]
    row["assisted_wall_time_s"] = assisted.wall_time
    row["assisted_real_time_factor"] = assisted.real_time_factor
    return row


def loop_settings(loop: CoSimulation) -> tuple[float, float, str]:
    """(threshold [N], actuator limit [N], solver) as the controller holds them (NaN/"none")."""
    threshold = read_variable(loop.controller, "force_threshold")
    limit = read_variable(loop.controller, "actuator_force_max")
    solver = read_variable(loop.controller, "solver")
    return (float(threshold) if threshold is not None else math.nan,
            float(limit) if limit is not None else math.nan,
            str(solver) if solver is not None else "none")


@dataclass
class PointRunner:
    """The reused loops of one process: plant alone (unassisted) and plant + controller."""

    plant: Path
    controller: Path | None
    step: float = 1e-3
    order: str = "gauss-seidel"
    instantiations: int = 0
    _unassisted: CoSimulation | None = None
    _assisted: CoSimulation | None = None
    _runs_on_instances: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)

    def stop(self) -> None:
        """Stop the point that runs (between two steps) and every later one: they return
        ``status = "interrupted"``. Called from the worker's event loop (another thread)."""
        self._stop.set()

    def _check_stop(self) -> None:
        if self._stop.is_set():
            raise Interrupted("the sweep was interrupted")

    def _loops(self) -> tuple[CoSimulation, CoSimulation | None]:
        if self._unassisted is None:
            unassisted = CoSimulation.from_fmus(self.plant, None, step=self.step, order=self.order)
            assisted = None
            if self.controller is not None:
                try:
                    assisted = CoSimulation.from_fmus(self.plant, self.controller, step=self.step,
                                                      order=self.order)
                except BaseException:
                    unassisted.close()
                    raise
            self._unassisted, self._assisted = unassisted, assisted
            self.instantiations += 1
            self._runs_on_instances = 0
        return self._unassisted, self._assisted

    def close(self) -> None:
        """Free the FMU instances (the next point instantiates them again)."""
        for loop in (self._assisted, self._unassisted):
            if loop is not None:
                loop.close()
        self._unassisted = self._assisted = None

    def run(self, point: SweepPoint) -> dict[str, object]:
        """The point's table row: its figures, or ``status = "failed"`` and the error."""
        with self._lock:  # a worker with several threads still runs one point at a time
            if (point.step, point.order) != (self.step, self.order):
                self.close()
                self.step, self.order = point.step, point.order
            row: dict[str, object] = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
            # CPU time of this thread (the FMUs run in the caller's thread): the cost of the
            # point, whatever else the machine runs; wall times also count the waiting
            cpu = time.thread_time()
            try:
                row.update(self._run(point))
                row["status"], row["error"] = "ok", ""
                row["cpu_time_s"] = time.thread_time() - cpu
            except Interrupted as exc:   # stopped between steps: the instances stay usable
                row["status"], row["error"] = INTERRUPTED, str(exc)
            except Exception as exc:  # noqa: BLE001 - a failed point is a row, not a stop
                said = self._fmu_error()
                self.close()  # after an FMI error only fmi2FreeInstance is safe
                text = error_line(exc)
                if said and said not in text:
                    text = one_line(f"{text}; the FMU said: {said}")
                row["status"], row["error"] = "failed", text
            return row

    def _clear_logs(self) -> None:
        for loop in (self._unassisted, self._assisted):
            if loop is not None:
                loop.log.clear()

    def _fmu_error(self) -> str:
        """The last error an FMU of either loop logged for the current point.

        PythonFMU's own lines ("Fatal py exception encountered: ...", "unknown error") say
        nothing; the slave's message is the last other line.
        """
        records = [r for loop in (self._unassisted, self._assisted) if loop is not None
                   for r in loop.log if r.status in ("error", "fatal", "discard")]
        for record in reversed(records):
            lines = [line.strip() for line in record.message.splitlines()]
            meaningful = [line for line in lines if line and line != "unknown error"
                          and not line.startswith("Fatal py exception")]
            if meaningful:
                return meaningful[-1]
        return ""

    def _run(self, point: SweepPoint) -> dict[str, object]:
        self._check_stop()
        stop_hook = _StopBetweenSteps(self._stop)
        unassisted_loop, assisted_loop = self._loops()
        self._clear_logs()
        self._runs_on_instances += 1
        instance_run = self._runs_on_instances
        plant_parameters = {k: v for k, v in point.parameters.items()
                            if k in unassisted_loop.plant.variables}
        unassisted_loop.reset(describe_system(self.plant, None, plant_parameters, step=self.step))
        unassisted = unassisted_loop.run(point.duration, hooks=[stop_hook])
        assisted = None
        threshold, limit, solver = math.nan, math.nan, "none"
        if assisted_loop is not None:
            assisted_loop.reset(describe_system(self.plant, self.controller, point.parameters,
                                                step=self.step))
            threshold, limit, solver = loop_settings(assisted_loop)
            self._check_stop()
            assisted = assisted_loop.run(point.duration, hooks=[stop_hook])
        row = run_figures(unassisted, assisted, threshold=threshold, actuator_limit=limit,
                          solver=solver, step=point.step)
        row["instance_run"] = instance_run
        return row


class _StopBetweenSteps:
    """A master hook that ends a run between two steps once ``event`` is set (the master keeps
    what was computed and raises the :class:`Interrupted`)."""

    def __init__(self, event: threading.Event) -> None:
        self.event = event

    def step_times(self, k: int, *_times: int) -> None:
        if self.event.is_set():
            raise Interrupted(f"the sweep was interrupted at step {k}")


def error_line(exc: BaseException, limit: int = 500) -> str:
    """One line for the table: the message of a known error, else where it happened too."""
    if isinstance(exc, MasterError):
        text = str(exc)
    else:
        where = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
        place = f" ({Path(where[0].filename).name}:{where[0].lineno})" if where else ""
        text = f"{type(exc).__name__}: {exc}{place}"
    return one_line(text, limit)


def one_line(text: str, limit: int = 500) -> str:
    """``text`` on one line, at most ``limit`` characters."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


class SweepWorkerPlugin(WorkerPlugin):
    """Dask worker plugin: the FMU files, the exit guard and the process's :class:`PointRunner`.

    The FMUs travel as bytes inside the plugin, so a worker on another machine needs only this
    project installed, not the client's files. ``name`` keys the plugin on the worker (derived
    from the FMUs' digests by the client), so sweeps with other FMUs can share a cluster.
    """

    def __init__(self, name: str, plant: tuple[str, bytes], controller: tuple[str, bytes] | None
                 ) -> None:
        self.name = name
        self._plant = plant
        self._controller = controller
        self.runner: PointRunner | None = None
        self._directory: str | None = None

    def setup(self, worker=None) -> None:
        exit_guard.install()
        base = getattr(worker, "local_directory", None) or tempfile.gettempdir()
        self._directory = tempfile.mkdtemp(prefix="cosim-sweep-", dir=base)
        paths = []
        for item in (self._plant, self._controller):
            if item is None:
                paths.append(None)
                continue
            file_name, content = item
            path = Path(self._directory) / file_name
            path.write_bytes(content)
            paths.append(path)
        self.runner = PointRunner(paths[0], paths[1])

    def teardown(self, worker=None) -> None:
        if self.runner is not None:
            # the extracted folders stay until the process exits (cosim.master.cosimulation removes them
            # then): PythonFMU put them on sys.path and later instances still import from them
            self.runner.close()
            self.runner = None
        if self._directory:
            shutil.rmtree(self._directory, ignore_errors=True)


def stop_points(plugin_name: str, dask_worker=None) -> bool:
    """Run by the client on every worker (``client.run``) after a Ctrl-C: the sweep's point
    that runs there stops between two steps, later ones do not start. True if there was one."""
    worker = dask_worker if dask_worker is not None else get_worker()
    plugin = worker.plugins.get(plugin_name)
    if plugin is None or plugin.runner is None:
        return False
    plugin.runner.stop()
    return True


def run_point(plugin_name: str, point: SweepPoint) -> dict[str, object]:
    """The dask task: run one point on this worker's reused instances."""
    plugin = get_worker().plugins.get(plugin_name)
    if plugin is None or plugin.runner is None:
        raise RuntimeError(f"the sweep plugin {plugin_name} is not set up on this worker")
    row = plugin.runner.run(point)
    row["point_id"] = point.point_id
    return row
