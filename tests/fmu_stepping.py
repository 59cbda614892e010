"""One FMI 2.0 co-simulation FMU stepped by hand in a test: :class:`SteppedFmu` (fmpy underneath).

It does what every hand-stepping test needs, once: extract the FMU (once per process and path),
instantiate it with a logger that keeps the instance's messages (:attr:`SteppedFmu.log`),
setupExperiment / enter / exit initialisation, set and get variables by name with the setter of
their FMI type, doStep, the FMU state (get, set, free, serialise), and a teardown that follows the
FMI 2.0 state machine (the same rules as :class:`cosim.master.fmu.FmuComponent`):

- ``fmi2Terminate`` only once ``fmi2ExitInitializationMode`` has returned;
- after ``fmi2Error`` only ``fmi2FreeInstance`` (an ``fmi2Reset`` that succeeds makes it usable);
- after ``fmi2Fatal`` nothing at all, not even ``fmi2FreeInstance``: its memory is left to the
  process exit.

Failed calls still raise fmpy's ``FMICallException`` (the tests check its function and status);
the helper only records them, through every FMI call the instance makes, also those a test makes
on the raw :attr:`SteppedFmu.fmu` (``FMU2Slave``). It never refuses a call: several tests call
an FMU out of sequence on purpose, to check that the FMU refuses.

Logging: the master's one ctypes logger for the whole process
(:func:`cosim.master.fmu.process_callbacks`, :func:`cosim.master.fmu.register_log_route`) routes
each message by instance name to the instance's :attr:`SteppedFmu.log`, as it does for the
master's own instances; it lives until the process ends (an FMU may log after a fatal).

Use it as a context manager::

    with SteppedFmu(plant_fmu, "plant").start(body_weight=650.0) as plant:
        plant.set(actuator_force=150.0)
        plant.step(0.0, 1e-3)
        force = plant.value("tendon_force")
"""

from __future__ import annotations

import atexit
import shutil
from collections.abc import Callable, Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from cosim.master.fmu import (
    FMI2_ERROR,
    FMI2_FATAL,
    STATUS_LABELS,
    LogRecord,
    drop_log_route,
    process_callbacks,
    register_log_route,
)

#: FMI type -> (fmpy setter, conversion of the value), looked up once per variable set.
_SETTERS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "Real": ("setReal", float), "Integer": ("setInteger", int),
    "Enumeration": ("setInteger", int), "Boolean": ("setBoolean", bool),
    "String": ("setString", str)}
_GETTERS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "Real": ("getReal", float), "Integer": ("getInteger", int),
    "Enumeration": ("getInteger", int), "Boolean": ("getBoolean", bool),
    "String": ("getString", lambda v: v.decode() if isinstance(v, bytes) else v)}


#: Called after every FMI call with its name and its failure (None: it returned OK or warning).
Outcome = Callable[[str, FMICallException | None], None]


class FMU2TrackedSlave(FMU2Slave):
    """fmpy's FMU2Slave that reports the outcome of every FMI call to ``outcome`` (fmpy 0.3.32,
    pinned, sends each one through ``_call``). The name starts with "FMU2": fmpy picks the FMI
    version of the functions it loads from the class name."""

    def __init__(self, outcome: Outcome, **kwargs: Any) -> None:
        self.outcome = outcome
        super().__init__(**kwargs)

    def _call(self, fname: str, *args: Any) -> Any:
        try:
            result = super()._call(fname, *args)
        except FMICallException as exc:
            self.outcome(fname, exc)
            raise
        self.outcome(fname, None)
        return result


class SteppedFmu:
    """One instance of a co-simulation FMU, driven call by call.

    Args:
        fmu: the ``.fmu`` file (or an extracted folder).
        name: the instance name (made unique in the process: ``name``, ``name#2``, ...).
        unzipdir: an extracted copy to use; default: one extraction per path and process.
        logging_on: the ``loggingOn`` argument of fmi2Instantiate.
        instantiate: call fmi2Instantiate now (else :meth:`instantiate` does).
        call_logger: called with fmpy's line for every FMI call (fmpy's ``fmiCallLogger``).

    Attributes:
        fmu: the fmpy ``FMU2Slave`` (for the calls this class does not wrap).
        model_description: fmpy's model description.
        variables: name -> fmpy ``ScalarVariable``; :attr:`vr` name -> value reference.
        log: every message of this instance, in order (the master's ``LogRecord``).
        state: "loaded", "instantiated", "initialisation", "stepping", "terminated", "error"
            (only free or reset allowed), "fatal" (no call allowed) or "freed".
    """

    def __init__(self, fmu: Path | str, name: str = "fmu", *, unzipdir: str | None = None,
                 logging_on: bool = True, instantiate: bool = True,
                 call_logger: Callable[[str], None] | None = None) -> None:
        self.path = Path(fmu)
        self.model_description = _model_description(_key(self.path))
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.vr = {name: v.valueReference for name, v in self.variables.items()}
        self.log: list[LogRecord] = []
        self.logging_on = logging_on
        self.state = "loaded"
        self.instance_name = register_log_route(name, self.log)
        self.fmu = FMU2TrackedSlave(self._track, guid=self.model_description.guid,
                                     unzipDirectory=unzipdir or _extracted(_key(self.path)),
                                     modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                                     instanceName=self.instance_name,
                                     fmiCallLogger=call_logger)
        # the typed setters and getters of this instance, bound once
        self._setters = {kind: (getattr(self.fmu, method), convert)
                         for kind, (method, convert) in _SETTERS.items()}
        self._getters = {kind: (getattr(self.fmu, method), convert)
                         for kind, (method, convert) in _GETTERS.items()}
        if instantiate:
            self.instantiate()

    # ---------------------------------------------------------------- the state machine
    def _track(self, fname: str, failure: FMICallException | None) -> None:
        """The state after FMI call ``fname`` (``failure``: what it raised, if it failed)."""
        if failure is not None:
            if failure.status >= FMI2_FATAL:
                self.state = "fatal"
            elif failure.status >= FMI2_ERROR and self.state != "fatal":
                self.state = "error"
        elif fname == "fmi2FreeInstance":
            self.state = "freed"          # also when a test frees by hand, after anything
        elif self.state not in ("error", "fatal") or (fname == "fmi2Reset"
                                                     and self.state == "error"):
            # a later call that returns OK does not undo an error; a reset does
            self.state = _NEXT_STATE.get(fname, self.state)

    @property
    def usable(self) -> bool:
        """Neither an error nor a fatal so far (nor freed)."""
        return self.state not in ("error", "fatal", "freed")

    # ---------------------------------------------------------------- life cycle
    def instantiate(self) -> SteppedFmu:
        """fmi2Instantiate with the process's logger."""
        self.fmu.instantiate(callbacks=process_callbacks(), loggingOn=self.logging_on)
        self.state = "instantiated"
        return self

    def setup(self, start_time: float = 0.0, stop_time: float | None = None) -> SteppedFmu:
        """fmi2SetupExperiment from ``start_time`` [s] (to ``stop_time`` [s] if given)."""
        self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
        return self

    def enter_initialisation(self, **values: Any) -> SteppedFmu:
        """fmi2EnterInitializationMode, then the start ``values`` by name."""
        self.fmu.enterInitializationMode()
        self.set_values(values)
        return self

    def exit_initialisation(self) -> SteppedFmu:
        """fmi2ExitInitializationMode: the instance steps from here."""
        self.fmu.exitInitializationMode()
        return self

    def start(self, *, stop_time: float | None = None, values_before_initialisation: bool = False,
              **values: Any) -> SteppedFmu:
        """setupExperiment at t = 0 s, enter initialisation, set ``values``, exit initialisation;
        with ``values_before_initialisation`` the values are set before entering initialisation
        mode (in the instantiated state, as fmpy's simulate_fmu and the master do)."""
        self.setup(0.0, stop_time)
        if values_before_initialisation:
            self.set_values(values)
            return self.enter_initialisation().exit_initialisation()
        return self.enter_initialisation(**values).exit_initialisation()

    def reset(self) -> SteppedFmu:
        """fmi2Reset: back to instantiated with the FMU's own start values."""
        self.fmu.reset()
        return self

    def terminate(self) -> None:
        """fmi2Terminate."""
        self.fmu.terminate()

    def free(self) -> None:
        """Terminate and free as the state machine allows; never raises (it runs in teardown,
        maybe while another failure is being reported)."""
        if self.state == "stepping":
            try:
                self.fmu.terminate()
            except FMICallException:
                pass        # recorded by _track: free below only if that allows it
        if self.state == "loaded":     # never instantiated: only the library to unload
            self.fmu.freeLibrary()
            self.state = "freed"
        elif self.state not in ("fatal", "freed"):
            try:
                self.fmu.freeInstance()
            except Exception:  # noqa: BLE001 - freeing must not hide the original error
                pass
            self.state = "freed"
        if self.state == "freed":
            drop_log_route(self.instance_name)
        # a fatal instance keeps its route and its memory: the FMU may still log

    def __enter__(self) -> SteppedFmu:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.free()

    # ---------------------------------------------------------------- variables and steps
    def set(self, **values: Any) -> None:
        """Set variables by name, each with the setter of its FMI type."""
        self.set_values(values)

    def set_values(self, values: Mapping[str, Any]) -> None:
        """Set the variables of ``values`` by name, in order, each with its type's setter
        (Reals only: in one call)."""
        if values and all(self.variables[n].type == "Real" for n in values):
            self.fmu.setReal([self.vr[n] for n in values], [float(v) for v in values.values()])
            return
        for name, value in values.items():
            setter, convert = self._setters[self.variables[name].type]
            setter([self.vr[name]], [convert(value)])

    def get(self, *names: str) -> list[Any]:
        """The values of ``names``, each as its FMI type (Reals in one call)."""
        kinds = {self.variables[n].type for n in names}
        if kinds == {"Real"}:
            return self.fmu.getReal([self.vr[n] for n in names])
        return [self.value(n) for n in names]

    def value(self, name: str) -> Any:
        """The value of variable ``name`` as its FMI type (str for a String)."""
        getter, convert = self._getters[self.variables[name].type]
        return convert(getter([self.vr[name]])[0])

    def step(self, t: float, h: float) -> None:
        """fmi2DoStep from ``t`` [s] over ``h`` [s]."""
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    # ---------------------------------------------------------------- the FMU state
    def get_state(self) -> Any:
        """fmi2GetFMUstate: a snapshot (free it with :meth:`free_state`)."""
        return self.fmu.getFMUstate()

    def set_state(self, state: Any) -> None:
        """fmi2SetFMUstate."""
        self.fmu.setFMUstate(state)

    def free_state(self, state: Any) -> None:
        """fmi2FreeFMUstate."""
        self.fmu.freeFMUstate(state)

    def serialise_state(self, state: Any) -> bytes:
        """The snapshot ``state`` as bytes (fmi2SerializeFMUstate)."""
        return self.fmu.serializeFMUstate(state)

    def deserialise_state(self, data: bytes) -> Any:
        """A new snapshot from ``data`` (fmi2DeSerializeFMUstate)."""
        return self.fmu.deSerializeFMUstate(data)

    # ---------------------------------------------------------------- the log
    @property
    def messages(self) -> list[str]:
        """The text of every message, in order."""
        return [m.message for m in self.log]

    def messages_with(self, status: int) -> list[str]:
        """The text of the messages of exactly ``status`` (1 warning, 3 error, 4 fatal)."""
        return [m.message for m in self.log if m.status == STATUS_LABELS[status]]

    def errors(self) -> list[str]:
        """The text of the error and fatal messages."""
        return [m.message for m in self.log
                if m.status in (STATUS_LABELS[FMI2_ERROR], STATUS_LABELS[FMI2_FATAL])]


#: The state after an FMI call that returned OK (calls not named leave it unchanged).
_NEXT_STATE = {"fmi2EnterInitializationMode": "initialisation",
               "fmi2ExitInitializationMode": "stepping", "fmi2Terminate": "terminated",
               "fmi2Reset": "instantiated"}


# ---------------------------------------------------------------- extraction, once per file
def extracted(fmu: Path | str) -> Path:
    """The folder the FMU ``fmu`` is extracted to, once per process (as every
    :class:`SteppedFmu` of it uses)."""
    return Path(_extracted(_key(Path(fmu))))


def model_description(fmu: Path | str) -> Any:
    """fmpy's model description of ``fmu``, read once per process."""
    return _model_description(_key(Path(fmu)))


def _key(path: Path) -> tuple[str, int, int]:
    """The path and its file's modification time and size: an FMU rebuilt at the same path is
    read and extracted again."""
    stat = path.stat()
    return str(path), stat.st_mtime_ns, stat.st_size


@cache
def _model_description(key: tuple[str, int, int]) -> Any:
    return read_model_description(key[0])


_EXTRACTED: list[str] = []


@cache
def _extracted(key: tuple[str, int, int]) -> str:
    """The FMU of ``key`` extracted once per process; removed at exit, not when an instance is
    freed (a PythonFMU FMU put its resources/ on sys.path, and later imports still read it)."""
    path = key[0]
    if Path(path).is_dir():
        return path
    if not _EXTRACTED:
        atexit.register(_remove_extracted, _EXTRACTED)
    folder = extract(path)
    _EXTRACTED.append(folder)
    return folder


def _remove_extracted(folders: Iterable[str]) -> None:
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)
