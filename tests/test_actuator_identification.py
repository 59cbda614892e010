"""The actuator's lag and delay identified from the measured tendon force and MTU velocity
(controller/estimation/actuator_identification.py), and the robust NMPC's hand-over to the actuator-aware
structure.

The identifier sees only what the controller measures; the plant is the library's RK4 with its
own actuator (fmu_src.leg.actuated_rk4_step_function, 10 sub-steps per ms: the lag's exact
closed form at every stage), with the linearised and with the De Groote contraction model (the
reconstruction, eq. 6, must not depend on the muscle)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.configurations import variants
from controller.estimation.actuator_identification import (
    ActuatorIdentifier,
    IdentifiedActuator,
    IdentifierSettings,
    ProbeSettings,
)
from cosim.studies.compare import library as comparison
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.fmi import state_format
from fmu_src.leg import HoppingParameters
from tests.goal_bounds import assert_goal_held_without_over_assisting


def _identify(plant: HoppingParameters, command, duration: float = 0.6, noise: float = 0.0,
              told: float = 0.0) -> ActuatorIdentifier:
    """Run ``plant`` open loop with ``command(t)`` and the identifier beside it."""
    identifier = ActuatorIdentifier(1e-3, plant.body_weight, plant.gravity, told)
    rng = np.random.default_rng(3)
    m = np.zeros(5)

    def actuator(t: float, x: np.ndarray) -> float:
        m[0:4] = leg.fiber_state_to_force_state(x, plant)
        if noise:
            m[0] += rng.normal(0.0, noise * 100.0)   # N
            m[2] += rng.normal(0.0, noise * 1e-3)    # m/s
        identifier.update(m)
        u = command(t)
        identifier.record(u)
        return u

    hopping.simulate_rk4(plant, duration, excitation=PulseTrain(), actuator=actuator)
    return identifier


def _pushes(t: float) -> float:
    """Three pushes of 150-400 N while hopping."""
    return 400.0 if 0.10 <= t < 0.13 else 150.0 if 0.25 <= t < 0.27 else 300.0 if 0.45 <= t < 0.5 else 0.0


@pytest.mark.parametrize(("time_constant", "delay"), [(0.01, 0.0), (0.02, 0.0), (0.03, 0.002),
                                                      (0.0, 0.003)])
@pytest.mark.parametrize("model", ["linearised", "degroote"])
def test_the_plants_lag_and_delay_are_found_whatever_its_muscle(time_constant, delay, model):
    plant = HoppingParameters(contraction_model=model,
                              actuator=ActuatorParameters(time_constant, delay))
    identifier = _identify(plant, _pushes)
    assert identifier.identified == IdentifiedActuator(time_constant, round(delay / 1e-3))
    rms = identifier.rms_errors()
    best = identifier.candidates.index(identifier.identified)
    # the reconstruction (eq. 6) explains the applied force to well under a newton
    assert rms[best] < 1.0
    assert rms[identifier.candidates.index(identifier.told)] > 30.0


def test_an_ideal_actuator_stays_ideal_with_noisy_measurements():
    plant = HoppingParameters()
    identifier = _identify(plant, _pushes, noise=1.0)   # 1 N and 1 mm/s of noise
    assert identifier.identified == identifier.told
    noisy_lag = _identify(replace(plant, actuator=ActuatorParameters(0.02)), _pushes, noise=1.0)
    assert noisy_lag.identified.time_constant == pytest.approx(0.02, abs=0.0051)


def test_without_a_push_nothing_is_concluded():
    identifier = _identify(HoppingParameters(actuator=ActuatorParameters(0.03)), lambda t: 0.0)
    assert identifier.identified == identifier.told


def test_settings_refuse_bad_values_by_name():
    with pytest.raises(ValueError, match="time_constants"):
        IdentifierSettings(time_constants=(0.0, -0.01))
    with pytest.raises(ValueError, match="delays"):
        IdentifierSettings(delays=(0.5,))
    with pytest.raises(ValueError, match="evidence_ratio"):
        IdentifierSettings(evidence_ratio=0.0)
    with pytest.raises(ValueError, match="samples"):
        ProbeSettings(samples=-1)


def _run(lag: float, delay: float = 0.0, threshold_fraction: float | None = None):
    case = comparison.ComparisonCase(actuator_time_constant=lag, actuator_delay=delay,
                                     known=False, hops=4, threshold_fraction=threshold_fraction)
    unassisted = comparison.run_case(case, None)
    case = comparison.resolve_threshold(case, unassisted)
    controller = comparison.make_controller("robust", case)
    try:
        record = comparison.run_case(case, controller)
        figures = comparison.evaluate(case, record, unassisted)
        return case, record, figures, controller.adaptation.switched_at, controller.model.actuator
    finally:
        controller.close()


def test_the_robust_nmpc_on_its_own_model_never_hands_over():
    _, record, figures, switched, actuator = _run(0.0)
    assert switched is None and actuator == ActuatorParameters()
    assert figures["worst_peak_N"] == pytest.approx(1500.0, abs=0.05)
    # the probe: 150 N for 20 ms from the sample that completes the 20-sample standing
    # calibration, nothing before it
    assert record.commanded_force[19:39] == pytest.approx(150.0)
    assert np.all(record.commanded_force[:19] == 0.0)


@pytest.mark.parametrize(("lag", "delay"), [(0.02, 0.0), (0.03, 0.003)])
def test_an_unmodelled_lag_is_identified_while_standing_and_then_held(lag, delay):
    case, record, figures, switched, actuator = _run(lag, delay)
    assert switched is not None and switched < case.pulses.onset * 1e3   # before the first pulse
    assert actuator.time_constant == pytest.approx(lag)
    assert actuator.delay == pytest.approx(delay)
    # the told-ideal robust NMPC gave 1669.7 N (20 ms) through the FMUs; now as if told: 0.999 x
    # at both lags, and not under 0.97 x (the NLP holding 0.9 x the threshold: 0.90 x)
    assert_goal_held_without_over_assisting(figures["worst_peak_N"], case.force_threshold,
                                            figures["unassisted_worst_peak_N"],
                                            detail=figures["hop_peaks_N"])
    assert 0.0 <= record.commanded_force[:-1].min() and record.commanded_force[:-1].max() <= 1000.0


def test_the_hand_over_survives_a_snapshot():
    model = HoppingParameters()
    controller = variants.make_nmpc("robust", model, hop_frequency=2.5, deadline=None)
    plant = HoppingParameters(actuator=ActuatorParameters(0.02))
    pulses = PulseTrain()
    commands: list[float] = []
    saved: list[dict] = []
    m = np.zeros(5)

    def actuator(t: float, x: np.ndarray) -> float:
        m[0:4] = leg.fiber_state_to_force_state(x, plant)
        m[4] = pulses(t)
        if round(t * 1e3) == 60:
            saved.append(controller.snapshot())
            saved.append(m.copy())
        u = controller.step(m).actuator_force
        commands.append(u)
        return u

    try:
        hopping.simulate_rk4(plant, 0.2, excitation=pulses, actuator=actuator)
        assert controller.adaptation.switched
        state, measurement = saved
        first = commands[60]
        controller.reset()
        assert not controller.adaptation.switched and controller.settings.actuator_model == "ideal"
        # a snapshot is plain data: it goes through the FMU state format (no code, no objects
        # but the project's dataclasses) and restores from the decoded copy
        _, _, decoded = state_format.decode(state_format.encode("robust", None, {"s": state}))
        controller.restore(decoded["s"])
        assert controller.settings.actuator_model == "lag"
        assert controller.step(measurement).actuator_force == pytest.approx(first, abs=1e-6)
    finally:
        controller.close()
