"""The one Python closed loop (controller.nmpc.simulate_closed_loop): its hooks (the master's
to_controller / to_plant), the force sensor, state feedback and the last sample."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from controller.nmpc import StepResult, StepStatus, simulate_closed_loop
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

DURATION = 0.02      # 20 samples of 1 ms
SAMPLES = 20


@dataclass
class _Settings:
    sample_time: float = 1e-3


@dataclass
class _Recorder:
    """A controller that commands 100 N + the sample index and remembers what it was given."""

    settings: _Settings = field(default_factory=_Settings)
    seen: list = field(default_factory=list)
    applied: list = field(default_factory=list)
    states: list = field(default_factory=list)

    def step(self, measurement, applied_force=None) -> StepResult:
        self.seen.append(np.array(measurement))
        self.applied.append(applied_force)
        return StepResult(100.0 + len(self.seen), 0.0, StepStatus.OK, 0.0)

    def step_state(self, state, t) -> StepResult:
        self.states.append((np.array(state), t))
        return StepResult(50.0, 0.0, StepStatus.OK, 0.0)


class _Faults:
    """Sensor hook: the tendon force reads 0; actuator hook: the plant gets half the command."""

    def to_controller(self, _k, _t, values) -> None:
        values[0] = 0.0

    def to_plant(self, _k, _t, values) -> None:
        values[0] *= 0.5


def test_hooks_change_what_the_controller_sees_and_what_the_plant_gets():
    controller, results = _Recorder(), []
    trajectory = simulate_closed_loop(controller, DURATION, HoppingParameters(), PulseTrain(),
                                      hooks=[_Faults()], step_results=results)
    assert all(m[0] == 0.0 for m in controller.seen)
    assert controller.seen[0][1:4].tolist() == trajectory.states[0][1:4].tolist()
    commands = np.array([r.actuator_force for r in results])
    np.testing.assert_array_equal(trajectory.actuator_force, 0.5 * commands)
    plain = simulate_closed_loop(_Recorder(), DURATION, HoppingParameters(), PulseTrain())
    assert plain.tendon_force[-1] != trajectory.tendon_force[-1]      # the plant got less


def test_the_last_sample_steps_or_holds():
    stepped, held = _Recorder(), _Recorder()
    every = simulate_closed_loop(stepped, DURATION, HoppingParameters())
    last_held = simulate_closed_loop(held, DURATION, HoppingParameters(), final_step=False)
    assert len(stepped.seen) == SAMPLES + 1 and len(held.seen) == SAMPLES
    assert last_held.actuator_force[-1] == last_held.actuator_force[-2]
    np.testing.assert_array_equal(every.tendon_force, last_held.tendon_force)


def test_force_sensor_and_state_feedback():
    sensed = _Recorder()
    simulate_closed_loop(sensed, DURATION, HoppingParameters(), force_sensor=True)
    assert sensed.applied[0] == 0.0 and sensed.applied[2] == pytest.approx(102.0)
    blind = _Recorder()
    simulate_closed_loop(blind, DURATION, HoppingParameters())
    assert set(blind.applied) == {None}
    oracle = _Recorder()
    trajectory = simulate_closed_loop(oracle, DURATION, HoppingParameters(), state_feedback=True)
    assert not oracle.seen and len(oracle.states) == SAMPLES + 1
    np.testing.assert_array_equal(oracle.states[3][0], trajectory.states[3])
    assert oracle.states[3][1] == pytest.approx(0.003)
