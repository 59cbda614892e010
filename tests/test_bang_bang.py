"""The bang-bang yardstick (controller.baselines.bang_bang): it holds the threshold on a small
closed loop, it never commands outside [0, u_max], and its best-tau rule breaks ties as stated."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.baselines.bang_bang import (
    PREDICTION_TIMES,
    BangBangController,
    BangBangSettings,
    best_prediction_time,
)
from controller.nmpc import simulate_closed_loop
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters


def _run(controller: BangBangController, hops: int = 4):
    pulses = PulseTrain()
    duration = round((pulses.onset + hops * pulses.period) / 1e-3) * 1e-3
    results = []
    trajectory = simulate_closed_loop(controller, duration, HoppingParameters(), pulses,
                                      step=1e-3, step_results=results)
    peaks = hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)
    impulses = [float(np.sum(trajectory.applied_actuator_force[w])) * 1e-3
                for w in hopping.hop_windows(trajectory.excitation)[1:]]
    return float(peaks[1:].max()), float(np.mean(impulses)), results


def test_the_best_tau_holds_the_default_threshold_with_only_0_or_u_max():
    settings = BangBangSettings(force_threshold=1500.0, actuator_force_max=1000.0)
    choice = best_prediction_time(_run, settings)
    assert choice.prediction_time in PREDICTION_TIMES
    assert [t for t, _, _ in choice.table] == list(PREDICTION_TIMES)
    # the unassisted peak is about 1885 N: holding means the rule pushed at the right time
    assert choice.worst_peak <= 1.03 * 1500.0
    assert choice.worst_peak == min(w for _, w, _ in choice.table)
    commands = {r.actuator_force for r in choice.result}
    assert commands == {0.0, 1000.0}


def test_commands_stay_in_bounds_for_any_measurement():
    controller = BangBangController(BangBangSettings(force_threshold=1500.0,
                                                     actuator_force_max=700.0))
    rng = np.random.default_rng(3)
    values = [*rng.normal(1500.0, 3000.0, 200), math.nan, math.inf, -math.inf, 1e308, -1e308,
              2000.0, 2000.0]
    for value in values:
        u = controller.step([value, 0.3, 0.0, 0.1, 0.1]).actuator_force
        assert math.isfinite(u) and 0.0 <= u <= 700.0
    assert controller.step([]).actuator_force == 0.0
    assert controller.stats.invalid_inputs == 4


def test_the_force_filter_delays_a_step_above_the_threshold():
    # a measured jump from 0 to 1600 N (threshold 1500 N): the 3 ms filter needs a few samples
    # (1 - exp(-k/3) > 15/16 at k = 9 without the rate term); unfiltered, the first sample pushes
    controller = BangBangController(BangBangSettings(prediction_time=0.0))
    assert controller.step([0.0, 0, 0, 0, 0]).actuator_force == 0.0
    commands = [controller.step([1600.0, 0, 0, 0, 0]).actuator_force for _ in range(12)]
    assert commands[0] == 0.0 and commands[-1] == 1000.0
    first = commands.index(1000.0)
    assert first == int(np.argmax(1600.0 * (1 - np.exp(-np.arange(1, 13) / 3.0)) > 1500.0))


def test_ties_go_to_the_lower_impulse_then_the_earlier_tau():
    figures = {0.010: (1500.0, 20.0), 0.020: (1500.005, 18.0), 0.050: (1400.0, 30.0)}

    def simulate(controller):
        worst, impulse = figures[controller.settings.prediction_time]
        return worst, impulse, controller.settings.prediction_time

    assert best_prediction_time(simulate).prediction_time == 0.050
    figures[0.050] = (1600.0, 30.0)
    assert best_prediction_time(simulate).prediction_time == 0.020    # tie, less impulse
    figures[0.020] = (1500.005, 20.0)
    assert best_prediction_time(simulate).prediction_time == 0.010    # full tie: earlier tau
    figures[0.010] = (math.nan, 1.0)
    assert best_prediction_time(simulate).prediction_time == 0.020    # NaN is the worst


@pytest.mark.parametrize("field", ["force_filter_time", "rate_filter_time"])
def test_the_filters_cannot_be_switched_off(field):
    with pytest.raises(ValueError, match=field):
        BangBangSettings(**{field: 0.0})
