"""MTU geometry with constant-thickness pennation and the tendon relations.

The fibre keeps a constant width w = l_opt sin(alpha_0), so
l_M^2 = w^2 + (L_MT - l_T)^2 and cos(alpha) = (L_MT - l_T) / l_M.
"""

from __future__ import annotations

import casadi as ca

from fmu_src import curves
from fmu_src.muscles import MuscleParameters


def fiber_length(mtu_length, tendon_length, muscle: MuscleParameters):
    """Fibre length l_M [m] for an MTU length and a tendon length [m]."""
    along = mtu_length - tendon_length
    return ca.sqrt(muscle.fiber_width ** 2 + along * along)


def fiber_length_along_tendon(fiber_length_, muscle: MuscleParameters):
    """l_M cos(alpha) [m], the fibre's projection on the tendon line."""
    return ca.sqrt(fiber_length_ * fiber_length_ - muscle.fiber_width ** 2)


def cos_pennation(fiber_length_, muscle: MuscleParameters):
    """cos(alpha) [1] for a fibre length [m]."""
    return fiber_length_along_tendon(fiber_length_, muscle) / fiber_length_


def tendon_length(mtu_length, fiber_length_, muscle: MuscleParameters):
    """Tendon length l_T = L_MT - l_M cos(alpha) [m]."""
    return mtu_length - fiber_length_along_tendon(fiber_length_, muscle)


def tendon_force(tendon_length_, muscle: MuscleParameters,
                 strain_at_one: float = curves.TENDON_STRAIN_AT_ONE_NORM_FORCE,
                 sharpness: float = curves.TENDON_SOFTPLUS_SHARPNESS):
    """One-sided tendon force F_T [N] for a tendon length [m]."""
    return muscle.max_isometric_force * curves.one_sided_tendon_force_length(
        tendon_length_ / muscle.tendon_slack_length, strain_at_one, sharpness)


def tendon_length_from_force(tendon_force_, muscle: MuscleParameters,
                             strain_at_one: float = curves.TENDON_STRAIN_AT_ONE_NORM_FORCE,
                             sharpness: float = curves.TENDON_SOFTPLUS_SHARPNESS):
    """Tendon length [m] that carries a force F_T > 0 [N] (inverse of :func:`tendon_force`)."""
    return muscle.tendon_slack_length * curves.one_sided_tendon_force_length_inverse(
        tendon_force_ / muscle.max_isometric_force, strain_at_one, sharpness)


def tendon_stiffness(tendon_length_, muscle: MuscleParameters,
                     strain_at_one: float = curves.TENDON_STRAIN_AT_ONE_NORM_FORCE,
                     sharpness: float = curves.TENDON_SOFTPLUS_SHARPNESS):
    """k_T = dF_T/dl_T [N/m] of the one-sided tendon, closed form."""
    norm_length = tendon_length_ / muscle.tendon_slack_length
    k = curves.tendon_stiffness_constant(strain_at_one)
    raw = curves.tendon_force_length(norm_length, strain_at_one)
    d_raw = curves.TENDON_C1 * k * ca.exp(k * (norm_length - curves.TENDON_C2))
    sigmoid = 0.5 * (1.0 + ca.tanh(0.5 * sharpness * raw))  # d softplus / dx, overflow-free
    return muscle.max_isometric_force * sigmoid * d_raw / muscle.tendon_slack_length
