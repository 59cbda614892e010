"""The NMPC that knows its actuator (lag state, delay prediction, applied-force estimate), the
longer horizon, the eliminated states, the positive-work penalty, the periodic excitation
forecast, and the closed-loop claims of issue 16 in Python (plant library, no FMUs)."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from controller.configurations import variants
from controller.excitation import PeriodicExcitationForecast
from controller.nlp.formulation import Formulation, FormulationSettings, RuntimeParameters
from controller.nlp.solvers import IpoptBackend
from controller.nmpc import NmpcController, StepStatus
from cosim.studies.compare.library import ComparisonCase, evaluate, run_case
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters
from tests.goal_bounds import assert_goal_held_without_over_assisting

LAG = ActuatorParameters(time_constant=0.02)


@cache
def unassisted_record():
    return run_case(ComparisonCase(), None)


def aware(model: HoppingParameters, **options) -> NmpcController:
    return variants.make_nmpc("actuator_aware", model, hop_frequency=2.5,
                              **{"deadline": None, **options})


# ------------------------------------------------------------------------------------------------
# Formulation
# ------------------------------------------------------------------------------------------------

def test_lag_model_predicts_the_lagging_plant():
    """15 steps of the "lag" inner model (1 RK4 step per ms, force-state form) against the
    lagging plant (10 RK4 sub-steps per ms, fibre-length form) from states along a hop, with a
    command that switches: the applied force to round-off, the tendon force within 1 N."""
    f = Formulation(FormulationSettings(actuator_model="lag"))
    model = HoppingParameters(actuator=LAG)
    plant = leg.actuated_rk4_step_function(model, 1e-3, 10)
    outputs = leg.outputs_function(model)
    trajectory = hopping.simulate_rk4(HoppingParameters(), 1.2)
    worst_force = worst_applied = 0.0
    for k in range(420, 1200, 37):
        x = np.append(trajectory.states[k], 250.0)
        z = f.scale_state(np.concatenate([leg.fiber_state_to_force_state(x[:4], model), [0.0, 250.0]]))
        e = trajectory.excitation[k]
        for j in range(15):
            command = 800.0 * (j % 3 == 0)
            z = np.asarray(f.step_function(z, command / 1000.0, e, f.model_vector(model))).ravel()
            x = np.asarray(plant(x, command, e)).ravel()
            predicted = f.unscale_state(z)
            worst_force = max(worst_force, abs(predicted[0] - float(outputs(x[:4])[0])))
            worst_applied = max(worst_applied, abs(predicted[5] - x[4]))
    assert worst_applied < 1e-9
    assert worst_force < 1.0, f"{worst_force:.3f} N"


def test_eliminated_states_solve_the_same_problem():
    """Substituting activation and previous command (eliminate_states) leaves the optimum of
    the NLP unchanged: IPOPT gives the same plan for both from a state in a pulse."""
    model = HoppingParameters()
    trajectory = hopping.simulate_rk4(model, 0.47)
    m = np.append(leg.fiber_state_to_force_state(trajectory.states[-1], model), 1.0)
    plans = []
    for eliminate in (False, True):
        f = Formulation(FormulationSettings(eliminate_states=eliminate, actuator_model="lag"))
        backend = IpoptBackend(f, tolerance=1e-10)
        f.parameter_vector(m, 120.0, RuntimeParameters(model=replace(model, actuator=LAG)),
                           out=backend.p, applied_actuator_force=200.0)
        backend.cold_start()
        assert backend.solve()
        plans.append(f.controls(backend.x))
    assert plans[0].max() > 100.0            # the pulse needs assistance: a real plan
    np.testing.assert_allclose(plans[1], plans[0], atol=1e-3)
    assert Formulation(FormulationSettings(eliminate_states=True)).layout.n_w < \
        Formulation().layout.n_w


def test_coarse_intervals_extend_the_horizon():
    s = FormulationSettings(horizon_steps=8, coarse_steps=6, coarse_sample_time=0.005)
    assert s.horizon == pytest.approx(0.038)
    assert s.interval_lengths == (0.001,) * 8 + (0.005,) * 6
    f = Formulation(s)
    assert f.layout.control.size == 14
    shift_w, _ = f.shift_indices()
    w = np.arange(f.layout.n_w)
    # fine stages shift by one sample; coarse stages keep their values
    assert w[shift_w][f.layout.control[3]] == f.layout.control[4]
    assert w[shift_w][f.layout.control[10]] == f.layout.control[10]


def test_paper_structure_keeps_its_layout_and_key():
    """The added settings at their defaults change neither the parameter layout nor the key."""
    f = Formulation()
    assert "actuator_model" not in FormulationSettings().key()
    assert f.n_state == 5 and f.decided == (0, 1, 2, 3, 4)
    from controller.nlp.formulation import PARAMETER_NAMES

    assert f.parameter_names == PARAMETER_NAMES


def test_ideal_structure_refuses_a_lag_it_would_ignore():
    with pytest.raises(ValueError, match="actuator_time_constant.*'lag'"):
        NmpcController(configuration="default",
                       runtime=RuntimeParameters(model=HoppingParameters(actuator=LAG)),
                       warm_up=False)


def test_actuator_delay_adds_to_the_input_delay():
    model = HoppingParameters(actuator=ActuatorParameters(delay=0.003))
    controller = NmpcController(configuration="default",
                                runtime=RuntimeParameters(model=model), input_delay_steps=1,
                                warm_up=False)
    assert controller.delay_steps == 4
    with pytest.raises(ValueError, match="actuator_delay"):
        controller.update_runtime(model=HoppingParameters(actuator=ActuatorParameters(delay=0.0025)))
    controller.close()


# ------------------------------------------------------------------------------------------------
# Excitation forecast
# ------------------------------------------------------------------------------------------------

def test_forecast_repeats_the_last_period():
    pulses = PulseTrain()
    forecast = PeriodicExcitationForecast(1e-3)
    for k in range(1190):
        forecast.record(pulses(k * 1e-3))
    assert forecast.period_samples == 400
    ahead = forecast.forecast(np.arange(0, 120))
    truth = np.array([pulses((1189 + j) * 1e-3) for j in range(120)])
    np.testing.assert_array_equal(ahead, truth)


def test_forecast_holds_until_it_knows_a_period():
    pulses = PulseTrain()
    blind = PeriodicExcitationForecast(1e-3)
    told = PeriodicExcitationForecast(1e-3, expected_period=0.4)
    for k in range(430):    # one pulse seen (at 50 ms)
        blind.record(pulses(k * 1e-3))
        told.record(pulses(k * 1e-3))
    assert blind.period_samples is None
    np.testing.assert_array_equal(blind.forecast(np.arange(40)), np.zeros(40))
    assert told.period_samples == 400
    np.testing.assert_array_equal(told.forecast(np.array([20, 21])), [0.0, 1.0])   # 450 ms
    for _ in range(1000):   # the pattern stops: back to holding
        told.record(0.0)
    assert told.period_samples is None


def test_forecast_interval_means_and_bad_samples():
    pulses = PulseTrain()
    forecast = PeriodicExcitationForecast(1e-3)
    for k in range(1230):
        forecast.record(pulses(k * 1e-3) if k != 1000 else math.nan)
    lengths = [1] * 8 + [5] * 6
    means = forecast.interval_means(2, lengths)
    edges = np.concatenate(([2], 2 + np.cumsum(lengths)))
    truth = [np.mean([pulses((1229 + j) * 1e-3) for j in range(a, b)])
             for a, b in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_allclose(means, truth)


# ------------------------------------------------------------------------------------------------
# Controller
# ------------------------------------------------------------------------------------------------

@cache
def _aware_lag_controller() -> NmpcController:
    return aware(HoppingParameters(actuator=replace(LAG, delay=0.003)))


def test_applied_force_estimate_follows_the_plant_and_a_sensor():
    """Without a sensor the controller's applied-force estimate is the plant's (same lag, the
    delayed commands it sent); a sensor value replaces it."""
    controller = _aware_lag_controller()
    controller.reset()
    case = ComparisonCase(actuator_time_constant=0.02, actuator_delay=0.003, hops=2)
    estimates = []
    step = controller.step

    def recording(m, applied=None):
        estimates.append(controller.predicted_applied_force)
        return step(m, applied)

    controller.step = recording
    try:
        record = run_case(case, controller)
    finally:
        del controller.step
    np.testing.assert_allclose(estimates, record.applied_force, rtol=1e-9, atol=1e-9)
    assert record.applied_force.max() > 100.0
    acting = controller.snapshot()["pending"][0]     # the command that acts over the next sample
    controller.step(np.array([1400.0, 0.372, 0.1, 0.5, 1.0]), 321.0)
    expected = acting + (321.0 - acting) * math.exp(-1e-3 / LAG.time_constant)
    assert controller.snapshot()["applied"] == pytest.approx(expected, rel=1e-12)
    controller.reset()


def test_aware_controller_output_is_always_bounded():
    controller = _aware_lag_controller()
    controller.reset()
    for m, applied in [([np.nan] * 5, None), ([1e30, 0.37, 0.0, 0.5, 1.0], 1e30),
                       ([1500.0, 0.37, -5.0, 2.0, -1.0], math.nan), ([-100.0, 0.2, 3.0, 0.0, 0.0], -50.0),
                       ([1600.0, 0.375, 0.1, 0.6, 1.0], 400.0)]:
        result = controller.step(np.asarray(m, float), applied)
        assert math.isfinite(result.actuator_force) and 0.0 <= result.actuator_force <= 1000.0
    assert controller.stats.invalid_inputs >= 1
    controller.reset()


def test_snapshot_restores_forecast_and_estimate():
    controller = _aware_lag_controller()
    controller.reset()
    pulses = PulseTrain()
    trajectory = hopping.simulate_rk4(HoppingParameters(), 1.0)
    m = lambda k: np.append(leg.fiber_state_to_force_state(trajectory.states[k], HoppingParameters()),  # noqa: E731
                            pulses(k * 1e-3))
    for k in range(900):
        controller.step(m(k))
    state = controller.snapshot()
    first = [controller.step(m(k)).actuator_force for k in range(900, 960)]
    controller.restore(state)
    again = [controller.step(m(k)).actuator_force for k in range(900, 960)]
    assert first == again
    controller.reset()


# ------------------------------------------------------------------------------------------------
# Closed-loop claims (issue 16 "Must show", Python level)
# ------------------------------------------------------------------------------------------------

def _figures(case: ComparisonCase, controller: str) -> dict:
    return evaluate(case, run_case(case, controller), unassisted_record())


def _assert_goal(e: dict, case: ComparisonCase, **options) -> None:
    """Both sides of the goal for the figures ``e`` of ``case`` (tests/goal_bounds.py)."""
    assert_goal_held_without_over_assisting(e["worst_peak_N"], case.force_threshold,
                                            e["unassisted_worst_peak_N"], detail=e["hop_peaks_N"],
                                            **options)


@pytest.mark.parametrize("tau, delay", [(0.020, 0.0), (0.030, 0.003)])
def test_known_lag_holds_the_threshold(tau, delay):
    """0.999 x the threshold at both lags (0.90 x with the NLP holding 0.9 x)."""
    case = ComparisonCase(actuator_time_constant=tau, actuator_delay=delay)
    e = _figures(case, "actuator_aware")
    _assert_goal(e, case)
    assert not e["harm"]


@pytest.mark.slow
@pytest.mark.parametrize("tau", [0.010, 0.020, 0.030])
@pytest.mark.parametrize("delay", [0.0, 0.003])
def test_known_lag_holds_the_threshold_everywhere(tau, delay):
    """0.998 x to 0.999 x the threshold over the grid."""
    case = ComparisonCase(actuator_time_constant=tau, actuator_delay=delay)
    _assert_goal(_figures(case, "actuator_aware"), case)


def test_unmodelled_lag_does_no_harm():
    """Plant lags 20 ms, the controllers are told 0: the NMPC without remedies (15 x 1 ms,
    excitation prediction, no penalty: the default before issue 16) raises the peak above the
    unassisted one; the actuator-aware NMPC and that NMPC with only the positive-work penalty
    do not. Told no lag, the actuator-aware NMPC holds the peak under the threshold, at 0.938 x
    (1407 N): an over-assistance of 6 %, pinned at 0.92 x so that it does not grow (with the
    NLP holding 0.9 x the threshold: 0.881 x)."""
    case = ComparisonCase(actuator_time_constant=0.02, known=False)
    plain = NmpcController(FormulationSettings(horizon_steps=15, activation_prediction="excitation",
                                               coarse_steps=0, positive_work_penalty=False),
                           deadline=None)
    try:
        assert evaluate(case, run_case(case, plain), unassisted_record())["harm"]
    finally:
        plain.close()
    aware_figures = _figures(case, "actuator_aware")
    assert not aware_figures["harm"]
    _assert_goal(aware_figures, case, floor=0.92)
    settings = replace(variants.DEFAULT_SETTINGS, positive_work_penalty=True, eliminate_states=True)
    runtime = RuntimeParameters(positive_work_weight=variants.AWARE_POSITIVE_WORK_WEIGHT)
    controller = NmpcController(settings, runtime, deadline=None)
    try:
        e = evaluate(case, run_case(case, controller), unassisted_record())
    finally:
        controller.close()
    assert not e["harm"], e["hop_peaks_N"]


def test_positive_work_penalty_keeps_the_nominal_peak_without_positive_work():
    """Ideal actuator: the penalty moves the assistance before the shortening (no positive
    work) and still holds 1500 N; the default NMPC does positive work at the peak."""
    settings = replace(variants.DEFAULT_SETTINGS, positive_work_penalty=True, eliminate_states=True)
    runtime = RuntimeParameters(positive_work_weight=variants.AWARE_POSITIVE_WORK_WEIGHT)
    controller = NmpcController(settings, runtime, deadline=None)
    try:
        penalised = evaluate(ComparisonCase(), run_case(ComparisonCase(), controller))
    finally:
        controller.close()
    default = _figures(ComparisonCase(), "default")
    assert abs(default["worst_peak_N"] - 1500.0) < 0.05
    assert abs(penalised["worst_peak_N"] - 1500.0) < 0.5
    assert default["positive_work_per_hop_J"] > 1.0
    assert penalised["positive_work_per_hop_J"] < 0.05


def test_aware_controller_ideal_actuator_holds_and_reports_ok():
    """1474.7 N (0.983 x): under 1500.5 N and not under 0.97 x (0.897 x with the NLP holding
    0.9 x the threshold)."""
    e = _figures(ComparisonCase(), "actuator_aware")
    assert e["worst_peak_N"] <= 1500.5
    _assert_goal(e, ComparisonCase())
    assert e["controller_stats"]["failures"] == 0
    assert e["commanded_within_bounds"]


def test_step_status_of_the_lag_structure():
    controller = _aware_lag_controller()
    controller.reset()
    r = controller.step(np.array([700.0, 0.3727, 0.14, 0.0, 0.0]))
    assert r.status == StepStatus.OK
    controller.reset()


def test_contact_gate_keeps_a_mismatched_plant_on_the_ground():
    """A plant whose tendon is 10 % longer than the inner model's: the 38 ms prediction sees tens
    of kN at standing. Without the contact gate the actuator-aware NMPC pushed 1000 N (more than
    the body weight) off a slack tendon and launched the body (the plant state left every
    physical range); with it the command stays proportional to the tendon force below half the
    body weight, the body keeps hopping and no peak exceeds the unassisted one. It still
    over-assists: the inner model sees a slack tendon and the worst later peak is 825 N (0.55 x
    the 1500 N threshold, 1906 N unassisted); pinned at 0.52 x so that it does not grow (the NLP
    holding 0.9 x the threshold: 737 N, 0.49 x)."""
    nominal = HoppingParameters()
    plant = replace(nominal, muscle=nominal.muscle.with_(
        tendon_slack_length=1.1 * nominal.muscle.tendon_slack_length))
    pulses = PulseTrain()
    controller = aware(nominal)
    gate = controller.runtime.contact_force
    assert gate == pytest.approx(0.5 * nominal.body_weight)
    m = np.zeros(5)
    worst_ratio = [0.0]

    def command(t, x):
        m[0:4] = leg.fiber_state_to_force_state(x, plant)
        m[4] = pulses(t)
        u = controller.step(m).actuator_force
        worst_ratio[0] = max(worst_ratio[0], u / (1000.0 * min(1.0, max(m[0], 1.0) / gate)))
        return u

    try:
        assisted = hopping.simulate_rk4(plant, 1.25, excitation=pulses, actuator=command)
    finally:
        controller.close()
    unassisted = hopping.simulate_rk4(plant, 1.25, excitation=pulses)
    assert np.all(np.isfinite(assisted.states))
    assert assisted.mtu_length.min() > 0.3                      # no launch
    assert worst_ratio[0] <= 1.0 + 1e-9                         # the gate held every sample
    later = assisted.time >= pulses.onset + pulses.period
    assert assisted.tendon_force[later].max() <= unassisted.tendon_force[later].max()
    assert assisted.tendon_force[later].max() >= 0.52 * controller.runtime.force_threshold
