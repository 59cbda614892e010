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
