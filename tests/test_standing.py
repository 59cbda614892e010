"""Every plant model starts in its own passive standing equilibrium (a = 0, F_T = W, at rest)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import root

from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters
from fmu_src.regression import default_regression_coefficients

#: Models whose fibre velocity is defined at a = 0 (the undamped one divides by the activation).
MODELS = ("linearised", "regression", "full_range", "ceinms", "degroote")


def _params(model: str, weight: float) -> HoppingParameters:
    contraction = ContractionParameters(regression_coefficients=tuple(
        default_regression_coefficients())) if model == "regression" else ContractionParameters()
    return HoppingParameters(contraction=contraction, contraction_model=model, body_weight=weight)


@pytest.mark.parametrize("weight", [700.0, 900.0])
@pytest.mark.parametrize("model", MODELS)
def test_standing_state_is_the_models_own_equilibrium(model, weight):
    params = _params(model, weight)
    x0 = leg.standing_state(params)
    assert x0[2] == 0.0 and x0[3] == 0.0
    assert float(leg.tendon_force_of_state(x0, params)) == pytest.approx(weight, rel=1e-12)
    rhs = leg.rhs_function(params)
    xdot = np.asarray(rhs(x0, 0.0, 0.0)).ravel()
    assert abs(xdot[0]) < 1e-12 and abs(xdot[2]) < 1e-9 and xdot[1] == 0.0 and xdot[3] == 0.0

    # independent: scipy's hybrid root finder on the right-hand side itself (fibre velocity and
    # body acceleration zero) in the unknowns (l_M, L_MT), from a guess 0.5 mm off
    def residual(y):
        out = np.asarray(rhs([y[0], y[1], 0.0, 0.0], 0.0, 0.0)).ravel()
        return [out[0] * 1e3, out[2]]

    found = root(residual, x0[:2] + [5e-4, -5e-4], method="hybr", options={"xtol": 1e-13})
    assert np.max(np.abs(residual(found.x))) < 1e-6, found.message
    np.testing.assert_allclose(found.x, x0[:2], rtol=0.0, atol=1e-9)

    # it stays there: unassisted, zero excitation, half a second
    still = hopping.simulate_rk4(params, 0.5, excitation=PulseTrain(amplitude=0.0))
    assert np.max(np.abs(still.tendon_force - weight)) < 1e-6


def test_models_with_other_curves_stand_elsewhere_and_ceinms_no_longer_starts_at_2083_N():
    """The regression model's velocity is not zero at zero contractile force and the CEINMS model
    has its own tendon and passive curves: their equilibria differ from the linearised one, which
    they used to start from (the CEINMS plant at W = 900 N then began at 2083 N)."""
    linear = leg.standing_state(_params("linearised", 900.0))
    for model in ("regression", "ceinms"):
        own = leg.standing_state(_params(model, 900.0))
        assert abs(own[0] - linear[0]) > 5e-4, model   # fibre lengths differ by > 0.5 mm
    ceinms = _params("ceinms", 900.0)
    assert float(leg.tendon_force_of_state(linear, ceinms)) > 2000.0
    run = hopping.simulate_rk4(ceinms, 0.05)       # before the first pulse's force arrives
    assert run.tendon_force[0] == pytest.approx(900.0, rel=1e-12)
    assert np.max(np.abs(run.tendon_force[:51] - 900.0)) < 1e-6


def test_undamped_and_degroote_share_the_linearised_passive_balance():
    """At a = 0 these models' zero-velocity condition is f_PE = F / (F0 cos alpha) on the same
    curves and tendon: the same standing state (the undamped model through its a -> 0 limit)."""
    linear = leg.standing_state(_params("linearised", 800.0))
    np.testing.assert_array_equal(leg.standing_state(_params("undamped", 800.0)), linear)
    np.testing.assert_allclose(leg.standing_state(_params("degroote", 800.0)), linear, rtol=1e-12)
    np.testing.assert_allclose(leg.standing_state(_params("full_range", 800.0)), linear, rtol=1e-12)


def test_no_equilibrium_is_a_clear_error():
    params = _params("ceinms", 900.0)
    heavy = replace(params, body_weight=9e4)
    with pytest.raises(ValueError, match="body_weight = 90000.0 N has no passive standing"):
        leg.standing_state(heavy)
