"""Normalised muscle and tendon curves as CasADi expressions.

Every function takes plain floats or CasADi symbols (SX/MX/DM) and returns the same kind,
so one definition serves the plant, the NMPC inner model, code generation and the tests.

Conventions (as in OpenSim, CEINMS and De Groote 2016):
- ``norm_fiber_length`` = l_M / l_opt, ``norm_tendon_length`` = l_T / l_Ts,
- ``norm_fiber_velocity`` = v_M / (v_max * l_opt), positive when the fibre lengthens,
- forces are normalised by the maximum isometric force F0.

De Groote curves use the constants of OpenSim 4.6 ``DeGrooteFregly2016Muscle`` (verified against
the ``opensim`` wheel in ``tests/test_curves.py``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

# --------------------------------------------------------------------------------------------
# De Groote et al. 2016, OpenSim 4.6 constants
# --------------------------------------------------------------------------------------------

#: Active force-length: three Gaussian-like terms (b1, b2, b3, b4). OpenSim raises b11 so f_L(1) = 1.
ACTIVE_FL_TERMS: tuple[tuple[float, float, float, float], ...] = (
    (0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465),
    (0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188),
    (0.1, 1.0, 0.353553390593274, 0.0),
)
#: Passive force-length exponent and strain at one normalised force (OpenSim defaults).
PASSIVE_FL_EXPONENT = 4.0
PASSIVE_FIBER_STRAIN_AT_ONE_NORM_FORCE = 0.6
PASSIVE_FL_MIN_NORM_LENGTH = 0.2
#: Force-velocity inverse-sinh constants (d1..d4), refitted in OpenSim through (-1, 0) and (0, 1).
FV_D1 = -0.3211346127989808
FV_D2 = -8.149
FV_D3 = -0.374
FV_D4 = 0.8825327733249912
#: Tendon force-length: f = c1 exp(kT (l - c2)) - c3 with kT = ln((1 + c3)/c1) / strain_at_one.
TENDON_C1 = 0.2
TENDON_C2 = 1.0
TENDON_C3 = 0.2
TENDON_STRAIN_AT_ONE_NORM_FORCE = 0.049


def tendon_stiffness_constant(strain_at_one_norm_force: float = TENDON_STRAIN_AT_ONE_NORM_FORCE) -> float:
    """Exponent kT of the De Groote tendon curve [1/(normalised length)]."""
    return math.log((1.0 + TENDON_C3) / TENDON_C1) / (1.0 + strain_at_one_norm_force - TENDON_C2)


def active_force_length(norm_fiber_length, width_scale: float = 1.0):
    """De Groote active force-length multiplier f_L(l_M/l_opt) [1]."""
    x = (norm_fiber_length - 1.0) / width_scale + 1.0
    total = 0.0
    for b1, b2, b3, b4 in ACTIVE_FL_TERMS:
        total = total + b1 * ca.exp(-0.5 * (x - b2) ** 2 / (b3 + b4 * x) ** 2)
    return total


def passive_force_length(norm_fiber_length,
                         strain_at_one: float = PASSIVE_FIBER_STRAIN_AT_ONE_NORM_FORCE):
    """De Groote/OpenSim passive force-length multiplier f_PE(l_M/l_opt) [1], zero at l = 0.2."""
    k = PASSIVE_FL_EXPONENT
    offset = math.exp(k * (PASSIVE_FL_MIN_NORM_LENGTH - 1.0) / strain_at_one)
    denominator = math.exp(k) - offset
    return (ca.exp(k * (norm_fiber_length - 1.0) / strain_at_one) - offset) / denominator


def force_velocity(norm_fiber_velocity):
    """De Groote force-velocity multiplier f_V(v/(v_max l_opt)) [1]; domain [-1, 1]."""
    z = FV_D2 * norm_fiber_velocity + FV_D3
    # asinh(z) = ln(z + sqrt(z^2 + 1)); asinh itself avoids the cancellation for z << 0 (fast
    # lengthening), where the log form loses ~1e-10 and the implicit solve could not be exact
    return FV_D1 * ca.asinh(z) + FV_D4


def force_velocity_inverse(force_velocity_multiplier):
    """Inverse of :func:`force_velocity`: the normalised velocity for a multiplier in [0, 1.794]."""
    return (ca.sinh((force_velocity_multiplier - FV_D4) / FV_D1) - FV_D3) / FV_D2


#: Slope df_V/dv at v = 0 of the De Groote curve (the linearised model's default).
FORCE_VELOCITY_SLOPE_AT_ZERO = -FV_D1 * (-FV_D2) / math.sqrt(1.0 + FV_D3 ** 2)


def tendon_force_length(norm_tendon_length,
                        strain_at_one: float = TENDON_STRAIN_AT_ONE_NORM_FORCE):
    """De Groote/OpenSim tendon force multiplier f_T(l_T/l_Ts) [1]; -0.2 when fully slack."""
    k = tendon_stiffness_constant(strain_at_one)
    return TENDON_C1 * ca.exp(k * (norm_tendon_length - TENDON_C2)) - TENDON_C3


def tendon_force_length_inverse(norm_tendon_force,
                                strain_at_one: float = TENDON_STRAIN_AT_ONE_NORM_FORCE):
    """Inverse of :func:`tendon_force_length`: l_T/l_Ts for a multiplier > -0.2."""
    k = tendon_stiffness_constant(strain_at_one)
    return ca.log((norm_tendon_force + TENDON_C3) / TENDON_C1) / k + TENDON_C2


# --------------------------------------------------------------------------------------------
# One-sided smooth tendon: the tendon pulls but never pushes, so the body flies when it is slack.
# --------------------------------------------------------------------------------------------

#: Sharpness of the softplus that makes the tendon one-sided [1/(normalised force)].
TENDON_SOFTPLUS_SHARPNESS = 50.0


def softplus(x, sharpness: float):
    """Smooth max(x, 0): log(1 + exp(k x)) / k, written so that it never overflows."""
    kx = sharpness * x
    return (ca.fmax(kx, 0.0) + ca.log(1.0 + ca.exp(-ca.fabs(kx)))) / sharpness


def softplus_inverse(y, sharpness: float):
    """Inverse of :func:`softplus` for y > 0, stable for small and large y."""
    ky = sharpness * y
    return (ky + ca.log(-ca.expm1(-ky))) / sharpness


def one_sided_tendon_force_length(norm_tendon_length,
                                  strain_at_one: float = TENDON_STRAIN_AT_ONE_NORM_FORCE,
                                  sharpness: float = TENDON_SOFTPLUS_SHARPNESS):
    """Smooth, non-negative tendon force multiplier: softplus of the De Groote curve [1]."""
    return softplus(tendon_force_length(norm_tendon_length, strain_at_one), sharpness)


def one_sided_tendon_force_length_inverse(norm_tendon_force,
                                          strain_at_one: float = TENDON_STRAIN_AT_ONE_NORM_FORCE,
                                          sharpness: float = TENDON_SOFTPLUS_SHARPNESS):
    """l_T/l_Ts for a one-sided tendon force multiplier > 0 (inverse of the softplus curve)."""
    return tendon_force_length_inverse(softplus_inverse(norm_tendon_force, sharpness), strain_at_one)


# --------------------------------------------------------------------------------------------
# CEINMS default curves: cubic splines through the points of the CEINMS subject schema.
# --------------------------------------------------------------------------------------------

CEINMS_ACTIVE_FL_POINTS = (
    (-5, 0, 0.401, 0.402, 0.4035, 0.52725, 0.62875, 0.71875, 0.86125, 1.045, 1.2175, 1.43875,
     1.61875, 1.62, 1.621, 2.2, 5),
    (0, 0, 0, 0, 0, 0.226667, 0.636667, 0.856667, 0.95, 0.993333, 0.77, 0.246667, 0, 0, 0, 0, 0),
)
CEINMS_PASSIVE_FL_POINTS = (
    (-5, 0.998, 0.999, 1, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.601, 1.602, 5),
    (0, 0, 0, 0, 0.035, 0.12, 0.26, 0.55, 1.17, 2, 2, 2, 2),
)
CEINMS_FV_POINTS = (
    (-10, -1, -0.6, -0.3, -0.1, 0, 0.1, 0.3, 0.6, 0.8, 10),
    (0, 0, 0.08, 0.2, 0.55, 1, 1.4, 1.6, 1.7, 1.75, 1.75),
)
#: Tendon force against STRAIN (l_T - l_Ts)/l_Ts, not normalised length.
CEINMS_TENDON_FORCE_STRAIN_POINTS = (
    (-10, -0.002, -0.001, 0, 0.00131, 0.00281, 0.00431, 0.00581, 0.00731, 0.00881, 0.0103, 0.0118,
     0.0123, 9.2, 9.201, 9.202, 20),
    (0, 0, 0, 0, 0.0108, 0.0257, 0.0435, 0.0652, 0.0915, 0.123, 0.161, 0.208, 0.227, 345, 345, 345,
     345),
)
#: CEINMS activation-dependent optimal fibre length (Huijing): l_opt(a) = l_opt (gamma (1 - a) + 1).
CEINMS_OPTIMAL_LENGTH_ACTIVATION_SHIFT = 0.15


# --------------------------------------------------------------------------------------------
# CEINMS cubic splines, SX-compatible.
#
# CEINMS (lib/Curve/ceinms/Curve.cpp) computes its spline coefficients with the Forsythe, Malcolm
# & Moler routine (FMM end conditions: the third derivative at each end equals that of the cubic
# through the four end points) and evaluates y_k + dx (b_k + dx (c_k + dx d_k)) on the interval
# holding x, holding the end values outside the points. The same algorithm is used here, so the
# curves reproduce CEINMS to rounding, not an approximation of it (scipy's not-a-knot spline
# differs from FMM in the end intervals only). The piecewise cubic is written with nested
# ``if_else``, so it works on SX and MX symbols and goes into code generation and RK4 graphs.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CubicSplineCoefficients:
    """Piecewise cubic s(x) = y_k + b_k dx + c_k dx^2 + d_k dx^3, dx = x - x_k on [x_k, x_k+1)."""

    x: tuple[float, ...]
    y: tuple[float, ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    d: tuple[float, ...]


def fmm_spline_coefficients(x, y) -> CubicSplineCoefficients:
    """Cubic spline coefficients with Forsythe-Malcolm-Moler end conditions (as CEINMS).

    ``x`` strictly increasing, at least 4 points.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.size
    if n < 4 or y.shape != x.shape or not np.all(np.diff(x) > 0):
        raise ValueError(f"spline points: need >= 4 strictly increasing x with matching y "
                         f"(got {n} x and {y.size} y values)")
    b = np.zeros(n)
    c = np.zeros(n)
    d = np.zeros(n)
    nm1 = n - 1
    # tridiagonal system: b = diagonal, d = off-diagonal, c = right-hand side
    d[0] = x[1] - x[0]
    c[1] = (y[1] - y[0]) / d[0]
    for i in range(1, nm1):
        d[i] = x[i + 1] - x[i]
        b[i] = 2.0 * (d[i - 1] + d[i])
        c[i + 1] = (y[i + 1] - y[i]) / d[i]
        c[i] = c[i + 1] - c[i]
    # end conditions: third derivatives at the ends from divided differences
    b[0] = -d[0]
    b[nm1] = -d[nm1 - 1]
    c[0] = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0])
    c[nm1] = c[nm1 - 1] / (x[nm1] - x[n - 3]) - c[n - 3] / (x[nm1 - 1] - x[n - 4])
    c[0] = c[0] * d[0] ** 2 / (x[3] - x[0])
    c[nm1] = -c[nm1] * d[nm1 - 1] ** 2 / (x[nm1] - x[n - 4])
    for i in range(1, n):  # forward elimination
        t = d[i - 1] / b[i - 1]
        b[i] -= t * d[i - 1]
        c[i] -= t * c[i - 1]
    c[nm1] /= b[nm1]  # back substitution
    for i in range(nm1 - 1, -1, -1):
        c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
    b[nm1] = (y[nm1] - y[nm1 - 1]) / d[nm1 - 1] + d[nm1 - 1] * (c[nm1 - 1] + 2.0 * c[nm1])
    for i in range(nm1):
        b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
        d[i] = (c[i + 1] - c[i]) / d[i]
        c[i] *= 3.0
    c[nm1] *= 3.0
    d[nm1] = d[nm1 - 1]
    return CubicSplineCoefficients(*(tuple(float(v) for v in arr) for arr in (x, y, b, c, d)))


def spline_segment_polynomial(coefficients: CubicSplineCoefficients, k: int, x, derivative: int = 0):
    """The cubic of interval k (or its first/second derivative) at x, Horner form."""
    dx = x - coefficients.x[k]
    y, b, c, d = (coefficients.y[k], coefficients.b[k], coefficients.c[k], coefficients.d[k])
    if derivative == 0:
        return y + dx * (b + dx * (c + dx * d))
    if derivative == 1:
        return b + dx * (2.0 * c + 3.0 * dx * d)
    if derivative == 2:
        return 2.0 * c + 6.0 * dx * d
    raise ValueError(f"derivative = {derivative!r} (allowed: 0, 1, 2)")


def spline_expression(coefficients: CubicSplineCoefficients, x, derivative: int = 0):
    """Evaluate the piecewise cubic (or a derivative) at x: float or CasADi SX/MX.

    Outside [x_0, x_n-1] the value is held at the end value (CEINMS ``Curve::getValue``); the
    derivative there is 0, consistent with the held value.
    """
    n = len(coefficients.x)
    outside = coefficients.y[-1] if derivative == 0 else 0.0
    result = outside
    for k in range(n - 2, -1, -1):  # nested so only one interval's cubic is selected
        result = ca.if_else(x < coefficients.x[k + 1],
                            spline_segment_polynomial(coefficients, k, x, derivative), result)
    below = coefficients.y[0] if derivative == 0 else 0.0
    result = ca.if_else(x < coefficients.x[0], below, result)
    return result


def spline_numpy(coefficients: CubicSplineCoefficients, x, derivative: int = 0) -> np.ndarray:
    """Vectorised numpy evaluation of the same piecewise cubic (for fitting and plots)."""
    x = np.asarray(x, dtype=float)
    knots = np.asarray(coefficients.x)
    k = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    dx = x - knots[k]
    y, b, c, d = (np.asarray(getattr(coefficients, name))[k] for name in "ybcd")
    if derivative == 0:
        out = y + dx * (b + dx * (c + dx * d))
        held = (coefficients.y[0], coefficients.y[-1])
    elif derivative == 1:
        out = b + dx * (2.0 * c + 3.0 * dx * d)
        held = (0.0, 0.0)
    else:
        raise ValueError(f"derivative = {derivative!r} (allowed: 0, 1)")
    out = np.where(x < knots[0], held[0], out)
    return np.where(x >= knots[-1], held[1], out)


@functools.cache
def ceinms_spline(name: str) -> CubicSplineCoefficients:
    """FMM coefficients of a CEINMS default curve: 'active_force_length', 'passive_force_length',
    'force_velocity' or 'tendon_force_strain'."""
    points = {
        "active_force_length": CEINMS_ACTIVE_FL_POINTS,
        "passive_force_length": CEINMS_PASSIVE_FL_POINTS,
        "force_velocity": CEINMS_FV_POINTS,
        "tendon_force_strain": CEINMS_TENDON_FORCE_STRAIN_POINTS,
    }
    if name not in points:
        raise ValueError(f"ceinms curve = {name!r} is unknown (allowed: {', '.join(points)})")
    return fmm_spline_coefficients(*points[name])


def ceinms_active_force_length(norm_fiber_length):
    """CEINMS default active force-length f_a(l_M / l_opt(a)) [1]."""
    return spline_expression(ceinms_spline("active_force_length"), norm_fiber_length)


def ceinms_passive_force_length(norm_fiber_length):
    """CEINMS default passive force-length f_p(l_M / l_opt) [1]."""
    return spline_expression(ceinms_spline("passive_force_length"), norm_fiber_length)


def ceinms_force_velocity(norm_fiber_velocity):
    """CEINMS default force-velocity f_v(v / (v_max l_opt)) [1], + = lengthening."""
    return spline_expression(ceinms_spline("force_velocity"), norm_fiber_velocity)


def ceinms_tendon_force_strain(tendon_strain):
    """CEINMS default tendon force f_t(strain) [1] for strain (l_T - l_Ts) / l_Ts [1]."""
    return spline_expression(ceinms_spline("tendon_force_strain"), tendon_strain)


def ceinms_tendon_stiffness_strain(tendon_strain):
    """d f_t / d strain of the CEINMS tendon curve [1 per unit strain] (exact spline derivative)."""
    return spline_expression(ceinms_spline("tendon_force_strain"), tendon_strain, derivative=1)


def ceinms_one_sided_tendon_force_strain(tendon_strain):
    """CEINMS tendon curve made one-sided for the plant: exactly 0 at and below slack, >= 0 above.

    The spline through the padded points dips slightly below zero on the long interval left of
    -0.002 and could ring near 0; the tendon must never push, so it is clamped.
    """
    return ca.if_else(tendon_strain > 0.0, ca.fmax(ceinms_tendon_force_strain(tendon_strain), 0.0),
                      0.0)
