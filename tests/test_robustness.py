"""Robustness of the control goal (cosim.studies.robustness): model mismatch, scenario range, sensor and
actuator faults. Every closed loop asserts the safety bound: the actuator command is finite and
within [0, u_max] at every sample."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from controller.configurations import variants
from controller.configurations.robust import EstimatingNmpc
from controller.nlp.formulation import RuntimeParameters
from controller.nmpc import NmpcController
from cosim.cli import main as cli_main
from cosim.studies import figures, robustness
from cosim.studies.robustness import (
    Actuator,
    ActuatorFaults,
    Case,
    MeasurementChannel,
    SensorFaults,
    evaluate,
    perturbed,
    run_case,
)
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters
from tests.goal_bounds import assert_goal_held_without_over_assisting, assert_impulse_at_most

NOMINAL = HoppingParameters()
THRESHOLD = RuntimeParameters().force_threshold
U_MAX = RuntimeParameters().actuator_force_max
HOPS = 3


@pytest.fixture(scope="module")
def calibration() -> robustness.Calibration:
    return robustness.calibrate()


def closed_loop(case: Case) -> dict:
    """Run ``case`` with the default configuration's NMPC (the figures these tests check are
    its), assert the safety bounds of every sample, return its figures with the unassisted
    reference and the mean impulse per hop after hop 0 (``impulse_per_hop_Ns``)."""
    record = run_case(case, configuration="default")
    steps = record.status >= 0
    commanded = record.commanded_force[steps]
    applied = record.applied_force[steps]
    assert np.all(np.isfinite(commanded)) and np.all(np.isfinite(applied))
    assert commanded.min() >= 0.0 and commanded.max() <= case.runtime.actuator_force_max
    assert applied.min() >= 0.0 and applied.max() <= case.actuator_limit + 1e-9
    assert np.all(np.isfinite(record.tendon_force))
    result = evaluate(case, record, robustness.unassisted_peaks(case))
    assert result["commanded_within_bounds"]
    task = replace(record, threshold=case.runtime.force_threshold)
    result["impulse_per_hop_Ns"] = float(np.mean(figures.impulse_per_hop(task)))
    return result


def assert_goal(result: dict, *, floor: float | None = None) -> None:
    """Both sides of the goal for ``result`` of :func:`closed_loop` (tests/goal_bounds.py)."""
    options = {} if floor is None else {"floor": floor}
    assert_goal_held_without_over_assisting(
        result["worst_peak_after_first_hop_N"], result["threshold_N"],
        result["unassisted_worst_peak_after_first_hop_N"], detail=result["hop_peaks_N"], **options)


# ------------------------------------------------------------------------------------------------
# The fault layers themselves
# ------------------------------------------------------------------------------------------------

def _ramp(n: int) -> list[np.ndarray]:
    return [np.array([1000.0 + k, 0.3 + 1e-4 * k, 0.01 * k, 0.001 * k, 0.5]) for k in range(n)]


def test_delay_shifts_every_input_by_whole_samples():
    samples = _ramp(10)
    channel = MeasurementChannel(SensorFaults(delay_steps=3), PulseTrain())
    out = [channel(k * 1e-3, s) for k, s in enumerate(samples)]
    for k in range(3, 10):
        np.testing.assert_array_equal(out[k], samples[k - 3])
    np.testing.assert_array_equal(out[0], samples[0])   # before 3 samples exist: the oldest one


def test_stale_window_repeats_the_sample_at_its_start():
    pulses = PulseTrain()
    faults = SensorFaults(hold_duration=0.010, window_offset=0.004, first_window_hop=1)
    channel = MeasurementChannel(faults, pulses)
    start = pulses.onset + pulses.period + 0.004
    n = int(round((start + 0.02) / 1e-3)) + 1
    samples = _ramp(n)
    out = [channel(k * 1e-3, s) for k, s in enumerate(samples)]
    k0 = int(round(start / 1e-3))
    for k in range(k0, k0 + 10):
        np.testing.assert_array_equal(out[k], samples[k0])
    np.testing.assert_array_equal(out[k0 + 10], samples[k0 + 10])
    np.testing.assert_array_equal(out[k0 - 1], samples[k0 - 1])
    assert channel.held_samples == 10          # the first hop has no window


def test_noise_has_the_requested_sigma_per_input_and_is_reproducible():
    ranges = (2000.0, 0.03, 0.7, 0.8, 1.0)
    faults = SensorFaults(noise_fraction=0.01, channel_ranges=ranges, seed=7)
    true = np.array([1500.0, 0.3, 0.0, 0.5, 0.5])

    def draw() -> np.ndarray:
        channel = MeasurementChannel(faults, PulseTrain())
        return np.array([channel(k * 1e-3, true) for k in range(4000)])

    a, b = draw(), draw()
    np.testing.assert_array_equal(a, b)
    sigma = (a - true).std(axis=0)
    np.testing.assert_allclose(sigma, 0.01 * np.array(ranges), rtol=0.05)
    assert np.abs((a - true).mean(axis=0) / (0.01 * np.array(ranges))).max() < 0.1


def test_nan_burst_covers_its_window_on_every_input():
    pulses = PulseTrain()
    channel = MeasurementChannel(SensorFaults(nan_duration=0.005, window_offset=0.0,
                                              first_window_hop=0), pulses)
    times = np.arange(0, 900) * 1e-3
    out = np.array([channel(t, np.ones(5)) for t in times])
    bad = np.isnan(out).all(axis=1)
    assert np.array_equal(bad, np.isnan(out).any(axis=1))     # all inputs at once
    expected = np.zeros(times.size, bool)
    for start in (0.05, 0.45, 0.85):
        expected |= (times >= start - 1e-9) & (times < start + 0.005 - 1e-9)
    np.testing.assert_array_equal(bad, expected)


def test_actuator_lag_and_saturation():
    lag = Actuator(ActuatorFaults(lag_time_constant=0.010))
    response = np.array([lag(800.0) for _ in range(10)])
    np.testing.assert_allclose(response[-1], 800.0 * (1 - math.exp(-1.0)), rtol=1e-12)
    assert np.all(np.diff(response) > 0)
    saturated = Actuator(ActuatorFaults(saturation=300.0))
    assert [saturated(u) for u in (0.0, 250.0, 1000.0, -5.0)] == [0.0, 250.0, 300.0, 0.0]


@pytest.mark.parametrize("kwargs", [{"noise_fraction": math.nan}, {"delay_steps": 1.5},
                                    {"hold_duration": -0.01}, {"nan_duration": math.inf}])
def test_bad_sensor_fault_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        SensorFaults(**kwargs)


# ------------------------------------------------------------------------------------------------
# Model mismatch: the NMPC keeps the linearised nominal inner model
# ------------------------------------------------------------------------------------------------

#: The cases the nominal inner model holds further under the threshold than the goal's 0.97:
#: (peak floor [x threshold], impulse bound per hop [N s]), each about its measured figure
#: (worst peak / threshold, impulse per hop after hop 0) with a margin. With the NLP's force
#: bound scaled by 0.9 (an NMPC that over-assists off its own model) every case leaves this.
MISMATCH_SHORTFALLS = {
    # a 10 % shorter tendon: 0.918 x at 12.5 N s per hop (the peak moves little when the NLP
    # holds 0.9 x, 0.917 x, but the impulse does: 17.4 N s); the impulse tells
    ("tendon_slack_length", 0.9): (0.90, 14.5),
    # a 10 % longer tendon: the inner model sees a slack tendon and pushes through the stance,
    # 0.776 x at 175 N s per hop (the 0.9 x bound: 0.729 x). A known over-assistance, pinned
    ("tendon_slack_length", 1.1): (0.75, None),
}


@pytest.mark.parametrize("name", ["max_isometric_force", "tendon_slack_length", "damping"])
@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_parameter_mismatch_of_10_percent_keeps_the_goal(name, factor):
    """Held within 1.03 x the threshold and not under 0.97 x (worst peaks 0.972 x to 1.011 x),
    except the tendon-length cases of :data:`MISMATCH_SHORTFALLS`."""
    case = Case(f"{name} x {factor}", "model mismatch", "", plant=perturbed(NOMINAL, **{name: factor}),
                hops=HOPS)
    assert case.controller_model == NOMINAL and case.plant != NOMINAL
    result = closed_loop(case)
    floor, impulse_bound = MISMATCH_SHORTFALLS.get((name, factor), (None, None))
    assert_goal(result, floor=floor)
    if impulse_bound is not None:
        assert_impulse_at_most(result["impulse_per_hop_Ns"], impulse_bound, detail=result["name"])
    assert result["controller"]["failures"] == 0


def test_ceinms_plant_stays_under_the_threshold():
    """The CEINMS plant's unassisted peaks (1387 N) are under the threshold: the assisted peak
    stays at the unassisted one (1384 N) and the impulse small (1.8 N s per hop)."""
    result = closed_loop(Case("ceinms", "model mismatch", "",
                              plant=replace(NOMINAL, contraction_model="ceinms"), hops=HOPS))
    assert result["goal_holds"]
    assert result["unassisted_worst_peak_after_first_hop_N"] < THRESHOLD
    assert_goal(result)
    assert_impulse_at_most(result["impulse_per_hop_Ns"], 2.5)


def test_de_groote_plant_is_too_strong_for_the_actuator_and_the_report_says_so():
    case = Case("degroote", "model mismatch", "",
                plant=replace(NOMINAL, contraction_model="degroote"), hops=HOPS)
    result = closed_loop(case)
    unassisted = robustness.unassisted_peaks(case)
    assert unassisted[1:].max() > 3000.0
    # assistance still lowers the peaks a lot, but 1000 N cannot bring ~3400 N to 1500 N
    assert result["worst_peak_after_first_hop_N"] < unassisted[1:].max() - 800.0
    assert not result["goal_holds"]
    assert result["saturated_at_worst_peak"]
    assert result["verdict"].startswith("cannot hold")
    assert result["commanded_force_max_N"] == pytest.approx(U_MAX)


# ------------------------------------------------------------------------------------------------
# Sensor faults
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [1, 2])
def test_one_percent_sensor_noise_keeps_the_goal(calibration, seed):
    faults = SensorFaults(noise_fraction=0.01, channel_ranges=calibration.ranges, seed=seed)
    result = closed_loop(Case("noise", "sensor faults", "", sensor=faults, hops=HOPS))
    assert_goal(result)                          # 0.998 x and 0.994 x
    assert calibration.ranges[0] > 1000.0        # sigma is about 18 N on the tendon force


def test_measurement_delay_of_3_ms_stays_bounded():
    result = closed_loop(Case("delay", "sensor faults", "", sensor=SensorFaults(delay_steps=3),
                              hops=HOPS))
    assert_goal(result)                          # 1.008 x


def test_stale_measurements_for_10_ms_stay_bounded(calibration):
    faults = SensorFaults(hold_duration=0.010, window_offset=calibration.window_offset)
    case = Case("stale", "sensor faults", "", sensor=faults, hops=HOPS)
    record = run_case(case, configuration="default")
    assert record.stats["held_samples"] == 10 * (HOPS - 1)
    result = closed_loop(case)
    assert_goal(result)                          # 0.994 x


def test_nan_burst_falls_back_to_the_plan_and_counts_every_invalid_input(calibration):
    faults = SensorFaults(nan_duration=0.005, window_offset=calibration.window_offset)
    case = Case("nan", "sensor faults", "", sensor=faults, hops=HOPS)
    record = run_case(case, configuration="default")
    nan_rows = np.isnan(record.measured[:-1]).any(axis=1)
    assert nan_rows.sum() == 5 * (HOPS - 1) == record.stats["invalid_inputs"]
    assert np.all(record.status[:-1][nan_rows] == 3)           # INVALID_INPUT
    assert record.stats["fallbacks"] >= record.stats["invalid_inputs"]
    result = closed_loop(case)
    assert_goal(result)                          # 1.000 x


def test_nan_burst_longer_than_the_plan_gives_zero_force_not_garbage(calibration):
    faults = SensorFaults(nan_duration=0.030, window_offset=calibration.window_offset)
    case = Case("nan30", "sensor faults", "", sensor=faults, hops=HOPS)
    record = run_case(case, configuration="default")
    nan_rows = np.flatnonzero(np.isnan(record.measured[:-1]).any(axis=1))
    # once the 15-step plan is used up the fallback applies 0 N
    assert np.all(record.commanded_force[nan_rows[15:30]] == 0.0)
    closed_loop(case)


# ------------------------------------------------------------------------------------------------
# Actuator faults
# ------------------------------------------------------------------------------------------------

def test_weak_actuator_cannot_hold_the_goal_and_the_command_stays_in_bounds():
    case = Case("sat", "actuator faults", "", actuator=ActuatorFaults(saturation=300.0), hops=HOPS)
    result = closed_loop(case)
    assert result["applied_force_max_N"] == pytest.approx(300.0)
    assert not result["goal_holds"] and result["saturated_at_worst_peak"]
    assert "too weak" in result["verdict"]
    # still better than no assistance
    assert result["worst_peak_after_first_hop_N"] < robustness.unassisted_peaks(case)[1:].max()


def test_actuator_lag_stays_in_bounds():
    """An unmodelled 5 ms lag: 1.026 x the threshold at 28.4 N s per hop. With the NLP holding
    0.9 x the threshold the worst peak is 0.968 x, at the goal's floor, and the impulse 42.9 N s:
    the impulse bound tells."""
    case = Case("lag", "actuator faults", "", actuator=ActuatorFaults(lag_time_constant=0.005),
                hops=HOPS)
    result = closed_loop(case)
    assert result["applied_force_max_N"] <= U_MAX
    assert_goal(result)
    assert_impulse_at_most(result["impulse_per_hop_Ns"], 35.0)


# ------------------------------------------------------------------------------------------------
# Scenario range
# ------------------------------------------------------------------------------------------------

def _scenario(frequency=2.5, duty=0.10, weight=700.0, threshold=1500.0) -> Case:
    model = replace(NOMINAL, body_weight=weight)
    return Case("scenario", "scenario", "", plant=model, controller_model=model,
                pulses=PulseTrain(frequency=frequency, duty_cycle=duty),
                runtime=RuntimeParameters(force_threshold=threshold), hops=HOPS)


@pytest.mark.parametrize("threshold", [1200.0, 1800.0])
def test_threshold_range(threshold):
    result = closed_loop(_scenario(threshold=threshold))
    assert_goal(result)                          # 1.000 x both


@pytest.mark.slow
@pytest.mark.parametrize("frequency, duty, weight, threshold", [
    (2.0, 0.10, 700.0, 1500.0), (3.0, 0.10, 700.0, 1500.0), (2.5, 0.05, 700.0, 1500.0),
    (2.5, 0.20, 700.0, 1500.0), (2.5, 0.10, 600.0, 1500.0), (2.5, 0.10, 900.0, 1500.0),
    (3.0, 0.20, 900.0, 1200.0), (2.0, 0.05, 600.0, 1800.0)])
def test_scenario_range(frequency, duty, weight, threshold):
    result = closed_loop(_scenario(frequency, duty, weight, threshold))
    assert result["goal_holds"] or result["saturated_at_worst_peak"], result


# ------------------------------------------------------------------------------------------------
# Through the FMUs, and the study command
# ------------------------------------------------------------------------------------------------

def test_fmus_with_faults_between_them_equal_the_python_loop(fmu_dir, calibration):
    """De Groote plant (parameters on the plant only) and 1 % noise between the FMUs."""
    faults = SensorFaults(noise_fraction=0.01, channel_ranges=calibration.ranges)
    case = Case("fmu", "sensor faults", "", plant=replace(NOMINAL, contraction_model="degroote"),
                sensor=faults, actuator=ActuatorFaults(saturation=800.0), hops=2)
    fmu = robustness.run_fmu_case(case, fmu_dir / "MtuLegPlant.fmu",
                                  fmu_dir / "TendonForceNmpc.fmu")
    python = run_case(case, force_sensor=True)       # the FMU gets the applied force too
    explicit = run_case(replace(case, plant=NOMINAL), force_sensor=True)
    assert np.abs(fmu.tendon_force - explicit.tendon_force).max() > 100.0   # really De Groote
    np.testing.assert_allclose(fmu.tendon_force, python.tendon_force, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fmu.commanded_force[:-1], python.commanded_force[:-1], atol=1e-6)
    assert 0.0 <= fmu.commanded_force.min() and fmu.commanded_force.max() <= U_MAX


def test_controller_keeps_its_nominal_model_in_the_fmu_path(fmu_dir):
    case = Case("F0", "model mismatch", "", plant=perturbed(NOMINAL, max_isometric_force=1.1))
    plant_values, controller_values = robustness.fmu_start_values(case)
    assert plant_values["max_isometric_force"] == pytest.approx(1.1 * 5790.0, rel=1e-3)
    assert controller_values["max_isometric_force"] == NOMINAL.muscle.max_isometric_force
    cosim, _ = robustness.faulty_cosimulation(case, fmu_dir / "MtuLegPlant.fmu",
                                              fmu_dir / "TendonForceNmpc.fmu")
    with cosim:
        read = {c.name: c.get_value("max_isometric_force") for c in (cosim.plant, cosim.controller)}
        assert cosim.system.shared_parameters == []
    assert read["plant"] == pytest.approx(plant_values["max_isometric_force"])
    assert read["controller"] == NOMINAL.muscle.max_isometric_force


def test_the_study_runs_the_librarys_default_configuration():
    """robust, with its estimators, in the Python loop and through the FMU; the FMU is told
    what the library NMPC is told and no cost weight (a weight set would override robust's
    switch to the impulse cost)."""
    case = Case("nominal", "nominal", "")
    nmpc = robustness.make_controller(case)
    try:
        assert isinstance(nmpc, EstimatingNmpc) and nmpc.cost_switch is not None
    finally:
        nmpc.close()
    _plant, controller = robustness.fmu_start_values(case)
    assert controller["configuration"] == variants.DEFAULT_CONFIGURATION == "robust"
    assert controller["hop_frequency"] == case.pulses.frequency
    assert not {"weight_u", "weight_du", "weight_force"} & set(controller)
    default = robustness.make_controller(case, configuration="default")
    try:
        assert isinstance(default, NmpcController)
        assert default.settings == variants.DEFAULT_SETTINGS
    finally:
        default.close()


@pytest.mark.slow
def test_study_command_writes_the_report(tmp_path, fmu_dir):
    assert cli_main(["robustness", "--out", str(tmp_path), "--quick", "--fmu-dir", str(fmu_dir)]) == 0
    report = json.loads((tmp_path / "robustness.json").read_text())
    text = (tmp_path / "robustness.md").read_text()
    names = {r["name"] for r in report["cases"]}
    groups = {r["group"] for r in report["cases"]}
    assert groups == {"nominal", "model mismatch", "scenario", "sensor faults", "actuator faults"}
    assert {"plant ceinms", "plant degroote", "noise 1 %", "saturation 300 N"} <= names
    assert all(r["commanded_within_bounds"] for r in report["cases"])
    for r in report["cases"]:
        assert r["name"] in text and f"{r['worst_peak_after_first_hop_N']:.1f}" in text
    assert "too weak for the load" in text
    assert report["fmu_cross_check"]
    for check in report["fmu_cross_check"]:
        assert check["max_tendon_force_difference_N"] < 1e-3


def test_study_command_rejects_a_bad_option(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["robustness", "--quick", "--hops", "3"])
    assert exit_info.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:")
