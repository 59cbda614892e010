"""The robust NMPC in field conditions (issue 26 item 4, docs/field-conditions.md): each test a
small case of the field study (:mod:`cosim.studies.field`) that fails without the mechanism it
names, two-sided where the unassisted peak is above the threshold: held (worst peak after hop 1
<= 1.03 x threshold) and not over-assisting (>= 0.97 x)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.configurations import variants
from controller.estimation.actuator_identification import ActuatorIdentifier
from controller.estimation.calibration import StandingCalibration
from controller.estimation.noise import noise_sigma, still_noise_sigma
from controller.excitation import PeriodicExcitationForecast
from cosim.studies import figures
from cosim.studies.field.cases import RUN_END_MARGIN, THRESHOLD, FieldCase, FieldConditions
from cosim.studies.field.loop import make_robust, run_controlled, run_unassisted
from fmu_src import leg
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

NOMINAL = HoppingParameters()
HELD = figures.GOAL_TOLERANCE * THRESHOLD
NOT_OVER_ASSISTING = 0.97 * THRESHOLD


def _run(case: FieldCase):
    """(robust's worst peak after hop 1 [N], the unassisted one [N], the controller)."""
    unassisted = figures.peak_after_first_hop(run_unassisted(case))
    controller = make_robust(case)
    record = run_controlled(case, controller)
    controller.close()
    return figures.peak_after_first_hop(record), unassisted, controller


# -- the hops vary: the forecast with timing uncertainty -------------------------------------

def test_forecast_expects_an_early_hop_from_the_measured_period_spread():
    """Periods 380 / 420 / 380 / 420 ms measured: the robust forecast puts the next pulse two
    standard deviations (about 2 x 22 ms) before the mean period; the metronome forecast one
    period after the last onset."""
    periods = [380, 420, 380, 420]
    onsets = np.concatenate(([50], 50 + np.cumsum(periods)))
    signal = np.zeros(onsets[-1] + 500)
    for start in onsets:
        signal[start:start + 40] = 1.0
    robust = PeriodicExcitationForecast(1e-3, settings=variants.ROBUST_EXCITATION_FORECAST)
    metronome = PeriodicExcitationForecast(1e-3)
    now = onsets[-1] + 320
    for k in range(now + 1):
        robust.record(signal[k])
        metronome.record(signal[k])
    ahead = np.arange(1, 120)
    deviation = np.std(periods, ddof=1)
    early = onsets[-1] + round(np.mean(periods) - 2.0 * deviation) - now
    np.testing.assert_array_equal(np.flatnonzero(robust.forecast(ahead))[:1] + 1, [early])
    np.testing.assert_array_equal(np.flatnonzero(metronome.forecast(ahead))[:1] + 1,
                                  [onsets[-1] + periods[-1] - now])


def test_variable_hops_with_a_told_lag_are_held():
    """Hop period CV 10 %, amplitude CV 20 %, a 20 ms lag the controller is told (6 hops, seed
    12 of the plant's draws): the metronome forecast pushes too late (1594 N); the forecast with
    timing uncertainty holds every hop (1498 N). (Seed 11's six hops are held by both.)"""
    case = FieldCase("hops, told lag", "hop variability", FieldConditions(
        period_variability=0.10, amplitude_variability=0.20, lag=0.020, lag_told=True), 12, 6)
    worst, unassisted, _ = _run(case)
    assert unassisted > THRESHOLD
    assert NOT_OVER_ASSISTING <= worst <= HELD


def test_variable_hops_are_the_plants_draws_of_the_seed():
    """The case's hops are the plant's pulse train with the case's variability and seed (the
    hops the plant FMUs draw from ``hop_period_variability`` etc.); the run ends 10 ms after
    the onset that closes the last hop."""
    conditions = FieldConditions(period_variability=0.1, amplitude_variability=0.2)
    case = FieldCase("hops", "hop variability", conditions, 3, 5)
    pulses = case.excitation
    assert pulses == PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=3)
    onsets = np.array(pulses.onsets(case.duration))
    assert len(onsets) == case.hops + 1
    assert case.duration == pytest.approx(onsets[-1] + RUN_END_MARGIN, abs=1e-3)
    assert np.std(np.diff(onsets)) > 0.0
    other = FieldCase("hops", "hop variability", conditions, 4, 5).excitation
    assert not np.allclose(onsets, other.onsets(case.duration)[:len(onsets)])
    metronome = FieldCase("periodic", "hop variability", FieldConditions(), 3, 5).excitation
    assert np.diff(metronome.onsets(2.0)) == pytest.approx(metronome.period)


# -- noisy measurements ---------------------------------------------------------------------

def _noisy_standing(sigma: np.ndarray, samples: int, seed: int = 1) -> np.ndarray:
    x = leg.standing_state(NOMINAL)
    clean = np.array([float(leg.tendon_force_of_state(x, NOMINAL)), x[1], x[2], x[3], 0.0])
    return clean + np.random.default_rng(seed).normal(size=(samples, 5)) * sigma


def test_noise_estimates_from_second_differences():
    sigma = np.array([18.0, 3e-4, 7e-3, 8e-3, 1e-2])
    window = _noisy_standing(sigma, 4000)
    np.testing.assert_allclose(still_noise_sigma(window), sigma, rtol=0.05)
    np.testing.assert_allclose(noise_sigma(window), sigma, rtol=0.1)
    stepped = window.copy()
    stepped[2000:, 1] += 0.05        # one step: the robust estimate does not see it
    assert noise_sigma(stepped)[1] == pytest.approx(noise_sigma(window)[1], rel=0.01)


def test_standing_calibration_triggers_with_noise_and_measures_it():
    """1 % noise (each signal's range): |V_MT| <= 1 mm/s never held; the bounds from the noise
    the window shows calibrate on the first 20 samples, l_Ts and W right, the noise measured."""
    sigma = 0.01 * np.array([1785.0, 0.0285, 0.722, 0.794, 1.0])
    calibration = StandingCalibration()
    model = None
    for sample in _noisy_standing(sigma, 60):
        model = model or calibration.update(sample, NOMINAL)
    assert model is not None and calibration.waited <= 25
    assert model.muscle.tendon_slack_length == pytest.approx(
        NOMINAL.muscle.tendon_slack_length, rel=2e-3)
    assert model.body_weight == NOMINAL.body_weight   # within 2 %: the told weight stays
    np.testing.assert_allclose(calibration.noise[::2], sigma[::2], rtol=0.5)


def test_standing_calibration_measures_a_carried_load():
    plant = replace(NOMINAL, body_weight=1.2 * NOMINAL.body_weight)
    x = leg.standing_state(plant)
    standing = np.array([float(leg.tendon_force_of_state(x, plant)), x[1], x[2], x[3], 0.0])
    calibration = StandingCalibration()
    model = None
    while model is None:
        model = calibration.update(standing, NOMINAL)
    assert model.body_weight == pytest.approx(plant.body_weight, rel=1e-9)


def test_identifier_window_and_allowance_follow_the_noise():
    identifier = ActuatorIdentifier(1e-3, 700.0, 9.81)
    identifier.set_measurement_noise(0.0, 0.0)       # exact: the settings stay
    assert identifier.settings.window == 5 and identifier.noise_variance == 0.0
    identifier.set_measurement_noise(17.85, 7.22e-3)   # 1 % noise
    s = identifier.settings
    assert s.window > 5
    assert identifier.noise_variance <= s.reconstruction_noise ** 2
    assert identifier.reconstruction_variance(s.window - 1, 17.85, 7.22e-3) > (
        s.reconstruction_noise ** 2)


def test_noise_alone_does_not_over_assist():
    """1 % sensor noise, ideal actuator: the one-sided offset filter turned noise into a
    positive dF_T/dt offset (1384 N at 1500 N); the noise-set filters hold the threshold
    without over-assisting."""
    case = FieldCase("noise", "sensor noise", FieldConditions(noise=0.01), 11, 6)
    worst, unassisted, controller = _run(case)
    assert unassisted > THRESHOLD
    assert NOT_OVER_ASSISTING <= worst <= HELD
    assert controller.offset.force_gain < 1.0


@pytest.mark.parametrize("noise", [0.0, 0.005])
def test_the_peak_feedback_margin_starts_at_the_calibration_from_the_measured_noise(noise):
    """Through the composition (both NMPCs get it by the ``set_threshold`` op): from the sample
    the standing calibration ends on, the running NMPC's threshold is F_max - m_0 with
    m_0 = min(noise_margin sigma_F, max_noise_margin F_max) (hop_peak_feedback.h), sigma_F the
    force noise it measured; with exact measurements m_0 = 0 and the threshold is the user's
    until a hop has taught a margin."""
    case = FieldCase("noise", "sensor noise", FieldConditions(noise=noise), 11, 2)
    controller = make_robust(case)
    thresholds, margins, calibrated = [], [], []
    step = controller.step

    def recording_step(*args, **kwargs):
        result = step(*args, **kwargs)
        thresholds.append(controller.runtime.force_threshold)
        margins.append(controller.peak_feedback.margin)
        calibrated.append(controller.calibration.noise is not None)
        return result

    controller.step = recording_step
    run_controlled(case, controller)
    controller.close()
    settings = controller.peak_feedback.settings
    sigma_f = controller.calibration.noise[0]
    start = min(settings.noise_margin * sigma_f, settings.max_noise_margin * THRESHOLD)
    first = calibrated.index(True)
    hop_1_end = int(round(case.excitation.onsets(case.duration)[2] / 1e-3))   # none learned before
    assert thresholds[:first] == [THRESHOLD] * first
    np.testing.assert_allclose(margins[first:hop_1_end - 1], start, rtol=0, atol=1e-12)
    np.testing.assert_allclose(thresholds[first:hop_1_end - 1], THRESHOLD - start, rtol=0,
                               atol=1e-9)
    if noise == 0.0:
        assert sigma_f == 0.0 and start == 0.0
    else:
        assert sigma_f == pytest.approx(noise * 1800.0, rel=0.3)     # the noise's scale: 1800 N
        assert settings.noise_margin * sigma_f > start == settings.max_noise_margin * THRESHOLD
        # 12 x about 9 N = 108 N, capped at 0.05 x 1500 N = 75 N


def test_noise_with_an_unmodelled_lag_is_identified_before_the_first_hop():
    """1 % noise and a 20 ms lag not told: the calibration and the probe ran (the probe above
    the reconstruction's noise), the lag is identified while standing, and the threshold is
    held with no harm (1714 N before; a 150 N probe is lost in the noise of this draw)."""
    case = FieldCase("noise, lag", "sensor noise", FieldConditions(noise=0.01, lag=0.020), 13, 6)
    worst, unassisted, controller = _run(case)
    adaptation = controller.adaptation
    assert adaptation.switched_at is not None and adaptation.switched_at < 450   # hop 1: 450 ms
    assert adaptation.identifier.identified.time_constant == pytest.approx(0.020, abs=0.0051)
    assert worst <= HELD and worst < unassisted


# -- a told rate limit --------------------------------------------------------------------------

def test_told_rate_limit_is_respected_and_held():
    """10 kN/s told: robust's 15 x 1 ms horizon saw the push too late (1777 N); the
    actuator-aware horizon with the command-change rows holds, every command change within
    R T_s (the plant's limiter never acts)."""
    case = FieldCase("rate told", "rate limit", FieldConditions(rate_limit=1e4,
                                                                rate_limit_told=True), 11, 6)
    controller = make_robust(case)
    assert controller.settings == variants.ROBUST_RATE_LIMITED_SETTINGS
    record = run_controlled(case, controller)
    controller.close()
    worst = figures.peak_after_first_hop(record)
    assert NOT_OVER_ASSISTING <= worst <= HELD
    steps = record.commanded_force[record.stepped]
    assert np.max(np.abs(np.diff(steps))) <= 1e4 * 1e-3 + 1e-9
    # the plant's limiter reaches each command within its sample: F_ac at k + 1 is command k
    k = np.flatnonzero(record.stepped)[:-1]
    np.testing.assert_allclose(record.applied_force[k + 1], record.commanded_force[k], atol=1e-6)


def test_rate_limit_with_an_untold_lag_is_the_plants_actuator():
    """10 kN/s and a 20 ms lag, neither told: the plant's actuator lags the command and then
    limits the applied force's rate to R (the study's former hook could not do both)."""
    case = FieldCase("rate, lag", "combination", FieldConditions(rate_limit=1e4, lag=0.020),
                     11, 3)
    controller = make_robust(case)
    record = run_controlled(case, controller)
    controller.close()
    applied, commanded = record.applied_force, record.commanded_force
    move = np.abs(np.diff(applied))
    assert np.max(move) <= 1e4 * 1e-3 * (1 + 1e-9)
    # the limit acted: somewhere the lag alone would have moved F_ac faster than R
    gap = np.abs(commanded[:-1] - applied[:-1])
    assert np.max(gap) * -np.expm1(-1e-3 / 0.020) > 1e4 * 1e-3
    # a ramp alone would move min(|command - F_ac|, R T_s) per sample; the lag moves less
    ramp = np.minimum(gap, 1e4 * 1e-3)
    assert np.max(ramp - move) > 5.0
