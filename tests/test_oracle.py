"""The oracle: the NMPC task with the plant's own model (the exact implicit references included)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.baselines.oracle import OracleController, OracleFormulation, OracleSettings
from controller.nlp.formulation import RuntimeParameters
from controller.nmpc import StepStatus, simulate_closed_loop
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters


@pytest.mark.parametrize("model", ["linearised", "ceinms", "degroote"])
def test_the_oracles_model_is_the_plants(model):
    """With the plant's 10 sub-steps the oracle's step is the plant's RK4 step, and for the
    implicit references the stage velocities of the exact solve make every equilibrium residual
    of the NLP vanish: the NLP's model is the plant, not an approximation of it."""
    plant = HoppingParameters(contraction_model=model, body_weight=800.0)
    settings = OracleSettings(horizon_steps=3, integrator_steps=10)
    f = OracleFormulation(plant, settings)
    plant_step = leg.rk4_step_function(plant, 1e-3, 10)
    x = leg.standing_state(plant)
    x[3] = 0.4
    for u, e in ((0.0, 1.0), (300.0, 1.0), (800.0, 0.0)):
        ours = np.asarray(f.step(x, u, e)[0]).ravel()
        theirs = np.asarray(plant_step(x, u, e)).ravel()
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-15)
        x = theirs
    w = f.rollout(leg.standing_state(plant), np.array([0.0, 200.0, 400.0]), np.ones(3), 1500.0)
    p = np.zeros(f.n_p)
    p[:4] = leg.standing_state(plant)
    p[5:8] = 1.0
    p[8] = 1500.0
    import casadi as ca

    g = np.asarray(ca.Function("g", [f.nlp["x"], f.nlp["p"]], [f.nlp["g"]])(w, p)).ravel()
    kind = np.array(f.kind)
    assert np.max(np.abs(g[kind == "eq"])) < 1e-9
    assert f.implicit == (model != "linearised")


def test_oracle_holds_the_threshold_with_less_force_than_it_needs_without_preview():
    """First hop of the nominal plant (unassisted peak about 1331 N) at a 1300 N threshold: the
    oracle holds it; with its horizon cut to 15 ms and the excitation held (the NMPC's view) it
    needs a larger actuator force for the same hop."""
    plant = HoppingParameters()
    runtime = RuntimeParameters(force_threshold=1300.0, weight_force=0.0)
    pulses = PulseTrain()
    results = {}
    for name, settings in (("oracle", OracleSettings(horizon_steps=40)),
                           ("short", OracleSettings(horizon_steps=15, excitation_preview="held"))):
        oracle = OracleController(plant, runtime, settings, pulses)
        run = simulate_closed_loop(oracle, 0.2, plant, pulses, state_feedback=True)
        results[name] = run
        assert oracle.stats.failures == 0
        assert np.all((run.actuator_force >= 0.0) & (run.actuator_force <= 1000.0))
    unassisted = hopping.simulate_rk4(plant, 0.2)
    assert unassisted.tendon_force.max() > 1330.0
    assert results["oracle"].tendon_force.max() == pytest.approx(1300.0, abs=1.0)
    assert results["short"].actuator_force.max() > 1.2 * results["oracle"].actuator_force.max()


def test_oracle_output_is_safe_on_bad_input():
    plant = HoppingParameters()
    oracle = OracleController(plant, RuntimeParameters(actuator_force_max=400.0),
                              OracleSettings(horizon_steps=5))
    x = leg.standing_state(plant)
    assert oracle.step_state(x, 0.0).status == StepStatus.OK
    bad = oracle.step_state(np.array([np.nan, *x[1:]]), 0.001)
    assert bad.status == StepStatus.INVALID_INPUT and 0.0 <= bad.actuator_force <= 400.0
    assert oracle.stats.invalid_inputs == 1


def test_oracle_settings_are_checked():
    with pytest.raises(ValueError, match="horizon_steps = 0"):
        OracleSettings(horizon_steps=0)
    with pytest.raises(ValueError, match="excitation_preview = 'future'"):
        OracleSettings(excitation_preview="future")
    assert replace(OracleSettings(), integrator_steps=4).integrator_steps == 4


def test_idle_samples_answer_what_ipopt_answers():
    """OracleSettings.skip_idle: where the 0 N rollout stays under the threshold and the previous
    force was 0, the oracle answers 0 N without IPOPT (the exact optimum: every cost term vanishes
    there); IPOPT on the same samples answers within its interior point's distance from the bound
    (measured 0.3-0.6 N: the cost's gradient at 0 N is 0, so the barrier term sets it), under
    1 N = 0.1 % of u_max. Not taken with weight_force > 0 (the force term does not vanish)."""
    plant = HoppingParameters()
    pulses = PulseTrain()
    x = leg.standing_state(plant)
    runtime = RuntimeParameters(force_threshold=1500.0, weight_force=0.0)
    times = (0.0, 0.05, 0.1)      # standing, before the first pulse
    answers = {}
    for skip in (True, False):
        oracle = OracleController(plant, runtime, OracleSettings(horizon_steps=20, skip_idle=skip),
                                  pulses)
        answers[skip] = [oracle.step_state(x, t).actuator_force for t in times]
        assert oracle.idle_steps == (len(times) if skip else 0)
    assert answers[True] == [0.0] * len(times)
    assert all(0.0 <= u < 1.0 for u in answers[False])
    weighted = OracleController(plant, replace(runtime, weight_force=0.1),
                                OracleSettings(horizon_steps=20), pulses)
    weighted.step_state(x, 0.0)
    assert weighted.idle_steps == 0
