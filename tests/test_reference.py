"""Reference models: exact implicit solves, plant interface, force-state form, regression fit."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_src import curves, leg, muscles, prescribed, reference, regression
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters
from tests.hand_written_model import (
    FORCE_VELOCITY_D,
    TENDON_C1,
    TENDON_C2,
    TENDON_C3,
    active_force_length,
    passive_force_length,
)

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


# --------------------------------------------------------------------------------------------
# Tests written for mutants of fmu_src/reference.py that survived (docs/testing.md)
# --------------------------------------------------------------------------------------------

def testsafeguarded_newton_ends_with_one_plain_newton_step():
    """With no safeguarded iterations the solve is the one final Newton step t - R(t)/R'(t)
    (the step that makes the derivatives the IFT ones): 1.5 - (1.5^3 - 2) / (3 * 1.5^2)."""
    t = reference.safeguarded_newton(lambda t: t ** 3 - 2.0, lambda t: 3.0 * t ** 2,
                                      1.0, 2.0, 1.5, 0)
    assert float(t) == pytest.approx(1.5 - 1.375 / 6.75, rel=1e-15, abs=0.0)


@pytest.mark.parametrize(("low", "high", "start", "expected"), [
    (-10.0, 1.0, -3.0, np.pi / 2 - 1.0),    # Newton from -3 lands at +9.5, above the bracket
    (-1.0, 10.0, 3.0, 1.0 - np.pi / 2)])    # and from +3 at -9.5, below it
def testsafeguarded_newton_bisects_a_step_that_leaves_the_bracket(low, high, start, expected):
    """R = atan(t): plain Newton diverges from |t| > 1.39. One safeguarded iteration from the
    start replaces the step by the bracket's midpoint (-1 or +1, the start having become one
    end), and the final Newton step from +-1 lands at +-(pi/2 - 1); enough iterations converge
    to the root 0 where Newton alone would not."""
    residual, derivative = ca.atan, (lambda t: 1.0 / (1.0 + t * t))
    one = reference.safeguarded_newton(residual, derivative, low, high, start, 1)
    assert float(one) == pytest.approx(expected, rel=1e-15, abs=0.0)
    assert abs(float(reference.safeguarded_newton(residual, derivative, low, high, start, 30))) \
        < 1e-15


#: CEINMS's f_v knots on [-1, 1] (the breaks of its piecewise cubic; f_v is held beyond them)
_FV_BREAKS = (-1.0, -0.6, -0.3, -0.1, 0.0, 0.1, 0.3, 0.6, 0.8, 1.0)
#: a prescribed velocity inside every interval and beyond the held ends, and 1e-6 inside each
#: end of every interval (a start away from such a root needs more than a few bisections)
_SEGMENT_VELOCITIES = (-1.2, -0.8, -0.45, -0.2, -0.05, 0.05, 0.2, 0.45, 0.7, 0.85, 0.95, 2.5,
                       *(b + s for b in _FV_BREAKS for s in (-1e-6, 1e-6)))


@pytest.mark.parametrize("damping", [0.01, 0.1, 1.0])
def test_ceinms_velocity_recovers_a_prescribed_velocity_in_every_segment(damping):
    """The force that the numpy residual above (clamped f_a, f_v held beyond +-1, linear damper)
    gives at a prescribed velocity v* is solved back to v* (1e-12): the root is found on the
    right interval of the piecewise cubic, in the last one (0.8 to 1) too, and within 1e-6 of an
    interval's end. Random forces hit these rarely: f_v rises only 1.75 to 1.78 on the last
    interval, and within 1e-6 of a knot is a sliver (the worst of the cases here is 4e-14)."""
    a_s, l_s, f_s = ca.SX.sym("a"), ca.SX.sym("l"), ca.SX.sym("f")
    fn = ca.Function("v", [a_s, l_s, f_s],
                     [reference.ceinms_norm_fiber_velocity(a_s, l_s, f_s, damping)])
    cases = [(a, length, v_star, _ceinms_residual(v_star, a, length, 0.0, damping))
             for a in (0.05, 0.3, 1.0) for length in (0.6, 1.0, 1.4, 1.8)
             for v_star in _SEGMENT_VELOCITIES]
    cases = [case for case in cases if case[3] >= 0.0]  # a tendon cannot push
    assert {case[2] for case in cases} == set(_SEGMENT_VELOCITIES)  # every segment is solved
    for a, length, v_star, force in cases:
        v = float(fn(a, length, force))
        assert abs(v - v_star) <= 1e-12 * max(1.0, abs(v_star)), (a, length, v_star)


def _hand_written_degroote_force(v, a, length, damping):
    """F_T / (F0 cos(alpha)) [1] that De Groote's damped fibre carries at a normalised velocity v:
    a f_L f_V(v) + f_PE + beta v, with the curves of tests/hand_written_model.py; and dF/dv."""
    d1, d2, d3, d4 = FORCE_VELOCITY_D
    z = d2 * v + d3
    active = a * active_force_length(length)
    # asinh(z) = ln(z + sqrt(z^2 + 1)) without the log form's cancellation for z << 0
    force = active * (d1 * np.arcsinh(z) + d4) + passive_force_length(length)
    return force + damping * v, active * d1 * d2 / np.sqrt(z * z + 1.0) + damping


@pytest.mark.parametrize("damping", [1e-4, 0.01, 0.1, 1.0])
def test_degroote_velocity_recovers_a_prescribed_velocity(damping):
    """The force of the hand-written De Groote fibre at a prescribed velocity v* (1e-8 to 100 in
    both directions, and 0) is solved back to v*, within 1e-14 (1 + F) / R_v (45 eps of F over
    the residual's slope; the solve stays within about 1 eps of F over it), also where the
    linearised start is the root to rounding (|v*| tiny, beta small): the bracket is
    [0, -R(0) / beta] whatever side of 1 it lies on."""
    a_s, l_s, f_s = ca.SX.sym("a"), ca.SX.sym("l"), ca.SX.sym("f")
    fn = ca.Function("v", [a_s, l_s, f_s],
                     [reference.degroote_norm_fiber_velocity(a_s, l_s, f_s, damping)])
    speeds = np.logspace(-8.0, 2.0, 11)
    checked = 0
    for a in (1e-6, 0.05, 0.3, 0.6, 1.0):
        for length in (0.6, 1.0, 1.5, 1.8):
            for v_star in (*(-speeds), 0.0, *speeds):
                force, slope = _hand_written_degroote_force(v_star, a, length, damping)
                if force < 0.0:  # a tendon cannot push
                    continue
                v = float(fn(a, length, force))
                assert abs(v - v_star) <= 1e-14 * (1.0 + force) / slope, (a, length, v_star)
                checked += 1
    assert checked > 300


def test_degroote_tendon_force_takes_the_tendon_parameters():
    """reference.tendon_force of De Groote's model with a non-default tendon (strain 0.06 at F0,
    softplus sharpness 5) is the hand-written softplus of c1 exp(kT (l~T - c2)) - c3, near slack
    where the sharpness matters (strain 0.5 %: 0.155 F0; the default sharpness 50 gives 0.036 F0,
    the default strain 0.049 gives 0.160 F0)."""
    strain_at_one, sharpness = 0.06, 5.0
    params = ContractionParameters(tendon_strain_at_one_norm_force=strain_at_one,
                                   tendon_sharpness=sharpness)
    height = SOL.optimal_fiber_length * np.sin(SOL.pennation_angle)
    l_m = SOL.optimal_fiber_length
    l_mt = 1.005 * SOL.tendon_slack_length + np.sqrt(l_m ** 2 - height ** 2)
    k_t = np.log((1.0 + TENDON_C3) / TENDON_C1) / (1.0 + strain_at_one - TENDON_C2)
    raw = sharpness * (TENDON_C1 * np.exp(k_t * (1.005 - TENDON_C2)) - TENDON_C3)
    expected = SOL.max_isometric_force * np.logaddexp(0.0, raw) / sharpness
    assert float(reference.tendon_force("degroote", l_m, l_mt, SOL, params)) == \
        pytest.approx(expected, rel=1e-13, abs=0.0)


@pytest.mark.parametrize("params", [
    ContractionParameters(), ContractionParameters(damping=0.05, ceinms_optimal_length_shift=0.3)])
def test_ceinms_fiber_velocity_takes_the_damping_and_optimal_length_shift(params):
    """reference.fiber_velocity of CEINMS [m/s] is v_max l_opt times the brentq root of the numpy
    residual above, at the damping and the activation-dependent optimal-length shift of
    ``params``, with the tendon force from the CEINMS strain curve and the constant-thickness
    geometry written out here (1e-12 relative)."""
    a, l_m = 0.3, 1.1 * SOL.optimal_fiber_length
    height = SOL.optimal_fiber_length * np.sin(SOL.pennation_angle)
    along = np.sqrt(l_m ** 2 - height ** 2)
    l_mt = 1.02 * SOL.tendon_slack_length + along
    norm_force = (SOL.max_isometric_force * float(curves.ceinms_one_sided_tendon_force_strain(0.02))
                  / (SOL.max_isometric_force * along / l_m))
    exact = brentq(_ceinms_residual, -1e3, 1e3, xtol=1e-15, rtol=1e-15, maxiter=2000,
                   args=(a, l_m / SOL.optimal_fiber_length, norm_force, params.damping,
                         params.ceinms_optimal_length_shift))
    assert abs(exact) > 0.4  # away from rest, where neither the damping nor the shift would act
    ours = float(reference.fiber_velocity("ceinms", a, l_m, l_mt, SOL, params))
    assert ours == pytest.approx(exact * SOL.max_contraction_velocity * SOL.optimal_fiber_length,
                                 rel=1e-12, abs=0.0)


def test_a_slack_mtu_at_zero_activation_rests_at_the_longest_fibre_searched():
    """De Groote at a = 0 with the MTU 0.4 % longer than the tendon's slack length: the softplus
    tendon still pulls a little 2 % below slack, more than the passive fibre there, so the fibre
    lengthens over the whole search and isometric_fiber_length returns its longest fibre, the
    one whose tendon is 2 % below slack (constant thickness: hypot(height, l_MT - 0.98 l_Ts))."""
    params = ContractionParameters()
    l_mt = 1.004 * SOL.tendon_slack_length
    height = SOL.optimal_fiber_length * np.sin(SOL.pennation_angle)
    longest = np.hypot(height, l_mt - 0.98 * SOL.tendon_slack_length)
    l_m = reference.isometric_fiber_length("degroote", 0.0, l_mt, SOL, params)
    assert l_m == pytest.approx(longest, rel=1e-15, abs=0.0)
    assert float(reference.fiber_velocity("degroote", 0.0, l_m, l_mt, SOL, params)) > 0.0
