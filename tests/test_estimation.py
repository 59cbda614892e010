"""Estimation for the NMPC: standing calibration of l_Ts and the offset-free dF_T/dt estimate."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.configurations.robust import EstimatingNmpc
from controller.estimation.calibration import (
    CalibrationSettings,
    StandingCalibration,
    standing_tendon_slack_length,
)
from controller.estimation.offset import (
    EstimatorSettings,
    ForceRateOffsetEstimator,
    steady_state_gain,
)
from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController, simulate_closed_loop
from fmu_src import hopping, leg
from fmu_src.leg import HoppingParameters

NOMINAL = HoppingParameters()


def _with_slack(factor: float, **changes) -> HoppingParameters:
    d = replace(NOMINAL, **changes)
    return replace(d, muscle=d.muscle.with_(tendon_slack_length=d.muscle.tendon_slack_length
                                            * factor))


def _standing_measurement(plant: HoppingParameters) -> np.ndarray:
    x = leg.standing_state(plant)
    return np.array([float(leg.tendon_force_of_state(x, plant)), x[1], x[2], x[3], 0.0])


@pytest.fixture(scope="module")
def offset_controller():
    controller = NmpcController(FormulationSettings(force_rate_offset=True), deadline=None)
    yield controller
    controller.close()


def test_steady_state_gain_is_the_limit_of_the_riccati_recursion():
    for q, r in [(1e8, 1.0), (1e4, 10.0), (1e2, 1.0)]:
        h, p = 1e-3, 1e12
        for _ in range(100_000):
            prior = p + q
            k = prior * h / (h * h * prior + r)
            p = (1.0 - k * h) * prior
        assert steady_state_gain(q, r, h) == pytest.approx(k, rel=1e-9)


@pytest.mark.parametrize("factor", [0.8, 0.9, 1.0, 1.1, 1.2])
@pytest.mark.parametrize("weight", [700.0, 900.0])
def test_standing_calibration_recovers_the_plants_slack_length(factor, weight):
    """A linearised plant whose tendon is longer or shorter: the inner model's l_Ts that makes the
    measured standing state its equilibrium is the plant's."""
    plant = _with_slack(factor, body_weight=weight)
    m = _standing_measurement(plant)
    model = replace(NOMINAL, body_weight=weight)
    slack = standing_tendon_slack_length(model, m[0], m[1])
    assert slack == pytest.approx(plant.muscle.tendon_slack_length, rel=1e-10)


def test_standing_calibration_refuses_what_is_no_standing_state():
    m = _standing_measurement(NOMINAL)
    with pytest.raises(ValueError, match="no passive standing state"):
        standing_tendon_slack_length(NOMINAL, m[0], m[1] + 0.2)   # 20 cm longer MTU
    with pytest.raises(ValueError, match="tendon_force = -5.0"):
        standing_tendon_slack_length(NOMINAL, -5.0, m[1])


def test_online_calibration_waits_for_consecutive_standing_samples():
    plant = _with_slack(1.1)
    standing = _standing_measurement(plant)
    calibration = StandingCalibration(CalibrationSettings(samples=5, max_wait=50))
    moving = standing.copy()
    moving[2] = 0.05
    for sample in (standing, standing, standing, moving):       # interrupted: starts again
        assert calibration.update(sample, NOMINAL) is None
    for _ in range(4):
        assert calibration.update(standing, NOMINAL) is None
    model = calibration.update(standing, NOMINAL)
    assert calibration.done and model is calibration.calibrated
    assert model.muscle.tendon_slack_length == pytest.approx(plant.muscle.tendon_slack_length,
                                                             rel=1e-10)
    assert calibration.update(standing, NOMINAL) is None        # once only
    never = StandingCalibration(CalibrationSettings(samples=5, max_wait=3))
    for _ in range(3):
        assert never.update(moving, NOMINAL) is None
    assert never.done and never.calibrated is None


def test_offset_estimate_converges_to_a_constant_model_error(offset_controller):
    """Measurements made by the inner model itself plus a constant d0 on dF_T/dt: the estimate
    tends to d0 at the filter's rate; clipped to max_offset; decays while the tendon is unloaded."""
    c = offset_controller
    f = c.formulation
    estimator = ForceRateOffsetEstimator(c, EstimatorSettings(process_noise=1e6))
    weight = min(estimator.gain * estimator.sample_time, 1.0)
    assert 0.0 < weight < 1.0
    assert estimator.time_constant == pytest.approx(-1e-3 / np.log(1.0 - weight))
    m = _standing_measurement(NOMINAL)
    m[3], m[4] = 0.3, 0.3          # active, excitation held: the force changes every step
    d0, u = 2.0e4, 100.0
    model = f.model_vector(NOMINAL)
    history = []
    for _ in range(200):
        estimator.update(m)
        history.append(estimator.offset)
        estimator.predict(m, u, model)
        z = f.scale_state(np.append(m[:4], u))
        nxt = f.unscale_state(np.asarray(f.step_function(z, u / 1000.0, m[4], model)).ravel())
        m = m.copy()
        m[:4] = nxt[:4]
        m[0] += d0 * 1e-3
    assert history[0] == 0.0 and history[-1] == pytest.approx(d0, rel=1e-6)
    k = int(np.argmax(np.asarray(history) > 0.63 * d0))
    assert k * 1e-3 == pytest.approx(estimator.time_constant, abs=2e-3)
    clipped = ForceRateOffsetEstimator(c, EstimatorSettings(max_offset=5e3))
    clipped.predict(m, u, model)
    high = m.copy()
    high[0] += 100.0                       # 100 N in 1 ms: 1e5 N/s
    assert clipped.update(high) == 5e3
    slack = high.copy()
    slack[0] = 10.0                        # below active_force: decays by `decay` per sample
    assert clipped.update(slack) == pytest.approx(5e3 * clipped.settings.decay)


def test_estimating_nmpc_leaves_the_nominal_case_as_it_is():
    """On the nominal plant the calibration finds the nominal l_Ts (no model change) and the hop
    peak is the default NMPC's (the default pushes a few newtons while standing, its F_T^2 cost,
    where the calibrating controller holds 0 N); with the offset it stays within 1 N of the
    threshold."""
    runs = {}
    for name, settings, offset in (("default", FormulationSettings(), False),
                                   ("calibrated", FormulationSettings(), False),
                                   ("offset", FormulationSettings(force_rate_offset=True), True)):
        nmpc = NmpcController(settings, deadline=None)
        controller = nmpc
        if name != "default":
            controller = EstimatingNmpc(nmpc, ForceRateOffsetEstimator(nmpc) if offset else None,
                                        StandingCalibration())
        runs[name] = simulate_closed_loop(controller, 0.85)
        if name != "default":
            assert controller.calibration.calibrated.muscle == NOMINAL.muscle
        nmpc.close()
    peaks = {k: hopping.hop_peaks(r.tendon_force, r.excitation) for k, r in runs.items()}
    assert peaks["default"][1] == pytest.approx(1500.0, abs=0.5)
    assert peaks["calibrated"][1] == pytest.approx(peaks["default"][1], abs=0.1)
    assert np.max(np.abs(runs["calibrated"].tendon_force - runs["default"].tendon_force)) < 5.0
    assert abs(peaks["offset"][1] - 1500.0) < 1.0


def test_calibration_removes_the_over_assistance_of_a_longer_tendon():
    """l_Ts +10 %: uncalibrated, the NMPC infers a fibre 3 cm too long and pushes with all it has
    while the real force is low; calibrated, it holds the threshold with the nominal case's
    effort."""
    plant = _with_slack(1.1)
    runtime = RuntimeParameters(force_threshold=1534.0)
    impulses, worst = {}, {}
    for calibrated in (False, True):
        nmpc = NmpcController(configuration="default", runtime=runtime, deadline=None)
        controller = EstimatingNmpc(nmpc, None, StandingCalibration()) if calibrated else nmpc
        run = simulate_closed_loop(controller, 0.85, params=plant)
        nmpc.close()
        impulses[calibrated] = float(np.sum(run.actuator_force[:-1]) * 1e-3)
        worst[calibrated] = float(hopping.hop_peaks(run.tendon_force, run.excitation)[1])
    assert worst[False] < 0.9 * 1534.0 and impulses[False] > 200.0
    assert worst[True] == pytest.approx(1534.0, rel=0.01) and impulses[True] < 0.3 * impulses[False]


def test_snapshot_and_restore_replay_the_same_steps():
    """FMU get/set state: after restoring a snapshot the wrapper repeats its steps exactly, the
    calibration's progress and the offset estimate included."""
    plant = _with_slack(1.1)
    nmpc = NmpcController(FormulationSettings(force_rate_offset=True), deadline=None)
    controller = EstimatingNmpc(nmpc, ForceRateOffsetEstimator(nmpc, EstimatorSettings(
        min_offset=None)), StandingCalibration(CalibrationSettings(samples=5)))
    try:
        x = leg.standing_state(plant)
        step = leg.rk4_step_function(plant, 1e-3, 10)
        states, first = [], []
        for k in range(80):              # calibrates at sample 5, then a pulse from 20 ms
            e = 1.0 if k >= 20 else 0.0
            if k == 3:
                saved = controller.snapshot()
            m = np.append(leg.fiber_state_to_force_state(x, plant), e)
            result = controller.step(m)
            if k >= 3:
                states.append((x.copy(), e))
                first.append(result)
            x = np.asarray(step(x, result.actuator_force, e)).ravel()
        controller.restore(saved)
        assert not controller.calibration.done
        again = [controller.step(np.append(leg.fiber_state_to_force_state(s, plant), e))
                 for s, e in states]
    finally:
        nmpc.close()
    assert [r.actuator_force for r in again] == [r.actuator_force for r in first]
    assert controller.calibration.tendon_slack_length == pytest.approx(
        plant.muscle.tendon_slack_length, rel=1e-10)
    assert max(r.actuator_force for r in first) > 10.0 and controller.offset.offset != 0.0


def test_estimating_nmpc_needs_the_offset_parameter():
    nmpc = NmpcController(configuration="default", deadline=None, warm_up=False)
    try:
        with pytest.raises(ValueError, match="force_rate_offset = False"):
            EstimatingNmpc(nmpc, ForceRateOffsetEstimator(nmpc))
    finally:
        nmpc.close()
