"""An fmpy co-simulation master for the plant FMU and an optional controller FMU.

``CoSimulation(system)`` instantiates the FMUs of a :class:`cosim.master.system.System`, applies
its start values and steps it at the system's fixed step h, t_k = k h (time from an integer
counter, never accumulated):

- Gauss-Seidel (default): read plant outputs y(t_k) -> set controller inputs -> controller
  doStep -> read u_k -> set plant inputs -> plant doStep. Sampled-data control with no artificial
  delay.
- Jacobi (as libcosim, fmpy.ssp, ecos, OMSimulator): both FMUs step from the values exchanged at
  t_k, so the plant sees the controller output of the previous step (one step of loop delay).

Hooks: :meth:`CoSimulation.run` takes objects that may define any of

- ``to_controller(k, t, values)``: change, in place, the values passed from the plant to the
  controller at step k (``values[i]`` is ``system.to_controller[i]``): sensor faults, filters,
  measurement channels;
- ``to_plant(k, t, values)``: the same for the values passed from the controller to the plant
  (``system.to_plant``): actuators in the loop, actuator faults;
- ``step_times(k, start_ns, controller_ns, plant_ns)``: called after step k with the
  ``perf_counter_ns`` at its start and the wall time of each doStep (measured only when a hook
  asks for it): benchmark timers.

In Gauss-Seidel order a hook sees exactly what the receiving FMU gets; in Jacobi order the plant
receives the previous step's (hooked) command. The data flow of one step is drawn in
``docs/architecture.md``.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy.fmi1 import FMICallException

from cosim.defaults import STEP
from cosim.master import exit_guard, interrupts
from cosim.master.errors import Interrupted, MasterError
from cosim.master.fmu import DISCRETE_TYPES, DiscretePort, FmuComponent, LogRecord, RealPort, status_text
from cosim.master.system import System, describe_system

exit_guard.install()

ORDERS = ("gauss-seidel", "jacobi")
#: Rows are flushed to the CSV every this many steps (and at the end, also on errors).
FLUSH_EVERY = 100


@dataclass
class RunResult:
    """What a co-simulation produced: columns by name (time first) and the run's figures."""

    columns: dict[str, np.ndarray]
    simulated_time: float
    wall_time: float
    log: list[LogRecord] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        return self.simulated_time / self.wall_time if self.wall_time > 0 else math.inf


class CoSimulation:
    """The FMUs of ``system`` instantiated, initialised and ready to :meth:`run`.

    Args:
        system: what to run (:func:`cosim.master.system.describe_system`).
        order: "gauss-seidel" or "jacobi".
        echo_log: called with every message the FMUs log, as it arrives.
    """

    def __init__(self, system: System, *, order: str = "gauss-seidel",
                 echo_log: Callable[[LogRecord], None] | None = None) -> None:
        if order not in ORDERS:
            raise MasterError(f"order = {order!r} is unknown (allowed: {', '.join(ORDERS)})")
        self.system = system
        self.step = system.step
        self.order = order
        self.log: list[LogRecord] = []
        self.components: list[FmuComponent] = []
        with interrupts.deferred():
            try:
                for component in system.components:
                    self.components.append(FmuComponent(component, self.log, echo_log))
                self.initialise()
            except BaseException:
                self.close()
                raise
        self.plant = self.components[0]
        self.controller = self.components[1] if len(self.components) > 1 else None

    @classmethod
    def from_fmus(cls, plant: Path | str, controller: Path | str | None = None,
                  parameters: dict[str, object] | None = None, *, step: float = STEP,
                  order: str = "gauss-seidel", copy_shared: bool = True,
                  ignore_missing: bool = False,
                  component_parameters: dict[str, dict[str, object]] | None = None,
                  echo_log: Callable[[LogRecord], None] | None = None,
                  disconnected: tuple[str, ...] = ()) -> CoSimulation:
        """``CoSimulation(describe_system(...))`` in one call (see
        :func:`cosim.master.system.describe_system` for the arguments)."""
        system = describe_system(plant, controller, parameters, step=step,
                                 component_parameters=component_parameters,
                                 copy_shared=copy_shared, ignore_missing=ignore_missing,
                                 disconnected=disconnected)
        return cls(system, order=order, echo_log=echo_log)

    # ---------------------------------------------------------------- start values
    def initialise(self) -> None:
        """Start values of the system in instantiated mode, then initialisation mode for all
        FMUs in turn (FMI 2.0: setupExperiment, set, enter, exit)."""
        for fmu in self.components:
            fmu.initialise(fmu.component.start_values)
        for fmu in self.components:
            fmu.enter_initialisation()
        for fmu in self.components:
            fmu.exit_initialisation()

    def reset(self, system: System | None = None) -> None:
        """``fmi2Reset`` every FMU and initialise again, with the start values of ``system`` (the
        same FMUs, e.g. other parameters: :meth:`System` of ``describe_system``) or the current
        ones. A run after a reset equals one on fresh instances."""
        if system is not None:
            if [(c.fmu, c.name) for c in system.components] != [(c.fmu, c.name)
                                                               for c in self.system.components]:
                raise MasterError("reset: the system has other FMUs than this co-simulation")
            self.system = system
            for fmu, component in zip(self.components, system.components, strict=True):
                fmu.component = component
        with interrupts.deferred():
            self.log.clear()      # the components append to this very list
            for fmu in self.components:
                fmu.reset()
            self.initialise()

    # ---------------------------------------------------------------- stepping
    @property
    def column_names(self) -> list[str]:
        components = self.system.components
        names = ["time"]
        for component in components:
            names += component.names("output", ("Real",))
        for component in components:
            names += component.names("output", DISCRETE_TYPES)
        return names

    def run(self, duration: float, csv_path: Path | None = None,
            progress: Callable[[int], None] | None = None,
            extra_columns: dict[str, np.ndarray] | None = None,
            hooks: Iterable[object] = ()) -> RunResult:
        """Step until ``duration`` and return every output at every communication point.

        Rows are written to ``csv_path`` as the run goes (flushed every :data:`FLUSH_EVERY`
        steps), so a run that fails or is interrupted keeps what it computed. ``extra_columns``
        (same length as the run + 1) are appended to each row, e.g. the unassisted run beside the
        assisted one. ``hooks``: see the module docstring.
        """
        n = int(round(duration / self.step))
        if n < 1 or not math.isclose(n * self.step, duration, rel_tol=1e-9, abs_tol=1e-12):
            raise MasterError(f"duration = {duration!r} is not a positive multiple of the "
                              f"step {self.step!r} s")
        for fmu in self.components:
            if not fmu.usable:
                raise MasterError(f"{fmu.name} is unusable after an earlier {fmu.state}")
        names = self.column_names
        extra = extra_columns or {}
        for key, column in extra.items():
            if len(column) != n + 1:
                raise MasterError(f"extra column {key} has {len(column)} rows, expected {n + 1}")
        with _CsvRows(csv_path, [*names, *extra], list(extra.values())) as rows, \
                interrupts.deferred():
            data = np.full((n + 1, len(names)), np.nan)
            loop = _Loop(self, data, list(hooks))
            start = time.perf_counter()
            try:
                loop.run(n, progress, rows)
            finally:
                wall = time.perf_counter() - start
                rows.write(data, loop.complete)   # what was computed stays on disk
                if isinstance(loop.failure, Interrupted):
                    interrupts.clear()            # reported as such below
        if loop.failure is not None:
            raise loop.failure
        columns = {name: data[:, i] for i, name in enumerate(names)}
        return RunResult(columns, n * self.step, wall, list(self.log))

    def close(self) -> None:
        """Free the FMU instances (as far as the FMI state machine allows)."""
        with interrupts.deferred():
            for fmu in reversed(self.components):
                fmu.free()
        self.components = []

    def __enter__(self) -> CoSimulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _time_text(t: float) -> str:
    """A communication point k h as written in the CSV: 15 significant digits drop the float
    product's last-bit noise (19.74, not 19.740000000000002); every other value keeps its
    shortest exact representation."""
    return repr(float(f"{t:.15g}"))


class _CsvRows:
    """The result CSV, written in blocks of complete rows (``time`` first)."""

    def __init__(self, path: Path | None, header: list[str], extra: list[np.ndarray]) -> None:
        self.path = path
        self.header = header
        self.extra = extra
        self.written = 0
        self.handle = None
        self.writer = None

    def __enter__(self) -> _CsvRows:
        if self.path is not None:
            self.handle = open(self.path, "w", newline="")  # noqa: SIM115 - closed in __exit__
            self.writer = csv.writer(self.handle)
            self.writer.writerow(self.header)
        return self

    def write(self, data: np.ndarray, upto: int) -> None:
        """Append rows [written, upto) of ``data`` (and of the extra columns)."""
        if self.writer is None or upto <= self.written:
            return
        self.writer.writerows([_time_text(data[k, 0])]
                              + [repr(float(v)) for v in data[k, 1:]]
                              + [repr(float(col[k])) for col in self.extra]
                              for k in range(self.written, upto))
        self.handle.flush()
        self.written = upto

    def __exit__(self, *exc) -> None:
        if self.handle is not None:
            self.handle.close()


class _Loop:
    """The stepping loop of one :meth:`CoSimulation.run` (preallocated ports, the hooks)."""

    def __init__(self, cosim: CoSimulation, data: np.ndarray, hooks: list[object]) -> None:
        system = cosim.system
        self.cosim = cosim
        self.data = data
        self.h = cosim.step
        self.jacobi = cosim.order == "jacobi"
        plant, controller = cosim.plant, cosim.controller
        plant_outputs = plant.component.names("output", ("Real",))
        self.plant_out = RealPort(plant, plant_outputs)
        self.n_y = len(plant_outputs)
        self.others = [DiscretePort(fmu, name) for fmu in cosim.components
                       for name in fmu.component.names("output", DISCRETE_TYPES)]
        self.controller = controller
        self.to_controller_hooks = [h.to_controller for h in hooks if hasattr(h, "to_controller")]
        self.to_plant_hooks = [h.to_plant for h in hooks if hasattr(h, "to_plant")]
        self.timers = [h.step_times for h in hooks if hasattr(h, "step_times")]
        if controller is not None:
            controller_outputs = controller.component.names("output", ("Real",))
            self.n_c = len(controller_outputs)
            self.controller_in = RealPort(controller, system.to_controller)
            self.controller_out = RealPort(controller, controller_outputs)
            self.command_in = RealPort(plant, system.to_plant)
            self.to_controller_index = [plant_outputs.index(n) for n in system.to_controller]
            # the commands are among the controller's outputs: one read per step gets both
            self.command_index = [controller_outputs.index(n) for n in system.to_plant]
        self.complete = 0          # rows [0, complete) hold every value
        self.failure: MasterError | None = None
        self.controller_ns = 0     # the last controller doStep's wall time (timers only)
        self.current, self.what = plant, "getReal"   # the FMU call in progress (for errors)

    def run(self, n: int, progress: Callable[[int], None] | None, rows: _CsvRows) -> None:
        """Steps 0..n (row n holds the outputs at t_n); a failed FMI call or an interrupt ends
        the loop with :attr:`failure` set and rows [0, :attr:`complete`) filled."""
        h, data = self.h, self.data
        timers = self.timers
        clock = time.perf_counter_ns
        self.current, self.what = self.cosim.plant, "getReal"
        if self.controller is not None and self.jacobi:
            self._initial_command()
        k = 0
        try:
            for k in range(n + 1):
                if interrupts.requested():
                    kept = f" in {rows.path}" if rows.path is not None else ", no file written"
                    raise Interrupted(f"interrupted after t = {k * h:.6g} s ({self.complete} rows "
                                      f"kept{kept})")
                t = k * h
                row = data[k]
                start_ns = clock() if timers else 0
                y = self._read_plant(row, t)
                if self.controller is not None:
                    self._control(k, t, y, row, last=k == n)
                self._read_discrete(row)
                self.complete = k + 1
                if k < n:
                    self._step_plant(k, t, start_ns)
                if progress:
                    progress(k)
                if k % FLUSH_EVERY == FLUSH_EVERY - 1:
                    rows.write(data, self.complete)
        except FMICallException as exc:
            current = self.current
            current.failed(exc)
            self.failure = MasterError(f"{current.name}.{self.what} at t = {k * h:.6f} s returned "
                                       f"{status_text(exc)}{current.last_error()}")
        except Interrupted as exc:
            self.failure = exc

    def _initial_command(self) -> None:
        """Jacobi: the plant's first command is the controller's initial output."""
        self.current, self.what = self.controller, "getReal"
        outputs = self.controller_out.get()
        values = self.command_in.values
        for j, i in enumerate(self.command_index):
            values[j] = outputs[i]
        for hook in self.to_plant_hooks:
            hook(0, 0.0, values)

    def _read_plant(self, row: np.ndarray, t: float):
        self.current, self.what = self.cosim.plant, "getReal"
        y = self.plant_out.get()
        row[0] = t
        row[1:1 + self.n_y] = y
        return y

    def _control(self, k: int, t: float, y, row: np.ndarray, last: bool) -> None:
        """Plant outputs -> controller inputs -> controller doStep -> command (Gauss-Seidel: set
        on the plant now; Jacobi: the previous command is set, this one at the next step)."""
        controller, plant = self.controller, self.cosim.plant
        controller_out, command = self.controller_out, self.command_in.values
        if not last:
            values = self.controller_in.values
            for j, i in enumerate(self.to_controller_index):
                values[j] = y[i]
            for hook in self.to_controller_hooks:
                hook(k, t, values)
            self.current, self.what = controller, "setReal"
            self.controller_in.put()
            if self.jacobi:
                self.current, self.what = plant, "setReal"
                self.command_in.put()          # the command of the previous step
            self.current, self.what = controller, "doStep"
            if self.timers:
                c0 = time.perf_counter_ns()
                self.controller_in.do_step(t, self.h)
                self.controller_ns = time.perf_counter_ns() - c0
            else:
                self.controller_in.do_step(t, self.h)
        self.current, self.what = controller, "getReal"
        outputs = controller_out.get()
        row[1 + self.n_y:1 + self.n_y + self.n_c] = outputs
        if last:
            return
        for j, i in enumerate(self.command_index):
            command[j] = outputs[i]
        for hook in self.to_plant_hooks:         # at the step at which the plant gets it
            if self.jacobi:
                hook(k + 1, (k + 1) * self.h, command)
            else:
                hook(k, t, command)
        if not self.jacobi:
            self.current, self.what = plant, "setReal"
            self.command_in.put()

    def _read_discrete(self, row: np.ndarray) -> None:
        others = self.others
        for j, port in enumerate(others, start=len(row) - len(others)):
            self.current, self.what = port.owner, "getInteger/getBoolean"
            row[j] = port.get()

    def _step_plant(self, k: int, t: float, start_ns: int) -> None:
        self.current, self.what = self.cosim.plant, "doStep"
        if self.timers:
            p0 = time.perf_counter_ns()
            self.plant_out.do_step(t, self.h)
            plant_ns = time.perf_counter_ns() - p0
            for timer in self.timers:
                timer(k, start_ns, self.controller_ns, plant_ns)
        else:
            self.plant_out.do_step(t, self.h)


__all__ = ["ORDERS", "CoSimulation", "RunResult"]
