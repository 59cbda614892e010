"""Curves: De Groote vs OpenSim 4.6, CEINMS FMM splines, the tendon-stiffness polynomial."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from fmu_src import curves, tendon_polynomial
from tests.hand_written_model import FORCE_VELOCITY_D, active_force_length, tendon_force_length

N_POINTS = 61

# OpenSim 4.6 bundles its own libcasadi 3.7, which clashes with casadi 3.8 in one process, so the
# oracle runs in a subprocess that imports only opensim.
_OPENSIM_SCRIPT = r"""
import json, sys
import opensim
m = opensim.DeGrooteFregly2016Muscle()
x = json.load(sys.stdin)
out = {
    "active_fl": [m.calcActiveForceLengthMultiplier(v) for v in x["length"]],
    "passive_fl": [m.calcPassiveForceMultiplier(v) for v in x["length"]],
    "fv": [m.calcForceVelocityMultiplier(v) for v in x["velocity"]],
    "fv_inverse": [m.calcForceVelocityInverseCurve(v) for v in x["fv"]],
    "tendon_fl": [m.calcTendonForceMultiplier(v) for v in x["tendon_length"]],
    "tendon_fl_inverse": [m.calcTendonForceLengthInverseCurve(v) for v in x["tendon_force"]],
    "version": opensim.__version__,
}
json.dump(out, sys.stdout)
"""

INPUTS = {
    "length": np.linspace(0.25, 1.9, N_POINTS),
    "velocity": np.linspace(-1.0, 1.0, N_POINTS),
    "fv": np.linspace(0.0, 1.79, N_POINTS),
    "tendon_length": np.linspace(0.98, 1.07, N_POINTS),
    "tendon_force": np.linspace(0.0, 2.0, N_POINTS),
}


@pytest.fixture(scope="module")
def opensim_values() -> dict:
    if importlib.util.find_spec("opensim") is None:
        pytest.skip("opensim is not installed (pip install .[test])")
    run = subprocess.run([sys.executable, "-c", _OPENSIM_SCRIPT], check=True, capture_output=True,
                         text=True, input=json.dumps({k: v.tolist() for k, v in INPUTS.items()}),
                         timeout=120)
    return json.loads(run.stdout)


def _ours(curve, x: np.ndarray) -> np.ndarray:
    s = ca.SX.sym("s")
    return np.asarray(ca.Function("c", [s], [curve(s)]).map(x.size)(x[None, :])).ravel()


@pytest.mark.parametrize(("key", "inputs", "curve"), [
    ("active_fl", "length", curves.active_force_length),
    ("passive_fl", "length", curves.passive_force_length),
    ("fv", "velocity", curves.force_velocity),
    ("fv_inverse", "fv", curves.force_velocity_inverse),
    ("tendon_fl", "tendon_length", curves.tendon_force_length),
    ("tendon_fl_inverse", "tendon_force", curves.tendon_force_length_inverse),
])
def test_degroote_curves_equal_opensim(opensim_values, key, inputs, curve):
    assert opensim_values["version"].startswith("4.6")
    expected = np.asarray(opensim_values[key])
    ours = _ours(curve, INPUTS[inputs])
    assert expected.size >= 50
    assert np.max(np.abs(ours - expected)) < 1e-9
    assert np.ptp(expected) > 0.05  # a real range of the curve, not a constant


CEINMS_CURVES = {
    "active_force_length": (curves.CEINMS_ACTIVE_FL_POINTS, curves.ceinms_active_force_length),
    "passive_force_length": (curves.CEINMS_PASSIVE_FL_POINTS, curves.ceinms_passive_force_length),
    "force_velocity": (curves.CEINMS_FV_POINTS, curves.ceinms_force_velocity),
    "tendon_force_strain": (curves.CEINMS_TENDON_FORCE_STRAIN_POINTS,
                            curves.ceinms_tendon_force_strain),
}


@pytest.mark.parametrize("name", list(CEINMS_CURVES))
def test_ceinms_splines_pass_through_their_points_on_sx(name):
    (x, y), curve = CEINMS_CURVES[name]
    values = _ours(curve, np.asarray(x, dtype=float))
    assert np.max(np.abs(values - np.asarray(y))) < 1e-12


@pytest.mark.parametrize("name", list(CEINMS_CURVES))
def test_ceinms_splines_are_fmm_c2_cubics(name):
    co = curves.ceinms_spline(name)
    x, y = np.asarray(co.x), np.asarray(co.y)

    def divided3(xs, ys):
        d1 = np.diff(ys) / np.diff(xs)
        d2 = np.diff(d1) / (xs[2:] - xs[:-2])
        return (d2[1] - d2[0]) / (xs[3] - xs[0])

    # FMM end conditions: s''' at each end equals 6 x the third divided difference of 4 points
    assert 6.0 * co.d[0] == pytest.approx(6.0 * divided3(x[:4], y[:4]), rel=1e-9, abs=1e-9)
    assert 6.0 * co.d[-2] == pytest.approx(6.0 * divided3(x[-4:], y[-4:]), rel=1e-9, abs=1e-9)
    # C2 at every interior knot: value, slope and curvature of the left cubic match the right
    for k in range(1, len(x) - 1):
        for derivative in (0, 1, 2):
            left = curves.spline_segment_polynomial(co, k - 1, x[k], derivative)
            right = curves.spline_segment_polynomial(co, k, x[k], derivative)
            scale = max(1.0, abs(right))
            assert abs(left - right) < 1e-8 * scale


def test_ceinms_spline_expression_matches_numpy_and_derivative():
    co = curves.ceinms_spline("force_velocity")
    v = np.linspace(-1.2, 1.2, 97)
    assert np.max(np.abs(_ours(curves.ceinms_force_velocity, v) - curves.spline_numpy(co, v))) < 1e-14
    s = ca.SX.sym("s")
    slope = ca.Function("d", [s], [ca.jacobian(curves.ceinms_force_velocity(s), s)])
    inner = np.linspace(-0.95, 0.95, 41)
    assert np.max(np.abs(np.asarray(slope.map(inner.size)(inner[None, :])).ravel()
                         - curves.spline_numpy(co, inner, 1))) < 1e-12
    # CEINMS holds the end values outside the points
    assert float(curves.ceinms_force_velocity(50.0)) == pytest.approx(1.75)
    assert float(curves.ceinms_force_velocity(-50.0)) == 0.0


def test_ceinms_curve_landmarks():
    # f_v monotone on [-1, 1] (so the damped equilibrium has one root), tendon at F0 near 3.3 %
    co = curves.ceinms_spline("force_velocity")
    v = np.linspace(-1.0, 1.0, 4001)
    assert np.min(curves.spline_numpy(co, v, 1)) > 0.1
    tendon = curves.ceinms_spline("tendon_force_strain")
    assert float(curves.spline_numpy(tendon, 0.033)) == pytest.approx(1.03, abs=0.01)


def test_one_sided_tendons_never_push():
    strain = np.linspace(-0.05, 0.08, 1301)
    ceinms = _ours(curves.ceinms_one_sided_tendon_force_strain, strain)
    assert np.all(ceinms >= 0.0)
    assert np.all(ceinms[strain <= 0.0] == 0.0)
    assert ceinms[-1] > 2.0
    degroote = _ours(curves.one_sided_tendon_force_length, 1.0 + strain)
    assert np.all(degroote >= 0.0)
    assert np.max(degroote[strain < -0.04]) < 1e-5  # softplus tail, ~1e-3 at 1 % below slack


def test_tendon_stiffness_polynomial_fit():
    series = tendon_polynomial.ceinms_tendon_stiffness_polynomial()
    assert series.degree() == tendon_polynomial.TENDON_POLYNOMIAL_ORDER == 20
    error = tendon_polynomial.tendon_stiffness_polynomial_fit_error()
    # measured: max 2.38, RMS 0.41 (F0 per unit strain) on a stiffness of up to 39
    assert error["max_abs"] < 2.6
    assert error["rms"] < 0.45
    assert error["rms_relative"] < 0.012
    strain = np.linspace(0.0, 0.05, 11)
    ours = _ours(tendon_polynomial.tendon_stiffness_polynomial, strain)
    assert np.max(np.abs(ours - series(strain))) < 1e-9
    # the linear region's stiffness, about 37.5 F0 per unit strain (SIMM/Zajac tendon)
    assert ours[-1] == pytest.approx(39.0, abs=1.0)


# The curves' parameters and the one-sided tendon against formulas written out here (written to
# kill the mutants that survived: docs/testing.md). OpenSim checks the defaults above.

@pytest.mark.parametrize("width_scale", [0.8, 1.3])
def test_active_force_length_width_scale_stretches_the_curve_about_the_optimum(width_scale):
    """f_L(l; w) = f_L((l - 1) / w + 1): the hand-written De Groote sum at the stretched length."""
    lengths = np.linspace(0.5, 1.6, 23)
    ours = [float(curves.active_force_length(x, width_scale)) for x in lengths]
    expected = [active_force_length((x - 1.0) / width_scale + 1.0) for x in lengths]
    np.testing.assert_allclose(ours, expected, rtol=1e-13)


@pytest.mark.parametrize("strain", [0.4, 0.8])
def test_passive_force_length_strain_at_one(strain):
    """f_PE(l; e0) = (exp(4 (l - 1) / e0) - exp(4 (0.2 - 1) / e0)) / (exp(4) - exp(4 (0.2 - 1) / e0)):
    zero at l = 0.2, one at l = 1 + e0."""
    offset = np.exp(4.0 * (0.2 - 1.0) / strain)
    lengths = np.linspace(0.3, 1.8, 16)
    expected = (np.exp(4.0 * (lengths - 1.0) / strain) - offset) / (np.exp(4.0) - offset)
    ours = [float(curves.passive_force_length(x, strain)) for x in lengths]
    np.testing.assert_allclose(ours, expected, rtol=1e-13)
    assert float(curves.passive_force_length(1.0 + strain, strain)) == pytest.approx(1.0, rel=1e-14)
    assert float(curves.passive_force_length(0.2, strain)) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("strain", [0.03, 0.1])
def test_tendon_force_length_strain_at_one_and_inverse(strain):
    """f_T(l; e) = 0.2 exp(kT (l - 1)) - 0.2 with kT = ln(6) / e: one at l = 1 + e; the inverse
    undoes it."""
    k = np.log((1.0 + 0.2) / 0.2) / strain
    assert curves.tendon_stiffness_constant(strain) == pytest.approx(k, rel=1e-15)
    lengths = np.linspace(0.99, 1.0 + 1.5 * strain, 12)
    ours = np.array([float(curves.tendon_force_length(x, strain)) for x in lengths])
    np.testing.assert_allclose(ours, 0.2 * np.exp(k * (lengths - 1.0)) - 0.2, rtol=1e-13, atol=1e-15)
    back = [float(curves.tendon_force_length_inverse(f, strain)) for f in ours]
    np.testing.assert_allclose(back, lengths, rtol=1e-13)
    assert float(curves.tendon_force_length(1.0 + strain, strain)) == pytest.approx(1.0, rel=1e-13)


def test_force_velocity_inverse_undoes_the_curve():
    velocities = np.linspace(-1.0, 1.0, 21)
    forces = [float(curves.force_velocity(v)) for v in velocities]
    back = [float(curves.force_velocity_inverse(f)) for f in forces]
    np.testing.assert_allclose(back, velocities, atol=1e-13)
    d1, d2, d3, _ = FORCE_VELOCITY_D
    assert curves.FORCE_VELOCITY_SLOPE_AT_ZERO == pytest.approx(d1 * d2 / np.sqrt(1 + d3 * d3),
                                                                rel=1e-15)


@pytest.mark.parametrize("sharpness", [10.0, 50.0, 400.0])
def test_softplus_and_its_inverse(sharpness):
    """softplus(x) = ln(1 + exp(k x)) / k (numpy's logaddexp), without overflow at k x = +-4e4,
    and softplus_inverse undoes it for y from 1e-6 to 5."""
    x = np.concatenate([np.linspace(-0.5, 0.5, 41), [-100.0, 100.0]])
    ours = np.array([float(curves.softplus(v, sharpness)) for v in x])
    # ln(1 + exp(-|k x|)) without log1p: absolute accuracy in the tail, where it is ~1e-13
    np.testing.assert_allclose(ours, np.logaddexp(0.0, sharpness * x) / sharpness, rtol=1e-13,
                               atol=1e-16)
    y = np.array([1e-6, 1e-3, 0.05, 0.5, 1.0, 5.0])
    back = np.array([float(curves.softplus(curves.softplus_inverse(v, sharpness), sharpness))
                     for v in y])
    np.testing.assert_allclose(back, y, rtol=1e-10)


def test_one_sided_tendon_is_the_softplus_of_de_groote_and_inverts():
    """The hand-written one-sided tendon, and the inverse back to the length, at the defaults."""
    lengths = np.linspace(0.97, 1.06, 19)
    ours = np.array([float(curves.one_sided_tendon_force_length(x)) for x in lengths])
    np.testing.assert_allclose(ours, [tendon_force_length(x) for x in lengths], rtol=1e-12,
                               atol=1e-16)
    carrying = lengths[ours > 1e-3]
    back = [float(curves.one_sided_tendon_force_length_inverse(
        float(curves.one_sided_tendon_force_length(x)))) for x in carrying]
    np.testing.assert_allclose(back, carrying, rtol=1e-12)


@pytest.mark.parametrize("name", ["active_force_length", "passive_force_length", "force_velocity",
                                  "tendon_force_strain"])
def test_ceinms_splines_reproduce_a_cubic_exactly(name):
    """An FMM spline through samples of one cubic is that cubic (its end conditions are the
    cubic's third derivative): coefficients b, c, d of every interval are p', p''/2, p'''/6 at
    its left knot, on the x of each CEINMS curve."""
    x = np.asarray(curves.ceinms_spline(name).x)
    p = np.polynomial.Polynomial([0.3, -1.2, 0.7, 2.5])
    co = curves.fmm_spline_coefficients(x, p(x))
    scale = np.max(np.abs(p(x))) + 1.0
    # measured: b and c to 1e-9, d to 2.5e-5 relative (the padded end intervals are long)
    np.testing.assert_allclose(co.b[:-1], p.deriv(1)(x[:-1]), atol=1e-9 * scale)
    np.testing.assert_allclose(co.c[:-1], p.deriv(2)(x[:-1]) / 2, atol=1e-9 * scale)
    np.testing.assert_allclose(co.d[:-1], 2.5, rtol=1e-4)
    np.testing.assert_allclose(curves.spline_numpy(co, x[:-1] + 0.4 * np.diff(x)),
                               p(x[:-1] + 0.4 * np.diff(x)), atol=1e-10 * scale)


def test_spline_points_are_checked():
    four = np.array([0.0, 0.7, 1.5, 3.0])                         # the fewest points it takes
    cubic = curves.fmm_spline_coefficients(four, four ** 3)
    np.testing.assert_allclose(cubic.d[:-1], 1.0, rtol=1e-12)
    with pytest.raises(ValueError, match="strictly increasing"):
        curves.fmm_spline_coefficients([0.0, 1.0, 1.0, 2.0], [0.0, 1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=">= 4"):
        curves.fmm_spline_coefficients([0.0, 1.0, 2.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="matching y"):
        curves.fmm_spline_coefficients([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="unknown"):
        curves.ceinms_spline("moon")
    with pytest.raises(ValueError, match="derivative"):
        curves.spline_segment_polynomial(curves.ceinms_spline("force_velocity"), 0, 0.0, 3)


def test_spline_expression_holds_its_end_values_and_has_exact_derivatives():
    """On a spline whose end values differ from their neighbours: the value is held at y_0 below
    x_0 and at y_n-1 above x_n-1 (CEINMS Curve::getValue), the derivatives are 0 there, and the
    first and second derivative expressions are the cubics' inside."""
    x = np.array([0.0, 0.5, 1.2, 2.0, 2.6])
    co = curves.fmm_spline_coefficients(x, np.array([0.1, 0.9, 0.4, 1.3, 2.2]))
    s = ca.SX.sym("s")
    value, slope, curvature = (ca.Function("f", [s], [curves.spline_expression(co, s, d)])
                               for d in (0, 1, 2))
    assert float(value(3.5)) == 2.2 and float(value(-1.0)) == 0.1
    assert float(slope(3.5)) == 0.0 == float(slope(-1.0)) == float(curvature(3.5))
    inside = np.array([0.2, 0.7, 1.5, 2.3])
    np.testing.assert_allclose([float(slope(v)) for v in inside], curves.spline_numpy(co, inside, 1),
                               rtol=1e-13)
    k = np.searchsorted(x, inside, side="right") - 1
    np.testing.assert_allclose([float(curvature(v)) for v in inside],
                               [curves.spline_segment_polynomial(co, int(i), v, 2)
                                for i, v in zip(k, inside, strict=True)], rtol=1e-13)
    assert float(curvature(0.7)) != 0.0
    # the segment polynomial is the value unless a derivative is asked for
    assert curves.spline_segment_polynomial(co, 1, 0.7) == pytest.approx(float(value(0.7)), rel=1e-14)


@pytest.mark.parametrize(("strain", "sharpness"), [(0.06, 20.0), (0.035, 120.0)])
def test_one_sided_tendon_inverse_at_other_parameters(strain, sharpness):
    lengths = np.linspace(0.995, 1.0 + 1.2 * strain, 9)
    forces = [float(curves.one_sided_tendon_force_length(x, strain, sharpness)) for x in lengths]
    back = [float(curves.one_sided_tendon_force_length_inverse(f, strain, sharpness)) for f in forces]
    np.testing.assert_allclose(back, lengths, rtol=1e-12)


def test_spline_numpy_holds_its_end_values_and_is_the_expression_inside():
    """The numpy evaluation used for fitting and plots: y_0 below x_0, y_n-1 above x_n-1, slope 0
    outside, and the CasADi expression's value and slope inside."""
    x = np.array([0.0, 0.5, 1.2, 2.0, 2.6])
    co = curves.fmm_spline_coefficients(x, np.array([0.1, 0.9, 0.4, 1.3, 2.2]))
    outside = np.array([-1.0, -0.01, 2.61, 4.0])
    np.testing.assert_array_equal(curves.spline_numpy(co, outside), [0.1, 0.1, 2.2, 2.2])
    np.testing.assert_array_equal(curves.spline_numpy(co, outside, 1), 0.0)
    inside = np.array([0.2, 0.7, 1.5, 2.3])
    s = ca.SX.sym("s")
    for derivative in (0, 1):
        expression = ca.Function("f", [s], [curves.spline_expression(co, s, derivative)])
        np.testing.assert_allclose(curves.spline_numpy(co, inside, derivative),
                                   [float(expression(v)) for v in inside], rtol=1e-13)
    with pytest.raises(ValueError, match="derivative"):
        curves.spline_numpy(co, inside, 2)
