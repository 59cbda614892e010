"""Reference models: exact implicit solves, plant interface, force-state form, regression fit."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_src import curves, leg, muscles, prescribed, reference, regression
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters

SOL = muscles.muscle("SOL")


def _ceinms_residual(v, a, length, force, damping, shift=0.15):
    # independent numpy evaluation of the CEINMS equilibrium (clamped f_a, clipped f_v argument)
    fa = max(float(curves.spline_numpy(curves.ceinms_spline("active_force_length"),
                                       length / (shift * (1 - a) + 1))), 0.0)
    fv = float(curves.spline_numpy(curves.ceinms_spline("force_velocity"), np.clip(v, -1, 1)))
    fp = float(curves.spline_numpy(curves.ceinms_spline("passive_force_length"), length))
    return a * fa * fv + fp + damping * v - force


def _degroote_residual(v, a, length, force, damping):
    return float(reference.degroote_residual(v, a, length, force, damping))


def _samples(n=150, seed=3):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, 1.0, n)
    a[:20] = 0.0                      # zero activation
    length = rng.uniform(0.4, 1.8, n)
    force = rng.uniform(0.0, 5.0, n)  # up to five times F0: fast lengthening
    force[20:35] = 0.0                # slack tendon: fast shortening
    return a, length, force


@pytest.mark.parametrize(("model", "residual", "damping"), [
    ("ceinms", _ceinms_residual, 0.1), ("ceinms", _ceinms_residual, 0.01),
    ("degroote", _degroote_residual, 0.01), ("degroote", _degroote_residual, 0.1)])
def test_implicit_velocity_is_exact(model, residual, damping):
    a_s, l_s, f_s = ca.SX.sym("a"), ca.SX.sym("l"), ca.SX.sym("f")
    solve = (reference.ceinms_norm_fiber_velocity if model == "ceinms"
             else reference.degroote_norm_fiber_velocity)
    fn = ca.Function("v", [a_s, l_s, f_s], [solve(a_s, l_s, f_s, damping)])
    a, length, force = _samples()
    v = np.asarray(fn.map(a.size)(a[None, :], length[None, :], force[None, :])).ravel()
    assert np.all(np.isfinite(v))
    for i in range(a.size):
        exact = brentq(residual, -1e4, 1e4, args=(a[i], length[i], force[i], damping),
                       xtol=1e-15, rtol=1e-15, maxiter=2000)
        assert abs(v[i] - exact) <= 1e-12 * max(1.0, abs(exact))
    assert v.max() > 10.0 and v.min() < -1.0  # the samples include the extreme regimes


def test_implicit_velocity_derivative_is_the_implicit_function_theorem():
    a_s, l_s, f_s = ca.SX.sym("a"), ca.SX.sym("l"), ca.SX.sym("f")
    beta = 0.01
    v = reference.degroote_norm_fiber_velocity(a_s, l_s, f_s, beta)
    dv_df = ca.Function("dv", [a_s, l_s, f_s], [ca.jacobian(v, f_s), v])
    vv = ca.SX.sym("v")
    r_v = ca.Function("rv", [vv, a_s, l_s, f_s],
                      [ca.jacobian(reference.degroote_residual(vv, a_s, l_s, f_s, beta), vv)])
    for a, length, force in [(0.0, 1.0, 0.3), (0.5, 1.1, 0.2), (0.9, 0.8, 1.5)]:
        slope, velocity = (float(x) for x in dv_df(a, length, force))
        assert slope == pytest.approx(1.0 / float(r_v(velocity, a, length, force)), rel=1e-10)


@pytest.mark.parametrize("model", reference.REFERENCE_MODELS)
def test_plant_interface_rk4_step(model):
    params = HoppingParameters(contraction_model=model)
    assert params.needs_mx
    step = leg.rk4_step_function(params, 1e-3, 10)
    x = leg.standing_state(params)
    for _ in range(50):
        x = np.asarray(step(x, 0.0, 1.0)).ravel()
    assert np.all(np.isfinite(x))
    assert x[3] > 0.5  # activated
    # the MX velocity equals the SX solve, and is zero at the model's static equilibrium
    l_mt = 0.97 * SOL.tendon_slack_length + SOL.optimal_fiber_length
    l_m = reference.isometric_fiber_length(model, 0.3, l_mt, SOL, ContractionParameters())
    mx = [ca.MX.sym(n) for n in "alL"]
    fn = ca.Function("f", mx, [reference.fiber_velocity(model, *mx, SOL, ContractionParameters())])
    assert abs(float(fn(0.3, l_m, l_mt))) < 1e-9
    assert float(fn(0.3, 0.98 * l_m, l_mt)) > 0.0  # shorter fibre, stretched tendon: lengthens


def test_degroote_force_state_matches_fibre_state():
    t = np.linspace(0.0, 1.0, 1001)
    base = 1.02 * SOL.tendon_slack_length + SOL.optimal_fiber_length * np.cos(SOL.pennation_angle)

    def length(s):
        return base + 0.006 * np.sin(2 * np.pi * s)

    def velocity(s):
        return 0.006 * 2 * np.pi * np.cos(2 * np.pi * s)

    def activation(s):
        return 0.3 + 0.25 * np.sin(3 * np.pi * s + 0.3)

    fibre = prescribed.simulate_prescribed("degroote", SOL, t, length, activation, substeps=4)
    force = prescribed.simulate_prescribed("degroote", SOL, t, length, activation, substeps=4,
                                           form="force", mtu_velocity=velocity)
    assert np.ptp(fibre.tendon_force) > 500.0
    assert np.max(np.abs(fibre.tendon_force - force.tendon_force)) < 1e-4
    assert np.max(np.abs(fibre.fiber_length - force.fiber_length)) < 1e-9
    # normalised-state rate is the force rate over F0
    args = (0.4, 1000.0, base, 0.05, SOL, ContractionParameters())
    assert (float(reference.degroote_norm_tendon_force_rate(0.4, 1000.0 / SOL.max_isometric_force,
                                                            *args[2:]))
            == pytest.approx(float(reference.degroote_tendon_force_rate(*args))
                             / SOL.max_isometric_force, rel=1e-12))


def test_ceinms_tendon_is_zero_below_slack():
    l_m = SOL.optimal_fiber_length
    along = float(np.sqrt(l_m ** 2 - SOL.fiber_width ** 2))
    slack = SOL.tendon_slack_length + along
    assert float(reference.ceinms_tendon_force(l_m, slack - 1e-4, SOL)) == 0.0
    assert float(reference.ceinms_tendon_force(l_m, slack + 0.033 * SOL.tendon_slack_length, SOL)) \
        == pytest.approx(1.03 * SOL.max_isometric_force, rel=0.01)


@pytest.fixture(scope="module")
def default_fit():
    return regression.default_regression_fit()


def test_default_regression_fit(default_fit):
    fit = default_fit
    assert len(fit.coefficients) == 8
    assert fit.coefficients[4] == 0.0 and fit.coefficients[7] == 0.0  # redundant, held
    assert fit.nrmse < 0.01 and fit.nrmse < fit.start_nrmse
    assert regression.default_regression_coefficients() == fit.coefficients
    # the fit's internal simulation equals the public simulator: recompute eq. 5
    task = regression.dynamometer_task()
    target = regression.reference_tendon_force(task)
    sim = prescribed.simulate_prescribed(
        "regression", task.muscle, task.time, task.mtu_length, task.activation,
        ContractionParameters(regression_coefficients=fit.coefficients), substeps=4)
    cost = float(np.sum((sim.tendon_force - target) ** 2))
    assert cost == pytest.approx(fit.cost, rel=1e-6)
    # and it is a minimum: perturbing a fitted coefficient raises the cost
    worse = list(fit.coefficients)
    worse[1] *= 1.05
    sim = prescribed.simulate_prescribed(
        "regression", task.muscle, task.time, task.mtu_length, task.activation,
        ContractionParameters(regression_coefficients=tuple(worse)), substeps=4)
    assert float(np.sum((sim.tendon_force - target) ** 2)) > 1.05 * fit.cost


def test_regression_fit_recovers_known_coefficients(default_fit):
    # a target made by the regression model itself is fitted back to its coefficients
    task = regression.dynamometer_task(duration=2.0, sample_step=1e-2)
    truth = default_fit.coefficients
    target = prescribed.simulate_prescribed(
        "regression", task.muscle, task.time, task.mtu_length, task.activation,
        ContractionParameters(regression_coefficients=truth), substeps=4).tendon_force
    start = tuple(p * 1.1 if i not in (4, 7) else p for i, p in enumerate(truth))
    fit = regression.fit_regression_coefficients(task, target, start=start)
    assert fit.nrmse < 1e-6
    assert np.allclose(fit.coefficients, truth, rtol=1e-4, atol=1e-8)


def test_a_fixed_step_solution_that_leaves_the_physical_range_is_refused():
    """De Groote's damping 0.01 near zero activation needs short RK4 steps: with 1 sub-step per
    10 ms sample the solution blows up, and the simulator says so instead of returning it."""
    from fmu_src.muscles import muscle
    from fmu_src.prescribed import simulate_prescribed

    time = np.arange(0.0, 2.0, 0.01)
    mtu_length = 0.30 + 0.01 * np.sin(2 * np.pi * 0.6 * time)
    activation = np.where(time < 1.0, 0.3, 0.005)
    with pytest.raises(RuntimeError, match="left the physical range"):
        simulate_prescribed("degroote", muscle("SOL"), time, mtu_length, activation, substeps=1)
    fine = simulate_prescribed("degroote", muscle("SOL"), time, mtu_length, activation, substeps=64)
    assert np.all(np.isfinite(fine.tendon_force))
