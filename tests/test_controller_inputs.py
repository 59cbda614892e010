"""The controller FMU's inputs: standing-state start values, and a log of implausible inputs and
failed solves (the first in full, then counts at a bounded rate), besides the counters.

The slave class is stepped directly, as PythonFMU steps it inside the FMU: a host that connects
nothing leaves every input at its start value; one that sets zeros gives the NMPC an MTU of 0 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.fmu.parameters import CONTROLLER
from controller.fmu.tendon_force_nmpc import TendonForceNmpc
from controller.nlp.formulation import MEASUREMENT_NAMES
from controller.nmpc import StepStatus
from fmu_src import leg
from fmu_src.leg import HoppingParameters

STEP = 1e-3


def _controller(name: str, configuration: str | None = None) -> TendonForceNmpc:
    nmpc = TendonForceNmpc(instance_name=name)
    nmpc.setup_experiment(0.0, None, None)
    nmpc.enter_initialization_mode()
    nmpc.solve_deadline = 0.0      # no wall-clock fallbacks: the statuses are the solver's
    if configuration is not None:
        nmpc.configuration = configuration
    nmpc.exit_initialization_mode()
    return nmpc


def _run(nmpc: TendonForceNmpc, steps: int) -> list[float]:
    statuses = []
    for k in range(steps):
        assert nmpc.do_step(k * STEP, STEP)
        statuses.append(nmpc.solver_status)
        assert math.isfinite(nmpc.actuator_force)
        assert 0.0 <= nmpc.actuator_force <= nmpc.actuator_force_max
    return statuses


def test_the_input_start_values_are_the_default_plants_standing_state():
    params = HoppingParameters()
    standing = leg.fiber_state_to_force_state(leg.standing_state(params), params)
    expected = dict(zip(MEASUREMENT_NAMES, [*standing, 0.0], strict=True))
    for name in MEASUREMENT_NAMES:
        assert CONTROLLER[name].start == pytest.approx(expected[name], rel=1e-12, abs=1e-12), name
    slave = TendonForceNmpc(instance_name="starts")
    xml = {e.get("name"): e.find("Real").get("start") for e in slave.to_xml().iter("ScalarVariable")
           if e.get("name") in MEASUREMENT_NAMES}
    for name in MEASUREMENT_NAMES:
        assert float(xml[name]) == pytest.approx(expected[name], rel=1e-12, abs=1e-12), name


def test_an_unconnected_controller_solves_from_its_start_values():
    """No input ever set: the NMPC holds the standing leg (no solver failure, no fallback)."""
    statuses = _run(_controller("unconnected"), 300)
    assert statuses == [float(StepStatus.OK)] * 300


def test_implausible_inputs_and_failed_solves_are_logged_first_then_counted():
    # the default configuration solves from the first sample (robust first waits up to 200
    # samples for a standing calibration that zeros never give, then solves likewise)
    nmpc = _controller("zeros", "default")
    for name in MEASUREMENT_NAMES:        # a host that sets 0 on every input
        setattr(nmpc, name, 0.0)
    steps = 3000
    statuses = _run(nmpc, steps)
    nmpc.terminate()
    assert statuses == [float(StepStatus.SOLVER_FAILURE)] * steps   # the counters say so too
    assert nmpc.solver_failures == steps
    lines = [m.msg for m in nmpc.log_queue]
    implausible = [line for line in lines if "implausible input at" in line]
    assert len(implausible) == 1 and "t = 0 s" in implausible[0]
    assert "mtu_length = 0 m (plausible: [" in implausible[0]
    assert "tendon_force" not in implausible[0].split("implausible input")[1].split(";")[0]
    failed = [line for line in lines if "solve failed at" in line]
    assert len(failed) == 1 and "mtu_length = 0" in failed[0]
    counts = {what: [line for line in lines if f"more {what}" in line]
              for what in ("samples with implausible inputs", "failed solves")}
    for what, found in counts.items():
        # a count after 1 s, after 2 s more, and the rest at fmi2Terminate: every sample counted
        assert 2 <= len(found) <= 4, (what, found)
        assert found[-1].endswith(f"({steps} in all)"), found[-1]
    assert len(lines) <= 10, lines      # 3000 failing samples, a handful of lines


def test_a_plausible_closed_loop_logs_nothing_implausible():
    """The default hopping leg's measurements, and those of plants that differ from the inner
    model, are all plausible (the ranges flag unconnected inputs, not mismatch)."""
    from dataclasses import replace

    from controller.nlp.formulation import implausible_inputs, plausible_ranges

    for params in (HoppingParameters(),
                   replace(HoppingParameters(), body_weight=900.0,
                           muscle=HoppingParameters().muscle.with_(
                               tendon_slack_length=0.8 * 0.303007, max_isometric_force=4500.0))):
        trajectory = leg_trajectory(params)
        ranges = plausible_ranges(HoppingParameters())
        for row in trajectory:
            assert implausible_inputs(row, ranges) == [], row


def leg_trajectory(params: HoppingParameters) -> np.ndarray:
    """The controller's measurements of an unassisted hopping run of ``params`` (2 s)."""
    from fmu_src import hopping

    run = hopping.simulate_rk4(params, 2.0)
    force_states = np.array([leg.fiber_state_to_force_state(x, params) for x in run.states])
    return np.column_stack([force_states, run.excitation])


def test_repeated_events_are_logged_with_a_doubling_interval():
    from fmu_src.fmi.repeated import RepeatedEvent

    lines: list[str] = []
    event = RepeatedEvent("misses", interval=1.0, max_interval=4.0)
    for k in range(20_001):          # every millisecond for 20 s
        event.occurred(k * 1e-3, lambda: "the first miss", lines.append)
    event.flush(20.0, lines.append)
    assert lines[0].startswith("the first miss")
    # counts at t = 1, 3, 7, 11, 15, 19 s (the interval doubles up to 4 s), the rest at the end
    assert len(lines) == 1 + 6 + 1, lines
    assert lines[-1].endswith("(20001 in all)")
    total = sum(int(line.split()[0]) for line in lines[1:])
    assert total == 20_000
