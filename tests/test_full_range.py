"""The full-range contraction model: the damped De Groote equilibrium by unrolled Newton steps."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_src import curves, full_range, hopping, leg, prescribed, reference
from fmu_src.contraction import ContractionParameters, norm_fiber_velocity
from fmu_src.leg import HoppingParameters

#: The operating grid of the measurement: a f_L in [0, 1], f_PE - F in [-3, 1.8].
ACTIVE, OFFSET = (g.ravel() for g in np.meshgrid(np.linspace(0.0, 1.0, 201),
                                                 np.linspace(-3.0, 1.8, 481)))

#: De Groote force-velocity constants d1..d4 as published in OpenSim 4.6 DeGrooteFregly2016Muscle,
#: retyped here (not imported) so the roots below do not share the module's curve.
_D1, _D2, _D3, _D4 = -0.3211346127989808, -8.149, -0.374, 0.8825327733249912


def _brentq_root(active: float, offset: float, damping: float) -> float:
    """Root v [1] of the hand-written R(v) = active f_V(v) + offset + beta v (f_V = d1 asinh(d2 v
    + d3) + d4), by scipy's brentq: R is increasing and R(0) and R(-(active + offset) / beta)
    have opposite signs (f_V > 0 there)."""
    def r(v: float) -> float:
        return active * (_D1 * np.arcsinh(_D2 * v + _D3) + _D4) + offset + damping * v

    far = -(active + offset) / damping
    if active == 0.0:                            # R is linear: far is the root
        return far
    if far == 0.0:
        return 0.0
    low, high = min(0.0, far), max(0.0, far)
    return brentq(r, low, high, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=500)


@pytest.mark.parametrize("damping", [0.01, 0.1])
def test_exact_root_is_the_brentq_root_of_the_hand_written_residual(damping):
    """exact_root (the module's bisection, the reference of newton_errors) against scipy's brentq
    on the residual written out in this test, over every 17th point of the operating grid;
    1e-13 relative to max(1, |v|): both are solved to rounding."""
    active, offset = ACTIVE[::17], OFFSET[::17]
    expected = np.array([_brentq_root(a, o, damping) for a, o in zip(active, offset, strict=True)])
    bisected = full_range.exact_root(active, offset, damping)
    assert np.max(np.abs(bisected - expected) / np.maximum(1.0, np.abs(expected))) < 1e-13
    assert np.ptp(expected) > 10.0               # far beyond the linear part of the curve


@pytest.mark.parametrize("damping", [0.01, 0.1])
def test_newton_steps_reach_the_exact_root_over_the_operating_range(damping):
    """The measurement behind NEWTON_STEPS: from the linearised start the error against a
    200-bisection root (exact_root, itself checked against brentq above) falls quadratically
    and is at rounding level after the chosen steps."""
    errors = full_range.newton_errors(ACTIVE, OFFSET, damping, max_steps=full_range.NEWTON_STEPS)
    assert errors[0] > 1e-2                     # the linearised start is far off somewhere
    assert errors[-1] < 1e-11
    assert np.all(errors[1:] <= errors[:-1] * 1.01 + 1e-14)
    # one step fewer is not enough at De Groote's damping: six are needed
    if damping == 0.01:
        assert errors[-2] > 1e-9


def test_casadi_expression_equals_the_exact_implicit_roots():
    """The unrolled expression against scipy's brentq on the residual written out in this test
    (f_V retyped; a f_L and f_PE from fmu_src.curves, checked in test_curves.py) and against the
    De Groote reference's safeguarded Newton (at the same damping)."""
    a, l_m, f = ca.SX.sym("a"), ca.SX.sym("l"), ca.SX.sym("f")
    beta = 0.1
    fn = ca.Function("v", [a, l_m, f], [full_range.full_range_norm_fiber_velocity(a, l_m, f, beta),
                                        reference.degroote_norm_fiber_velocity(a, l_m, f, beta)])
    rng = np.random.default_rng(7)
    act, length, force = rng.uniform(0, 1, 3000), rng.uniform(0.4, 1.8, 3000), rng.uniform(0, 3, 3000)
    ours, degroote = (np.asarray(o).ravel() for o in fn.map(3000)(act, length, force))
    fl = np.array([float(curves.active_force_length(x)) for x in length])
    fpe = np.array([float(curves.passive_force_length(x)) for x in length])
    exact = np.array([_brentq_root(a_fl, o, beta)
                      for a_fl, o in zip(act * fl, fpe - force, strict=True)])
    scale = np.maximum(1.0, np.abs(exact))
    assert np.max(np.abs(ours - exact) / scale) < 1e-12
    assert np.max(np.abs(ours - degroote) / scale) < 1e-12
    assert np.ptp(exact) > 10.0                 # far beyond the linear part of the curve


def test_finite_at_zero_activation_and_exact_there():
    """a = 0: R is linear, the linearised start is the root, v = (F - f_PE) / beta."""
    for length, force in [(1.0, 0.0), (1.3, 0.12), (0.6, 2.0), (1.7, 0.0)]:
        v = float(full_range.full_range_norm_fiber_velocity(0.0, length, force, 0.1))
        assert np.isfinite(v)
        assert v == pytest.approx((force - float(curves.passive_force_length(length))) / 0.1,
                                  rel=1e-14)


def test_derivatives_are_the_implicit_function_derivatives():
    """AD through the unrolled steps gives dv/dF = 1 / R'(v) and dv/da = -f_L f_V(v) / R'(v)."""
    a, l_m, f = ca.SX.sym("a"), ca.SX.sym("l"), ca.SX.sym("f")
    v = full_range.full_range_norm_fiber_velocity(a, l_m, f, 0.05)
    fn = ca.Function("d", [a, l_m, f], [v, ca.jacobian(v, f), ca.jacobian(v, a)])
    for point in [(0.0, 1.2, 0.3), (0.4, 1.0, 0.9), (0.9, 0.8, 0.1), (1.0, 1.1, 2.5)]:
        value, dv_df, dv_da = (float(x) for x in fn(*point))
        active = point[0] * float(curves.active_force_length(point[1]))
        slope = float(full_range.residual_derivative(value, active, 0.05))
        assert dv_df == pytest.approx(1.0 / slope, rel=1e-9)
        fl_fv = float(curves.active_force_length(point[1])) * float(curves.force_velocity(value))
        assert dv_da == pytest.approx(-fl_fv / slope, rel=1e-9)


def test_dispatch_and_the_linearised_model_near_isometric():
    params = ContractionParameters()
    # near v = 0 the curve is its tangent: the two models agree to second order
    isometric = 0.8 + float(curves.passive_force_length(1.0))
    v_full = float(norm_fiber_velocity("full_range", 0.8, 1.0, isometric + 1e-3, params))
    v_lin = float(norm_fiber_velocity("linearised", 0.8, 1.0, isometric + 1e-3, params))
    assert 0.0 < v_full < 1e-3 and v_full == pytest.approx(v_lin, rel=1e-3)
    # far from it (eccentric overload, 1.6 x the isometric force) they do not
    v_full = float(norm_fiber_velocity("full_range", 1.0, 1.0, 1.6, params))
    v_lin = float(norm_fiber_velocity("linearised", 1.0, 1.0, 1.6, params))
    assert v_full > 1.5 * v_lin > 0.0


def test_plant_with_the_full_range_model_is_de_groote_at_the_same_damping():
    """As a plant contraction model: the hopping leg with full_range (damping 0.1) and with the
    De Groote reference at damping 0.1 are the same equations, solved two ways."""
    d = HoppingParameters()
    full = replace(d, contraction_model="full_range")
    ref = replace(d, contraction_model="degroote",
                  contraction=replace(d.contraction, degroote_damping=d.contraction.damping))
    a, b = hopping.simulate_rk4(full, 1.0), hopping.simulate_rk4(ref, 1.0)
    assert np.max(np.abs(a.tendon_force - b.tendon_force)) < 1e-6
    peaks = hopping.hop_peaks(a.tendon_force, a.excitation)
    assert peaks.size == 2 and peaks.min() > 1000.0


def test_force_form_matches_the_fibre_form():
    """Eq. 2 (tendon-force state) and the fibre-length state give the same force."""
    muscle = leg.HoppingParameters().muscle
    t = np.linspace(0.0, 1.0, 201)
    base = 1.02 * muscle.tendon_slack_length + muscle.optimal_fiber_length * np.cos(
        muscle.pennation_angle)

    def length(s):
        return base + 0.008 * np.sin(2 * np.pi * 1.5 * s)

    def activation(s):
        return 0.5 + 0.5 * np.sin(2 * np.pi * s) ** 3

    fibre = prescribed.simulate_prescribed("full_range", muscle, t, length, activation,
                                           substeps=8)
    force = prescribed.simulate_prescribed("full_range", muscle, t, length, activation,
                                           substeps=8, form="force")
    assert np.ptp(fibre.tendon_force) > 500.0
    assert np.max(np.abs(fibre.tendon_force - force.tendon_force)) < 0.05
