"""Shared FMI 2.0 support for the project's PythonFMU slaves (plant and NMPC controller).

Subclass :class:`SafeSlave` instead of ``pythonfmu.Fmi2Slave`` and implement the hooks:

``__init__``
    ``super().__init__(**kwargs)``, create every attribute the instance will have (the FMU
    state is the set of instance attributes: a state is restored only into an instance with
    the same attribute names, so none may appear later), then declare the variables from the
    FMU's variable table
    (:meth:`fmu_src.fmi.table.Table.declare`: attributes at their start values, description,
    unit, min/max), or register each one with :meth:`SafeSlave.parameter`,
    :meth:`SafeSlave.input`, :meth:`SafeSlave.output` (or :meth:`SafeSlave.add`). Keep it cheap
    and free of CasADi: the builder
    instantiates it (``instance_name="dummyInstance"``) to write the XML, and it runs again per
    ``fmi2Instantiate`` and ``fmi2Reset``.
``validate_parameters()``
    Called at ``fmi2ExitInitializationMode``; raise ``ValueError`` naming the variable, the value
    and the allowed range (the library's :mod:`fmu_src.checks` messages do). The message is
    logged and the call refused. :attr:`SafeSlave.host_set` names the variables the host set
    before (a value the user chose, even one equal to the start value).
``on_exit_initialization()``
    Build the numerics (CasADi Functions) once parameters are known; compute the initial outputs.
``step(current_time, step_size)``
    Advance; raise on failure (the step is then refused with ``fmi2Discard``).
``on_state_restored()``
    Rebuild derived objects after ``fmi2SetFMUstate`` (attributes in ``fmu_state_exclude``).
``release_numerics()``
    Drop every CasADi object (and solver) the instance holds; called at ``fmi2Terminate`` and
    when the initialisation is refused (an instance freed without either releases them with
    itself). Module-level caches of CasADi objects are declared with
    :func:`fmu_src.fmi.lifetime.process_cache` instead.

What the base class does for you:

- every FMI callback is wrapped: a Python exception is caught and reported with the reason
  (the traceback too, unless it is a parameter refusal). In ``do_step`` it is logged through the
  FMU logger (``Fmi2Status.error``) and ``do_step`` returns False, which PythonFMU 0.7.0 reports
  as ``fmi2Discard`` with ``fmi2Terminated`` set. Every other callback raises one
  :class:`FmiCallbackError` carrying the message: PythonFMU turns any Python exception into
  ``fmi2Fatal`` (it has no ``fmi2Error`` path for Python code) and logs
  ``Fatal py exception encountered: [callback] ...`` followed by that message. Two PythonFMU
  0.7.0 defects are worked around on that path (``PySlaveInstance::handle_py_exception``):
  it flushes the log queue to the host logger *while the exception is still set* (a Python
  host's logger then runs with a pending exception, and the exception text is lost), so the
  queue is emptied into the exception message before raising; and it releases its references
  to the instance, the class and the log queue without clearing them, so ``fmi2FreeInstance``
  releases them a second time (a segfault, seen under ``PYTHONMALLOC=debug``), so
  :func:`_balance_pythonfmu_release` adds those three references first;
- ``to_xml`` adds ``UnitDefinitions`` (SI base-unit exponents), ``unit=`` on Real variables,
  ``min``/``max`` on the numeric variables registered with bounds (from the FMU's variable
  table, :mod:`fmu_src.fmi.table`),
  ``dependencies=""`` on Outputs (outputs change only inside ``do_step``: no direct
  feedthrough) and ``InitialUnknowns`` with the knowns from :meth:`SafeSlave.initial_dependencies`
  (default: every parameter, no input), in schema order;
- FMU state: all instance attributes except the PythonFMU plumbing and ``fmu_state_exclude`` are
  the state, so hidden state (integrator state, warm starts, counters) is included without
  listing it. ``fmi2GetFMUstate`` encodes them as data (:mod:`fmu_src.fmi.state_format`: JSON
  and raw arrays, no pickle), and ``fmi2SetFMUstate`` decodes and checks every state before it
  sets anything (format, checksum, model, GUID, attribute names, variable types and parameter
  ranges), whether it came from this instance or from bytes a host deserialised: a state
  runs no code, and a refused one leaves the instance as it was;
- lifetime (:mod:`fmu_src.fmi.lifetime`): every instance is tracked until ``fmi2Terminate``, a
  refused initialisation or its deallocation, and the variables' getters and setters hold the
  instance weakly (PythonFMU's own closures would put it in a reference cycle, so
  ``fmi2FreeInstance`` would leave it to the interpreter's final garbage collection, which in a
  C host runs after CasADi's static destructors: a segfault at exit). When the last instance
  goes, the process caches of CasADi objects are cleared. Every callback balances PythonFMU's
  reference release on any exception (an instance in no cycle has no reference to spare).

Logging: PythonFMU forwards messages only if the host instantiated with ``loggingOn`` (fmpy:
``simulate_fmu(..., debug_logging=True)``) and without a category filter that omits them.

This module needs only the standard library and pythonfmu: it must import even where numpy or
casadi are missing, so that a slave can report that cleanly.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import math
import traceback
import weakref
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, ClassVar
from xml.etree import ElementTree
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.variables import ScalarVariable

from fmu_src.fmi import lifetime, state_format

#: SI base-unit exponents of every unit the project's FMUs use (FMI 2.0 ``BaseUnit`` attributes).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "1/s": {"s": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
}

#: File in the FMU's resources/ that records what was bundled (written by ``cosim.export.pythonfmu``).
BUILD_INFO_FILE = "build_info.json"

#: Attributes of Fmi2Slave and SafeSlave that are plumbing, never FMU state.
_PLUMBING = frozenset({
    "vars", "log_queue", "instance_name", "resources", "visible", "guid", "author", "license",
    "version", "copyright", "modelName", "description", "default_experiment", "_fmi_units",
    "_fmi_bounds",
})

_PARAMETER_CAUSALITIES = (Fmi2Causality.parameter, Fmi2Causality.calculatedParameter)


class InitialisationRefused(RuntimeError):
    """Raise from :meth:`SafeSlave.on_exit_initialization` when the instance cannot run for a
    reason the message states completely (no C compiler on PATH, no writable cache): it is
    logged as that message, without a traceback, and ``fmi2ExitInitializationMode`` is refused
    (fmi2Fatal in PythonFMU 0.7.0, the only status it has for a failed callback)."""


class FmiCallbackError(RuntimeError):
    """Raised out of a callback so that PythonFMU reports a non-OK status (fmi2Fatal).

    PythonFMU logs ``repr()`` of the exception: it is the plain message, so that the host log
    shows readable lines instead of an escaped string.
    """

    def __repr__(self) -> str:
        return str(self)


class FmuState:
    """An FMU state as the host holds it (``fmi2FMUstate``): its serialised bytes. Made by
    ``fmi2GetFMUstate`` or, unchecked, by ``fmi2DeSerializeFMUstate``; ``fmi2SetFMUstate`` reads
    and checks them every time."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data


@functools.lru_cache(maxsize=16)
def _model_guid(resources: str | None) -> str | None:
    """The ``guid`` of the ``modelDescription.xml`` beside an FMU's ``resources/`` folder (the
    FMU's own file, trusted like its resources), or None where there is none."""
    if not resources:
        return None
    path = Path(resources).parent / "modelDescription.xml"
    try:
        return ElementTree.parse(path).getroot().get("guid")
    except (OSError, ElementTree.ParseError):
        return None


def _status_name(status: Any) -> str:
    """Name of a queued message's status (``Fmi2Status`` or int)."""
    try:
        return Fmi2Status(int(status)).name
    except ValueError:
        return str(status)


def _balance_pythonfmu_release(slave: Fmi2Slave) -> None:
    """Add the references that PythonFMU 0.7.0 drops on a Python exception.

    ``PySlaveInstance::handle_py_exception`` calls ``cleanPyObject()``, which ``Py_XDECREF``s
    the class, the instance and the log queue but leaves the pointers set; ``fmi2FreeInstance``
    calls ``cleanPyObject()`` again. One extra reference to each makes the pair balanced. If a
    later PythonFMU stops the early release, this costs one leaked instance per failed call.
    """
    for obj in (type(slave), slave, slave.log_queue):
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


#: The methods PythonFMU calls on an instance, with the FMI function each serves.
_CALLBACKS = {
    "setup_experiment": "fmi2SetupExperiment",
    "enter_initialization_mode": "fmi2EnterInitializationMode",
    "exit_initialization_mode": "fmi2ExitInitializationMode",
    "do_step": "fmi2DoStep",
    "terminate": "fmi2Terminate",
    "set_real": "fmi2SetReal", "set_integer": "fmi2SetInteger",
    "set_boolean": "fmi2SetBoolean", "set_string": "fmi2SetString",
    "get_real": "fmi2GetReal", "get_integer": "fmi2GetInteger",
    "get_boolean": "fmi2GetBoolean", "get_string": "fmi2GetString",
    "_get_fmu_state": "fmi2GetFMUstate", "_set_fmu_state": "fmi2SetFMUstate",
}


def _fmi_boundary(method: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a callback so that no exception reaches PythonFMU unbalanced: PythonFMU drops a
    reference to the instance on *any* exception (see :func:`_balance_pythonfmu_release`), and
    the instance holds no other reference to itself, so an unbalanced one frees it while the
    host still uses it. An ``Exception`` becomes the callback's refusal (FmiCallbackError,
    balanced); any other (KeyboardInterrupt, SystemExit) is balanced and goes on."""
    callback = _CALLBACKS[method.__name__]

    @functools.wraps(method)
    def boundary(self: SafeSlave, *args: Any) -> Any:
        # a subclass's callback that calls super()'s runs through two boundaries: only the
        # outermost, whose exception reaches PythonFMU, balances (a count per instance, kept
        # here and not on the instance: an attribute would be part of its FMU state)
        key = id(self)
        depth = _BOUNDARY_DEPTH.get(key, 0) + 1
        _BOUNDARY_DEPTH[key] = depth
        try:
            return method(self, *args)
        except FmiCallbackError:
            raise   # made by _refuse: balanced
        except Exception as exc:  # noqa: BLE001 - a status for the host, not a dangling instance
            detail = "".join(traceback.format_exception(exc)).rstrip()
            raise self._refuse(callback, f"{type(exc).__name__}: {exc}\n{detail}") from None
        except BaseException:
            if depth == 1:
                _balance_pythonfmu_release(self)
            raise
        finally:
            if depth == 1:
                del _BOUNDARY_DEPTH[key]
            else:
                _BOUNDARY_DEPTH[key] = depth - 1

    _BOUNDARIES.add(boundary)
    return boundary


#: Callbacks running now, per instance (``id``): how many boundaries deep.
_BOUNDARY_DEPTH: dict[int, int] = {}
#: The callbacks already wrapped by :func:`_fmi_boundary` (a class inherits its parent's).
_BOUNDARIES: weakref.WeakSet[Callable[..., Any]] = weakref.WeakSet()


def _wrap_callbacks(cls: type) -> None:
    for name in _CALLBACKS:
        method = cls.__dict__.get(name)
        if method is not None and method not in _BOUNDARIES:
            setattr(cls, name, _fmi_boundary(method))


def _weak_accessors(instance: Fmi2Slave, name: str) -> tuple[Callable[[], Any], Callable[[Any], None]]:
    """Getter and setter of an attribute that hold the instance weakly: PythonFMU's default
    closures capture the instance, a reference cycle that keeps it alive after
    ``fmi2FreeInstance`` until a garbage collection. Closures over a weak reference (as cheap to
    call as PythonFMU's, which matters at one call per variable per step)."""
    reference = weakref.ref(instance)

    def get() -> Any:
        return getattr(reference(), name)

    def put(value: Any) -> None:
        setattr(reference(), name, value)

    return get, put


def _guarded_init(init: Callable[..., None]) -> Callable[..., None]:
    """Wrap a subclass ``__init__``: PythonFMU runs it at fmi2Instantiate and fmi2Reset, where an
    exception is a fatal error that also releases stale references. Once SafeSlave's part has
    run, a failure is recorded instead; exitInitializationMode then refuses with the reason."""

    @functools.wraps(init)
    def guarded(self: SafeSlave, *args: Any, **kwargs: Any) -> None:
        try:
            init(self, *args, **kwargs)
        except Exception as exc:
            if "fmi_failure" not in vars(self):
                raise   # before SafeSlave.__init__: no logger and no state to report through
            if self.fmi_failure is None:
                self.fmi_failure = (f"instantiation failed: {type(exc).__name__}: {exc}\n"
                                    + "".join(traceback.format_exception(exc)).rstrip())
            self._give_up()

    return guarded


class SafeSlave(Fmi2Slave):
    """Fmi2Slave with units, model structure, guarded callbacks, validation and full FMU state.

    Class attributes a subclass may set:
        fmu_state_exclude: attribute names that are derived (rebuilt by
            :meth:`on_state_restored`) or not copyable (CasADi Functions, solvers, caches).
        fmu_state_classes: the project classes that are no dataclasses whose instances the
            state holds, as ``module:qualname`` (dataclasses of ``fmu_src`` and ``controller``
            need no listing): a serialised state may rebuild these and no other
            (:mod:`fmu_src.fmi.state_format`).
    """

    fmu_state_exclude: ClassVar[frozenset[str]] = frozenset()
    fmu_state_classes: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _guarded_init(cls.__dict__["__init__"])
        _wrap_callbacks(cls)   # a subclass's overrides too

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._fmi_units: dict[str, str] = {}
        self._fmi_bounds: dict[str, tuple[str, str]] = {}
        #: "instantiated", "initialization", "stepping" or "failed"
        self.fmi_mode = "instantiated"
        #: Reason why the instance cannot run (set by a refused initialisation).
        self.fmi_failure: str | None = None
        #: Names of the variables the host set before fmi2ExitInitializationMode (through
        #: fmi2SetReal/Integer/Boolean/String, or :meth:`preset`): a value a user chose, which a
        #: slave must not take for a start value left alone even when the two are equal.
        self.host_set: set[str] = set()
        lifetime.track(self)

    # ------------------------------------------------------------------------------------------
    # Variables: one call each, with description and unit
    # ------------------------------------------------------------------------------------------

    def add(self, variable: ScalarVariable, unit: str | None = None,
            bounds: tuple[str, str] | None = None) -> ScalarVariable:
        """Register ``variable`` (name = attribute of ``self``) with an optional unit from
        :data:`UNITS` (Real variables only) and optional FMI ``min``/``max`` texts (Real and
        Integer variables; see :meth:`fmu_src.fmi.table.Variable.fmi_bounds`)."""
        if not variable.description:
            raise ValueError(f"variable {variable.name!r} needs a description")
        if unit is not None:
            if not isinstance(variable, Real):
                raise ValueError(f"unit {unit!r} on non-Real variable {variable.name!r}")
            if unit not in UNITS:
                raise ValueError(f"unit {unit!r} of {variable.name!r} is not in fmi_support.UNITS "
                                 f"(allowed: {', '.join(UNITS)})")
            self._fmi_units[variable.name] = unit
        if bounds is not None:
            if not isinstance(variable, (Real, Integer)):
                raise ValueError(f"min/max on non-numeric variable {variable.name!r}")
            self._fmi_bounds[variable.name] = bounds
        self.register_variable(variable, nested=False)
        return variable

    def register_variable(self, var: ScalarVariable, nested: bool = True) -> None:
        """PythonFMU's registration, with accessors that hold the instance weakly (for an
        attribute of the instance itself), so that the instance is in no reference cycle."""
        if not (nested and "." in var.name):
            get, put = _weak_accessors(self, var.local_name)
            if var.getter is None:
                var.getter = get
            if (var.setter is None and hasattr(self, var.local_name)
                    and var.variability != Fmi2Variability.constant):
                var.setter = put
        super().register_variable(var, nested)

    def parameter(self, name: str, description: str, unit: str | None = None,
                  kind: type[ScalarVariable] = Real,
                  variability: Fmi2Variability = Fmi2Variability.fixed) -> ScalarVariable:
        """A parameter (fixed by default: settable until exitInitializationMode) whose start
        value is the attribute's current value."""
        return self.add(kind(name, causality=Fmi2Causality.parameter, variability=variability,
                             description=description), unit)

    def preset(self, name: str, value: Any) -> None:
        """Set variable ``name`` to ``value`` as a host does before initialisation (counted in
        :attr:`host_set`): for builders that configure an instance without an FMI host."""
        if self.fmi_mode not in ("instantiated", "initialization"):
            raise RuntimeError(f"{name} preset in mode {self.fmi_mode!r} (allowed only before "
                               "fmi2ExitInitializationMode)")
        setattr(self, name, value)
        self.host_set.add(name)

    def input(self, name: str, description: str, unit: str | None = None,
              kind: type[ScalarVariable] = Real) -> ScalarVariable:
        """An input, continuous if Real, else discrete; its start value is the attribute's."""
        variability = Fmi2Variability.continuous if kind is Real else Fmi2Variability.discrete
        return self.add(kind(name, causality=Fmi2Causality.input, variability=variability,
                             description=description), unit)

    def output(self, name: str, description: str, unit: str | None = None,
               kind: type[ScalarVariable] = Real) -> ScalarVariable:
        """An output (initial = calculated: available after exitInitializationMode)."""
        variability = Fmi2Variability.continuous if kind is Real else Fmi2Variability.discrete
        return self.add(kind(name, causality=Fmi2Causality.output, variability=variability,
                             description=description), unit)

    # ------------------------------------------------------------------------------------------
    # Hooks for subclasses
    # ------------------------------------------------------------------------------------------

    def validate_parameters(self) -> None:
        """Raise ValueError naming the variable, its value and the allowed range."""

    def on_exit_initialization(self) -> None:
        """Build the numerics and compute the initial outputs."""

    def step(self, current_time: float, step_size: float) -> None:
        """Advance from ``current_time`` by ``step_size`` [s]; raise on failure."""
        raise NotImplementedError

    def before_state_saved(self) -> None:
        """Bring the state attributes up to date before a state is taken (e.g. copy a solver's
        warm start from an object in ``fmu_state_exclude``)."""

    def on_state_restored(self) -> None:
        """Rebuild what ``fmu_state_exclude`` left out after a state was set."""

    def release_numerics(self) -> None:
        """Drop the CasADi objects and solvers this instance holds (the instance does not step
        again; outputs stay readable). Called at ``fmi2Terminate``: a C host may end the process
        without a garbage collection that runs while CasADi still works (:mod:`fmu_src.fmi.lifetime`).
        """

    def initial_dependencies(self, name: str) -> list[str] | None:
        """Knowns (parameters, inputs) on which the value of output ``name`` after
        exitInitializationMode depends, for ``InitialUnknowns``; None omits the attribute
        (= depends on every known). Default: every parameter and no input, true when the
        initial outputs are computed from the parameters only; override otherwise."""
        return [v.name for v in self.vars.values() if v.causality == Fmi2Causality.parameter]

    # ------------------------------------------------------------------------------------------
    # Logging and failure handling
    # ------------------------------------------------------------------------------------------

    def log_error(self, message: str) -> None:
        """Log ``message`` with status error, prefixed by the model and instance name."""
        self.log(f"{self.modelName} '{self.instance_name}': {message}", Fmi2Status.error)

    def log_warning(self, message: str) -> None:
        self.log(f"{self.modelName} '{self.instance_name}': {message}", Fmi2Status.warning)

    def _refuse(self, callback: str, message: str) -> FmiCallbackError:
        """The exception to raise out of a callback, carrying ``message`` and any messages
        still queued (PythonFMU must find the queue empty on its exception path)."""
        lines = [f"[{_status_name(m.status)}] {m.msg}" for m in self.log_queue]
        self.log_queue.clear()   # in place: PythonFMU holds this very list
        lines.append(f"{self.modelName} '{self.instance_name}': {callback} refused: {message}")
        _balance_pythonfmu_release(self)
        return FmiCallbackError("\n".join(lines))

    def _guarded(self, callback: str, function: Callable[..., Any], *args: Any) -> Any:
        try:
            return function(*args)
        except FmiCallbackError:
            raise
        except InitialisationRefused as exc:   # stated in full: one readable message, no traceback
            raise self._refuse(callback, str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - the host must get a status, not a crash
            detail = "".join(traceback.format_exception(exc)).rstrip()
            raise self._refuse(callback, f"{type(exc).__name__}: {exc}\n{detail}") from None

    # ------------------------------------------------------------------------------------------
    # FMI callbacks
    # ------------------------------------------------------------------------------------------

    def _require_mode(self, callback: str, mode: str) -> None:
        """Refuse ``callback`` outside ``mode`` (the FMI 2.0 co-simulation state machine);
        a failed instance is let through, its calls report the failure later."""
        if self.fmi_mode not in (mode, "failed"):
            raise self._refuse(callback, f"called in mode {self.fmi_mode!r} (allowed only in "
                                         f"mode {mode!r}: out of the FMI call sequence)")

    def setup_experiment(self, start_time: float, stop_time: float | None,
                         tolerance: float | None) -> None:
        self._require_mode("fmi2SetupExperiment", "instantiated")
        if not math.isfinite(start_time) or (stop_time is not None
                                             and not math.isfinite(stop_time)):
            raise self._refuse("fmi2SetupExperiment", f"startTime = {start_time!r} s, stopTime = "
                                                      f"{stop_time!r} s (allowed: finite)")
        self._guarded("fmi2SetupExperiment", super().setup_experiment, start_time, stop_time,
                      tolerance)

    def enter_initialization_mode(self) -> None:
        self._require_mode("fmi2EnterInitializationMode", "instantiated")

        def enter() -> None:
            if self.fmi_mode != "failed":
                self.fmi_mode = "initialization"
        self._guarded("fmi2EnterInitializationMode", enter)

    def exit_initialization_mode(self) -> None:
        if self.fmi_failure is not None:
            raise self._refuse("fmi2ExitInitializationMode", self.fmi_failure)
        self._require_mode("fmi2ExitInitializationMode", "initialization")
        try:
            self.validate_parameters()
        except ValueError as exc:
            # a user error: one readable line, no traceback
            self.fmi_failure = f"invalid parameter: {exc}"
            self._give_up()
            raise self._refuse("fmi2ExitInitializationMode", self.fmi_failure) from None
        except Exception as exc:  # noqa: BLE001
            self.fmi_failure = f"parameter check failed: {type(exc).__name__}: {exc}"
            self._give_up()
            raise self._refuse("fmi2ExitInitializationMode",
                               self.fmi_failure + "\n" + traceback.format_exc()) from None

        def build() -> None:
            try:
                self.on_exit_initialization()
            except InitialisationRefused as exc:
                self.fmi_mode = "failed"
                self.fmi_failure = str(exc)
                raise
            except BaseException:
                self.fmi_failure = "initialisation failed (see the earlier error)"
                self._give_up()
                raise
            self.fmi_mode = "stepping"
        self._guarded("fmi2ExitInitializationMode", build)

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.fmi_mode != "stepping":
            self.log_error(f"fmi2DoStep at t = {current_time:g} s refused: "
                           + (self.fmi_failure or f"the instance is in mode {self.fmi_mode!r}, "
                                                  "not initialised"))
            return False
        if not math.isfinite(current_time):
            self.log_error(f"fmi2DoStep refused: currentCommunicationPoint = {current_time!r} s "
                           "(allowed: finite)")
            return False
        try:
            self.step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 - refused step, the host decides what to do
            detail = "".join(traceback.format_exception(exc)).rstrip()
            self.log_error(f"fmi2DoStep from t = {current_time:.9g} s by {step_size:.9g} s refused: "
                           f"{type(exc).__name__}: {exc}\n{detail}")
            return False
        return True

    def terminate(self) -> None:
        def stop() -> None:
            if self.fmi_mode != "failed":
                self.fmi_mode = "terminated"
            self._retire()
        self._guarded("fmi2Terminate", stop)

    def _retire(self) -> None:
        """Release the numerics; the instance no longer counts as live (the last one to go
        clears the process caches, :mod:`fmu_src.fmi.lifetime`)."""
        try:
            self.release_numerics()
        finally:
            lifetime.retire(self)

    def _give_up(self) -> None:
        """The instance can never step (a refused initialisation): mode "failed", retired. A
        host need not free it: FMI 2.0 forbids any call after the fmi2Fatal it gets now."""
        self.fmi_mode = "failed"
        try:
            self._retire()
        except Exception:  # noqa: BLE001 - the refusal that follows says what went wrong
            pass

    def _set_values(self, callback: str, setter: Callable[[list[int], list[Any]], None],
                    vrs: list[int], values: list[Any]) -> None:
        if self.fmi_mode not in ("instantiated", "initialization"):
            for vr in vrs:
                variable = self.vars[vr]
                if (variable.causality in _PARAMETER_CAUSALITIES
                        and variable.variability in (Fmi2Variability.fixed,
                                                     Fmi2Variability.constant)):
                    raise self._refuse(callback, f"{variable.name} is a fixed parameter and cannot "
                                                 f"be set in mode {self.fmi_mode!r} (reset first)")
        self._guarded(callback, setter, vrs, values)
        if self.fmi_mode in ("instantiated", "initialization"):
            self.host_set.update(self.vars[vr].name for vr in vrs)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set_values("fmi2SetReal", super().set_real, vrs, values)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set_values("fmi2SetInteger", super().set_integer, vrs, values)

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set_values("fmi2SetBoolean", super().set_boolean, vrs, values)

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set_values("fmi2SetString", super().set_string, vrs, values)

    def get_real(self, vrs: list[int]) -> list[float]:
        return self._guarded("fmi2GetReal", super().get_real, vrs)

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._guarded("fmi2GetInteger", super().get_integer, vrs)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._guarded("fmi2GetBoolean", super().get_boolean, vrs)

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._guarded("fmi2GetString", super().get_string, vrs)

    # ------------------------------------------------------------------------------------------
    # FMU state: everything but the plumbing, as data (fmu_src.fmi.state_format)
    # ------------------------------------------------------------------------------------------

    def _state_names(self) -> list[str]:
        excluded = _PLUMBING | self.fmu_state_exclude
        return [name for name in vars(self) if name not in excluded]

    def _model_guid(self) -> str | None:
        """The GUID of this FMU's ``modelDescription.xml`` (beside ``resources/``); None for an
        instance made outside an FMU (PythonFMU's ``self.guid`` is new in every instance)."""
        return _model_guid(self.resources)

    def _encoded_state(self) -> FmuState:
        self.before_state_saved()
        return FmuState(state_format.encode(
            self.modelName, self._model_guid(), {n: getattr(self, n) for n in self._state_names()},
            self.fmu_state_classes))

    def _get_fmu_state(self) -> FmuState:
        return self._guarded("fmi2GetFMUstate", self._encoded_state)

    def _set_fmu_state(self, state: Any) -> None:
        if not isinstance(state, FmuState):
            raise self._refuse("fmi2SetFMUstate", f"not a {self.modelName} FMU state")
        try:
            attributes = self._checked_state(state.data)
        except state_format.StateFormatError as exc:
            raise self._refuse("fmi2SetFMUstate", f"the FMU state is refused ({exc}); the "
                               "instance keeps its state") from None

        def restore() -> None:
            backup = self._encoded_state()   # trusted: taken from this instance just now
            try:
                self._apply_state(attributes)
            except Exception:
                self._apply_state(state_format.decode(backup.data, self.fmu_state_classes)[2])
                raise
        self._guarded("fmi2SetFMUstate", restore)

    def _apply_state(self, attributes: dict[str, Any]) -> None:
        for name, value in attributes.items():
            setattr(self, name, value)
        if self.fmi_mode == "stepping":
            self.on_state_restored()

    def _checked_state(self, data: bytes) -> dict[str, Any]:
        """The attributes of a serialised state, decoded and checked against this instance;
        raises :class:`state_format.StateFormatError` naming the check that failed."""
        _, _, attributes = state_format.decode(data, self.fmu_state_classes, self.modelName,
                                               self._model_guid())
        names = set(self._state_names())
        missing, unexpected = sorted(names - set(attributes)), sorted(set(attributes) - names)
        if missing or unexpected:
            raise state_format.StateFormatError(
                "attributes: " + "; ".join(part for part in (
                    f"missing {', '.join(missing)}" if missing else "",
                    f"unexpected {', '.join(unexpected)}" if unexpected else "") if part))
        variables = {v.name: v for v in self.vars.values()}
        for name, value in attributes.items():
            if name in variables:
                self._check_variable_value(variables[name], value)
        return attributes

    def _check_variable_value(self, variable: ScalarVariable, value: Any) -> None:
        """An FMU variable's value in a state: its FMI type; a parameter within its min/max."""
        expected = {Real: (float, int), Integer: (int,), Boolean: (bool,), String: (str,)}
        kinds = next(k for cls, k in expected.items() if isinstance(variable, cls))
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            raise state_format.StateFormatError(
                f"variable {variable.name}: a {type(value).__name__}, not a {type(variable).__name__}")
        bounds = self._fmi_bounds.get(variable.name)
        if bounds is not None and variable.causality in _PARAMETER_CAUSALITIES:
            low, high = (float(text) for text in bounds)
            if not low <= value <= high:
                raise state_format.StateFormatError(
                    f"variable {variable.name} = {value!r} is outside [{bounds[0]}, {bounds[1]}]")

    @staticmethod
    def _fmu_state_to_bytes(state: FmuState) -> bytes:
        return state.data   # made and checked by fmi2GetFMUstate

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> FmuState:
        # untrusted bytes: kept as they are, read and checked by fmi2SetFMUstate, which can log
        # (a static method has no logger, and its exception could not be balanced)
        return FmuState(bytes(state))

    # ------------------------------------------------------------------------------------------
    # modelDescription.xml
    # ------------------------------------------------------------------------------------------

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        if self.fmi_failure is not None:   # at build time: fail the build, not the FMU's users
            raise RuntimeError(f"cannot describe {self.modelName}: {self.fmi_failure}")
        root = super().to_xml(model_options if model_options is not None else {})
        used = sorted(set(self._fmi_units.values()))
        if used:
            definitions = Element("UnitDefinitions")
            for name in used:
                unit = SubElement(definitions, "Unit", name=name)
                if UNITS[name]:
                    SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
            # schema order: ModelExchange?, CoSimulation?, UnitDefinitions?, TypeDefinitions?, ...
            root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)
        for element in root.find("ModelVariables"):
            real = element.find("Real")
            if real is not None and real.get("start", "").lower() == "nan":
                real.set("start", "NaN")   # xs:double's spelling (PythonFMU writes "nan")
            unit = self._fmi_units.get(element.get("name"))
            if unit is not None:
                element.find("Real").set("unit", unit)
            bounds = self._fmi_bounds.get(element.get("name"))
            if bounds is not None:
                kind = element.find("Real")
                kind = kind if kind is not None else element.find("Integer")
                kind.set("min", bounds[0])
                kind.set("max", bounds[1])
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs")
        if outputs is not None:
            for unknown in outputs:
                unknown.set("dependencies", "")   # outputs change only inside do_step
        index = {v.name: i + 1 for i, v in enumerate(self.vars.values())}
        initial = [v for v in self.vars.values()
                   if (v.causality == Fmi2Causality.output
                       and v.initial in (None, Fmi2Initial.approx, Fmi2Initial.calculated))
                   or v.causality == Fmi2Causality.calculatedParameter]
        if initial:
            unknowns = SubElement(structure, "InitialUnknowns")
            for variable in initial:    # ascending index, as the standard requires
                attributes = {"index": str(index[variable.name])}
                knowns = self.initial_dependencies(variable.name)
                if knowns is not None:
                    attributes["dependencies"] = " ".join(
                        str(i) for i in sorted(index[name] for name in knowns))
                SubElement(unknowns, "Unknown", attributes)
        return root


_wrap_callbacks(SafeSlave)


# ----------------------------------------------------------------------------------------------
# Checks and bundled-source helpers
# ----------------------------------------------------------------------------------------------

def file_digests(root: Path, relative_paths: Iterable[str]) -> dict[str, str]:
    """SHA-256 of each file under ``root`` (missing files map to "missing")."""
    digests = {}
    for rel in relative_paths:
        path = root / rel
        digests[rel] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"
    return digests


def read_build_info(location: str | Path | None) -> dict[str, Any] | None:
    """The build record (``build_info.json``) of an FMU: ``location`` is its ``resources/`` folder
    (inside a running FMU) or the ``.fmu`` archive; None if there is none or it cannot be read."""
    if not location:
        return None
    location = Path(location)
    try:
        if location.is_dir():
            path = location / BUILD_INFO_FILE
            return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None
        with zipfile.ZipFile(location) as archive:
            return json.loads(archive.read(f"resources/{BUILD_INFO_FILE}").decode("utf-8"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError):
        return None


def shadowed_package_differences(resources: str | Path | None, package: Any) -> list[str]:
    """Files of ``package`` (an imported module) that differ from this FMU's bundled copy.

    All PythonFMU FMUs in a process share one interpreter and one ``sys.modules``: the first
    ``import fmu_src`` wins, from the host's installation or from the first FMU's resources/.
    An FMU built from different sources then runs with the other copy; this lists the files that
    differ (empty if identical, if the package is the bundled copy or outside an FMU).
    """
    info = read_build_info(resources)
    name = package.__name__
    if info is None or name not in info.get("bundled", {}):
        return []
    loaded = Path(package.__file__).resolve().parent
    if loaded == (Path(resources) / name).resolve():
        return []
    bundled = info["bundled"][name]
    current = file_digests(loaded, bundled)
    return sorted(rel for rel, digest in bundled.items() if current[rel] != digest)


def real_input(value: Any) -> float:
    """A host's value of a Real input as a float; NaN for one that is not a number (the
    controllers count it as an invalid input instead of failing the step)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


__all__ = [
    "BUILD_INFO_FILE", "UNITS", "Boolean", "FmiCallbackError", "InitialisationRefused", "Integer",
    "Real", "SafeSlave",
    "String", "file_digests", "read_build_info", "real_input", "shadowed_package_differences",
]
