"""The rate-limited actuator of the plant library (fmu_src.actuator.rate_limited_response, the
actuated RK4 step, fmu_src.hopping.simulate_rk4 and controller.nmpc.simulate_closed_loop)
against hand-written solve_ivp solutions of dF/dt = clip((c - F) / tau, -R, R)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.nmpc import simulate_closed_loop
from fmu_src import actuator, hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters


def _limited_rate(command: float, applied: float, tau: float, rate: float) -> float:
    """dF/dt [N/s] of the rate-limited lag (tau > 0), written out here (not the project's): the
    lag's rate clipped to +-R."""
    return float(np.clip((command - applied) / tau, -rate, rate))


def _reference(applied: float, command: float, tau: float, rate: float, elapsed: float) -> float:
    """The applied force after ``elapsed`` [s]: a tight LSODA integration of the limited ODE;
    without a lag (tau = 0) the force moves to the command at the rate R and stops there."""
    if tau == 0.0:
        return applied + math.copysign(min(rate * elapsed, abs(command - applied)),
                                       command - applied)
    sol = solve_ivp(lambda _t, y: [_limited_rate(command, y[0], tau, rate)], (0.0, elapsed),
                    [applied], method="LSODA", rtol=1e-12, atol=1e-10, max_step=elapsed / 50)
    return float(sol.y[0, -1])


@pytest.mark.parametrize("applied, command, tau, rate", [
    (0.0, 1000.0, 0.02, 2e4),     # ramps at the limit, then the lag
    (1000.0, 0.0, 0.02, 2e4),     # the same downwards
    (0.0, 1000.0, 0.0, 2e4),      # no lag: a ramp, then the command
    (500.0, 520.0, 0.02, 2e4),    # inside the band: the lag alone
    (0.0, 1000.0, 0.01, 1e6),     # a limit the lag never reaches
    (200.0, 200.0, 0.01, 1e4),    # at rest
])
@pytest.mark.parametrize("elapsed", [5e-5, 1e-3, 0.03, 0.08])
def test_rate_limited_response_is_the_limited_odes_solution(applied, command, tau, rate, elapsed):
    expected = _reference(applied, command, tau, rate, elapsed)
    got = float(actuator.rate_limited_response(applied, command, tau, rate, elapsed))
    assert got == pytest.approx(expected, abs=1e-6)


def test_no_rate_limit_is_the_lag_bit_for_bit():
    for elapsed in (5e-5, 1e-3):
        assert (actuator.limited_response(150.0, 800.0, 0.02, 0.0, elapsed)
                == actuator.lag_response(150.0, 800.0, 0.02, elapsed))


@pytest.mark.parametrize("value", [-1.0, math.nan, math.inf, 2e7])
def test_bad_rate_limit_is_refused_by_name(value):
    with pytest.raises(ValueError, match="actuator_force_rate_limit"):
        ActuatorParameters(force_rate_limit=value)


def test_plain_step_refuses_a_rate_limit():
    with pytest.raises(ValueError, match="actuator_force_rate_limit"):
        leg.rk4_step_function(HoppingParameters(actuator=ActuatorParameters(
            force_rate_limit=1e4)), 1e-3, 10)


_SCHEDULE = {0.1: 1000.0, 0.16: 0.0, 0.22: 600.0, 0.3: 0.0}


def _command(t: float) -> float:
    """A command of steps (a bang-bang controller's) [N]."""
    value = 0.0
    for start, force in _SCHEDULE.items():
        if t >= start - 1e-9:
            value = force
    return value


@pytest.mark.parametrize("tau, rate", [(0.02, 2e4), (0.0, 1e4), (0.005, 5e4)])
def test_plant_applies_the_rate_limited_force(tau, rate):
    """simulate_rk4's applied force, sample by sample, against solve_ivp of the limited ODE
    over the whole run (the command held over each 1 ms sample), and its rate never above R."""
    params = HoppingParameters(actuator=ActuatorParameters(time_constant=tau,
                                                           force_rate_limit=rate))
    run = hopping.simulate_rk4(params, 0.4, actuator=lambda t, x: _command(t))
    reference = [0.0]
    for k in range(run.time.size - 1):
        reference.append(_reference(reference[-1], _command(k * 1e-3), tau, rate, 1e-3))
    np.testing.assert_allclose(run.applied_actuator_force, reference, atol=1e-6)
    assert np.max(np.abs(np.diff(run.applied_actuator_force))) <= rate * 1e-3 * (1 + 1e-12)
    unlimited = hopping.simulate_rk4(HoppingParameters(actuator=ActuatorParameters(
        time_constant=tau)), 0.4, actuator=lambda t, x: _command(t))
    assert np.max(np.abs(np.diff(unlimited.applied_actuator_force))) > rate * 1e-3 * 1.5


def test_rate_limited_step_agrees_with_a_tight_reference_integration():
    """The 5-state step (leg + limited lag) against solve_ivp of the leg's rhs with the limited
    ODE written out, over a stance with a push: the leg sees the limited force."""
    tau, rate = 0.01, 3e4
    params = HoppingParameters(actuator=ActuatorParameters(time_constant=tau,
                                                           force_rate_limit=rate))
    step = leg.actuated_rk4_step_function(params, 1e-3, 10)
    rhs = leg.rhs_function(params)
    pulses = PulseTrain()
    x = np.append(hopping.simulate_rk4(HoppingParameters(), 0.5).states[440], 120.0)
    reference = x.copy()
    worst_force, worst_applied = 0.0, 0.0
    for k in range(440, 480):
        t = k * 1e-3
        command = 900.0 if k < 465 else 0.0
        e = pulses(t)
        x = np.asarray(step(x, command, e)).ravel()

        def f(_t, y, command=command, e=e):
            return [*np.asarray(rhs(y[:4], y[4], e)).ravel(),
                    _limited_rate(command, y[4], tau, rate)]

        reference = solve_ivp(f, (t, t + 1e-3), reference, method="LSODA", rtol=1e-11,
                              atol=1e-10, max_step=2e-5).y[:, -1]
        forces = [float(leg.outputs_function(params)(s[:4])[0]) for s in (x, reference)]
        worst_force = max(worst_force, abs(forces[0] - forces[1]))
        worst_applied = max(worst_applied, abs(x[4] - reference[4]))
    assert worst_applied < 1e-6
    assert worst_force < 0.05


class _Bang:
    """A minimal controller: 1000 N while the measured tendon force is above 1400 N."""

    model = HoppingParameters()

    class settings:  # noqa: N801 - the attribute the loop reads
        sample_time = 1e-3

    def step(self, measurement, applied=None):
        from types import SimpleNamespace

        return SimpleNamespace(actuator_force=1000.0 if measurement[0] > 1400.0 else 0.0)


def test_closed_loop_takes_the_rate_limit():
    """The library closed loop applies the plant's rate limit to the controller's commands."""
    rate = 1e4
    plant = HoppingParameters(actuator=ActuatorParameters(force_rate_limit=rate))
    limited = simulate_closed_loop(_Bang(), 1.0, plant, PulseTrain())
    ideal = simulate_closed_loop(_Bang(), 1.0, HoppingParameters(), PulseTrain())
    assert np.max(np.abs(np.diff(limited.applied_actuator_force))) <= rate * 1e-3 * (1 + 1e-12)
    assert np.max(np.abs(np.diff(ideal.applied_actuator_force))) == pytest.approx(1000.0)
