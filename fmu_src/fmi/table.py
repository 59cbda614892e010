"""An FMU's variable table: one row per variable, from which the slave declares its variables,
writes their FMI ``min``/``max`` and builds its library objects.

A row (:class:`Variable`) holds the name, FMI type, causality, unit, description and, for a
parameter, where its value lives in the library: ``source="model.muscle.max_isometric_force"``
is the attribute path ``muscle.max_isometric_force`` of the library object the table calls
``model`` (a :class:`fmu_src.leg.HoppingParameters`). A sourced row takes its start value from
the table's default object and its range (or choices) from the dataclass field's declaration
(:func:`fmu_src.checks.bounded`, :func:`fmu_src.checks.one_of`): the field's check, the FMU's
refusal and the XML's ``min``/``max`` are the same :class:`fmu_src.checks.Range`. A row without a
source (an FMU-only parameter, an input) gives its start and range itself.

Adding a parameter is one row: the slave declares it (:meth:`Table.declare`), validates and
builds it (:meth:`Table.build`), and ``modelDescription.xml``, the native FMUs' checks and the
start values of studies (:meth:`Table.values_of`) follow.

An input whose start value is NaN is optional (:attr:`Variable.optional`): "not measured" until
a master connects it, the one rule every master of the project applies
(:func:`cosim.master.system.describe_system`); such an input has no XML ``min``/``max``.

This module needs only the standard library and pythonfmu (like :mod:`fmu_src.fmi.slave`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Any

from pythonfmu import Boolean, Fmi2Causality, Fmi2Variability, Integer, Real, String

from fmu_src.checks import CHOICES, RANGE, Range, checked_name, require_choice

#: FMI 2.0 types of a row and the Python type of its value.
TYPES: dict[str, type] = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
CAUSALITIES = ("parameter", "input", "output")
_SCALAR = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


class TableError(ValueError):
    """A table row is inconsistent with the library (or with another row)."""


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    Attributes:
        name: the FMU variable name (also the slave attribute that holds the value).
        description: the XML description.
        unit: a unit of :data:`fmu_src.fmi.slave.UNITS` (Real variables), or None.
        fmi_type: "Real", "Integer", "Boolean" or "String".
        causality: "parameter", "input" or "output".
        source: ``"<root>.<attribute path>"`` in the table's library objects (parameters), or
            None for a value that only the FMU holds.
        start: the start value (resolved from ``source`` if None).
        range: allowed values of a number (resolved from ``source`` if None).
        choices: allowed values of a String (resolved from ``source`` if None).
    """

    name: str
    description: str
    unit: str | None = None
    fmi_type: str = "Real"
    causality: str = "parameter"
    source: str | None = None
    start: Any = None
    range: Range | None = None
    choices: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.fmi_type not in TYPES:
            raise TableError(f"{self.name}: fmi_type {self.fmi_type!r} (allowed: {', '.join(TYPES)})")
        if self.causality not in CAUSALITIES:
            raise TableError(f"{self.name}: causality {self.causality!r} "
                             f"(allowed: {', '.join(CAUSALITIES)})")
        if self.source is not None and (self.causality != "parameter" or "." not in self.source):
            raise TableError(f"{self.name}: source {self.source!r} needs a parameter and the "
                             "form 'root.attribute'")

    @property
    def root(self) -> str | None:
        """The library object the value lives in ("model", "pulses", ...), None if FMU-only."""
        return self.source.split(".", 1)[0] if self.source else None

    @property
    def path(self) -> str | None:
        """The attribute path inside :attr:`root` (e.g. ``muscle.max_isometric_force``)."""
        return self.source.split(".", 1)[1] if self.source else None

    @property
    def numeric(self) -> bool:
        return self.fmi_type in ("Real", "Integer")

    @property
    def optional(self) -> bool:
        """True for an optional input: a Real input whose start value is NaN, "not measured".
        A master may leave it unconnected (the FMU then keeps NaN and does without it,
        :mod:`cosim.master.system`); its XML has no min/max (no range holds NaN)."""
        return (self.causality == "input" and self.fmi_type == "Real"
                and isinstance(self.start, float) and math.isnan(self.start))

    def noted(self, note: str) -> Variable:
        """A copy whose description ends with ``; note`` (what this FMU does with the value)."""
        return replace(self, description=f"{self.description}; {note}")

    def typed(self, value: Any) -> Any:
        """``value`` as this variable's Python type (as the library dataclasses take it)."""
        return TYPES[self.fmi_type](value)

    def check(self, value: Any) -> Any:
        """``value`` if allowed, else a ValueError naming the variable, the value and the
        allowed values as the XML states them."""
        if self.range is not None:
            return self.range.check(self.name, value)
        if self.choices is not None:
            return require_choice(self.name, value, self.choices)
        return value

    def fmi_bounds(self) -> tuple[str, str] | None:
        """(min, max) attribute texts of the XML, None for Boolean and String variables."""
        if self.range is None or self.optional:
            return None
        low, high = self.range.inclusive_bounds()
        text = str if self.fmi_type == "Integer" else (lambda v: repr(float(v)))
        return text(low), text(high)


def parameter(name: str, description: str, unit: str | None = None, *, source: str | None = None,
              fmi_type: str = "Real", start: Any = None, range: Range | None = None,
              choices: tuple[str, ...] | None = None) -> Variable:
    """A parameter row (fixed: settable until exitInitializationMode)."""
    return Variable(name, description, unit, fmi_type, "parameter", source, start, range,
                    choices)


def input_variable(name: str, description: str, unit: str | None = None, *, start: Any = 0.0,
                   range: Range | None = None, fmi_type: str = "Real") -> Variable:
    """An input row (continuous if Real)."""
    return Variable(name, description, unit, fmi_type, "input", None, start, range)


def output_variable(name: str, description: str, unit: str | None = None,
                    fmi_type: str = "Real") -> Variable:
    """An output row (calculated: set at exitInitializationMode and by each step)."""
    return Variable(name, description, unit, fmi_type, "output", None, TYPES[fmi_type]())


def get_path(obj: Any, path: str) -> Any:
    """``obj.a.b.c`` for ``path = "a.b.c"``."""
    return functools.reduce(getattr, path.split("."), obj)


def _field(obj: Any, path: str) -> dataclasses.Field:
    *parents, last = path.split(".")
    owner = functools.reduce(getattr, parents, obj)
    specs = {f.name: f for f in dataclasses.fields(owner)} if dataclasses.is_dataclass(owner) else {}
    if last not in specs:
        raise TableError(f"{type(owner).__name__} has no field {last!r} (path {path!r})")
    return specs[last]


def _resolve(row: Variable, defaults: Mapping[str, Any]) -> Variable:
    """``row`` with its start, range and choices from the library when it has a source."""
    if row.source is None:
        resolved = row
    else:
        if row.root not in defaults:
            raise TableError(f"{row.name}: no default object {row.root!r} "
                             f"(the table has: {', '.join(defaults)})")
        spec = _field(defaults[row.root], row.path)
        declared_range, declared_choices = spec.metadata.get(RANGE), spec.metadata.get(CHOICES)
        if (row.range is not None and declared_range is not None) or (
                row.choices is not None and declared_choices is not None):
            raise TableError(f"{row.name}: its range is declared on the field {row.path!r}; "
                             "declare it once")
        if (declared_range or declared_choices) and checked_name(spec) != row.name:
            raise TableError(f"{row.name}: the field {row.path!r} is refused as "
                             f"{checked_name(spec)!r} (give the field name={row.name!r})")
        start = row.start if row.start is not None else get_path(defaults[row.root], row.path)
        resolved = replace(row, start=row.typed(start), range=row.range or declared_range,
                           choices=row.choices or declared_choices)
    if resolved.causality != "output" and resolved.numeric and resolved.range is None:
        raise TableError(f"{row.name}: a numeric {row.causality} needs a range (FMI min/max)")
    if resolved.start is None:
        raise TableError(f"{row.name}: no start value")
    if resolved.causality == "parameter":
        resolved.check(resolved.start)   # a default outside its own range is a table error
    return resolved


class Table:
    """The variables of one FMU, in value-reference order, resolved against ``defaults``: the
    library objects (by root name) whose values are the start values."""

    def __init__(self, variables: Iterable[Variable], defaults: Mapping[str, Any]) -> None:
        self.defaults = dict(defaults)
        self.variables = tuple(_resolve(v, self.defaults) for v in variables)
        self._by_name = {v.name: v for v in self.variables}
        if len(self._by_name) != len(self.variables):
            names = [v.name for v in self.variables]
            twice = sorted({n for n in names if names.count(n) > 1})
            raise TableError(f"variables declared twice: {', '.join(twice)}")

    def __iter__(self) -> Iterator[Variable]:
        return iter(self.variables)

    def __getitem__(self, name: str) -> Variable:
        return self._by_name[name]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def names(self, causality: str | None = None) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables if causality in (None, v.causality))

    def parameters(self, root: str | None = None) -> tuple[Variable, ...]:
        """The parameter rows (those in library object ``root`` if given)."""
        return tuple(v for v in self.variables if v.causality == "parameter"
                     and (root is None or v.root == root))

    # ------------------------------------------------------------------------------------------
    # The FMU side
    # ------------------------------------------------------------------------------------------

    def declare(self, slave: Any) -> None:
        """Set each variable's attribute of ``slave`` (a :class:`fmu_src.fmi.slave.SafeSlave`)
        to its start value and register it, with unit and min/max, in table order."""
        for v in self.variables:
            setattr(slave, v.name, v.start)
        for v in self.variables:
            causality = getattr(Fmi2Causality, v.causality)
            if v.causality == "parameter":
                variability = Fmi2Variability.fixed
            elif v.fmi_type == "Real":
                variability = Fmi2Variability.continuous
            else:
                variability = Fmi2Variability.discrete
            slave.add(_SCALAR[v.fmi_type](v.name, causality=causality, variability=variability,
                                          description=v.description), v.unit, v.fmi_bounds())

    def values(self, slave: Any) -> dict[str, Any]:
        """The current parameter values of ``slave`` by name."""
        return {v.name: getattr(slave, v.name) for v in self.parameters()}

    def check(self, values: Mapping[str, Any], names: Iterable[str]) -> None:
        """Check the values of the rows ``names`` against their range or choices."""
        for name in names:
            self._by_name[name].check(values[name])

    def build(self, root: str, values: Mapping[str, Any], base: Any = None, **changes: Any) -> Any:
        """The library object ``root``: ``base`` (default: the table's default object) with the
        value of every row in it set at its path, plus ``changes`` (keyword = field name).
        Nested dataclasses are replaced first, so their own checks run (and refuse by name)."""
        rows = self.parameters(root)
        if not rows and root not in self.defaults:
            raise TableError(f"no variable lives in {root!r}")
        paths = {v.path: v.typed(values[v.name]) for v in rows}
        return _replace_paths(self.defaults[root] if base is None else base, paths, changes)

    def values_of(self, **objects: Any) -> dict[str, Any]:
        """The parameter values that library objects hold, by FMU name: e.g.
        ``values_of(model=params)`` for every row sourced in ``model`` (start values of an FMU
        for a library configuration)."""
        return {v.name: get_path(objects[v.root], v.path) for v in self.parameters()
                if v.root in objects}


def _replace_paths(obj: Any, paths: Mapping[str, Any], changes: Mapping[str, Any]) -> Any:
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for path, value in paths.items():
        head, dot, rest = path.partition(".")
        if dot:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    for head, sub in nested.items():
        direct[head] = _replace_paths(getattr(obj, head), sub, {})
    return replace(obj, **direct, **changes)


__all__ = ["CAUSALITIES", "TYPES", "Table", "TableError", "Variable", "get_path",
           "input_variable", "output_variable", "parameter"]
