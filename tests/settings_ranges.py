"""Settings' documented ranges, written out by hand in each test module, turned into test cases.

A settings dataclass refuses a value with a message that names the field, the value and the
allowed range. A mutation of a bound, of a name, of a unit or of an end's inclusiveness changes
what is accepted at an end or what the message says; a value at each end, the next one past it
and NaN, with the whole message compared, catches each of them (docs/testing.md, "Mutation
testing").

A table row is ``(field, low, high, low_inclusive, allowed)``: the finite ends of the range, and
the text the refusal gives after "allowed: ", unit included. The high end is inclusive (as
``fmu_src.checks.require_in_range`` makes it unless told).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import pytest

#: relative step just past an end of a range (well above rounding, well below any tolerance)
JUST = 1e-9


def _just_inside_low(low: float) -> float:
    return low + JUST if low == 0.0 else low + JUST * abs(low)


def _just_outside_low(low: float) -> float:
    return -JUST if low == 0.0 else low - JUST * abs(low)


def range_cases(table: list[tuple[str, float, float, bool, str]]) -> Iterator[Any]:
    """Each field at both ends, just inside the low one, past each end (the high one by the next
    float) and NaN, as ``pytest.param(field, value, allowed)``; ``allowed`` is None where the
    value is accepted."""
    for field, low, high, low_inclusive, allowed in table:
        cases = [(high, None), (math.nextafter(high, math.inf), allowed),
                 (_just_inside_low(low), None), (math.nan, allowed)]
        if low_inclusive:
            cases += [(low, None), (_just_outside_low(low), allowed)]
        else:
            cases.append((low, allowed))
        for value, refused in cases:
            yield pytest.param(field, value, refused, id=f"{field}={value!r}")


def check_range_case(make: Callable[..., Any], field: str, value: float, allowed: str | None,
                     problem: str = "is out of range") -> None:
    """``make(**{field: value})`` keeps the value, or refuses it with the whole message."""
    if allowed is None:
        assert getattr(make(**{field: value}), field) == value
        return
    with pytest.raises(ValueError) as refused:
        make(**{field: value})
    assert str(refused.value) == f"{field} = {value!r} {problem} (allowed: {allowed})"
