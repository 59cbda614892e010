"""Parameter checks that raise a ValueError naming the parameter, the value and the allowed range."""

from __future__ import annotations

import math


def _describe(low: float, high: float, low_inclusive: bool, high_inclusive: bool, unit: str) -> str:
    left = "[" if low_inclusive else "("
    right = "]" if high_inclusive else ")"
    suffix = f" {unit}" if unit else ""
    return f"{left}{low:g}, {high:g}{right}{suffix}"


def require_in_range(name: str, value: float, low: float, high: float, unit: str = "",
                     low_inclusive: bool = False, high_inclusive: bool = True) -> float:
    """Return ``value`` as float if it lies in the range, else raise ValueError."""
    allowed = _describe(low, high, low_inclusive, high_inclusive, unit)
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number (allowed: {allowed})") from None
    ok = math.isfinite(number) or (math.isinf(number) and math.isinf(high) and number > 0)
    ok = ok and (number >= low if low_inclusive else number > low)
    ok = ok and (number <= high if high_inclusive else number < high)
    if not ok:
        raise ValueError(f"{name} = {value!r} is out of range (allowed: {allowed})")
    return number


def require_positive(name: str, value: float, unit: str = "") -> float:
    """A finite, strictly positive number."""
    return require_in_range(name, value, 0.0, math.inf, unit, high_inclusive=False)


def require_choice(name: str, value: str, choices: tuple[str, ...] | list[str]) -> str:
    """One of a fixed set of names."""
    if value not in choices:
        raise ValueError(f"{name} = {value!r} is unknown (allowed: {', '.join(choices)})")
    return value
