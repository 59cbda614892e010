"""The NMPC formulation's structural options of issue 17: inner_model and force_rate_offset."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from controller.nlp.formulation import (
    PARAMETER_NAMES,
    Formulation,
    FormulationSettings,
    RuntimeParameters,
)
from controller.nmpc import NmpcController
from fmu_src import leg
from fmu_src.leg import HoppingParameters


def _rk4(rhs, x, u, e, h):
    k1 = rhs(x, u, e)
    k2 = rhs(x + 0.5 * h * k1, u, e)
    k3 = rhs(x + 0.5 * h * k2, u, e)
    k4 = rhs(x + h * k3, u, e)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("inner", ["linearised", "full_range"])
def test_the_nlp_step_is_rk4_of_the_library_model(inner):
    """The step the NLP uses is one RK4 interval of fmu_src.leg.force_state_derivative with the
    chosen contraction model (independently integrated here)."""
    f = Formulation(FormulationSettings(inner_model=inner))
    params = HoppingParameters(contraction_model=inner)
    x, u, e = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("e")
    rhs = ca.Function("rhs", [x, u, e], [ca.vertcat(*leg.force_state_derivative(x, u, e, params))])
    state = np.array([1800.0, f.standing_mtu_length + 0.01, 0.3, 0.9])
    expected = np.asarray(_rk4(rhs, ca.DM(state), 250.0, 1.0, 1e-3)).ravel()
    z = f.scale_state(np.append(state, 250.0))
    got = f.unscale_state(np.asarray(f.step_function(z, 0.25, 1.0, f.model_vector(params))).ravel())
    np.testing.assert_allclose(got[:4], expected, rtol=1e-12)
    if inner == "full_range":    # the models differ where the force-velocity curve bends
        linear = Formulation()
        other = linear.unscale_state(np.asarray(linear.step_function(
            z, 0.25, 1.0, linear.model_vector(HoppingParameters()))).ravel())
        assert abs(other[0] - got[0]) > 0.1


def test_the_offset_parameter_exists_only_when_asked_and_shifts_the_prediction():
    plain = Formulation()
    assert plain.nlp["p"].numel() == len(PARAMETER_NAMES)
    with_offset = Formulation(FormulationSettings(force_rate_offset=True))
    assert with_offset.nlp["p"].numel() == len(PARAMETER_NAMES) + 1
    assert with_offset.parameter_index("tendon_force_rate_offset") == with_offset.model_slice.start - 1
    # the same NLP otherwise: at d = 0 the constraints are the plain ones
    w = plain.initial_guess(plain.parameter_vector(np.array([900.0, 0.375, 0.0, 0.2, 0.2]), 0.0,
                                                   RuntimeParameters()))
    g0 = ca.Function("g", [plain.nlp["x"], plain.nlp["p"]], [plain.nlp["g"]])
    g1 = ca.Function("g", [with_offset.nlp["x"], with_offset.nlp["p"]], [with_offset.nlp["g"]])
    m = np.array([900.0, 0.375, 0.0, 0.2, 0.2])
    p0 = plain.parameter_vector(m, 0.0, RuntimeParameters())
    p1 = with_offset.parameter_vector(m, 0.0, RuntimeParameters(), force_rate_offset=0.0)
    np.testing.assert_array_equal(np.asarray(g0(w, p0)), np.asarray(g1(w, p1)))
    # d enters each gap as d T_s on the scaled force: 1e4 N/s -> 10 N per interval
    p2 = with_offset.parameter_vector(m, 0.0, RuntimeParameters(), force_rate_offset=1e4)
    diff = (np.asarray(g1(w, p2)) - np.asarray(g1(w, p1))).ravel()
    gaps = with_offset.layout.gap
    np.testing.assert_allclose(diff[gaps[:, 0]] * 1000.0, -10.0, rtol=1e-12)
    assert np.all(diff[gaps[:, 1:]] == 0.0)


def test_the_controller_predicts_with_the_offset():
    """Standing at rest with an offset of 1e4 N/s: the controller's predicted forces are the inner
    model rolled out with its plan plus d T_s per interval (the passive fibre relaxes the extra
    tendon force within a few ms, so the rise is tens of newtons, not d x 15 ms)."""
    c = NmpcController(FormulationSettings(force_rate_offset=True), deadline=None)
    f = c.formulation
    try:
        model = HoppingParameters()
        x = leg.standing_state(model)
        m = np.append(leg.fiber_state_to_force_state(x, model), 0.0)
        for _ in range(3):
            base = c.step(m).predicted_peak_tendon_force
        c.force_rate_offset = 1e4
        for _ in range(5):
            raised = c.step(m).predicted_peak_tendon_force
        plan, forces = c.plan()
    finally:
        c.close()
    z = f.scale_state(np.append(m[:4], plan[0]))
    rolled = []
    for u in plan:
        z = np.asarray(f.step_function(z, u / 1000.0, 0.0, f.model_vector(model))).ravel()
        z[0] += 1e4 * 1e-3 / 1000.0
        rolled.append(f.unscale_state(z)[0])
    np.testing.assert_allclose(forces, rolled, atol=0.05)
    assert base == pytest.approx(700.0, abs=2.0) and raised > base + 20.0


def test_settings_and_runtime_model_are_checked():
    with pytest.raises(ValueError, match="inner_model = 'hill'"):
        FormulationSettings(inner_model="hill")
    with pytest.raises(ValueError, match="force_rate_offset = 1"):
        FormulationSettings(force_rate_offset=1)
    RuntimeParameters(model=HoppingParameters(contraction_model="full_range"))
    with pytest.raises(ValueError, match="contraction_model = 'ceinms'"):
        RuntimeParameters(model=replace(HoppingParameters(), contraction_model="ceinms"))
