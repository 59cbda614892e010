"""The plant FMU's actuator (issue 16): lag and transport delay as the library applies them,
``applied_actuator_force``, FMU states with pending commands, refusals by name, and the
full_range contraction model in the plant FMU.

The session's FMU is stepped by hand (:class:`tests.fmu_stepping.SteppedFmu`) with a fixed
command sequence and compared with :func:`fmu_src.hopping.simulate_rk4` given the same commands:
the same equations (:mod:`fmu_src.actuator`, :func:`fmu_src.leg.actuated_rk4_step_function`), so
the same numbers.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cosim.master import CoSimulation, MasterError
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters
from tests.fmu_stepping import SteppedFmu

STEP = 1e-3
STEPS = 400
#: A command sequence that changes every step (so a delay of n steps is visible sample by sample).
COMMANDS = 300.0 + 250.0 * np.sin(np.arange(STEPS + 1) * 0.07) + 40.0 * np.cos(np.arange(STEPS + 1) * 1.3)


def _plant(plant_fmu: Path, name: str = "plant", **parameters) -> SteppedFmu:
    """One instance of the plant FMU, initialised with ``parameters``."""
    return SteppedFmu(plant_fmu, name).start(**parameters)


def _run(fmu: SteppedFmu, start: int, commands) -> np.ndarray:
    """Step ``fmu`` from sample ``start`` with one command [N] per step; rows [tendon_force,
    applied_actuator_force, mtu_length] after each step."""
    rows = []
    for j, command in enumerate(commands):
        fmu.set(actuator_force=command)
        fmu.step((start + j) * STEP, STEP)
        rows.append(fmu.get("tendon_force", "applied_actuator_force", "mtu_length"))
    return np.array(rows)


def _library(actuator: ActuatorParameters, model: str = "linearised"):
    params = HoppingParameters(actuator=actuator, contraction_model=model)
    calls = iter(COMMANDS)
    return hopping.simulate_rk4(params, STEPS * STEP, excitation=PulseTrain(),
                                actuator=lambda _t, _x: next(calls))


@pytest.mark.parametrize(("tau", "delay"), [(0.0, 0.0), (0.0, 0.003), (0.02, 0.0), (0.02, 0.003),
                                            (0.03, 0.02)])
def test_the_fmu_applies_the_libraries_lag_and_delay(plant_fmu, tau, delay):
    """Tendon force and applied force, step by step, equal the library's closed loop with the
    same commands (the applied force after step k is the library's at k + 1 with a lag, the
    delayed command of step k without)."""
    fmu = _plant(plant_fmu, actuator_time_constant=tau, actuator_delay=delay)
    try:
        assert fmu.get("applied_actuator_force") == [0.0]
        rows = _run(fmu, 0, COMMANDS[:STEPS])
    finally:
        fmu.free()
    reference = _library(ActuatorParameters(tau, delay))
    np.testing.assert_array_equal(rows[:, 0], reference.tendon_force[1:])
    applied = reference.applied_actuator_force
    expected = applied[1:] if tau > 0 else applied[:-1]
    np.testing.assert_array_equal(rows[:, 1], expected)
    steps = round(delay / STEP)
    if tau == 0.0:   # without a lag the applied force is the command of `steps` samples before
        np.testing.assert_array_equal(rows[steps:, 1], COMMANDS[:STEPS - steps])
        assert np.all(rows[:steps, 1] == 0.0)


def test_the_ideal_actuator_is_todays_plant(plant_fmu):
    """tau = 0 and no delay: the plain step, the applied force is the command of the step."""
    fmu = _plant(plant_fmu)
    try:
        rows = _run(fmu, 0, COMMANDS[:100])
    finally:
        fmu.free()
    params = HoppingParameters()
    calls = iter(COMMANDS)
    reference = hopping.simulate_rk4(params, 100 * STEP, actuator=lambda _t, _x: next(calls))
    np.testing.assert_array_equal(rows[:, 0], reference.tendon_force[1:])
    np.testing.assert_array_equal(rows[:, 1], COMMANDS[:100])


@pytest.mark.parametrize(("tau", "delay"), [(0.0, 0.005), (0.02, 0.003)])
def test_fmu_state_carries_the_applied_force_and_the_pending_commands(plant_fmu, tau, delay):
    """getFMUstate after 150 steps; 100 more steps; setFMUstate (also from serialised bytes)
    and the same 100 steps give the same rows. With other commands after the restore, the
    first delay-many applied forces are still the commands sent before the snapshot."""
    fmu = _plant(plant_fmu, actuator_time_constant=tau, actuator_delay=delay)
    try:
        _run(fmu, 0, COMMANDS[:150])
        state = fmu.get_state()
        serialised = fmu.serialise_state(state)
        first = _run(fmu, 150, COMMANDS[150:250])
        fmu.set_state(state)
        again = _run(fmu, 150, COMMANDS[150:250])
        np.testing.assert_array_equal(again, first)
        fmu.set_state(fmu.deserialise_state(serialised))
        from_bytes = _run(fmu, 150, COMMANDS[150:250])
        np.testing.assert_array_equal(from_bytes, first)
        fmu.set_state(state)
        other = _run(fmu, 150, np.zeros(10))
        fmu.free_state(state)
    finally:
        fmu.free()
    steps = round(delay / STEP)
    if tau == 0.0:
        np.testing.assert_array_equal(other[:steps, 1], COMMANDS[150 - steps:150])
        assert np.all(other[steps:, 1] == 0.0)
    else:   # the lag goes on from the snapshot's applied force towards the pending commands
        np.testing.assert_array_equal(other[:steps], first[:steps])
        assert other[steps, 1] < first[steps, 1]     # then the zero command acts


@pytest.mark.parametrize(("parameters", "needle"), [
    ({"actuator_time_constant": -0.01}, "actuator_time_constant = -0.01 is out of range "
                                        "(allowed: [0, 1] s)"),
    ({"actuator_time_constant": 1.5}, "actuator_time_constant = 1.5 is out of range"),
    ({"actuator_delay": 0.2}, "actuator_delay = 0.2 is out of range (allowed: [0, 0.1] s)"),
])
def test_bad_actuator_parameters_are_refused_by_name(plant_fmu, parameters, needle):
    with pytest.raises(MasterError) as refused:
        CoSimulation.from_fmus(plant_fmu, None, parameters)
    assert needle in str(refused.value)


def _slave(**parameters):
    from fmu_src.mtu_leg_plant import MtuLegPlant

    slave = MtuLegPlant(instance_name="delay")
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    for name, value in parameters.items():
        setattr(slave, name, value)
    slave.exit_initialization_mode()
    return slave


def _last_error(slave) -> str:
    return slave.log_queue[-1].msg.splitlines()[0]


def test_a_delay_off_the_step_grid_is_refused_by_name_at_the_first_step(plant_fmu):
    slave = _slave(actuator_delay=0.0025)
    assert not slave.do_step(0.0, 1e-3)
    assert _last_error(slave).endswith(
        "ValueError: actuator_delay = 0.0025 s is not a whole number of 0.001 s steps (allowed: "
        "0, 0.001, 0.002, ... up to 0.1 s)")
    with pytest.raises(MasterError, match="actuator_delay = 0.0025 s is not a whole number"):
        with CoSimulation.from_fmus(plant_fmu, None, {"actuator_delay": 0.0025}) as loop:
            loop.run(0.01)


def test_a_delay_counts_the_first_step_and_refuses_another_step_by_name():
    slave = _slave(actuator_delay=0.0025)   # 5 steps of 0.5 ms
    for k in range(5):
        slave.actuator_force = 100.0 + k
        assert slave.do_step(k * 5e-4, 5e-4)
        assert slave.applied_actuator_force == 0.0
    slave.actuator_force = 0.0
    assert slave.do_step(5 * 5e-4, 5e-4)
    assert slave.applied_actuator_force == 100.0      # the first command, 5 steps late
    assert not slave.do_step(6 * 5e-4, 1e-3)
    assert _last_error(slave).endswith(
        "actuator_delay = 0.0025 s counts whole communication steps of the first step, 0.0005 s; "
        "this step is 0.001 s (allowed with a delay: a constant step)")
    # without a delay the step may change (canHandleVariableCommunicationStepSize)
    free = _slave(actuator_time_constant=0.02)
    assert free.do_step(0.0, 5e-4) and free.do_step(5e-4, 1e-3)


def test_the_full_range_model_runs_in_the_plant_fmu(plant_fmu):
    """contraction_model = full_range: the library's trajectory, in its own standing
    equilibrium."""
    fmu = _plant(plant_fmu, contraction_model="full_range")
    try:
        start = fmu.get("tendon_force")[0]
        rows = _run(fmu, 0, COMMANDS[:STEPS])
    finally:
        fmu.free()
    reference = _library(ActuatorParameters(), "full_range")
    assert start == reference.tendon_force[0]
    np.testing.assert_array_equal(rows[:, 0], reference.tendon_force[1:])
    assert abs(start - HoppingParameters().body_weight) < 1e-6   # standing: F_T = W


def test_lagged_plant_with_a_zero_command_stays_unassisted(plant_fmu):
    """A lag and a delay do nothing without commands: the unassisted run."""
    fmu = _plant(plant_fmu, actuator_time_constant=0.02, actuator_delay=0.003)
    ideal = _plant(plant_fmu, name="ideal")
    try:
        lagged_rows = _run(fmu, 0, np.zeros(300))
        ideal_rows = _run(ideal, 0, np.zeros(300))
    finally:
        fmu.free()
        ideal.free()
    np.testing.assert_array_equal(lagged_rows, ideal_rows)


def test_parameters_reach_the_library_objects():
    from fmu_src.mtu_leg_plant import MtuLegPlant

    slave = MtuLegPlant(instance_name="table")
    slave.actuator_time_constant, slave.actuator_delay = 0.02, 0.003
    slave.validate_parameters()
    assert slave.plant_model == replace(HoppingParameters(),
                                    actuator=ActuatorParameters(time_constant=0.02, delay=0.003))

