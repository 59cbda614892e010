"""The master's stepping semantics, wiring and error handling, on small FMUs built here.

The toy plant integrates dF/dt = (target - u - F) / tau with explicit Euler inside its doStep and
the toy controller commands u = clip(g (F - setpoint), 0, limit), so the exact discrete
trajectory of each step order is known in closed form and the master must reproduce it.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from cosim.master.cosimulation import CoSimulation, MasterError
from tests.fmu_factory import FIRST_ORDER_PLANT, PROPORTIONAL_CONTROLLER, build_fmu

GAIN, SETPOINT, LIMIT = 1.0, 500.0, 200.0
TARGET, TAU, STEP = 1000.0, 0.05, 1e-3


@pytest.fixture(scope="module")
def toy_fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("toy_fmus")
    plant = build_fmu(FIRST_ORDER_PLANT, "ToyPlant", folder)
    controller = build_fmu(PROPORTIONAL_CONTROLLER, "ToyController", folder, gain=GAIN,
                           setpoint=SETPOINT, limit=LIMIT)
    return plant, controller


def expected(n: int, delay: bool) -> tuple[np.ndarray, np.ndarray]:
    """F_k and u_k of the loop; with ``delay`` the plant sees u_{k-1} (Jacobi)."""
    force = np.zeros(n + 1)
    command = np.zeros(n + 1)
    applied_prev = 0.0
    for k in range(n):
        command[k] = min(max(GAIN * (force[k] - SETPOINT), 0.0), LIMIT)
        applied = applied_prev if delay else command[k]
        force[k + 1] = force[k] + STEP * (TARGET - applied - force[k]) / TAU
        applied_prev = command[k]
    command[n] = command[n - 1]
    return force, command


@pytest.mark.parametrize("order", ["gauss-seidel", "jacobi"])
def test_step_order_reproduces_the_discrete_loop(toy_fmus, order):
    plant, controller = toy_fmus
    with CoSimulation.from_fmus(plant, controller, step=STEP, order=order) as loop:
        result = loop.run(0.5)
    force, command = expected(500, delay=order == "jacobi")
    np.testing.assert_allclose(result.columns["tendon_force"], force, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.columns["actuator_force"], command, rtol=0, atol=1e-9)
    # the command saturates, so the loop settles at target - limit
    assert result.columns["tendon_force"][-1] == pytest.approx(TARGET - LIMIT, rel=1e-3)
    assert result.columns["actuator_force"].max() == pytest.approx(LIMIT)


def test_integer_and_boolean_outputs_are_recorded(toy_fmus):
    plant, controller = toy_fmus
    with CoSimulation.from_fmus(plant, controller, step=STEP) as loop:
        result = loop.run(0.5)
    _, command = expected(500, delay=False)
    saturated = command[:-1] >= LIMIT
    np.testing.assert_array_equal(result.columns["saturated"][:-1], saturated)
    np.testing.assert_array_equal(result.columns["saturated_steps"][:-1], np.cumsum(saturated))
    assert loop.column_names[-2:] == ["saturated_steps", "saturated"]


def test_time_comes_from_a_step_counter(toy_fmus):
    plant, controller = toy_fmus
    with CoSimulation.from_fmus(plant, controller, step=STEP) as loop:
        result = loop.run(1.0)
    time = result.columns["time"]
    assert len(time) == 1001
    assert time[-1] == 1.0  # k * h, exactly: no accumulated rounding
    np.testing.assert_array_equal(time, np.arange(1001) * STEP)


def test_parameters_reach_the_fmu_that_has_them(toy_fmus):
    plant, controller = toy_fmus
    with CoSimulation.from_fmus(plant, controller, {"target": 2000.0, "gain": 0.0}, step=STEP) as loop:
        result = loop.run(1.0)
    # no control: F relaxes to the target
    assert result.columns["tendon_force"][-1] == pytest.approx(2000.0, rel=1e-6)
    assert np.all(result.columns["actuator_force"] == 0.0)


def test_unknown_parameter_is_named(toy_fmus):
    plant, controller = toy_fmus
    with pytest.raises(MasterError, match="no FMU has a parameter or input named stiffness"):
        CoSimulation.from_fmus(plant, controller, {"stiffness": 1.0})
    with CoSimulation.from_fmus(plant, controller, {"stiffness": 1.0}, ignore_missing=True) as loop:
        assert loop.system.ignored_parameters == ["stiffness"]


def test_unconnectable_inputs_are_named(toy_fmus):
    plant, controller = toy_fmus
    # the plant as a "controller" of itself: its input actuator_force has no plant output
    with pytest.raises(MasterError, match="cannot connect controller inputs actuator_force"):
        CoSimulation.from_fmus(plant, plant)


def test_missing_fmu_is_one_line(tmp_path):
    with pytest.raises(MasterError, match="FMU not found"):
        CoSimulation.from_fmus(tmp_path / "nope.fmu")


def test_failed_step_keeps_the_rows_written_so_far(toy_fmus, tmp_path):
    plant, controller = toy_fmus
    csv_path = tmp_path / "result.csv"
    with CoSimulation.from_fmus(plant, controller, {"tau": 0.0}, step=STEP) as loop:
        with pytest.raises(MasterError, match=r"plant\.doStep at t = 0\.000000 s") as failure:
            loop.run(0.1, csv_path=csv_path)
    # the FMU's own log line reaches the error, routed by instance name, '%' intact
    assert "tau = 0.0 s must be > 0 (100 % of steps refused)" in str(failure.value)
    rows = list(csv.reader(csv_path.open()))
    assert rows[0] == ["time", "tendon_force", "actuator_force", "saturated_steps", "saturated"]
    assert len(rows) == 2 and float(rows[1][0]) == 0.0


def test_duration_must_be_a_multiple_of_the_step(toy_fmus):
    plant, _ = toy_fmus
    with CoSimulation.from_fmus(plant, step=STEP) as alone:
        with pytest.raises(MasterError, match="not a positive multiple"):
            alone.run(0.0105)


def test_plant_alone_runs_without_controller(toy_fmus):
    plant, _ = toy_fmus
    with CoSimulation.from_fmus(plant, None, {"target": 300.0}, step=STEP) as alone:
        result = alone.run(0.5)
    assert list(result.columns) == ["time", "tendon_force"]
    tau_steps = TAU / STEP
    assert result.columns["tendon_force"][-1] == pytest.approx(300.0 * (1 - (1 - 1 / tau_steps) ** 500))
