"""Contraction models on prescribed kinematics: convergence, a = 0, isometric steady state,
eq. 2 force vs fibre form, batched evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from fmu_src import batch, geometry, leg, muscles, prescribed, reference, regression
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters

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


@pytest.mark.parametrize("a", [0.0, 0.4, 1.0])
def test_linearised_isometric_steady_state_is_the_equilibrium(a):
    params = ContractionParameters()
    l_mt = BASE + 0.003
    t = np.linspace(0.0, 1.5, 1501)
    start = 1.1 * reference.isometric_fiber_length("degroote", a, l_mt, SOL, params)
    results = {m: prescribed.simulate_prescribed(m, SOL, t, np.full_like(t, l_mt), np.full_like(t, a),
                                                 params, initial_fiber_length=start)
               for m in ("linearised", "degroote")}
    # static equilibrium solved independently: tendon force = F0 (a f_L + f_PE) cos(alpha)
    l_m = reference.isometric_fiber_length("degroote", a, l_mt, SOL, params)
    expected = float(geometry.tendon_force(geometry.tendon_length(l_mt, l_m, SOL), SOL))
    for model, result in results.items():
        assert abs(result.tendon_force[0] - expected) > 10.0  # it starts away from equilibrium
        assert result.tendon_force[-1] == pytest.approx(expected, rel=1e-7), model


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
