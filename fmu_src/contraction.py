"""Closed-form contraction dynamics: the fibre velocity, and from it dF_T/dt (paper eq. 2).

Each model maps (activation a, normalised fibre length l_M/l_opt, normalised fibre force
F_T / (F0 cos alpha)) to the normalised fibre velocity v_M / (v_max l_opt), explicitly:

- ``linearised`` (the NMPC's model): f_V replaced by its tangent 1 + s v at v = 0 and a parallel
  damper beta, so  F = a f_L (1 + s v) + f_PE + beta v  solves to
  v = (F - f_PE - a f_L) / (s a f_L + beta); the denominator is >= beta > 0 for every activation.
- ``undamped``: the paper's baseline [16]: the inverse of a logistic force-velocity curve
  c1 + c2 / (c3 + exp(c4 v)) fitted to the De Groote curve; it divides by a f_L and leaves the
  curve's range when the activation is near zero, so it is unstable there (paper Fig. 3).
- ``regression``: paper eq. 4 with coefficients p1..p8.
- ``full_range``: the damped equilibrium with the full De Groote force-velocity curve,
  a f_L f_V(v) + f_PE + beta v = F, solved by a fixed number of Newton steps from the linearised
  solution, unrolled (:mod:`fmu_src.full_range`): valid over the whole force-velocity range,
  closed-form, smooth and finite at a = 0.

The reference models (implicit, spline curves) are in :mod:`fmu_src.reference`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_src import curves, full_range, geometry
from fmu_src.checks import bounded, check_fields, require_choice
from fmu_src.muscles import MuscleParameters

CLOSED_FORM_MODELS = ("linearised", "regression", "undamped", "full_range")


@dataclass(frozen=True)
class ContractionParameters:
    """Constants of the closed-form contraction models.

    Attributes:
        damping: parallel damping beta [1] (force F0 beta per unit normalised velocity); 0.1 as in
            the CEINMS documentation and OpenSim's Millard2012EquilibriumMuscle default.
        force_velocity_slope: s = df_V/dv at v = 0 [1]; 2.4511 is the De Groote curve's slope.
        tendon_strain_at_one_norm_force: tendon strain at F0 [1] (OpenSim 0.049).
        tendon_sharpness: softplus sharpness of the one-sided tendon [1].
        regression_coefficients: p1..p8 of eq. 4.
        degroote_damping: fibre damping beta of the De Groote 2016 reference model [1]; 0.01 as
            in De Groote's MuscleRedundancySolver and Falisse's code (the CEINMS reference uses
            ``damping``).
        ceinms_optimal_length_shift: gamma of the CEINMS activation-dependent optimal fibre length
            l_opt(a) = l_opt (gamma (1 - a) + 1) [1]; 0.15 (CEINMS ``percentageChange``).
    """

    # damping > 0: the linearised model divides by s a f_L + beta, which is beta at a = 0
    damping: float = bounded(0.1, low=0.0, high=10.0)
    force_velocity_slope: float = bounded(curves.FORCE_VELOCITY_SLOPE_AT_ZERO, low=0.0, high=100.0)
    # 1-20 % at F0 (human Achilles tendons: about 3-10 %); near 0 the curve's exponent diverges
    tendon_strain_at_one_norm_force: float = bounded(curves.TENDON_STRAIN_AT_ONE_NORM_FORCE,
                                                     low=0.01, high=0.2, low_inclusive=True)
    tendon_sharpness: float = bounded(curves.TENDON_SOFTPLUS_SHARPNESS, low=0.0, high=math.inf,
                                      high_inclusive=False)
    regression_coefficients: tuple[float, ...] = ()
    degroote_damping: float = bounded(0.01, low=0.0, high=10.0)
    ceinms_optimal_length_shift: float = bounded(curves.CEINMS_OPTIMAL_LENGTH_ACTIVATION_SHIFT,
                                                 low=0.0, high=1.0, low_inclusive=True)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.regression_coefficients and len(self.regression_coefficients) != 8:
            raise ValueError(f"regression_coefficients has {len(self.regression_coefficients)} "
                             "values (allowed: exactly 8, p1..p8 of eq. 4)")
        if not all(math.isfinite(p) for p in self.regression_coefficients):
            raise ValueError(f"regression_coefficients = {self.regression_coefficients} "
                             "(allowed: finite numbers)")


def linearised_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force,
                                   params: ContractionParameters):
    """Normalised fibre velocity of the linearised force-velocity model with damper [1]."""
    active = activation * curves.active_force_length(norm_fiber_length)
    passive = curves.passive_force_length(norm_fiber_length)
    return (norm_fiber_force - passive - active) / (params.force_velocity_slope * active
                                                    + params.damping)


# --------------------------------------------------------------------------------------------
# Undamped explicit baseline: logistic force-velocity curve and its closed-form inverse
# --------------------------------------------------------------------------------------------

def logistic_force_velocity(norm_fiber_velocity, c: tuple[float, float, float, float]):
    """c1 + c2 / (c3 + exp(c4 v)) [1] (the velocity scale c5 v_max of the paper is folded in c4)."""
    c1, c2, c3, c4 = c
    return c1 + c2 / (c3 + ca.exp(c4 * norm_fiber_velocity))


def logistic_force_velocity_inverse(force_velocity_multiplier, c: tuple[float, float, float, float]):
    """v = ln(c2 / (f - c1) - c3) / c4: finite only for f in (c1, c1 + c2/c3)."""
    c1, c2, c3, c4 = c
    return ca.log(c2 / (force_velocity_multiplier - c1) - c3) / c4


@functools.lru_cache(maxsize=1)
def logistic_force_velocity_constants() -> tuple[float, float, float, float]:
    """c1..c4 fitted by least squares to the De Groote curve on v in [-1, 1] (201 points)."""
    from scipy.optimize import least_squares

    v = np.linspace(-1.0, 1.0, 201)
    target = np.array([float(curves.force_velocity(x)) for x in v])

    def residual(c):
        c1, c2, c3, c4 = c
        return c1 + c2 / (c3 + np.exp(c4 * v)) - target

    fit = least_squares(residual, x0=[-0.05, 1.0, 0.5, -3.0], method="lm", xtol=1e-14,
                        ftol=1e-14, gtol=1e-14, max_nfev=20000)
    return tuple(float(x) for x in fit.x)


def undamped_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force,
                                 constants: tuple[float, float, float, float] | None = None):
    """Normalised fibre velocity of the undamped explicit baseline [1] (NaN/inf near a = 0)."""
    c = constants or logistic_force_velocity_constants()
    active = activation * curves.active_force_length(norm_fiber_length)
    passive = curves.passive_force_length(norm_fiber_length)
    return logistic_force_velocity_inverse((norm_fiber_force - passive) / active, c)


# --------------------------------------------------------------------------------------------
# Regression model, paper eq. 4
# --------------------------------------------------------------------------------------------

def regression_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force,
                                   coefficients):
    """Eq. 4 divided by v_max l_opt: p1 + p2 a f_L + p3 exp(p4 F_CE + p5) + p6 exp(p7 F_CE + p8).

    F_CE = F_T / (F0 cos alpha) - f_PE is the normalised contractile-element force [1].
    ``coefficients`` may be numbers or CasADi symbols (for fitting).
    """
    p = [coefficients[i] for i in range(8)]
    active = activation * curves.active_force_length(norm_fiber_length)
    contractile = norm_fiber_force - curves.passive_force_length(norm_fiber_length)
    return (p[0] + p[1] * active + p[2] * ca.exp(p[3] * contractile + p[4])
            + p[5] * ca.exp(p[6] * contractile + p[7]))


# --------------------------------------------------------------------------------------------
# Model dispatch and eq. 2
# --------------------------------------------------------------------------------------------

def norm_fiber_velocity(model: str, activation, norm_fiber_length, norm_fiber_force,
                        params: ContractionParameters):
    """Normalised fibre velocity [1] of a closed-form model by name."""
    require_choice("contraction_model", model, CLOSED_FORM_MODELS)
    if model == "linearised":
        return linearised_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force,
                                              params)
    if model == "undamped":
        return undamped_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force)
    if model == "full_range":
        return full_range.full_range_norm_fiber_velocity(
            activation, norm_fiber_length, norm_fiber_force, params.damping,
            params.force_velocity_slope)
    if not params.regression_coefficients:
        raise ValueError("contraction_model = 'regression' needs regression_coefficients "
                         "(allowed: 8 finite numbers p1..p8)")
    return regression_norm_fiber_velocity(activation, norm_fiber_length, norm_fiber_force,
                                          params.regression_coefficients)


def fiber_velocity(model: str, activation, fiber_length, mtu_length, muscle: MuscleParameters,
                   params: ContractionParameters):
    """Fibre velocity dl_M/dt [m/s] for fibre length and MTU length [m] (fibre-length state)."""
    l_t = geometry.tendon_length(mtu_length, fiber_length, muscle)
    force = geometry.tendon_force(l_t, muscle, params.tendon_strain_at_one_norm_force,
                                  params.tendon_sharpness)
    cos_a = geometry.cos_pennation(fiber_length, muscle)
    norm_force = force / (muscle.max_isometric_force * cos_a)
    v = norm_fiber_velocity(model, activation, fiber_length / muscle.optimal_fiber_length,
                            norm_force, params)
    return v * muscle.max_contraction_velocity * muscle.optimal_fiber_length


def tendon_force_rate(model: str, activation, tendon_force, mtu_length, mtu_velocity,
                      muscle: MuscleParameters, params: ContractionParameters):
    """dF_T/dt [N/s], paper eq. 2, with the tendon force as the state.

    F_T = k_T (dL_MT/dt - dl_M/dt cos(alpha) + l_M sin(alpha) dalpha/dt); with constant fibre
    thickness the bracket is dL_MT/dt - (dl_M/dt) / cos(alpha).
    """
    l_t = geometry.tendon_length_from_force(tendon_force, muscle,
                                            params.tendon_strain_at_one_norm_force,
                                            params.tendon_sharpness)
    l_m = geometry.fiber_length(mtu_length, l_t, muscle)
    cos_a = geometry.cos_pennation(l_m, muscle)
    v = norm_fiber_velocity(model, activation, l_m / muscle.optimal_fiber_length,
                            tendon_force / (muscle.max_isometric_force * cos_a), params)
    v_m = v * muscle.max_contraction_velocity * muscle.optimal_fiber_length
    k_t = geometry.tendon_stiffness(l_t, muscle, params.tendon_strain_at_one_norm_force,
                                    params.tendon_sharpness)
    return k_t * (mtu_velocity - v_m / cos_a)
