"""Contraction models on prescribed kinematics: convergence, a = 0, isometric steady state,
eq. 2 force vs fibre form, batched evaluation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_src import batch, leg, muscles, prescribed, reference, regression
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters
from tests.hand_written_model import active_force_length, passive_force_length, tendon_force_length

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
    assert project == pytest.approx(_hand_written_isometric_fiber_length(a, l_mt), rel=1e-13)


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
