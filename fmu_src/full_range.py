"""Full-range closed-form contraction model: the damped De Groote equilibrium by unrolled Newton.

The fibre force with the De Groote 2016 force-velocity curve and a parallel damper beta must carry
the tendon force,

    R(v) = a f_L f_V(v) + f_PE + beta v - F_T / (F0 cos(alpha)) = 0,

with v the normalised fibre velocity (+ = lengthening). f_V is increasing, so R' >= beta > 0 and
the root is unique for every activation including 0. This model takes the linearised model's
solution v_0 = (F - f_PE - a f_L) / (s a f_L + beta) (the root of R with f_V replaced by its
tangent at 0, exact at a = 0 and at v = 0) and applies :data:`NEWTON_STEPS` plain Newton steps
v <- v - R(v) / R'(v), unrolled into the expression: no branches, no root finder, the same
expression for floats, SX and MX, smooth in every input (so AD derivatives of the unrolled steps
converge to the implicit-function derivatives), and finite at a = 0, where R is linear and v_0
is already the root.

How the constants were chosen (``tests/test_full_range.py`` re-measures them): on the operating
grid a f_L in [0, 1] x (f_PE - F) in [-3, 1.8] (201 x 481 points: every activation, fibre length
and fibre force up to 3 F0; roots up to +-30 v_max at beta = 0.1, +-300 at 0.01), the largest
error of v against the exact root (bisection to rounding, :func:`exact_root`) relative to
max(1, |v|) after k steps from v_0 is (:func:`newton_errors`)

    k            1      2      3      4      5      6      7
    beta 0.3   2e-1   9e-3   1e-5   4e-11  1e-15  9e-16  9e-16
    beta 0.1   5e-1   7e-2   1e-3   2e-7   1e-14  1e-15  1e-15
    beta 0.03  7e-1   3e-1   2e-2   8e-5   2e-9   2e-15  2e-15
    beta 0.01  9e-1   5e-1   9e-2   2e-3   1e-6   6e-13  2e-15

Plain Newton converged on every grid point for beta in [0.001, 0.3] (measured), so no
safeguard is applied: projecting each iterate onto the bracket [min(0, v_far), max(0, v_far)],
v_far = -R(0)/beta (where the root must lie), changed no iterate on the grid and would only add
kinks. As in the linearised model, R' >= beta needs a f_L >= 0 (activations in [0, 1]). Six
steps make the model exact to rounding for beta >= 0.01 (the De Groote damping); five would do
for the default 0.1. :func:`newton_errors` is the measurement.

The damping is the model's ``damping`` (0.1, the linearised model's, an NLP parameter of the
NMPC). Measured for the NMPC's integrator (one RK4 step per 1 ms): the 15 ms force prediction
along an unassisted hop differs from a 50-step-per-ms integration by at most 0.01 N at 0.1,
0.016 N at 0.03, and diverges at De Groote's 0.01 (the passive fibre's time constant at a = 0 is
about 2.7 ms x beta / 0.1, below RK4's 1 ms stability limit there); against the references on the
dynamometer (SOL) the damping changes little (nRMSE vs CEINMS 0.047 / 0.046 / 0.044 / 0.042 at
0.01 / 0.03 / 0.1 / 0.3). So 0.1 stays; 0.03 is the smallest that a 1 ms step carries.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from fmu_src import curves

#: Newton steps from the linearised solution (see the module docstring for the measurement).
NEWTON_STEPS = 6


def residual(norm_fiber_velocity, active, passive, norm_fiber_force, damping):
    """R(v) = active f_V(v) + passive + beta v - F [1], with active = a f_L, passive = f_PE."""
    return (active * curves.force_velocity(norm_fiber_velocity) + passive
            + damping * norm_fiber_velocity - norm_fiber_force)


def residual_derivative(norm_fiber_velocity, active, damping):
    """dR/dv = active f_V'(v) + beta [1] (>= beta for active >= 0)."""
    z = curves.FV_D2 * norm_fiber_velocity + curves.FV_D3
    return active * (curves.FV_D1 * curves.FV_D2) / ca.sqrt(z * z + 1.0) + damping


def full_range_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force, damping,
                                   force_velocity_slope: float = curves.FORCE_VELOCITY_SLOPE_AT_ZERO,
                                   steps: int = NEWTON_STEPS):
    """Normalised fibre velocity [1] of the damped De Groote equilibrium, closed form.

    Args:
        activation: a [1], in [0, 1].
        norm_fiber_length: l_M / l_opt [1].
        norm_fiber_force: F_T / (F0 cos(alpha)) [1].
        damping: beta > 0 [1] (float or symbol).
        force_velocity_slope: s of the linearised start [1].
        steps: Newton steps (default :data:`NEWTON_STEPS`).
    """
    active = activation * curves.active_force_length(norm_fiber_length)
    passive = curves.passive_force_length(norm_fiber_length)
    v = (norm_fiber_force - passive - active) / (force_velocity_slope * active + damping)
    for _ in range(int(steps)):
        v = v - (residual(v, active, passive, norm_fiber_force, damping)
                 / residual_derivative(v, active, damping))
    return v


# --------------------------------------------------------------------------------------------
# The measurement behind NEWTON_STEPS (numpy, independent of the CasADi expression above)
# --------------------------------------------------------------------------------------------

def _fv(v: np.ndarray) -> np.ndarray:
    return curves.FV_D1 * np.arcsinh(curves.FV_D2 * v + curves.FV_D3) + curves.FV_D4


def _dfv(v: np.ndarray) -> np.ndarray:
    z = curves.FV_D2 * v + curves.FV_D3
    return curves.FV_D1 * curves.FV_D2 / np.sqrt(z * z + 1.0)


def exact_root(active: np.ndarray, offset: np.ndarray, damping: float,
               bisections: int = 200) -> np.ndarray:
    """Root of active f_V(v) + offset + beta v = 0 (offset = f_PE - F) by bisection on the bracket
    [min(0, v_far), max(0, v_far)], v_far = -(active + offset) / beta, to rounding (numpy)."""
    far = -(active + offset) / damping
    low, high = np.minimum(0.0, far), np.maximum(0.0, far)
    for _ in range(bisections):
        mid = 0.5 * (low + high)
        below = active * _fv(mid) + offset + damping * mid < 0.0
        low, high = np.where(below, mid, low), np.where(below, high, mid)
    return 0.5 * (low + high)


def newton_errors(active: np.ndarray, offset: np.ndarray, damping: float, max_steps: int = 8,
                  slope: float = curves.FORCE_VELOCITY_SLOPE_AT_ZERO) -> np.ndarray:
    """Largest |v_k - v*| / max(1, |v*|) over the points after k = 1..max_steps Newton steps from
    the linearised start (numpy re-implementation of :func:`full_range_norm_fiber_velocity`)."""
    exact = exact_root(active, offset, damping)
    v = -(active + offset) / (slope * active + damping)
    errors = []
    for _ in range(max_steps):
        v = v - (active * _fv(v) + offset + damping * v) / (active * _dfv(v) + damping)
        errors.append(float(np.max(np.abs(v - exact) / np.maximum(1.0, np.abs(exact)))))
    return np.array(errors)


__all__ = ["NEWTON_STEPS", "exact_root", "full_range_norm_fiber_velocity", "newton_errors",
           "residual", "residual_derivative"]
