"""The force-velocity slope estimate (controller/estimation/slope.py) and its NLP parameter."""

from __future__ import annotations

import numpy as np
import pytest

from controller.configurations.robust import EstimatingNmpc
from controller.estimation.slope import ForceVelocitySlopeEstimator, SlopeEstimatorSettings
from controller.nlp.formulation import Formulation, FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController, simulate_closed_loop
from cosim.studies.mismatch.library import MismatchCase, regression_plant
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

NOMINAL = HoppingParameters()
SLOPE = FormulationSettings(force_velocity_slope_parameter=True)
LIBRARY_SLOPE = NOMINAL.contraction.force_velocity_slope


def _loop(plant: HoppingParameters, threshold: float, settings=None):
    controller = NmpcController(SLOPE, RuntimeParameters(force_threshold=threshold,
                                                         actuator_force_max=1000.0),
                                deadline=None)
    estimator = ForceVelocitySlopeEstimator(controller, settings)
    wrapped = EstimatingNmpc(controller, slope=estimator)
    case = MismatchCase("x", plant)
    try:
        trajectory = simulate_closed_loop(wrapped, case.duration, params=plant,
                                          excitation=PulseTrain())
    finally:
        wrapped.close()
    peaks = hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)
    return estimator, peaks


def test_the_slope_parameter_at_the_library_value_is_the_constant_model():
    """Same one-interval step with the slope as a parameter (at the library's value) as without."""
    plain, param = Formulation(FormulationSettings()), Formulation(SLOPE)
    assert len(param.model_vector(NOMINAL)) == len(plain.model_vector(NOMINAL)) + 1
    assert param.model_vector(NOMINAL)[-1] == LIBRARY_SLOPE
    z = np.array([0.6, 0.4, 0.3, 0.5, 0.2])
    for u, e in [(0.0, 0.0), (0.3, 0.8), (1.0, 1.0)]:
        a = np.asarray(plain.step_function(z, u, e, plain.model_vector(NOMINAL))[0])
        b = np.asarray(param.step_function(z, u, e, param.model_vector(NOMINAL))[0])
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
        changed = param.model_vector(NOMINAL)
        changed[-1] = 0.5 * LIBRARY_SLOPE
        c = np.asarray(param.step_function(z, u, e, changed)[0])
        if e > 0.0:   # with activity, the slope changes the predicted force
            assert abs(c[0] - a[0]) > 1e-6


def test_on_its_own_model_the_estimate_is_the_library_slope_and_the_nmpc_keeps_it():
    estimator, peaks = _loop(NOMINAL, 1500.0)
    assert estimator.samples > 100
    assert estimator.estimate == pytest.approx(LIBRARY_SLOPE, rel=0.03)
    assert estimator.slope == LIBRARY_SLOPE   # within the deadband: the paper's NMPC
    assert peaks[1:].max() == pytest.approx(1500.0, abs=0.05)


def test_on_the_regression_plant_the_estimate_is_its_small_slope_and_holds_the_threshold():
    """The regression plant is nearly a force source (dF_CE/dv ~ 0.4 at a hop's peak): the
    library slope (2.45) makes the NMPC push too little (worst 1.22 x the threshold)."""
    threshold = 1862.0   # 0.8 x its unassisted worst peak after hop 1
    estimator, peaks = _loop(regression_plant(), threshold)
    assert estimator.slope < 1.0
    assert estimator.slope == estimator.estimate
    assert peaks[1:].max() <= 1.0 * threshold


def test_deadband_zero_uses_the_raw_estimate():
    estimator, _ = _loop(NOMINAL, 1500.0, SlopeEstimatorSettings(deadband=0.0))
    assert estimator.slope == pytest.approx(estimator.estimate)
    assert estimator.slope != LIBRARY_SLOPE


def test_the_estimator_needs_the_parameter_and_the_linearised_model():
    plain = NmpcController(FormulationSettings(), deadline=None)
    try:
        with pytest.raises(ValueError, match="force_velocity_slope_parameter"):
            ForceVelocitySlopeEstimator(plain)
        with pytest.raises(ValueError, match="force_velocity_slope_parameter"):
            plain.force_velocity_slope = 1.0
    finally:
        plain.close()
    with pytest.raises(ValueError, match="deadband"):
        SlopeEstimatorSettings(deadband=-0.1)
    with pytest.raises(ValueError, match="min_slope"):
        SlopeEstimatorSettings(min_slope=3.0, max_slope=2.0)


def test_snapshot_restore_and_non_finite_measurements():
    controller = NmpcController(SLOPE, deadline=None)
    try:
        estimator = ForceVelocitySlopeEstimator(controller, SlopeEstimatorSettings(min_samples=0))
        before = estimator.snapshot()
        assert estimator.update([np.nan, 0.4, 0.0, 0.5, 0.5],
                                controller.model_vector) == LIBRARY_SLOPE
        assert estimator.samples == 0
        estimator.restore({**before, "theta": np.array([1.0, 0.0])})
        assert estimator.snapshot()["theta"][0] == 1.0
        estimator.restore(before)
        assert estimator.snapshot()["theta"][0] == LIBRARY_SLOPE
    finally:
        controller.close()
