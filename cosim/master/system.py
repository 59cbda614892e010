"""The one description of the plant + controller system: FMUs, connections, start values.

Our master (:class:`cosim.master.CoSimulation`), the SSP/OSP export (:mod:`cosim.export.ssp`) and
the other masters' runners (:mod:`cosim.export.other_masters`) all consume a :class:`System` made
by :func:`describe_system`, so each of them wires and parameterises the system in the same way:

- components ``plant`` and (optionally) ``controller``;
- connections by name: every controller input is fed by the plant output of the same name, and
  every plant input that has a controller output of the same name is fed by it (at least one must
  be); only Real connections. A controller input that no plant output feeds is an error, unless it
  is **optional**: a Real input whose ``start`` in ``modelDescription.xml`` is NaN ("not measured":
  the FMU holds NaN until a value arrives and does without it, e.g. the NMPC's
  ``applied_actuator_force``, a force sensor that a plant may not have). An optional input is
  connected when the plant has the output, and left unconnected otherwise or when it is named in
  ``disconnected`` (:attr:`System.unconnected` lists them). The rule needs nothing but the XML, so
  it holds for any FMU, and every consumer of the :class:`System` (our master, the SSP export, the
  other masters' runners) leaves the same inputs unconnected;
- start values: each given value goes to every FMU that has a parameter or an input of that name
  (an unknown name is an error, or listed in :attr:`System.ignored_parameters`); per-component values
  go to that component only and win over a given value of the same name; with ``copy_shared``,
  each controller parameter that the plant also has
  (same type) and that was not given gets the plant's value (the NMPC's inner model gets the plant's
  muscle and body); the controller's ``sample_time`` parameter, if it has one, is the step unless given.
  An FMU may treat every value set before initialisation as the user's choice: the NMPC FMU does
  (a value set overrides its configuration's, :mod:`controller.fmu.configuration`), which the copied
  values never change (the inner model and the actuator are no configuration's, its
  ``hop_frequency`` only says which configurations use it, and ``sample_time`` is each
  configuration's 1 ms at the default step).

Values are converted to the variable's FMI type here (:func:`typed_value`), once for every consumer.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from cosim.defaults import STEP
from cosim.master.errors import MasterError

PLANT = "plant"
CONTROLLER = "controller"
SYSTEM_NAME = "AssistedHopping"
#: Controller parameter that equals the communication step (the NMPC's sample period).
SAMPLE_TIME_PARAMETER = "sample_time"
#: FMI 2.0 variable types a start value may have.
VALUE_TYPES = ("Real", "Integer", "Enumeration", "Boolean", "String")
#: The FMI versions the master runs.
FMI_VERSIONS = ("2.0", "3.0")
#: FMI 3.0 variable types by their FMI 2.0 names (the system speaks FMI 2.0 types; the FMU layer
#: calls each version's functions): Float64 is Real, Int32 Integer.
FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Enumeration": "Enumeration",
              "Boolean": "Boolean", "String": "String"}
SETTABLE = ("parameter", "input")
_BASE_UNIT_FIELDS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

Value = float | int | bool | str


@dataclass(frozen=True)
class Variable:
    """What the system needs of one FMU variable (from its modelDescription.xml)."""

    name: str
    type: str
    causality: str
    value_reference: int
    unit: str | None = None
    start: str | None = None      # the start attribute as written in the XML


@dataclass
class Component:
    """One FMU instance of the system: its variables, its connectors and its start values."""

    name: str
    fmu: Path
    model_identifier: str
    guid: str                   # FMI 3.0: the instantiation token
    variables: dict[str, Variable]
    #: what the master sets before initialisation, in this order (typed)
    start_values: dict[str, Value] = field(default_factory=dict)
    #: (variable name, "input" | "output"): every connected input and every output
    connectors: list[tuple[str, str]] = field(default_factory=list)
    #: the FMU's fmiVersion, "2.0" or "3.0" (which API :class:`cosim.master.fmu.FmuComponent` calls)
    fmi_version: str = "2.0"

    def names(self, causality: str, types: tuple[str, ...] = VALUE_TYPES) -> list[str]:
        """Variable names of a causality (and FMI types), in the XML's order."""
        return [v.name for v in self.variables.values()
                if v.causality == causality and v.type in types]


@dataclass(frozen=True)
class Connection:
    """An output of one component wired to the input of another."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str


@dataclass
class System:
    """The plant + controller system as every master of the project runs it."""

    components: list[Component]
    connections: list[Connection]
    step: float
    #: unit name -> BaseUnit attributes, of the units the connectors use
    units: dict[str, dict[str, str]] = field(default_factory=dict)
    #: controller parameters that took the plant's value
    shared_parameters: list[str] = field(default_factory=list)
    #: given start values that no FMU has (with ``ignore_missing``)
    ignored_parameters: list[str] = field(default_factory=list)
    #: optional controller inputs left unconnected (no plant output of the name, or disconnected)
    unconnected: list[str] = field(default_factory=list)
    name: str = SYSTEM_NAME

    def component(self, name: str) -> Component:
        for component in self.components:
            if component.name == name:
                return component
        raise KeyError(name)

    @property
    def plant(self) -> Component:
        return self.components[0]

    @property
    def controller(self) -> Component | None:
        return self.components[1] if len(self.components) > 1 else None

    @property
    def to_controller(self) -> list[str]:
        """Names of the plant outputs that feed controller inputs (in the controller's order)."""
        return [c.end_connector for c in self.connections if c.end_element == CONTROLLER]

    @property
    def to_plant(self) -> list[str]:
        """Names of the controller outputs that feed plant inputs (in the plant's order)."""
        return [c.end_connector for c in self.connections if c.end_element == PLANT]


# ------------------------------------------------------------------------------------ values
def _is_true(text: str) -> bool | None:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    return None


def typed_value(kind: str, value: object, what: str) -> Value:
    """``value`` (a number, a bool or text) as FMI type ``kind``; MasterError naming ``what`` if it
    does not fit (a Real must be finite, an Integer whole, a Boolean true/false/1/0)."""
    if kind == "Real":
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise MasterError(f"{what}: {value!r} is not a number") from None
        if not math.isfinite(number):
            raise MasterError(f"{what}: {value!r} is not a finite number")
        return number
    if kind in ("Integer", "Enumeration"):
        if isinstance(value, bool):
            return int(value)
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise MasterError(f"{what}: {value!r} is not a whole number") from None
        if not (math.isfinite(number) and number.is_integer()):
            raise MasterError(f"{what}: {value!r} is not a whole number")
        return int(number)
    if kind == "Boolean":
        if isinstance(value, bool):
            return value
        if isinstance(value, (int, float)) and value in (0, 1):
            return bool(value)
        truth = _is_true(str(value))
        if truth is None:
            raise MasterError(f"{what}: {value!r} is not a Boolean (true/false)")
        return truth
    if kind == "String":
        return value.decode() if isinstance(value, bytes) else str(value)
    raise MasterError(f"{what}: type {kind} is not supported")


# ------------------------------------------------------------------------------------ reading FMUs
def read_component(path: Path | str, name: str) -> tuple[Component, dict[str, dict[str, str]]]:
    """A :class:`Component` of the FMU at ``path`` (no start values yet) and its unit definitions
    (unit name -> BaseUnit attributes)."""
    from fmpy import read_model_description

    path = Path(path)
    if not path.is_file():
        raise MasterError(f"FMU not found: {path}")
    try:
        description = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a broken archive
        raise MasterError(f"cannot read {path}: {exc}") from None
    if description.fmiVersion not in FMI_VERSIONS or description.coSimulation is None:
        raise MasterError(f"{path} is not an FMI 2.0 or 3.0 co-simulation FMU (fmiVersion "
                          f"{description.fmiVersion})")
    variables = {}
    for v in description.modelVariables:
        kind = v.type
        if description.fmiVersion == "3.0":
            if v.causality == "independent":
                continue   # time: the master's own clock
            if kind not in FMI3_TYPES or v.shape:
                raise MasterError(f"{path}: variable {v.name} is of type {kind}"
                                  f"{' (an array)' if v.shape else ''}; the master supports the "
                                  f"FMI 3.0 scalar types {', '.join(FMI3_TYPES)}")
            kind = FMI3_TYPES[kind]
        unit = v.unit or getattr(v.declaredType, "unit", None)
        variables[v.name] = Variable(v.name, kind, v.causality, v.valueReference, unit,
                                     None if v.start is None else str(v.start))
    units = {}
    for unit in description.unitDefinitions or []:
        base = unit.baseUnit
        attributes: dict[str, str] = {}
        if base is not None:
            for field_name in _BASE_UNIT_FIELDS:
                exponent = int(getattr(base, field_name, 0) or 0)
                if exponent:
                    attributes[field_name] = str(exponent)
            factor = float(getattr(base, "factor", 1.0) or 1.0)
            offset = float(getattr(base, "offset", 0.0) or 0.0)
            if factor != 1.0:
                attributes["factor"] = repr(factor)
            if offset != 0.0:
                attributes["offset"] = repr(offset)
        units[unit.name] = attributes
    component = Component(name, path, description.coSimulation.modelIdentifier, description.guid,
                          variables, fmi_version=description.fmiVersion)
    return component, units


# ------------------------------------------------------------------------------------ the system
def is_optional_input(variable: Variable) -> bool:
    """True for an optional input: a Real input whose XML start value is NaN (module docstring)."""
    if variable.causality != "input" or variable.type != "Real" or variable.start is None:
        return False
    try:
        return math.isnan(float(variable.start))
    except ValueError:
        return False


def _connect(plant: Component, controller: Component,
             disconnected: tuple[str, ...] = ()) -> tuple[list[Connection], list[str]]:
    """(connections, optional controller inputs left unconnected)."""
    for name in disconnected:
        variable = controller.variables.get(name)
        if variable is None or not is_optional_input(variable):
            optional = [n for n, v in controller.variables.items() if is_optional_input(v)]
            raise MasterError(f"cannot leave {name} unconnected: it is no optional input of the "
                              f"controller ({controller.fmu.name}; optional inputs, whose start "
                              f"is NaN: {', '.join(optional) or 'none'})")
    plant_outputs = plant.names("output")
    unconnected = [n for n in controller.names("input")
                   if is_optional_input(controller.variables[n])
                   and (n in disconnected or n not in plant_outputs)]
    controller_inputs = [n for n in controller.names("input") if n not in unconnected]
    missing = [n for n in controller_inputs if n not in plant_outputs]
    if missing:
        raise MasterError("cannot connect controller inputs " + ", ".join(missing)
                          + f": the plant ({plant.fmu.name}) has no output of that name")
    controller_outputs = controller.names("output", ("Real",))
    plant_inputs = plant.names("input")
    fed = [n for n in plant_inputs if n in controller_outputs]
    if not fed:
        raise MasterError(
            f"cannot connect: no controller output matches a plant input (plant inputs: "
            f"{', '.join(plant_inputs) or 'none'}; controller outputs: "
            f"{', '.join(controller.names('output')) or 'none'})")
    for name in controller_inputs + fed:
        kinds = (plant.variables[name].type, controller.variables[name].type)
        if kinds != ("Real", "Real"):
            raise MasterError(f"cannot connect {name}: only Real connections are supported "
                              f"(plant {kinds[0]}, controller {kinds[1]})")
    return ([Connection(PLANT, n, CONTROLLER, n) for n in controller_inputs]
            + [Connection(CONTROLLER, n, PLANT, n) for n in fed]), unconnected


def _xml_start(variable: Variable) -> Value | None:
    return None if variable.start is None else typed_value(variable.type, variable.start,
                                                           variable.name)


def describe_system(plant_fmu: Path | str, controller_fmu: Path | str | None = None,
                    parameters: Mapping[str, object] | None = None, *, step: float = STEP,
                    component_parameters: Mapping[str, Mapping[str, object]] | None = None,
                    copy_shared: bool = True, ignore_missing: bool = False,
                    disconnected: tuple[str, ...] | list[str] = ()) -> System:
    """The system of ``plant_fmu`` and (unless None) ``controller_fmu`` (module docstring).

    Args:
        parameters: start values by variable name, set on every FMU that has a parameter or an
            input of that name.
        step: communication step [s].
        component_parameters: start values of one component only, by component name
            (``"plant"``, ``"controller"``); they win over ``parameters`` of the same name.
        copy_shared: give each controller parameter the plant's value of the same name, unless
            set explicitly.
        ignore_missing: skip (and list in :attr:`System.ignored_parameters`) given names that no
            FMU has, instead of failing: a user's own FMU need not have every parameter of ours.
        disconnected: optional controller inputs to leave unconnected although the plant has
            the output (e.g. ``applied_actuator_force``: an actuator without a force sensor).
    """
    if not (isinstance(step, (int, float)) and math.isfinite(step) and 0 < step <= 1):
        raise MasterError(f"step = {step!r} is out of range (allowed: (0, 1] s)")
    plant, units = read_component(plant_fmu, PLANT)
    components = [plant]
    connections: list[Connection] = []
    unconnected: list[str] = []
    controller = None
    if controller_fmu is not None:
        controller, controller_units = read_component(controller_fmu, CONTROLLER)
        units = {**controller_units, **units}
        components.append(controller)
        connections, unconnected = _connect(plant, controller, tuple(disconnected))
    elif disconnected:
        raise MasterError(f"cannot leave {', '.join(disconnected)} unconnected: there is no "
                          "controller")
    _set_connectors(components, connections)
    ignored = _set_start_values(components, dict(parameters or {}),
                                {name: dict(v) for name, v in (component_parameters or {}).items()},
                                ignore_missing)
    shared: list[str] = []
    if controller is not None:
        if copy_shared:
            shared = _share_plant_values(plant, controller)
        sample = controller.variables.get(SAMPLE_TIME_PARAMETER)
        if (sample is not None and sample.causality == "parameter"
                and SAMPLE_TIME_PARAMETER not in controller.start_values):
            controller.start_values[SAMPLE_TIME_PARAMETER] = typed_value(sample.type, step,
                                                                         SAMPLE_TIME_PARAMETER)
    used_units = {c.variables[n].unit for c in components for n, _ in c.connectors}
    return System(components, connections, float(step),
                  {u: units[u] for u in sorted(units) if u in used_units}, shared, ignored,
                  unconnected)


def _set_connectors(components: list[Component], connections: list[Connection]) -> None:
    """Every connected input and every output of each component (what masters can record)."""
    for component in components:
        fed = [c.end_connector for c in connections if c.end_element == component.name]
        component.connectors = [(n, "input") for n in fed]
        component.connectors += [(n, "output") for n in component.names("output")]


def _set_start_values(components: list[Component], given: dict[str, object],
                      by_component: dict[str, dict[str, object]], ignore_missing: bool) -> list[str]:
    """Per-component values, then the given ones on every FMU that has a parameter or input of
    that name (typed); returns the given names that no FMU has (an error unless ignored)."""
    names = [c.name for c in components]
    for name in by_component:
        if name not in names:
            raise MasterError(f"no component named {name!r} (allowed: {', '.join(names)})")
    unknown = [n for n in given if not any(n in c.variables and c.variables[n].causality in SETTABLE
                                           for c in components)]
    if unknown and not ignore_missing:
        raise MasterError("no FMU has a parameter or input named " + ", ".join(unknown))
    for component in components:
        own = by_component.get(component.name, {})
        for name in own:
            variable = component.variables.get(name)
            if variable is None or variable.causality not in SETTABLE:
                raise MasterError(f"{component.name} ({component.fmu.name}) has no parameter or "
                                  f"input named {name}")
        own = {**{n: v for n, v in given.items()
                  if n in component.variables and component.variables[n].causality in SETTABLE},
               **own}   # the component's own value wins
        for name, value in own.items():
            component.start_values[name] = typed_value(component.variables[name].type, value,
                                                       f"{component.name}.{name}")
    return unknown


def _share_plant_values(plant: Component, controller: Component) -> list[str]:
    """Give each controller parameter that the plant has too (same type) and that was not set
    the plant's value: its start value here, else the plant FMU's own; returns their names."""
    shared = []
    for name, variable in controller.variables.items():
        source = plant.variables.get(name)
        if (variable.causality != "parameter" or name in controller.start_values
                or source is None or source.causality != "parameter"
                or source.type != variable.type):
            continue
        value = plant.start_values.get(name, _xml_start(source))
        if value is not None:
            controller.start_values[name] = value
            shared.append(name)
    return sorted(shared)


__all__ = ["CONTROLLER", "PLANT", "SAMPLE_TIME_PARAMETER", "SYSTEM_NAME", "Component", "Connection",
           "System", "Value", "Variable", "describe_system", "is_optional_input", "read_component",
           "typed_value"]
