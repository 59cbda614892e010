"""One instantiated FMI 2.0 or 3.0 co-simulation FMU: typed access by name, log routing, the state
machine.

:class:`FmuComponent` instantiates the FMU of a :class:`cosim.master.system.Component` with fmpy
(``FMU2Slave`` or ``FMU3Slave``, by the component's ``fmi_version``), routes its log messages
(FMI 2.0: one process-wide logger callback, by instance name; FMI 3.0, whose logger gets no
instance name: one callback per instance), sets and reads variables by name with the setter and
getter of their FMI type (the system's FMI 2.0 type names; Real is Float64 in FMI 3.0, Integer
Int32), and follows the FMI state machine when things go wrong:

- ``fmi2Terminate`` only once ``fmi2ExitInitializationMode`` has returned (the standard allows it
  in the stepping states only);
- after ``fmi2Error`` the instance only gets ``fmi2FreeInstance`` (or ``fmi2Reset``);
- after ``fmi2Fatal`` no function of that FMU is called again, not even ``fmi2FreeInstance``
  (the standard: "it is not possible to call any other function for any of the FMU instances");
  its memory is left to the process exit.

FMI 3.0 differs for the master only in these calls: the start time goes to
``fmi3EnterInitializationMode`` (there is no setupExperiment), doStep has four outputs (none of
which can be set by these FMUs' flags: no event mode, no early return), and an fmi3Error leaves
the instance Terminated, which is the same "only free or reset" as after fmi2Error.

:class:`RealPort` and :class:`DiscretePort` are the stepping loop's typed ports: preallocated ctypes
buffers for the Real values exchanged every step, and single Integer/Boolean outputs.
"""

from __future__ import annotations

import atexit
import shutil
from collections.abc import Callable, Mapping
from ctypes import byref
from dataclasses import dataclass
from typing import Any

from fmpy import extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)
from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64, fmi3ValueReference

from cosim.master import interrupts
from cosim.master.errors import MasterError
from cosim.master.system import Component, Value, typed_value

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
#: fmi2Status and fmi3Status share these numbers.
FMI2_ERROR, FMI2_FATAL = 3, 4
FMI3 = "3.0"
DISCRETE_TYPES = ("Integer", "Enumeration", "Boolean")


@dataclass
class LogRecord:
    """One message an FMU sent through the FMI logger callback."""

    instance: str
    status: str
    category: str
    message: str


def status_text(exc: FMICallException) -> str:
    """fmpy's text for a failed call, e.g. "fmi2DoStep failed with status 3 (error)"."""
    return str(exc).rstrip(".")


class FmuComponent:
    """One instantiated FMU with name-based, typed access to its variables.

    Args:
        component: what the system says of this FMU (path, instance name, variables).
        log: the list every message of this instance is appended to.
        echo: called with each message as it arrives (e.g. to print it).
    """

    def __init__(self, component: Component, log: list[LogRecord],
                 echo: Callable[[LogRecord], None] | None = None) -> None:
        self.component = component
        self.path = component.fmu
        self.name = component.name
        self.variables = component.variables
        self._log = log
        self.unzipdir = extract(str(self.path))
        _remove_at_exit(self.unzipdir)
        self.instance_name = register_log_route(self.name, log, echo)
        #: FMI 3.0 (fmi3* calls) rather than 2.0
        self.fmi3 = component.fmi_version == FMI3
        slave = FMU3Slave if self.fmi3 else FMU2Slave
        self.fmu = slave(guid=component.guid, unzipDirectory=self.unzipdir,
                         modelIdentifier=component.model_identifier,
                         instanceName=self.instance_name)
        #: "instantiated" (usable), "error" (only free/reset), "fatal" (no call at all), "freed"
        self.state = "freed"
        #: exitInitializationMode returned (since instantiation or the last reset)
        self.initialised = False
        #: FMI 3.0: the start time, given to enterInitializationMode
        self.start_time = 0.0
        try:
            if self.fmi3:
                self.fmu.instantiate(loggingOn=True,
                                     logMessage=_fmi3_log_route(self.instance_name))
            else:
                self.fmu.instantiate(callbacks=process_callbacks(), loggingOn=True)
        except Exception as exc:  # noqa: BLE001 - fmpy raises a bare Exception here
            drop_log_route(self.instance_name)
            function = "fmi3InstantiateCoSimulation" if self.fmi3 else "fmi2Instantiate"
            raise MasterError(f"{self.path}: {function} failed ({exc})"
                              f"{self.last_error()}") from None
        self.state = "instantiated"

    # ---------------------------------------------------------------- calls and failures
    @property
    def usable(self) -> bool:
        return self.state == "instantiated"

    def failed(self, exc: FMICallException) -> None:
        """Record a failed call: the FMI state machine allows less afterwards."""
        if exc.status >= FMI2_FATAL:
            self.state = "fatal"
        elif exc.status >= FMI2_ERROR and self.state == "instantiated":
            self.state = "error"

    def call(self, what: str, function: Callable[..., Any], *args: Any) -> Any:
        """``function(*args)``; a failed status becomes a MasterError naming the call and the
        FMU's last message."""
        if not self.usable:
            raise MasterError(f"{self.name}.{what}: the instance is unusable after an earlier "
                              f"{self.state}")
        try:
            with interrupts.deferred():    # a Ctrl-C never lands inside the FMU's code
                return function(*args)
        except FMICallException as exc:
            self.failed(exc)
            raise MasterError(f"{self.name}.{what} returned {status_text(exc)}"
                              f"{self.last_error()}") from None

    def last_error(self) -> str:
        """": <the last warning or error line this instance logged>", or ""."""
        for record in reversed(self._log):
            if record.instance == self.instance_name and record.status in ("error", "fatal",
                                                                           "warning", "discard"):
                return ": " + record.message.strip().splitlines()[-1][:400]
        return ""

    # ---------------------------------------------------------------- variables
    def set_values(self, values: Mapping[str, object]) -> None:
        """Set variables by name, each with the setter of its FMI type (values are converted)."""
        for name, value in values.items():
            variable = self.variables[name]
            typed = typed_value(variable.type, value, f"{self.name}.{name}")
            vr = [variable.value_reference]
            setter = self.accessors("set")[variable.type]
            if not self.usable:
                raise MasterError(f"{self.name}: cannot set {name}: the instance is unusable "
                                  f"after an earlier {self.state}")
            try:
                setter(vr, [typed])
            except FMICallException as exc:
                self.failed(exc)
                raise MasterError(f"{self.name}: setting {name} = {value!r} failed "
                                  f"({status_text(exc)}){self.last_error()}") from None

    def accessors(self, kind: str) -> dict[str, Callable[..., Any]]:
        """fmpy's getters or setters (``kind`` "get" or "set") by the system's type name."""
        fmu = self.fmu
        if self.fmi3:
            names = {"Real": "Float64", "Integer": "Int32", "Enumeration": "Int64",
                     "Boolean": "Boolean", "String": "String"}
        else:
            names = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer",
                     "Boolean": "Boolean", "String": "String"}
        return {kind_name: getattr(fmu, kind + fmi_name) for kind_name, fmi_name in names.items()}

    def get_value(self, name: str) -> Value:
        """The current value of variable ``name``, as its FMI type."""
        variable = self.variables[name]
        vr = [variable.value_reference]
        value = self.call(f"get {name}", self.accessors("get")[variable.type], vr)[0]
        if variable.type == "Boolean":
            return bool(value)
        return value.decode() if isinstance(value, bytes) else value

    # ---------------------------------------------------------------- life cycle
    def initialise(self, start_values: Mapping[str, object], start_time: float = 0.0) -> None:
        """setupExperiment (FMI 2.0; FMI 3.0 takes the start time at enterInitializationMode)
        and the start values (instantiated mode); initialisation mode follows in
        :meth:`enter_initialisation` and :meth:`exit_initialisation` (called for all FMUs in
        turn by the master)."""
        if self.fmi3:
            self.start_time = start_time
        else:
            self.call("setupExperiment", self.fmu.setupExperiment, None, start_time)
        self.set_values(start_values)

    def enter_initialisation(self) -> None:
        if self.fmi3:
            self.call("enterInitializationMode", self.fmu.enterInitializationMode, None,
                      self.start_time)
        else:
            self.call("enterInitializationMode", self.fmu.enterInitializationMode)

    def exit_initialisation(self) -> None:
        self.call("exitInitializationMode", self.fmu.exitInitializationMode)
        self.initialised = True

    def reset(self) -> None:
        """fmi2Reset: back to instantiated with the FMU's own start values (allowed after an
        error, not after a fatal)."""
        if self.state not in ("instantiated", "error"):
            raise MasterError(f"{self.name}: cannot reset after {self.state}")
        try:
            self.fmu.reset()
        except FMICallException as exc:
            self.failed(exc)
            raise MasterError(f"{self.name}.reset returned {status_text(exc)}"
                              f"{self.last_error()}") from None
        self.state = "instantiated"
        self.initialised = False

    def free(self) -> None:
        """fmi2Terminate (if usable and initialised) and fmi2FreeInstance, as the state machine
        allows; never raises (it runs while another error is being reported)."""
        if self.state == "instantiated" and self.initialised:
            try:
                self.fmu.terminate()
            except FMICallException as exc:
                self.failed(exc)
        if self.state in ("instantiated", "error"):
            try:
                self.fmu.freeInstance()
            except Exception:  # noqa: BLE001 - freeing must not hide the original error
                pass
            self.state = "freed"
        # a fatal instance keeps its memory until the process ends: no call is allowed
        drop_log_route(self.instance_name)


# One logger callback for the whole process, routing each message by instance name. The master
# does not use fmpy's native logger proxy (fmpy.logging.addLoggerProxy): that proxy keeps ONE
# static Python logger per process, so the last caller would receive every FMU's messages and a
# freed logger would crash the next message. Without it a message arrives as the FMU passed it:
# FMUs that escape '%' as '%%' for printf (as FMI asks) are un-escaped here. The tests' hand
# stepping (tests/fmu_stepping.py) routes its instances' messages through the same callback.
_LOG_ROUTES: dict[str, tuple[list[LogRecord], Callable[[LogRecord], None] | None]] = {}
_CALLBACKS: list[fmi2CallbackFunctions] = []


def register_log_route(name: str, log: list[LogRecord],
                       echo: Callable[[LogRecord], None] | None = None) -> str:
    """A process-unique instance name (``name``, ``name#2``, ...) whose messages go to ``log``
    (and to ``echo``, if given, as they arrive)."""
    unique, k = name, 1
    while unique in _LOG_ROUTES:
        k += 1
        unique = f"{name}#{k}"
    _LOG_ROUTES[unique] = (log, echo)
    return unique


def drop_log_route(instance_name: str) -> None:
    """Stop routing the messages of ``instance_name`` (its instance is freed; a message for it
    is dropped from now on)."""
    _LOG_ROUTES.pop(instance_name, None)


def _route_message(_env, instance, status, category, message) -> None:
    _deliver(LogRecord((instance or b"").decode(errors="replace"), _status_label(status),
                       (category or b"").decode(errors="replace"),
                       (message or b"").decode(errors="replace").replace("%%", "%")))


def _status_label(status: int) -> str:
    return STATUS_LABELS[status] if 0 <= status < 6 else str(status)


def _fmi3_log_route(instance_name: str) -> Callable[..., None]:
    """The FMI 3.0 logMessage callback of one instance: FMI 3.0 passes no instance name (the
    instance environment would be its place; fmpy passes NULL) and plain text, not a printf
    format, so nothing is un-escaped."""
    def log_message(_env, status, category, message) -> None:
        _deliver(LogRecord(instance_name, _status_label(status),
                           (category or b"").decode(errors="replace"),
                           (message or b"").decode(errors="replace")))
    return log_message


def _deliver(record: LogRecord) -> None:
    route = _LOG_ROUTES.get(record.instance)
    if route is None:
        return
    log, echo = route
    log.append(record)
    if echo:
        echo(record)


def process_callbacks() -> fmi2CallbackFunctions:
    """The callbacks every instance of this process shares (created once, never freed)."""
    if not _CALLBACKS:
        from fmpy import calloc, free

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(_route_message)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        _CALLBACKS.append(callbacks)
    return _CALLBACKS[0]


# fmpy extracts each archive to a temporary folder: removed at process exit, not when the
# instance is freed, because a PythonFMU FMU put its resources/ on sys.path and later imports (a
# second instance in this process, lazily imported submodules) still read from it
_EXTRACTED: list[str] = []


def _remove_at_exit(folder: str) -> None:
    if not _EXTRACTED:
        atexit.register(lambda: [shutil.rmtree(f, ignore_errors=True) for f in _EXTRACTED])
    if folder not in _EXTRACTED:
        _EXTRACTED.append(folder)


# ---------------------------------------------------------------- the stepping loop's ports
class RealPort:
    """Real (FMI 3.0: Float64) values of one FMU in preallocated ctypes buffers (fmpy's
    getReal/setReal build new arrays on every call). ``values`` is the buffer; ``get`` reads into
    it, ``put`` writes it."""

    def __init__(self, fmu: FmuComponent, names: list[str]) -> None:
        self.owner = fmu
        self._fmu = fmu.fmu
        self._fmi3 = fmu.fmi3
        self.names = list(names)
        self.count = len(names)
        reference, real = (fmi3ValueReference, fmi3Float64) if fmu.fmi3 else (fmi2ValueReference,
                                                                              fmi2Real)
        self.vrs = (reference * self.count)(*[fmu.variables[n].value_reference for n in names])
        self.values = (real * self.count)()
        if fmu.fmi3:   # fmi3DoStep's outputs, allocated once
            self._step_outputs = tuple(byref(x) for x in (fmi3Boolean(), fmi3Boolean(),
                                                          fmi3Boolean(), fmi3Float64()))

    def get(self):
        """Read into :attr:`values` and return it (raises FMICallException on a bad status)."""
        if self.count:
            if self._fmi3:
                self._fmu.fmi3GetFloat64(self._fmu.component, self.vrs, self.count, self.values,
                                         self.count)
            else:
                self._fmu.fmi2GetReal(self._fmu.component, self.vrs, self.count, self.values)
        return self.values

    def put(self) -> None:
        """Write :attr:`values` to the FMU."""
        if self.count:
            if self._fmi3:
                self._fmu.fmi3SetFloat64(self._fmu.component, self.vrs, self.count, self.values,
                                         self.count)
            else:
                self._fmu.fmi2SetReal(self._fmu.component, self.vrs, self.count, self.values)

    def do_step(self, t: float, h: float) -> None:
        if self._fmi3:
            # eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime: the
            # flags of these FMUs (hasEventMode, mightReturnEarlyFromDoStep false) leave nothing
            # to act on; a refused step raises
            self._fmu.fmi3DoStep(self._fmu.component, t, h, True, *self._step_outputs)
        else:
            self._fmu.fmi2DoStep(self._fmu.component, t, h, 1)


class DiscretePort:
    """One Integer, Enumeration or Boolean output, read as a number for the recorded columns."""

    def __init__(self, fmu: FmuComponent, name: str) -> None:
        variable = fmu.variables[name]
        self.owner = fmu
        self.vr = [variable.value_reference]
        self.getter = fmu.accessors("get")[variable.type]

    def get(self) -> float:
        return float(self.getter(self.vr)[0])


__all__ = ["DISCRETE_TYPES", "DiscretePort", "FmuComponent", "LogRecord", "RealPort",
           "drop_log_route", "process_callbacks", "register_log_route", "status_text"]
