"""The predictive PD baseline (controller.baselines.predictive_pd): its law, its bounds, its tuning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.baselines.predictive_pd import (
    DEFAULT_GAINS,
    TUNING_GRID,
    PdGains,
    PdSettings,
    PredictivePdController,
    default_scenario_figures,
    tune_gains,
    tuning_objective,
)
from controller.nmpc import StepStatus


def test_law_on_a_force_ramp():
    """F_T = 1400 + 50000 t [N]: rate 50 kN/s, predicted 10 ms ahead 500 N higher; K_p = 2,
    K_d = 0.01 s: u = 2 e + 0.01 de/dt with de/dt = the ramp's rate once in excess."""
    pd = PredictivePdController(PdGains(2.0, 0.01, 0.010), PdSettings(1500.0, 20000.0))
    forces = 1400.0 + 50.0 * np.arange(6)          # 1 ms samples: +50 N each
    commands = [pd.step([f, 0.37, 0.0, 0.5, 1.0]).actuator_force for f in forces]
    # sample 0: no rate yet -> predicted 1400 < 1500 -> 0
    assert commands[0] == 0.0
    # sample 1: rate 50 kN/s -> predicted 1450 + 500 = 1950, excess 450 (from 0): 2*450 + 0.01*450/1e-3
    assert commands[1] == pytest.approx(2 * 450 + 0.01 * 450 / 1e-3)
    # later: excess grows 50 N per sample: 2 e + 0.01 * 50 / 1e-3
    for k in range(2, 6):
        excess = forces[k] + 500.0 - 1500.0
        assert commands[k] == pytest.approx(2 * excess + 500.0)


def test_idle_below_the_threshold():
    """A jump of the force rate far below the threshold (a pulse onset) kicks no derivative:
    the predicted force stays under the threshold, so the command stays 0."""
    pd = PredictivePdController(DEFAULT_GAINS)
    for f in (700.0, 700.0, 720.0, 745.0, 770.0):
        assert pd.step([f, 0.37, 0.1, 0.2, 1.0]).actuator_force == 0.0


def test_saturates_at_the_limit():
    pd = PredictivePdController(PdGains(5.0, 0.0, 0.0), PdSettings(1500.0, 300.0))
    assert pd.step([2000.0, 0, 0, 0, 0]).actuator_force == 300.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(-1e6, 1e6)), min_size=1, max_size=40))
def test_output_is_always_finite_and_bounded(forces):
    pd = PredictivePdController(DEFAULT_GAINS, PdSettings(1500.0, 1000.0))
    for f in forces:
        r = pd.step([f, 0.37, 0.0, 0.5, 1.0])
        assert math.isfinite(r.actuator_force) and 0.0 <= r.actuator_force <= 1000.0
        if not math.isfinite(f):
            assert r.status == StepStatus.INVALID_INPUT and r.actuator_force == 0.0


def test_bad_measurements_and_gains():
    pd = PredictivePdController()
    for m in (None, [], "x", [object()]):
        assert pd.step(m).actuator_force == 0.0
    with pytest.raises(ValueError, match="prediction_time"):
        PdGains(prediction_time=-0.01)
    with pytest.raises(ValueError, match="force_threshold"):
        PdSettings(force_threshold=math.nan)


def test_snapshot_restore():
    pd = PredictivePdController()
    for f in (1400.0, 1450.0, 1520.0):
        pd.step([f, 0, 0, 0, 0])
    state = pd.snapshot()
    a = [pd.step([f, 0, 0, 0, 0]).actuator_force for f in (1560.0, 1580.0)]
    pd.restore(state)
    assert [pd.step([f, 0, 0, 0, 0]).actuator_force for f in (1560.0, 1580.0)] == a


def test_tuned_gains_hold_the_nominal_threshold_and_are_locally_best():
    """The default gains hold 1500 N on the default scenario, and no neighbour on the tuning
    grid scores better by the tuning objective (the full search is the slow test below)."""
    worst, impulse = default_scenario_figures(PredictivePdController(DEFAULT_GAINS))
    assert worst <= 1.03 * 1500.0
    best = tuning_objective(worst, impulse, 1500.0)
    fields = {"prediction_time": DEFAULT_GAINS.prediction_time,
              "proportional_gain": DEFAULT_GAINS.proportional_gain,
              "derivative_gain": DEFAULT_GAINS.derivative_gain}
    for name, values in TUNING_GRID.items():
        i = values.index(fields[name])
        for j in (i - 1, i + 1):
            if 0 <= j < len(values):
                gains = PdGains(**{**fields, name: values[j]})
                score = tuning_objective(*default_scenario_figures(PredictivePdController(gains)),
                                         1500.0)
                assert score >= best, (gains, score, best)


@pytest.mark.slow
def test_tuning_rederives_the_default_gains():
    result = tune_gains()
    assert result.gains == DEFAULT_GAINS
    assert len(result.table) == np.prod([len(v) for v in TUNING_GRID.values()])
