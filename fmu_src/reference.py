"""Reference contraction models: CEINMS-style damped equilibrium elastic tendon and De Groote 2016.

Both are implicit in the normalised fibre velocity v = (dl_M/dt) / (v_max l_opt): the fibre force
with a parallel damper must equal the tendon force,

    R(v) = a f_act f_v(v) + f_pas + d v - F_T / (F0 cos(alpha)) = 0,

and R is strictly increasing in v for d > 0 (f_v is increasing), so the root is unique for every
activation including 0. It is solved exactly, as an unrolled safeguarded Newton iteration written
in CasADi SX (no rootfinder plugin), so the models work on SX and MX, go into RK4 graphs and code
generation, and are exact to rounding:

- ``ceinms``: CEINMS default spline curves (:mod:`fmu_src.curves`, FMM splines as in CEINMS), the
  activation-dependent optimal length l_opt (gamma (1 - a) + 1), damping ``params.damping`` (0.1,
  the CEINMS documentation default), tendon force from the CEINMS strain curve made one-sided
  (zero at and below slack). f_v is piecewise cubic, so the root is found exactly: R at the curve's
  knots brackets one interval, on which R is a monotone cubic that Newton solves. CEINMS clips the
  normalised velocity to [-1, 1] everywhere; here only f_v's argument is clipped (f_v is held at
  its end values, as CEINMS does at its outer points), the damper stays linear, so the equilibrium
  keeps a root when the tendon force exceeds what the clipped curve could carry.
- ``degroote``: De Groote 2016 curves with OpenSim 4.6 constants, the full inverse-sinh f_v,
  damping ``params.degroote_damping`` (0.01, De Groote's solver and Falisse's code), the same
  smooth one-sided tendon as the closed-form models. Bracket [0, -R(0)/d] (f_v < 1 for v < 0 and
  > 1 for v > 0), started from the linearised solution.

Each solve ends with one plain Newton step, so that algorithmic derivatives of the unrolled
iteration equal the implicit-function-theorem derivatives -R_p / R_v (the step's correction is 0
at the root but its derivative is the IFT term).

The plant (``fmu_src.leg``) uses the fibre-length form :func:`fiber_velocity`; the validation study
uses the De Groote tendon-force form :func:`degroote_tendon_force_rate` (De Groote's own state).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from fmu_src import curves, geometry
from fmu_src.checks import require_choice
from fmu_src.contraction import ContractionParameters
from fmu_src.fmi.lifetime import process_cache
from fmu_src.muscles import MuscleParameters

REFERENCE_MODELS = ("ceinms", "degroote")

#: Iterations of the safeguarded Newton solve (plus one final Newton step). Measured over 4000
#: random (a in 0..1, l_M/l_opt in 0.4..1.8, F/F0 in 0..5; damping 0.01 and 0.1): 6 iterations
#: reach 2.4e-15 relative to a 40-iteration solve for both models; 8 and 10 leave a margin.
CEINMS_NEWTON_ITERATIONS = 8
DEGROOTE_NEWTON_ITERATIONS = 10


def safeguarded_newton(residual, derivative, low, high, start, iterations: int):
    """Root of an increasing function on [low, high] (R(low) <= 0 <= R(high)).

    Newton steps that leave the bracket are replaced by bisection; the bracket shrinks every step.
    """
    t = start
    for _ in range(iterations):
        r = residual(t)
        below = r < 0
        low = ca.if_else(below, t, low)
        high = ca.if_else(below, high, t)
        newton = t - r / derivative(t)
        t = ca.if_else((newton >= low) * (newton <= high), newton, 0.5 * (low + high))
    return t - residual(t) / derivative(t)


# --------------------------------------------------------------------------------------------
# CEINMS-style damped equilibrium elastic tendon
# --------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _ceinms_fv_segments() -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
    """Breakpoints of f_v on [-1, 1] and each segment's cubic (x_k, y, b, c, d, length)."""
    fv = curves.ceinms_spline("force_velocity")
    knots = [x for x in fv.x if -1.0 <= x < 1.0]
    breaks = (*knots, 1.0)
    segments = []
    for j, start in enumerate(knots):
        k = fv.x.index(start)
        segments.append((start, fv.y[k], fv.b[k], fv.c[k], fv.d[k], breaks[j + 1] - start))
    return breaks, tuple(segments)


def ceinms_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force, damping: float,
                               optimal_length_shift: float = curves.CEINMS_OPTIMAL_LENGTH_ACTIVATION_SHIFT):
    """Exact normalised fibre velocity [1] of the CEINMS damped equilibrium.

    Args:
        activation: a [1].
        norm_fiber_length: l_M / l_opt [1].
        norm_fiber_force: F_T / (F0 cos(alpha)) [1].
        damping: d > 0 [1].
        optimal_length_shift: gamma [1].
    """
    if not damping > 0.0:
        raise ValueError(f"damping = {damping!r} is out of range (allowed: (0, 10]; the CEINMS "
                         "equilibrium needs a damper to have a root at zero activation)")
    shifted = norm_fiber_length / (optimal_length_shift * (1.0 - activation) + 1.0)
    # the spline rings by -1e-4 near its zero knots; clamping keeps R monotone
    active = activation * ca.fmax(curves.ceinms_active_force_length(shifted), 0.0)
    offset = curves.ceinms_passive_force_length(norm_fiber_length) - norm_fiber_force
    breaks, segments = _ceinms_fv_segments()
    fv_end = (curves.ceinms_spline("force_velocity").y[0],
              float(curves.spline_numpy(curves.ceinms_spline("force_velocity"), 1.0)))
    at_break = [active * float(curves.spline_numpy(curves.ceinms_spline("force_velocity"), b))
                + offset + damping * b for b in breaks]
    # the one interval where R changes sign: the lowest j with R(break j+1) > 0
    chosen = list(segments[-1])
    for j in range(len(segments) - 2, -1, -1):
        chosen = [ca.if_else(at_break[j + 1] > 0, segments[j][i], chosen[i]) for i in range(6)]
    x0, y, b, c, d, length = chosen

    def residual(t):
        return active * (y + t * (b + t * (c + t * d))) + offset + damping * (x0 + t)

    def derivative(t):  # >= damping: f_v is increasing on [-1, 1]
        return active * (b + t * (2.0 * c + 3.0 * t * d)) + damping

    r0, r1 = residual(0.0), residual(length)
    start = length * (-r0) / (r1 - r0)  # regula falsi inside the interval
    inside = x0 + safeguarded_newton(residual, derivative, 0.0, length, start,
                                      CEINMS_NEWTON_ITERATIONS)
    # beyond +-1 f_v is held, so R is linear in v there
    below = -(active * fv_end[0] + offset) / damping
    above = -(active * fv_end[1] + offset) / damping
    return ca.if_else(at_break[0] > 0, below, ca.if_else(at_break[-1] < 0, above, inside))


def ceinms_residual(norm_fiber_velocity, activation, norm_fiber_length, norm_fiber_force,
                    damping, optimal_length_shift: float = curves.CEINMS_OPTIMAL_LENGTH_ACTIVATION_SHIFT):
    """CEINMS fibre equilibrium residual [1] whose root :func:`ceinms_norm_fiber_velocity` is:
    a f_a(l_M / l_opt(a)) f_v(clip(v, -1, 1)) + f_p(l_M / l_opt) + d v - F_T / (F0 cos(alpha))
    (f_a clamped at 0, f_v held beyond +-1, the damper linear), for an implicit formulation that
    keeps the velocity as an unknown (the oracle's NLP, :mod:`controller.baselines.oracle`)."""
    shifted = norm_fiber_length / (optimal_length_shift * (1.0 - activation) + 1.0)
    active = activation * ca.fmax(curves.ceinms_active_force_length(shifted), 0.0)
    held = ca.fmin(ca.fmax(norm_fiber_velocity, -1.0), 1.0)
    return (active * curves.ceinms_force_velocity(held)
            + curves.ceinms_passive_force_length(norm_fiber_length)
            + damping * norm_fiber_velocity - norm_fiber_force)


def ceinms_tendon_force(fiber_length, mtu_length, muscle: MuscleParameters):
    """CEINMS one-sided tendon force F_T [N] from fibre and MTU length [m] (strain curve)."""
    strain = geometry.tendon_length(mtu_length, fiber_length, muscle) / muscle.tendon_slack_length - 1.0
    return muscle.max_isometric_force * curves.ceinms_one_sided_tendon_force_strain(strain)


# --------------------------------------------------------------------------------------------
# De Groote 2016 implicit model
# --------------------------------------------------------------------------------------------

def degroote_residual(norm_fiber_velocity, activation, norm_fiber_length, norm_fiber_force,
                      damping: float):
    """De Groote fibre equilibrium residual [1]: a f_L f_V(v) + f_PE + beta v - F_T/(F0 cos)."""
    return (activation * curves.active_force_length(norm_fiber_length)
            * curves.force_velocity(norm_fiber_velocity)
            + curves.passive_force_length(norm_fiber_length) + damping * norm_fiber_velocity
            - norm_fiber_force)


def degroote_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force, damping: float):
    """Exact normalised fibre velocity [1] of De Groote's damped implicit model (root of
    :func:`degroote_residual`), for any activation in [0, 1] and force."""
    if not damping > 0.0:
        raise ValueError(f"degroote_damping = {damping!r} is out of range (allowed: (0, 10])")
    active = activation * curves.active_force_length(norm_fiber_length)
    offset = curves.passive_force_length(norm_fiber_length) - norm_fiber_force
    r_zero = active + offset  # R(0), f_V(0) = 1
    far = -r_zero / damping   # the root lies between 0 and far
    low, high = ca.fmin(0.0, far), ca.fmax(0.0, far)
    start = -r_zero / (curves.FORCE_VELOCITY_SLOPE_AT_ZERO * active + damping)  # linearised

    def residual(v):
        return degroote_residual(v, activation, norm_fiber_length, norm_fiber_force, damping)

    def derivative(v):
        z = curves.FV_D2 * v + curves.FV_D3
        return active * curves.FV_D1 * curves.FV_D2 / ca.sqrt(z * z + 1.0) + damping

    return safeguarded_newton(residual, derivative, low, high, start, DEGROOTE_NEWTON_ITERATIONS)


# --------------------------------------------------------------------------------------------
# Fibre-length and tendon-force forms
# --------------------------------------------------------------------------------------------

def fiber_residual(model: str, norm_fiber_velocity, activation, fiber_length, mtu_length,
                   muscle: MuscleParameters, params: ContractionParameters):
    """The fibre equilibrium residual [1] of a reference model at a normalised fibre velocity,
    for activation [1], fibre and MTU length [m]: zero at :func:`fiber_velocity` / (v_max l_opt)."""
    require_choice("contraction_model", model, REFERENCE_MODELS)
    cos_a = geometry.cos_pennation(fiber_length, muscle)
    norm_force = tendon_force(model, fiber_length, mtu_length, muscle, params) / (
        muscle.max_isometric_force * cos_a)
    norm_length = fiber_length / muscle.optimal_fiber_length
    if model == "ceinms":
        return ceinms_residual(norm_fiber_velocity, activation, norm_length, norm_force,
                               params.damping, params.ceinms_optimal_length_shift)
    return degroote_residual(norm_fiber_velocity, activation, norm_length, norm_force,
                             params.degroote_damping)


def tendon_force(model: str, fiber_length, mtu_length, muscle: MuscleParameters,
                 params: ContractionParameters):
    """One-sided tendon force F_T [N] of a reference model for fibre and MTU length [m]."""
    require_choice("contraction_model", model, REFERENCE_MODELS)
    if model == "ceinms":
        return ceinms_tendon_force(fiber_length, mtu_length, muscle)
    l_t = geometry.tendon_length(mtu_length, fiber_length, muscle)
    return geometry.tendon_force(l_t, muscle, params.tendon_strain_at_one_norm_force,
                                 params.tendon_sharpness)


def _fiber_velocity_expression(model: str, activation, fiber_length, mtu_length,
                               muscle: MuscleParameters, params: ContractionParameters):
    cos_a = geometry.cos_pennation(fiber_length, muscle)
    norm_force = tendon_force(model, fiber_length, mtu_length, muscle, params) / (
        muscle.max_isometric_force * cos_a)
    norm_length = fiber_length / muscle.optimal_fiber_length
    if model == "ceinms":
        v = ceinms_norm_fiber_velocity(activation, norm_length, norm_force, params.damping,
                                       params.ceinms_optimal_length_shift)
    else:
        v = degroote_norm_fiber_velocity(activation, norm_length, norm_force,
                                         params.degroote_damping)
    return v * muscle.max_contraction_velocity * muscle.optimal_fiber_length


@process_cache(maxsize=64)
def fiber_velocity_function(model: str, muscle: MuscleParameters,
                            params: ContractionParameters) -> ca.Function:
    """SX Function (activation [1], fiber_length [m], mtu_length [m]) -> dl_M/dt [m/s]."""
    require_choice("contraction_model", model, REFERENCE_MODELS)
    a, l_m, l_mt = ca.SX.sym("activation"), ca.SX.sym("fiber_length"), ca.SX.sym("mtu_length")
    return ca.Function(f"{model}_fiber_velocity", [a, l_m, l_mt],
                       [_fiber_velocity_expression(model, a, l_m, l_mt, muscle, params)],
                       ["activation", "fiber_length", "mtu_length"], ["fiber_velocity"])


def fiber_velocity(model: str, activation, fiber_length, mtu_length, muscle: MuscleParameters,
                   params: ContractionParameters):
    """Fibre velocity dl_M/dt [m/s] of a reference model (fibre-length state), for activation [1],
    fibre length and MTU length [m]; floats, SX or MX.

    The solve is wrapped in one SX Function, so an MX graph (leg.py) holds a single call node per
    evaluation instead of the unrolled iteration; SX arguments inline it.
    """
    return fiber_velocity_function(model, muscle, params)(activation, fiber_length, mtu_length)


def degroote_tendon_force_rate(activation, tendon_force_, mtu_length, mtu_velocity,
                               muscle: MuscleParameters, params: ContractionParameters):
    """dF_T/dt [N/s] of De Groote's tendon-force-state form (eq. 2 with the implicit velocity).

    F_T [N] > 0 is the state; the tendon length follows from the one-sided tendon curve, the fibre
    from the constant-thickness geometry, and the fibre velocity from the exact implicit solve.
    """
    l_t = geometry.tendon_length_from_force(tendon_force_, muscle,
                                            params.tendon_strain_at_one_norm_force,
                                            params.tendon_sharpness)
    l_m = geometry.fiber_length(mtu_length, l_t, muscle)
    cos_a = geometry.cos_pennation(l_m, muscle)
    v = degroote_norm_fiber_velocity(activation, l_m / muscle.optimal_fiber_length,
                                     tendon_force_ / (muscle.max_isometric_force * cos_a),
                                     params.degroote_damping)
    v_m = v * muscle.max_contraction_velocity * muscle.optimal_fiber_length
    k_t = geometry.tendon_stiffness(l_t, muscle, params.tendon_strain_at_one_norm_force,
                                    params.tendon_sharpness)
    return k_t * (mtu_velocity - v_m / cos_a)


def degroote_norm_tendon_force_rate(activation, norm_tendon_force, mtu_length, mtu_velocity,
                                    muscle: MuscleParameters, params: ContractionParameters):
    """d(F_T/F0)/dt [1/s], the same with De Groote's normalised tendon-force state."""
    force = norm_tendon_force * muscle.max_isometric_force
    return degroote_tendon_force_rate(activation, force, mtu_length, mtu_velocity, muscle,
                                      params) / muscle.max_isometric_force


def isometric_fiber_length(model: str, activation: float, mtu_length: float,
                           muscle: MuscleParameters, params: ContractionParameters) -> float:
    """Fibre length [m] at which a model's fibre velocity is zero (static equilibrium).

    ``model`` is a reference model or a closed-form one; every closed-form model shares the De
    Groote curves, so their equilibrium is the De Groote one (found through ``degroote``).
    """
    from scipy.optimize import brentq

    name = "ceinms" if model == "ceinms" else "degroote"
    velocity = fiber_velocity_function(name, muscle, params)

    def v(l_m: float) -> float:
        return float(velocity(activation, l_m, mtu_length))

    width = muscle.fiber_width
    # longest fibre: tendon 2 % below slack (slack tendon: the fibre shortens, v < 0)
    along_max = mtu_length - 0.98 * muscle.tendon_slack_length
    if along_max <= 0.0:
        raise ValueError(f"mtu_length = {mtu_length!r} m is out of range (allowed: > "
                         f"{0.98 * muscle.tendon_slack_length:g} m, longer than the tendon)")
    high = float(np.hypot(width, along_max))
    low = float(np.hypot(width, 1e-6 * along_max))
    if v(high) > 0.0:
        return high
    return brentq(v, low, high, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=500)
