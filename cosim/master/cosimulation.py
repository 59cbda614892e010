"""An fmpy co-simulation master for a plant FMU and an optional controller FMU.

Outputs are wired to inputs of the same name. Each macro step of length h at t_k = k h
(time from an integer counter, never accumulated):

- Gauss-Seidel (default): read plant outputs y(t_k) -> set controller inputs -> controller
  doStep -> read u_k -> set plant input -> plant doStep. This is sampled-data control with no
  artificial delay.
- Jacobi (as libcosim, fmpy.ssp, ecos): both FMUs step from the values exchanged at t_k, so the
  plant sees the controller output of the previous step (one step of loop delay).
"""

from __future__ import annotations

import atexit
import csv
import math
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from cosim.master import exit_guard

exit_guard.install()

ORDERS = ("gauss-seidel", "jacobi")
_STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


class MasterError(RuntimeError):
    """A co-simulation problem the user can act on (one clear line)."""


@dataclass
class LogRecord:
    """One message an FMU sent through the FMI logger callback."""

    instance: str
    status: str
    category: str
    message: str


class FmuComponent:
    """One instantiated FMI 2.0 co-simulation FMU with name-based access to its variables."""

    def __init__(self, path: Path, instance_name: str, log: list[LogRecord],
                 echo: Callable[[LogRecord], None] | None = None) -> None:
        path = Path(path)
        if not path.is_file():
            raise MasterError(f"FMU not found: {path}")
        try:
            self.model_description = read_model_description(str(path))
        except Exception as exc:  # fmpy raises many kinds for a broken archive
            raise MasterError(f"cannot read {path}: {exc}") from None
        if self.model_description.fmiVersion != "2.0" or self.model_description.coSimulation is None:
            raise MasterError(f"{path} is not an FMI 2.0 co-simulation FMU")
        self.path = path
        self.name = instance_name
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.unzipdir = extract(str(path))
        self._log = log
        self.instance_name = _register_log_route(instance_name, log, echo)
        self.fmu = FMU2Slave(guid=self.model_description.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                             instanceName=self.instance_name)
        self.instantiated = False
        try:
            self.fmu.instantiate(callbacks=_process_callbacks(), loggingOn=True)
        except Exception as exc:  # noqa: BLE001 - fmpy raises a bare Exception here
            _LOG_ROUTES.pop(self.instance_name, None)
            raise MasterError(f"{path}: fmi2Instantiate failed ({exc})"
                              f"{self.last_error()}") from None
        self.instantiated = True

    # ---------------------------------------------------------------- variables
    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.model_description.modelVariables if v.causality == causality]

    def value_references(self, names: Iterable[str]) -> list[int]:
        return [self.variables[n].valueReference for n in names]

    def set_values(self, values: dict[str, object]) -> None:
        """Set variables by name, each with the setter of its FMI type."""
        for name, value in values.items():
            variable = self.variables[name]
            vr = [variable.valueReference]
            kind = variable.type
            try:
                if kind == "Real":
                    self.fmu.setReal(vr, [float(value)])
                elif kind in ("Integer", "Enumeration"):
                    self.fmu.setInteger(vr, [int(value)])
                elif kind == "Boolean":
                    self.fmu.setBoolean(vr, [_to_bool(value)])
                elif kind == "String":
                    self.fmu.setString(vr, [str(value)])
                else:
                    raise MasterError(f"{self.name}.{name}: unsupported type {kind}")
            except FMICallException as exc:
                raise MasterError(f"{self.name}: setting {name} = {value!r} failed "
                                  f"({_status(exc)}){self.last_error()}") from None

    def last_error(self) -> str:
        for record in reversed(self._log):
            if record.instance == self.instance_name and record.status in ("error", "fatal", "warning",
                                                                  "discard"):
                return ": " + record.message.strip().splitlines()[-1][:400]
        return ""

    def call(self, what: str, function: Callable, *args):
        try:
            return function(*args)
        except FMICallException as exc:
            raise MasterError(f"{self.name}.{what} returned {_status(exc)}{self.last_error()}") from None

    def free(self) -> None:
        if self.instantiated:
            self.instantiated = False
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - terminate after an error may fail; free anyway
                pass
            self.fmu.freeInstance()
        _LOG_ROUTES.pop(self.instance_name, None)
        # fmpy extracted the archive to a temporary folder: removed at process exit, not now,
        # because a PythonFMU FMU put its resources/ on sys.path and later imports (a second
        # instance in this process, lazily imported submodules) still read from it
        _remove_at_exit(self.unzipdir)


# One logger callback for the whole process, routing each message by instance name. The master
# does not use fmpy's native logger proxy (fmpy.logging.addLoggerProxy): that proxy keeps ONE
# static Python logger per process, so the last caller would receive every FMU's messages and a
# freed logger would crash the next message. Without it a message arrives as the FMU passed it:
# FMUs that escape '%' as '%%' for printf (as FMI asks) are un-escaped here.
_LOG_ROUTES: dict[str, tuple[list[LogRecord], Callable[[LogRecord], None] | None]] = {}
_CALLBACKS: list[fmi2CallbackFunctions] = []


def _register_log_route(name: str, log: list[LogRecord], echo) -> str:
    """A process-unique instance name (``name``, ``name#2``, ...) whose messages go to ``log``."""
    unique, k = name, 1
    while unique in _LOG_ROUTES:
        k += 1
        unique = f"{name}#{k}"
    _LOG_ROUTES[unique] = (log, echo)
    return unique


def _route_message(_env, instance, status, category, message) -> None:
    record = LogRecord((instance or b"").decode(errors="replace"),
                       _STATUS_LABELS[status] if 0 <= status < 6 else str(status),
                       (category or b"").decode(errors="replace"),
                       (message or b"").decode(errors="replace").replace("%%", "%"))
    route = _LOG_ROUTES.get(record.instance)
    if route is None:
        return
    log, echo = route
    log.append(record)
    if echo:
        echo(record)


def _process_callbacks() -> fmi2CallbackFunctions:
    """The callbacks every instance of this process shares (created once, never freed)."""
    if not _CALLBACKS:
        from fmpy import calloc, free

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(_route_message)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        _CALLBACKS.append(callbacks)
    return _CALLBACKS[0]


_EXTRACTED: list[str] = []


def _remove_at_exit(folder: str) -> None:
    if not _EXTRACTED:
        atexit.register(lambda: [shutil.rmtree(f, ignore_errors=True) for f in _EXTRACTED])
    if folder not in _EXTRACTED:
        _EXTRACTED.append(folder)


class _RealPort:
    """Real values of one FMU in preallocated ctypes buffers, for the stepping loop."""

    def __init__(self, component: FmuComponent, value_references: list[int]) -> None:
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        self.fmu = component.fmu
        self.count = len(value_references)
        self.vrs = (fmi2ValueReference * self.count)(*value_references)
        self.values = (fmi2Real * self.count)()

    def get(self):
        """Read into :attr:`values` and return it (raises FMICallException on a bad status)."""
        if self.count:
            self.fmu.fmi2GetReal(self.fmu.component, self.vrs, self.count, self.values)
        return self.values

    def put(self) -> None:
        """Write :attr:`values` to the FMU."""
        if self.count:
            self.fmu.fmi2SetReal(self.fmu.component, self.vrs, self.count, self.values)

    def do_step(self, t: float, h: float) -> None:
        self.fmu.fmi2DoStep(self.fmu.component, t, h, 1)


_DISCRETE = ("Integer", "Enumeration", "Boolean")


class _DiscretePort:
    """One Integer, Enumeration or Boolean output, read as a number for the recorded columns."""

    def __init__(self, component: FmuComponent, name: str) -> None:
        variable = component.variables[name]
        self.component = component
        self.vr = [variable.valueReference]
        fmu = component.fmu
        self.getter = fmu.getBoolean if variable.type == "Boolean" else fmu.getInteger

    def get(self) -> float:
        return float(self.getter(self.vr)[0])


def _status(exc: FMICallException) -> str:
    """fmpy's text for a failed call, e.g. "fmi2DoStep failed with status 3 (error)."."""
    return str(exc).rstrip(".")


def _to_bool(value: object) -> bool:
    if isinstance(value, str):
        lowered = value.strip().lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise MasterError(f"not a Boolean: {value!r}")
    return bool(value)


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
    """A plant FMU and an optional controller FMU stepped together at a fixed step.

    Args:
        plant: path of the plant FMU.
        controller: path of the controller FMU, or None to run the plant alone.
        parameters: start values by variable name; each is set on every FMU that has a
            parameter of that name (inputs too: an unconnected input keeps what is set here).
        step: communication step h [s].
        order: "gauss-seidel" or "jacobi".
        copy_shared: copy each plant parameter to the controller parameter of the same name
            (the NMPC's inner model gets the plant's muscle and body), unless set explicitly.
        ignore_missing: skip (and list in ``ignored_parameters``) start values that no FMU has,
            instead of failing: a user's own FMU need not have every parameter of ours.
    """

    def __init__(self, plant: Path, controller: Path | None = None,
                 parameters: dict[str, object] | None = None, step: float = 1e-3,
                 order: str = "gauss-seidel", copy_shared: bool = True,
                 ignore_missing: bool = False,
                 echo_log: Callable[[LogRecord], None] | None = None) -> None:
        if order not in ORDERS:
            raise MasterError(f"order = {order!r} is unknown (allowed: {', '.join(ORDERS)})")
        if not (math.isfinite(step) and step > 0):
            raise MasterError(f"step = {step!r} is out of range (allowed: > 0 s)")
        self.step = step
        self.order = order
        self.log: list[LogRecord] = []
        self.components: list[FmuComponent] = []
        try:
            self.plant = self._add(plant, "plant", echo_log)
            self.controller = self._add(controller, "controller", echo_log) if controller else None
            self._wire()
            self._initialise(dict(parameters or {}), copy_shared, ignore_missing)
        except BaseException:
            self.close()
            raise

    def _add(self, path: Path, name: str, echo) -> FmuComponent:
        component = FmuComponent(Path(path), name, self.log, echo)
        self.components.append(component)
        return component

    # ---------------------------------------------------------------- wiring
    def _wire(self) -> None:
        # Real outputs go through the fast path; Integer/Boolean outputs are recorded too (read
        # with their own getters); String outputs are not recorded
        plant_outputs = self._outputs_of(self.plant, ("Real",))
        self.plant_output_names = plant_outputs
        self.plant_output_vrs = self.plant.value_references(plant_outputs)
        self.other_outputs = [(self.plant, n) for n in self._outputs_of(self.plant, _DISCRETE)]
        if self.controller is None:
            self.controller_output_names: list[str] = []
            self.controller_output_vrs: list[int] = []
            return
        controller_inputs = self.controller.names("input")
        missing = [n for n in controller_inputs if n not in self.plant.variables
                   or self.plant.variables[n].causality != "output"]
        if missing:
            raise MasterError("cannot connect controller inputs " + ", ".join(missing)
                              + f": the plant ({self.plant.path.name}) has no output of that name")
        controller_outputs = self._outputs_of(self.controller, ("Real",))
        self.other_outputs += [(self.controller, n)
                               for n in self._outputs_of(self.controller, _DISCRETE)]
        plant_inputs = self.plant.names("input")
        fed = [n for n in plant_inputs if n in controller_outputs]
        if not fed:
            raise MasterError(
                f"cannot connect: no controller output matches a plant input (plant inputs: "
                f"{', '.join(plant_inputs) or 'none'}; controller outputs: "
                f"{', '.join(controller_outputs) or 'none'})")
        for name in controller_inputs + fed:
            a = self.plant.variables[name]
            b = self.controller.variables[name]
            if a.type != "Real" or b.type != "Real":
                raise MasterError(f"cannot connect {name}: only Real connections are supported "
                                  f"(plant {a.type}, controller {b.type})")
        self.connected_inputs = controller_inputs
        self.fed_plant_inputs = fed
        self.to_controller_index = [plant_outputs.index(n) for n in controller_inputs]
        self.to_controller_dst = self.controller.value_references(controller_inputs)
        self.to_plant_src = self.controller.value_references(fed)
        self.to_plant_dst = self.plant.value_references(fed)
        self.controller_output_names = controller_outputs
        self.controller_output_vrs = self.controller.value_references(controller_outputs)

    @staticmethod
    def _outputs_of(component: FmuComponent, types: tuple[str, ...]) -> list[str]:
        return [n for n in component.names("output") if component.variables[n].type in types]

    # ---------------------------------------------------------------- start values
    def _initialise(self, parameters: dict[str, object], copy_shared: bool,
                    ignore_missing: bool) -> None:
        unknown = [n for n in parameters if not any(n in c.variables for c in self.components)]
        self.ignored_parameters = unknown if ignore_missing else []
        if unknown and not ignore_missing:
            raise MasterError("no FMU has a variable named " + ", ".join(unknown))
        for name in unknown:
            del parameters[name]
        settable = ("parameter", "input")
        for component in self.components:
            component.call("setupExperiment", component.fmu.setupExperiment, None, 0.0)
        for component in self.components:
            own = {n: v for n, v in parameters.items()
                   if n in component.variables and component.variables[n].causality in settable}
            component.set_values(own)
        if copy_shared and self.controller is not None:
            shared = {}
            for name, variable in self.controller.variables.items():
                if variable.causality != "parameter" or name in parameters:
                    continue
                source = self.plant.variables.get(name)
                if source is None or source.causality != "parameter" or source.type != variable.type:
                    continue
                shared[name] = self._read(self.plant, source)
            self.controller.set_values(shared)
            self.copied_parameters = sorted(shared)
        else:
            self.copied_parameters = []
        for component in self.components:
            component.call("enterInitializationMode", component.fmu.enterInitializationMode)
        for component in self.components:
            component.call("exitInitializationMode", component.fmu.exitInitializationMode)

    @staticmethod
    def _read(component: FmuComponent, variable) -> object:
        vr = [variable.valueReference]
        if variable.type == "Real":
            return component.fmu.getReal(vr)[0]
        if variable.type in ("Integer", "Enumeration"):
            return component.fmu.getInteger(vr)[0]
        if variable.type == "Boolean":
            return bool(component.fmu.getBoolean(vr)[0])
        value = component.fmu.getString(vr)[0]
        return value.decode() if isinstance(value, bytes) else value

    # ---------------------------------------------------------------- stepping
    @property
    def column_names(self) -> list[str]:
        return ["time", *self.plant_output_names, *self.controller_output_names,
                *(name for _, name in self.other_outputs)]

    def run(self, duration: float, csv_path: Path | None = None,
            progress: Callable[[int], None] | None = None,
            extra_columns: dict[str, np.ndarray] | None = None) -> RunResult:
        """Step until ``duration`` and return every output at every communication point.

        Rows are written to ``csv_path`` as the run goes (flushed every 100 steps), so a run that
        fails keeps what it computed. ``extra_columns`` (same length as the run + 1) are appended
        to each row, e.g. the unassisted run beside the assisted one.
        """
        n = int(round(duration / self.step))
        if n < 1 or not math.isclose(n * self.step, duration, rel_tol=1e-9, abs_tol=1e-12):
            raise MasterError(f"duration = {duration!r} is not a positive multiple of the "
                              f"step {self.step!r} s")
        names = self.column_names
        extra = extra_columns or {}
        for key, column in extra.items():
            if len(column) != n + 1:
                raise MasterError(f"extra column {key} has {len(column)} rows, expected {n + 1}")
        data = np.full((n + 1, len(names)), np.nan)
        h = self.step
        plant, controller = self.plant, self.controller
        # preallocated ctypes buffers: fmpy's getReal/setReal build new arrays on every call
        plant_out = _RealPort(plant, self.plant_output_vrs)
        n_y = len(self.plant_output_vrs)
        n_c = len(self.controller_output_vrs)
        others = [_DiscretePort(component, name) for component, name in self.other_outputs]
        if controller is not None:
            controller_in = _RealPort(controller, self.to_controller_dst)
            controller_out = _RealPort(controller, self.controller_output_vrs)
            command_in = _RealPort(plant, self.to_plant_dst)
            # the commands are among the controller's outputs: one read per step gets both
            command_index = [self.controller_output_names.index(name)
                             for name in self.fed_plant_inputs]
            index = self.to_controller_index
            jacobi = self.order == "jacobi"
            if jacobi:
                outputs = controller_out.get()                # the controller's initial outputs
                for j, i in enumerate(command_index):
                    command_in.values[j] = outputs[i]
        handle = open(csv_path, "w", newline="") if csv_path else None  # noqa: SIM115
        writer = csv.writer(handle) if handle else None
        if writer:
            writer.writerow([*names, *extra])
        extra_values = list(extra.values())
        written = 0

        def write_rows(upto: int) -> None:
            nonlocal written
            if writer and upto > written:
                writer.writerows([repr(float(v)) for v in data[k]]
                                 + [repr(float(col[k])) for col in extra_values]
                                 for k in range(written, upto))
                handle.flush()
                written = upto

        current, what = plant, "getReal"
        complete = 0          # rows [0, complete) hold every value
        failure: MasterError | None = None
        k = 0
        start = time.perf_counter()
        try:
            for k in range(n + 1):
                t = k * h
                row = data[k]
                current, what = plant, "getReal"
                y = plant_out.get()
                row[0] = t
                row[1:1 + n_y] = y
                if controller is not None:
                    if k < n:
                        values = controller_in.values
                        for j, i in enumerate(index):
                            values[j] = y[i]
                        current, what = controller, "setReal"
                        controller_in.put()
                        if jacobi:
                            current, what = plant, "setReal"
                            command_in.put()      # the command of the previous step
                        current, what = controller, "doStep"
                        controller_in.do_step(t, h)
                        current, what = controller, "getReal"
                        outputs = controller_out.get()
                        for j, i in enumerate(command_index):
                            command_in.values[j] = outputs[i]
                        if not jacobi:
                            current, what = plant, "setReal"
                            command_in.put()
                    else:
                        current, what = controller, "getReal"
                        outputs = controller_out.get()
                    row[1 + n_y:1 + n_y + n_c] = outputs
                for j, port in enumerate(others, start=1 + n_y + n_c):
                    current, what = port.component, "getInteger/getBoolean"
                    row[j] = port.get()
                complete = k + 1
                if k < n:
                    current, what = plant, "doStep"
                    plant_out.do_step(t, h)
                if progress:
                    progress(k)
                if k % 100 == 99:
                    write_rows(complete)
        except FMICallException as exc:
            failure = MasterError(f"{current.name}.{what} at t = {k * h:.6f} s returned "
                                  f"{_status(exc)}{current.last_error()}")
        finally:
            wall = time.perf_counter() - start
            if handle:
                write_rows(complete)   # what was computed stays on disk, also on errors
                handle.close()
        if failure is not None:
            raise failure
        columns = {name: data[:, i] for i, name in enumerate(names)}
        return RunResult(columns, n * h, wall, list(self.log))

    def close(self) -> None:
        for component in reversed(self.components):
            try:
                component.free()
            except Exception:  # noqa: BLE001 - freeing must not hide the original error
                pass
        self.components = []

    def __enter__(self) -> CoSimulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
