"""The NMPC FMUs on a host's rounded communication grid (controller.fmu.sample_grid).

A host that accumulates ``t += h`` (OMSimulator, fmpy.ssp) passes step sizes that differ from
the sample time by rounding and, at a stop time its drifted sum falls short of, a last step of
the drift's length (3.3e-13 s at 4 s). Both NMPC FMUs (PythonFMU and native C) must take those
steps - samples, and one rounding remainder that is no sample - say so once in the log each, and
still refuse real mismatches. The driver below steps plant and controller as OMSimulator does
(Jacobi order, ``t_next = min(t + h, stop)``); the same loop with exact times k h is the
reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from controller.fmu.sample_grid import (
    GRID_TOLERANCE_CAP,
    STEP_TOLERANCE,
    GridMismatch,
    SampleGrid,
    StepKind,
)
from cosim.export.native import CONTROLLER_ID, PLANT_ID
from tests.fmu_stepping import SteppedFmu

T = 1e-3
INPUTS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")
STATE_OUTPUTS = ("actuator_force", "solve_time", "solver_status", "predicted_peak_tendon_force",
                 "deadline_misses", "solver_failures", "invalid_inputs")
REMAINDER = "not a new sample"
ROUNDED = "the rounding of the host's communication time"


def accumulated_steps(stop: float, h: float = T, start: float = 0.0) -> list[tuple[float, float]]:
    """(t, step) of a host that accumulates t += h and ends on ``stop`` (OMSimulator's
    SystemWC::stepUntil: t_next = min(t + h, stop), step = t_next - t)."""
    steps, t = [], start
    while t < stop:
        t_next = min(t + h, stop)
        steps.append((t, t_next - t))
        t = t_next
    return steps


# ------------------------------------------------------------------------------------ the rule
def test_accumulated_time_over_4_s_is_4000_samples_and_one_remainder():
    steps = accumulated_steps(4.0)
    assert len(steps) == 4001
    assert 0 < steps[-1][1] < 1e-12                  # OMSimulator's last step: 3.3e-13 s
    assert any(h != T for _, h in steps[:-1])        # its step sizes are rounded too
    grid = SampleGrid(T)
    kinds = [grid.classify(t, h) for t, h in steps]
    assert kinds == [StepKind.SAMPLE] * 4000 + [StepKind.REMAINDER]
    assert grid.samples == 4000


def test_ten_minutes_of_accumulated_time_stay_on_the_grid():
    """The drift grows: 7.3e-9 s after 600 s, beyond the fixed 1 ns of STEP_TOLERANCE. The
    allowance for k accumulated additions covers it, and the last step (the drift) is a
    remainder."""
    grid = SampleGrid(T)
    t = 0.0
    for _ in range(600_000):
        assert grid.classify(t, (t + T) - t) == StepKind.SAMPLE
        t += T
    assert STEP_TOLERANCE * T < 600.0 - t < 1e-8
    assert grid.classify(t, 600.0 - t) == StepKind.REMAINDER


def test_a_shortened_last_step_after_an_hour_of_drift_is_a_sample():
    """After 3.6e6 accumulated steps the sum is 2.7e-7 s past 3600 s: a host ending on the stop
    time shortens the last step by that much. It ends on the grid: a sample."""
    grid = SampleGrid(T, origin=0.0, samples=3_599_999)
    t = 0.0
    for _ in range(3_599_999):
        t += T
    assert abs(t - (3600.0 - T)) > 1e-7
    assert grid.classify(t, 3600.0 - t) == StepKind.SAMPLE


@pytest.mark.parametrize("step", [2 * T, T / 2, 1.001 * T, (1 + 1e-5) * T, 0.999 * T])
def test_real_mismatches_are_refused(step):
    grid = SampleGrid(T)
    for k in range(10):
        assert grid.classify(k * T, T) == StepKind.SAMPLE
    with pytest.raises(GridMismatch, match="off the sample grid"):
        grid.classify(10 * T, step)
    assert grid.samples == 10          # a refused step changes nothing


@pytest.mark.parametrize("step", [0.0, -T, math.nan, math.inf])
def test_a_step_that_is_not_positive_and_finite_is_refused(step):
    with pytest.raises(GridMismatch, match="allowed: > 0 s"):
        SampleGrid(T).classify(0.0, step)


def test_a_gap_in_time_is_refused():
    grid = SampleGrid(T)
    grid.classify(0.0, T)
    with pytest.raises(GridMismatch):
        grid.classify(2 * T, T)


def test_the_grid_starts_at_the_first_communication_point():
    grid = SampleGrid(T)
    assert grid.classify(12.5, T) == StepKind.SAMPLE
    assert grid.origin == 12.5 and grid.point(1) == 12.5 + T


def test_a_remainder_in_the_middle_leaves_the_grid_where_it_was():
    grid = SampleGrid(T)
    grid.classify(0.0, T)
    assert grid.classify(T, 3e-13) == StepKind.REMAINDER
    assert grid.samples == 1
    assert grid.classify(T + 3e-13, T) == StepKind.SAMPLE


def test_the_allowance_is_capped():
    grid = SampleGrid(T, origin=0.0, samples=10**9)
    assert grid.tolerance(1e6) == GRID_TOLERANCE_CAP * T
    with pytest.raises(GridMismatch):
        grid.classify(grid.point(10**9), 1.02 * T)


def test_step_logs_each_kind_of_rounding_once_and_exact_steps_never():
    grid, lines = SampleGrid(T), []
    t = 0.0
    for _ in range(3):                       # exact steps: samples, nothing said
        assert grid.step(t, T, lines.append) == StepKind.SAMPLE
        t += T
    assert lines == []
    for _ in range(3):                       # accumulated times: rounded samples, said once
        assert grid.step(t, T * (1 + 1e-9), lines.append) == StepKind.SAMPLE
        t = grid.point(grid.samples)
    assert len(lines) == 1 and "the rounding of the host's communication time" in lines[0]
    for _ in range(2):                       # remainders: said once, no sample
        assert grid.step(t, 1e-13, lines.append) == StepKind.REMAINDER
    assert len(lines) == 2 and "not a new sample" in lines[1]
    with pytest.raises(GridMismatch):
        grid.step(t, 2 * T, lines.append)
    assert len(lines) == 2


# ------------------------------------------------------------------------------------ the FMUs
@pytest.fixture(scope="module")
def fmus(plant_fmu, controller_fmu, native_fmus) -> dict[str, tuple[Path, Path]]:
    """The run's (plant, controller) pairs: PythonFMU, and native where it is provided."""
    pairs = {"pythonfmu": (plant_fmu, controller_fmu)}
    if CONTROLLER_ID in native_fmus:
        pairs["native"] = (native_fmus[PLANT_ID], native_fmus[CONTROLLER_ID])
    return pairs


def jacobi_loop(pair: tuple[Path, Path], steps: list[tuple[float, float]], stop: float):
    """Plant and controller stepped from the values exchanged at each t (Jacobi, as
    OMSimulator); returns the actuator and tendon force after every step and both slaves."""
    plant = SteppedFmu(pair[0], "plant").start(stop_time=stop)
    controller = SteppedFmu(pair[1], "controller").start(stop_time=stop, solve_deadline=0.0,
                                                         input_delay_steps=1)
    rows = []
    for t, h in steps:
        y = plant.get(*INPUTS)
        u = controller.value("actuator_force")
        controller.set(**dict(zip(INPUTS, y, strict=True)))
        plant.set(actuator_force=u)
        plant.step(t, h)
        controller.step(t, h)
        rows.append(plant.get("tendon_force") + controller.get(*STATE_OUTPUTS))
    return np.array(rows), plant, controller


@pytest.mark.parametrize("pair", ["native", "pythonfmu"])
def test_nmpc_takes_accumulated_host_times_over_4_s(fmus, pair):
    """OMSimulator's times over 4 s: no error, each kind of rounding logged once as a warning,
    the results of the exact grid k h, and the 3.3e-13 s last step holds every output."""
    if pair not in fmus:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    stop = 4.0
    steps = accumulated_steps(stop)
    rows, plant, controller = jacobi_loop(fmus[pair], steps, stop)
    exact, exact_plant, exact_controller = jacobi_loop(
        fmus[pair], [(k * T, T) for k in range(4000)], stop)
    try:
        for slave in (plant, controller, exact_plant, exact_controller):
            assert slave.errors() == []                               # no error, no fatal
        warnings = controller.messages_with(1)
        assert sum(REMAINDER in m for m in warnings) == 1
        assert sum(ROUNDED in m for m in warnings) == 1
        assert exact_controller.messages_with(1) == []                # an exact grid: silent
        assert np.array_equal(rows[-1, 1:], rows[-2, 1:])             # the remainder: held
        # the same closed loop as on the exact grid (a step that differs by an ulp integrates
        # by an ulp more or less)
        assert np.max(np.abs(rows[:4000, 0] - exact[:, 0])) < 1e-6
        assert np.max(np.abs(rows[:4000, 1] - exact[:, 1])) < 1e-6
        assert exact[:, 1].max() > 500.0                              # the actuator works
    finally:
        for slave in (plant, controller, exact_plant, exact_controller):
            slave.free()


@pytest.mark.parametrize("pair", ["native", "pythonfmu"])
@pytest.mark.parametrize("step", [2 * T, 1.001 * T, 0.5 * T])
def test_nmpc_still_refuses_a_step_off_its_grid(fmus, pair, step):
    if pair not in fmus:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    controller = SteppedFmu(fmus[pair][1], "controller").start(stop_time=1.0, solve_deadline=0.0)
    try:
        for k in range(5):
            controller.step(k * T, T)
        with pytest.raises(FMICallException):
            controller.step(5 * T, step)
        assert any("off the sample grid" in m for m in controller.messages_with(3))
    finally:
        controller.free()
