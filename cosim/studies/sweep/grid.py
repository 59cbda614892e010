"""The sweep's grid: ``--grid`` syntax, the FMUs' parameters and their types, the sweep's
default start values."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from cosim.defaults import EXIT_USAGE
from cosim.errors import UserError
from cosim.master import MasterError, typed_value

#: Grid names that differ from the FMU variable they set.
ALIASES = {"threshold": "force_threshold", "actuator_limit": "actuator_force_max"}

#: Inputs every row has (swept or the FMUs' default), in table order.
STANDARD_INPUTS = ("threshold", "actuator_limit", "hop_frequency", "duty_cycle", "body_weight",
                   "max_isometric_force", "tendon_slack_length")

#: Start values a sweep sets unless its grid names them: the NMPC's wall-clock deadline would
#: make the figures depend on the load of whichever machine ran a point (a late solve applies
#: the previous plan), so by default there is none. ``solve_deadline=0.001`` brings it back.
SWEEP_DEFAULTS: dict[str, object] = {"solve_deadline": 0.0}

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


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


__all__ = ["ALIASES", "STANDARD_INPUTS", "Axis", "GridError", "Parameter", "fmu_parameters",
           "parse_axis", "parse_grid", "typed_axes", "with_sweep_defaults"]
