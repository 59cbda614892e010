"""Actuator dynamics in the plant library (fmu_src.actuator, the actuated RK4 step, the delayed
and lagging plant of fmu_src.hopping.simulate_rk4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_src import actuator, hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters, TransportDelay
from fmu_src.leg import HoppingParameters


@pytest.mark.parametrize("kwargs, name", [
    ({"time_constant": -0.001}, "actuator_time_constant"),
    ({"time_constant": math.nan}, "actuator_time_constant"),
    ({"time_constant": 2.0}, "actuator_time_constant"),
    ({"delay": -0.001}, "actuator_delay"),
    ({"delay": 0.5}, "actuator_delay"),
])
def test_bad_actuator_parameters_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ActuatorParameters(**kwargs)


@pytest.mark.parametrize("delay, steps", [(0.0, 0), (0.001, 1), (0.003, 3), (0.02, 20), (0.1, 100)])
def test_delay_in_whole_steps(delay, steps):
    assert ActuatorParameters(delay=delay).delay_steps(1e-3) == steps


@pytest.mark.parametrize("delay", [0.0025, 0.0105, 1e-4])
def test_delay_that_is_not_a_whole_number_of_steps_is_refused(delay):
    with pytest.raises(ValueError, match="actuator_delay.*whole number"):
        ActuatorParameters(delay=delay).delay_steps(1e-3)


def test_transport_delay_is_a_fifo():
    delay = TransportDelay(3)
    assert [delay.push(c) for c in (1.0, 2.0, 3.0, 4.0, 5.0)] == [0.0, 0.0, 0.0, 1.0, 2.0]
    assert delay.pending == [3.0, 4.0, 5.0]
    delay.set_pending([7.0, 8.0, 9.0])
    assert delay.push(10.0) == 7.0
    with pytest.raises(ValueError, match="pending"):
        delay.set_pending([1.0])
    assert TransportDelay(0).push(4.5) == 4.5


def test_lag_response_is_the_closed_form_of_a_first_order_lag():
    """lag_response [N] against F(t) = c + (F0 - c) exp(-t / tau), the solution of
    dF/dt = (c - F) / tau written out here (not the project's lag_decay)."""
    tau, c, f0 = 0.02, 800.0, 150.0
    for t in (0.0, 0.001, 0.01, 0.05, 0.2):
        expected = c + (f0 - c) * np.exp(-t / tau)
        assert actuator.lag_response(f0, c, tau, t) == pytest.approx(expected, rel=1e-14, abs=1e-12)
    assert actuator.lag_response(f0, c, 0.0, 0.001) == c   # no lag: the command at once


@pytest.mark.parametrize("command, applied, tau", [(800.0, 150.0, 0.02), (0.0, 900.0, 0.005),
                                                   (-50.0, 25.0, 0.1)])
def test_applied_force_rate_is_the_first_order_lag_rate(command, applied, tau):
    """applied_force_rate [N/s] against the hand-written (c - F) / tau."""
    assert actuator.applied_force_rate(command, applied, tau) == pytest.approx(
        (command - applied) / tau, rel=1e-14)


def test_actuated_step_agrees_with_a_tight_reference_integration():
    """The 5-state step (leg + lag, closed-form applied force at the RK4 stages) against
    solve_ivp of the leg's rhs with dF_ac/dt = (c - F_ac) / tau, over a stance with a push."""
    tau = 0.015
    params = HoppingParameters(actuator=ActuatorParameters(time_constant=tau))
    step = leg.actuated_rk4_step_function(params, 1e-3, 10)
    rhs = leg.rhs_function(params)
    pulses = PulseTrain()
    unassisted = hopping.simulate_rk4(HoppingParameters(), 0.5)
    x = np.append(unassisted.states[440], 120.0)      # 10 ms before the second pulse
    reference = x.copy()
    worst_force, worst_applied = 0.0, 0.0
    for k in range(440, 480):
        t = k * 1e-3
        command = 900.0 if k < 465 else 0.0
        e = pulses(t)
        x = np.asarray(step(x, command, e)).ravel()

        def f(_t, y, command=command, e=e):
            return [*np.asarray(rhs(y[:4], y[4], e)).ravel(),
                    (command - y[4]) / tau]     # the lag, written out: not the project's

        reference = solve_ivp(f, (t, t + 1e-3), reference, method="DOP853", rtol=1e-11,
                              atol=1e-12).y[:, -1]
        forces = [float(leg.outputs_function(params)(s[:4])[0]) for s in (x, reference)]
        worst_force = max(worst_force, abs(forces[0] - forces[1]))
        worst_applied = max(worst_applied, abs(x[4] - reference[4]))
    assert worst_applied < 1e-6
    assert worst_force < 0.05


def test_plain_step_refuses_a_lag():
    with pytest.raises(ValueError, match="actuator_time_constant"):
        leg.rk4_step_function(HoppingParameters(actuator=ActuatorParameters(0.01)), 1e-3, 10)


def _commands(t: float, x: np.ndarray, *_) -> float:
    """A command that depends on time and state, like a controller's."""
    return max(0.0, 500.0 * math.sin(40.0 * t)) + 0.1 * abs(x[2]) * 1e3


def test_ideal_actuator_paths_are_bit_identical():
    """Explicitly ideal parameters and the sensing loop give the plain RK4 plant bit for bit."""
    plain = hopping.simulate_rk4(HoppingParameters(), 0.6, actuator=_commands)
    explicit = hopping.simulate_rk4(HoppingParameters(actuator=ActuatorParameters()), 0.6,
                                    actuator=_commands)
    sensed = hopping.simulate_rk4(HoppingParameters(), 0.6, actuator=_commands,
                                  sense_applied_force=True)
    for other in (explicit, sensed):
        np.testing.assert_array_equal(other.states, plain.states)
        np.testing.assert_array_equal(other.tendon_force, plain.tendon_force)
    np.testing.assert_array_equal(sensed.applied_actuator_force[:-1], plain.actuator_force[:-1])


def test_delay_applies_each_command_that_many_steps_later():
    """A 3 ms delay is the undelayed plant driven by the command 3 samples older."""
    params = HoppingParameters(actuator=ActuatorParameters(delay=0.003))
    schedule = np.maximum(0.0, 600.0 * np.sin(np.arange(701) * 0.02))
    delayed = hopping.simulate_rk4(params, 0.7, actuator=lambda t, x: schedule[round(t / 1e-3)])
    shifted = np.concatenate([np.zeros(3), schedule])
    reference = hopping.simulate_rk4(HoppingParameters(), 0.7,
                                     actuator=lambda t, x: shifted[round(t / 1e-3)])
    np.testing.assert_array_equal(delayed.states, reference.states)
    np.testing.assert_array_equal(delayed.applied_actuator_force[:-1], shifted[:700])


def test_lagging_plant_applies_the_lag_of_a_step_command():
    """A constant command from t = 0: the applied force is c (1 - exp(-t / tau)) at every
    sample, and the plant reacts less at first than to an ideal actuator."""
    tau, c = 0.02, 400.0
    lagging = hopping.simulate_rk4(HoppingParameters(actuator=ActuatorParameters(tau)), 0.05,
                                   actuator=lambda t, x: c)
    t = lagging.time
    np.testing.assert_allclose(lagging.applied_actuator_force, c * (1.0 - np.exp(-t / tau)),
                               rtol=1e-12, atol=1e-9)
    ideal = hopping.simulate_rk4(HoppingParameters(), 0.05, actuator=lambda t, x: c)
    # less upward force on the body so far: the MTU has lengthened more (it carries more weight)
    assert lagging.mtu_length[-1] > ideal.mtu_length[-1]


def test_force_sensor_reads_the_applied_force():
    seen = []

    def command(t, x, applied):
        seen.append(applied)
        return 300.0

    trajectory = hopping.simulate_rk4(HoppingParameters(actuator=ActuatorParameters(0.01)), 0.02,
                                      actuator=command, sense_applied_force=True)
    np.testing.assert_array_equal(np.asarray(seen), trajectory.applied_actuator_force)
