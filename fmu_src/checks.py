"""Parameter checks that raise a ValueError naming the parameter, the value and the allowed range.

A parameter's range is declared once, as a :class:`Range`: on the library dataclass field with
:func:`bounded` (or its choices with :func:`one_of`), checked by :func:`check_fields` in the
dataclass's ``__post_init__``; the FMUs' parameter tables (:mod:`fmu_src.fmi.parameters`) read
the same object for the FMI ``min``/``max`` and their own refusals.
"""

from __future__ import annotations

import math
import sys
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any

#: Keys of a dataclass field's metadata.
RANGE = "range"
CHOICES = "choices"
#: The name a refusal uses, if not the field's (e.g. ``PulseTrain.frequency`` is the FMU
#: parameter ``hop_frequency``).
NAME = "name"


def _describe(low: float, high: float, low_inclusive: bool, high_inclusive: bool, unit: str,
              integer: bool = False) -> str:
    left = "[" if low_inclusive else "("
    right = "]" if high_inclusive else ")"
    suffix = f" {unit}" if unit else ""
    if integer:   # every digit: 2147483647, not 2.14748e+09
        return f"{left}{low:.0f}, {high:.0f}{right}{suffix}"
    return f"{left}{low:g}, {high:g}{right}{suffix}"


def require_in_range(name: str, value: float, low: float, high: float, unit: str = "",
                     low_inclusive: bool = False, high_inclusive: bool = True) -> float:
    """Return ``value`` as float if it lies in the range, else raise ValueError."""
    return Range(low, high, low_inclusive, high_inclusive, unit).check(name, value)


def require_positive(name: str, value: float, unit: str = "") -> float:
    """A finite, strictly positive number."""
    return require_in_range(name, value, 0.0, math.inf, unit, high_inclusive=False)


def require_choice(name: str, value: str, choices: tuple[str, ...] | list[str]) -> str:
    """One of a fixed set of names."""
    if value not in choices:
        raise ValueError(f"{name} = {value!r} is unknown (allowed: {', '.join(choices)})")
    return value


@dataclass(frozen=True)
class Range:
    """The allowed values of a number: finite, from ``low`` to ``high``, each end inclusive or not.

    One object serves the check (:meth:`check`: the refusal names the variable, the value and
    :meth:`describe`) and the FMI 2.0 ``min``/``max`` (:meth:`inclusive_bounds`), so the two
    cannot disagree.

    Attributes:
        low, high: the ends; ``-inf``/``inf`` for none (an infinite end is never reached).
        low_inclusive, high_inclusive: whether a finite end is allowed.
        unit: shown after the range in messages ("" for none).
        integer: the value must be a whole number (and not a bool).
    """

    low: float
    high: float
    low_inclusive: bool = False
    high_inclusive: bool = True
    unit: str = ""
    integer: bool = False

    def __post_init__(self) -> None:
        # low == high, both inclusive: the one value allowed (a parameter compiled in)
        single = self.low == self.high and self.low_inclusive and self.high_inclusive
        if not (self.low < self.high or single):
            raise ValueError(f"Range({self.low!r}, {self.high!r}): low must be below high "
                             "(or equal to it, both ends inclusive)")

    @property
    def unbounded(self) -> bool:
        """True if every finite number is allowed."""
        return math.isinf(self.low) and math.isinf(self.high)

    def describe(self) -> str:
        """The range as refusals state it, e.g. ``(0, 100000] N`` or ``integer in [1, 200]``."""
        if self.unbounded:
            text = "any integer" if self.integer else "any finite number"
        else:
            text = _describe(self.low, self.high, self.low_inclusive and math.isfinite(self.low),
                             self.high_inclusive and math.isfinite(self.high), "",
                             self.integer and math.isfinite(self.low) and math.isfinite(self.high))
            text = f"integer in {text}" if self.integer else text
        return f"{text} {self.unit}" if self.unit else text

    def contains(self, value: Any) -> bool:
        """True if ``value`` is an allowed number."""
        if self.integer and isinstance(value, bool):
            return False
        try:
            number = float(value)
        except (TypeError, ValueError):
            return False
        if not math.isfinite(number) or (self.integer and int(number) != number):
            return False
        ok = number >= self.low if self.low_inclusive else number > self.low
        return ok and (number <= self.high if self.high_inclusive else number < self.high)

    def check(self, name: str, value: Any) -> float:
        """``value`` as a float (an int if :attr:`integer`) if allowed, else a ValueError naming
        ``name``, the value and the range."""
        if self.contains(value):
            return int(value) if self.integer else float(value)
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = None
        if number is None or (self.integer and isinstance(value, bool)):
            problem = "is not a number"
        elif self.unbounded and not math.isfinite(number):
            problem = "is not finite"
        elif self.integer and math.isfinite(number) and int(number) != number:
            problem = "is not an integer"
        else:
            problem = "is out of range"
        raise ValueError(f"{name} = {value!r} {problem} (allowed: {self.describe()})")

    def inclusive_bounds(self) -> tuple[float, float] | tuple[int, int]:
        """(min, max) of the closed interval that holds exactly the allowed numbers, as FMI 2.0
        ``min``/``max`` (which are inclusive) state it: an open finite end is the adjacent double
        (``math.nextafter``; +-1 for integers), an infinite end the largest finite double (the
        32-bit limit for integers). So ``(0, 1)`` is ``[5e-324, 0.9999999999999999]``."""
        if self.integer:
            low = -(2 ** 31) if math.isinf(self.low) else math.ceil(self.low)
            high = 2 ** 31 - 1 if math.isinf(self.high) else math.floor(self.high)
            if low == self.low and not self.low_inclusive:
                low += 1
            if high == self.high and not self.high_inclusive:
                high -= 1
            return int(low), int(high)
        if math.isinf(self.low):
            low = -sys.float_info.max
        else:
            low = self.low if self.low_inclusive else math.nextafter(self.low, math.inf)
        if math.isinf(self.high):
            high = sys.float_info.max
        else:
            high = self.high if self.high_inclusive else math.nextafter(self.high, -math.inf)
        return low, high


def bounded(default: Any = MISSING, *, low: float, high: float, unit: str = "",
            low_inclusive: bool = False, high_inclusive: bool = True, integer: bool = False,
            name: str | None = None) -> Any:
    """A dataclass field whose value :func:`check_fields` checks against a :class:`Range`
    (``name``: the name refusals use, if not the field's)."""
    metadata: dict[str, Any] = {RANGE: Range(low, high, low_inclusive, high_inclusive, unit,
                                             integer)}
    if name is not None:
        metadata[NAME] = name
    return field(default=default, metadata=metadata)


def one_of(default: Any = MISSING, *, choices: tuple[str, ...], name: str | None = None) -> Any:
    """A dataclass field whose value :func:`check_fields` checks against ``choices``."""
    metadata: dict[str, Any] = {CHOICES: tuple(choices)}
    if name is not None:
        metadata[NAME] = name
    return field(default=default, metadata=metadata)


def checked_name(spec: Field) -> str:
    """The name under which a field's refusals name it."""
    return spec.metadata.get(NAME, spec.name)


def check_fields(obj: Any) -> None:
    """Check every field of dataclass ``obj`` declared with :func:`bounded` or :func:`one_of`,
    in field order; raise the first refusal."""
    for spec in fields(obj):
        value = getattr(obj, spec.name)
        if RANGE in spec.metadata:
            spec.metadata[RANGE].check(checked_name(spec), value)
        elif CHOICES in spec.metadata:
            require_choice(checked_name(spec), value, spec.metadata[CHOICES])
