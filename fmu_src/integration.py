"""The classical fourth-order Runge-Kutta step, written once for every integrator of the project.

The plant's step (:mod:`fmu_src.leg`), the NMPC's shooting intervals (``controller.nlp.formulation``),
the prescribed-kinematics simulations (:mod:`fmu_src.prescribed`), the native plant's generated step
and the validation's activation integration all advance with :func:`rk4_step`. It works on numbers,
numpy arrays and CasADi expressions alike.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

#: Where an RK4 stage evaluates its inputs: the step's start, middle (stages 2 and 3) and end.
START, MIDDLE, END = 0, 1, 2


def rk4_step(derivative: Callable[[Any, int], Any], x: Any, h: Any) -> Any:
    """x after one RK4 step of length ``h``; ``derivative(state, where)`` is dx/dt with the inputs
    at ``where`` (:data:`START`, :data:`MIDDLE` or :data:`END` of the step: inputs held constant
    over the step ignore it)."""
    k1 = derivative(x, START)
    k2 = derivative(x + 0.5 * h * k1, MIDDLE)
    k3 = derivative(x + 0.5 * h * k2, MIDDLE)
    k4 = derivative(x + h * k3, END)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


__all__ = ["END", "MIDDLE", "START", "rk4_step"]
