"""Contraction models on prescribed kinematics: convergence, a = 0, isometric steady state,
eq. 2 force vs fibre form, batched evaluation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_src import batch, contraction, leg, muscles, prescribed, reference, regression
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters
from tests.hand_written_model import (
    FORCE_VELOCITY_D,
    HandWrittenLeg,
    active_force_length,
    force_velocity_slope_at_zero,
    passive_force_length,
    tendon_force_length,
)

SOL = muscles.muscle("SOL")
BASE = 1.02 * SOL.tendon_slack_length + SOL.optimal_fiber_length * np.cos(SOL.pennation_angle)


def length(t):
    return BASE + 0.006 * np.sin(2 * np.pi * t)


def activation(t):
    return 0.3 + 0.25 * np.sin(3 * np.pi * t + 0.3)


@pytest.fixture(scope="module")
def params_by_model():
    fitted = ContractionParameters(
        regression_coefficients=regression.default_regression_coefficients())
    return {m: (fitted if m == "regression" else ContractionParameters())
            for m in prescribed.PRESCRIBED_MODELS}


@pytest.mark.parametrize("model", prescribed.PRESCRIBED_MODELS)
def test_rk4_converges_to_tight_solve_ivp(model, params_by_model):
    params = params_by_model[model]
    t = np.linspace(0.0, 1.0, 101)
    exact = prescribed.simulate_prescribed(model, SOL, t, length, activation, params,
                                           method="ivp", rtol=1e-11, atol=1e-12).tendon_force
    errors = []
    for substeps in (2, 4, 8):
        rk4 = prescribed.simulate_prescribed(model, SOL, t, length, activation, params,
                                             substeps=substeps).tendon_force
        errors.append(float(np.max(np.abs(rk4 - exact))))
    assert np.ptp(exact) > 300.0
    assert errors[0] > errors[1] > errors[2]
    assert errors[1] / errors[2] > 6.0  # fourth order is 16; kinks in the splines cost some
    assert errors[2] < 0.05  # [N]


def test_linearised_finite_at_zero_activation_undamped_not():
    t = np.linspace(0.0, 1.0, 1001)
    zero = np.zeros_like(t)
    lin = prescribed.simulate_prescribed("linearised", SOL, t, length(t), zero,
                                         initial_fiber_length=SOL.optimal_fiber_length)
    assert np.all(np.isfinite(lin.tendon_force)) and np.all(np.isfinite(lin.fiber_length))
    assert np.all(lin.tendon_force >= 0.0)
    for a in (0.0, 0.005):
        undamped = prescribed.simulate_prescribed("undamped", SOL, t, length(t), zero + a,
                                                  initial_fiber_length=SOL.optimal_fiber_length)
        assert not np.all(np.isfinite(undamped.tendon_force)), a


# The equilibrium below uses the De Groote et al. 2016 curves written out again in
# tests/hand_written_model.py (not imported from fmu_src.curves), so it is independent of the
# project's code.


def _hand_written_isometric_fiber_length(a: float, l_mt: float) -> float:
    """Fibre length [m] where the tendon force equals F0 (a f_L + f_PE) cos(alpha), with
    l_MT = l_T + l_M cos(alpha) and l_M sin(alpha) = l_opt sin(alpha_opt); brentq root."""
    l_opt, f0 = SOL.optimal_fiber_length, SOL.max_isometric_force
    height = l_opt * np.sin(SOL.pennation_angle)

    def imbalance(l_m: float) -> float:
        cos_a = np.sqrt(l_m ** 2 - height ** 2) / l_m
        l_t = l_mt - l_m * cos_a
        fiber = f0 * (a * active_force_length(l_m / l_opt) + passive_force_length(l_m / l_opt)) * cos_a
        return f0 * tendon_force_length(l_t / SOL.tendon_slack_length) - fiber

    # from a nearly perpendicular fibre (tendon long, pulls harder) to a slack tendon
    longest = np.hypot(height, l_mt - 0.9 * SOL.tendon_slack_length)
    return brentq(imbalance, height * (1.0 + 1e-9), longest, xtol=1e-16,
                  rtol=4 * np.finfo(float).eps, maxiter=500)


def _hand_written_tendon_force(a: float, l_mt: float) -> float:
    """Tendon force [N] at the hand-written static equilibrium."""
    l_m = _hand_written_isometric_fiber_length(a, l_mt)
    height = SOL.optimal_fiber_length * np.sin(SOL.pennation_angle)
    l_t = l_mt - np.sqrt(l_m ** 2 - height ** 2)
    return SOL.max_isometric_force * tendon_force_length(l_t / SOL.tendon_slack_length)


@pytest.mark.parametrize("a", [0.0, 0.4, 1.0])
def test_isometric_fiber_length_is_the_hand_written_equilibrium(a):
    """reference.isometric_fiber_length [m] against an independent root of the equilibrium
    equations written out in this test (1e-13 relative: both roots are to machine precision and
    agree to ~1e-15; the margin is for the conditioning of the residual near the root)."""
    l_mt = BASE + 0.003
    project = reference.isometric_fiber_length("degroote", a, l_mt, SOL, ContractionParameters())
    assert project == pytest.approx(_hand_written_isometric_fiber_length(a, l_mt), rel=1e-13, abs=0.0)


@pytest.mark.parametrize(("a", "shift"), [(0.4, -0.03), (0.4, 0.003), (1.0, -0.01), (1.0, 0.03)])
def test_isometric_fiber_length_is_the_hand_written_equilibrium_over_mtu_lengths(a, shift):
    """The same at MTU lengths from 3 cm shorter to 3 cm longer than l_Ts + l_opt cos(alpha_opt):
    both roots to machine precision, 1e-13 relative and no absolute tolerance (pytest.approx's
    default 1e-12 would be 2e-11 of these lengths; brentq's default xtol of 2e-12 m leaves up to
    1e-11 here)."""
    l_mt = SOL.tendon_slack_length + SOL.optimal_fiber_length * np.cos(SOL.pennation_angle) + shift
    project = reference.isometric_fiber_length("degroote", a, l_mt, SOL, ContractionParameters())
    expected = _hand_written_isometric_fiber_length(a, l_mt)
    assert project == pytest.approx(expected, rel=1e-13, abs=0.0)


@pytest.mark.parametrize("a", [0.0, 0.4, 1.0])
def test_linearised_isometric_steady_state_is_the_equilibrium(a):
    """Both models settle, from a fibre 10 % too long, on the tendon force of the static
    equilibrium solved independently in this test (1e-12 relative: after 1.5 s both are within
    ~6e-14 of it, the rounding of the settled state; the test used to allow 1e-7)."""
    params = ContractionParameters()
    l_mt = BASE + 0.003
    t = np.linspace(0.0, 1.5, 1501)
    start = 1.1 * _hand_written_isometric_fiber_length(a, l_mt)
    results = {m: prescribed.simulate_prescribed(m, SOL, t, np.full_like(t, l_mt), np.full_like(t, a),
                                                 params, initial_fiber_length=start)
               for m in ("linearised", "degroote")}
    expected = _hand_written_tendon_force(a, l_mt)
    for model, result in results.items():
        assert abs(result.tendon_force[0] - expected) > 10.0  # it starts away from equilibrium
        assert result.tendon_force[-1] == pytest.approx(expected, rel=1e-12), model


def test_eq2_force_state_matches_fibre_state():
    t = np.linspace(0.0, 1.0, 1001)

    def velocity(s):
        return 0.006 * 2 * np.pi * np.cos(2 * np.pi * s)

    fibre = prescribed.simulate_prescribed("linearised", SOL, t, length, activation, substeps=4)
    force = prescribed.simulate_prescribed("linearised", SOL, t, length, activation, substeps=4,
                                           form="force", mtu_velocity=velocity)
    assert np.ptp(fibre.tendon_force) > 500.0
    assert np.max(np.abs(fibre.tendon_force - force.tendon_force)) < 1e-4


def test_batched_evaluation_matches_frames():
    params = HoppingParameters()
    rng = np.random.default_rng(0)
    n = 200
    states = np.column_stack([rng.uniform(100, 3000, n), 0.35 + rng.uniform(-5e-3, 5e-3, n),
                              rng.uniform(-0.3, 0.3, n), rng.uniform(0, 1, n)])
    u, e = rng.uniform(0, 1000, n), rng.uniform(0, 1, n)
    frame = batch.frame_function(params)
    expected = np.array([np.asarray(frame(states[i], u[i], e[i])).ravel() for i in range(n)])
    for compiled in (False, True):
        out = batch.evaluate_batched(states, u, e, params, compiled=compiled)
        assert out.shape == (n, 4)
        assert np.allclose(out, expected, rtol=1e-12, atol=1e-9)
    # a frame is the force-state leg model
    xdot = leg.force_state_derivative(states[0], u[0], e[0], params)
    assert float(xdot[2]) == pytest.approx(expected[0, 2], rel=1e-12)


# The closed-form models' fibre velocities against their defining equations, evaluated here
# with the hand-written curves (written to kill the mutants that survived: docs/testing.md).

_STATES = [(0.3, 0.9, 0.5), (0.7, 1.1, 0.9), (1.0, 0.95, 0.2)]   # (a, l~M, F~)


@pytest.mark.parametrize(("a", "norm_length", "norm_force"), _STATES)
def test_linearised_velocity_solves_its_damped_equilibrium(a, norm_length, norm_force):
    """F~ = a f_L (1 + s v~) + f_PE + beta v~ at the returned v~ (s: De Groote's slope at 0)."""
    c = ContractionParameters()
    v = float(contraction.linearised_norm_fiber_velocity(a, norm_length, norm_force, c))
    active = a * active_force_length(norm_length)
    balance = (active * (1.0 + force_velocity_slope_at_zero() * v)
               + passive_force_length(norm_length) + c.damping * v)
    assert balance == pytest.approx(norm_force, rel=1e-12)
    assert abs(v) > 1e-3


@pytest.mark.parametrize(("a", "norm_length", "norm_force"), _STATES)
def test_undamped_velocity_solves_its_logistic_equilibrium(a, norm_length, norm_force):
    """F~ = a f_L (c1 + c2 / (c3 + exp(c4 v~))) + f_PE at the returned v~, and the logistic
    curve is De Groote's to 3.5 % of its range on [-1, 1] (measured 2.9 %: a four-constant fit)."""
    c1, c2, c3, c4 = contraction.logistic_force_velocity_constants()
    v = float(contraction.undamped_norm_fiber_velocity(a, norm_length, norm_force))
    active = a * active_force_length(norm_length)
    logistic = c1 + c2 / (c3 + np.exp(c4 * v))
    assert active * logistic + passive_force_length(norm_length) == pytest.approx(norm_force,
                                                                                 rel=1e-10)
    grid = np.linspace(-1.0, 1.0, 41)
    d1, d2, d3, d4 = FORCE_VELOCITY_D
    de_groote = d1 * np.arcsinh(d2 * grid + d3) + d4
    assert np.max(np.abs(c1 + c2 / (c3 + np.exp(c4 * grid)) - de_groote)) < 0.035 * np.ptp(de_groote)


def test_logistic_inverse_undoes_the_logistic_curve():
    constants = contraction.logistic_force_velocity_constants()
    for v in (-0.8, -0.2, 0.0, 0.3, 0.9):
        f = float(contraction.logistic_force_velocity(v, constants))
        assert float(contraction.logistic_force_velocity_inverse(f, constants)) == pytest.approx(
            v, abs=1e-12)


def test_regression_velocity_is_eq_4():
    """p1 + p2 a f_L + p3 exp(p4 F_CE + p5) + p6 exp(p7 F_CE + p8), F_CE = F~ - f_PE, for
    coefficients that weigh every term differently."""
    p = (0.05, -0.3, 0.02, 1.5, -0.4, -0.01, -2.0, 0.3)
    for a, norm_length, norm_force in _STATES:
        active = a * active_force_length(norm_length)
        contractile = norm_force - passive_force_length(norm_length)
        expected = (p[0] + p[1] * active + p[2] * np.exp(p[3] * contractile + p[4])
                    + p[5] * np.exp(p[6] * contractile + p[7]))
        ours = float(contraction.regression_norm_fiber_velocity(a, norm_length, norm_force, p))
        assert ours == pytest.approx(expected, rel=1e-13, abs=0.0)
        by_name = contraction.norm_fiber_velocity(
            "regression", a, norm_length, norm_force, ContractionParameters(regression_coefficients=p))
        assert float(by_name) == pytest.approx(expected, rel=1e-13, abs=0.0)


def test_model_dispatch_and_its_refusals():
    c = ContractionParameters()
    a, norm_length, norm_force = _STATES[1]
    assert float(contraction.norm_fiber_velocity("linearised", a, norm_length, norm_force, c)) == \
        float(contraction.linearised_norm_fiber_velocity(a, norm_length, norm_force, c))
    assert float(contraction.norm_fiber_velocity("undamped", a, norm_length, norm_force, c)) == \
        float(contraction.undamped_norm_fiber_velocity(a, norm_length, norm_force))
    with pytest.raises(ValueError, match="regression_coefficients"):
        contraction.norm_fiber_velocity("regression", a, norm_length, norm_force, c)
    with pytest.raises(ValueError, match="contraction_model"):
        contraction.norm_fiber_velocity("moon", a, norm_length, norm_force, c)
    with pytest.raises(ValueError, match="exactly 8"):
        ContractionParameters(regression_coefficients=(1.0, 2.0))
    with pytest.raises(ValueError, match="finite"):
        ContractionParameters(regression_coefficients=(1.0,) * 7 + (float("nan"),))


@pytest.mark.parametrize("model", ["linearised", "full_range"])
def test_fibre_velocity_and_eq_2_in_si_units(model):
    """fiber_velocity [m/s] is v~ v_max l_opt at the fibre state's own normalised force, and
    eq. 2's dF_T/dt at the same state is k_T (dL_MT/dt - v_M / cos(alpha)) (k_T by central
    differences of the hand-written tendon)."""
    params = HoppingParameters()
    muscle, c = params.muscle, params.contraction
    hand = HandWrittenLeg(params)
    l_m, l_mt = hand.standing_state()[:2] + np.array([0.004, 0.010])
    a, v_mt = 0.4, -0.3
    height = muscle.optimal_fiber_length * np.sin(muscle.pennation_angle)
    cos_a = np.sqrt(l_m ** 2 - height ** 2) / l_m
    force = hand.tendon_force(l_m, l_mt)
    v_norm = float(contraction.norm_fiber_velocity(model, a, l_m / muscle.optimal_fiber_length,
                                                   force / (muscle.max_isometric_force * cos_a), c))
    v_m = v_norm * muscle.max_contraction_velocity * muscle.optimal_fiber_length
    assert float(contraction.fiber_velocity(model, a, l_m, l_mt, muscle, c)) == pytest.approx(
        v_m, rel=1e-12)
    if model == "linearised":
        assert v_m == pytest.approx(hand.derivative(np.array([l_m, l_mt, v_mt, a]), 0.0)[0],
                                    rel=1e-12)
    step = 1e-8
    k_t = (hand.tendon_force(l_m, l_mt + step) - hand.tendon_force(l_m, l_mt - step)) / (2 * step)
    rate = float(contraction.tendon_force_rate(model, a, force, l_mt, v_mt, muscle, c))
    assert rate == pytest.approx(k_t * (v_mt - v_m / cos_a), rel=1e-6)


def test_eq_2_carries_the_tendon_parameters():
    """At a tendon strain and softplus sharpness that are not the defaults, near slack (where
    the softplus matters), eq. 2's dF_T/dt equals the chain rule of F_T(l_M, L_MT) along the
    fibre state's motion at the same parameters."""
    from fmu_src import geometry

    muscle = HoppingParameters().muscle
    c = ContractionParameters(tendon_strain_at_one_norm_force=0.06, tendon_sharpness=20.0)
    l_m = 1.05 * muscle.optimal_fiber_length
    along = float(geometry.fiber_length_along_tendon(l_m, muscle))
    l_mt = muscle.tendon_slack_length * 1.002 + along           # 0.2 % strain
    a, v_mt = 0.3, 0.2

    def force(fiber: float, mtu: float) -> float:
        return float(geometry.tendon_force(geometry.tendon_length(mtu, fiber, muscle), muscle,
                                           c.tendon_strain_at_one_norm_force, c.tendon_sharpness))

    f_t = force(l_m, l_mt)
    v_m = float(contraction.fiber_velocity("linearised", a, l_m, l_mt, muscle, c))
    step = 1e-9
    chain = (force(l_m + step * v_m, l_mt + step * v_mt)
             - force(l_m - step * v_m, l_mt - step * v_mt)) / (2 * step)
    rate = float(contraction.tendon_force_rate("linearised", a, f_t, l_mt, v_mt, muscle, c))
    assert 0.0 < f_t < 0.05 * muscle.max_isometric_force
    assert rate == pytest.approx(chain, rel=1e-5)
