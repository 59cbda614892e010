"""The robust composition in C (controller/clib/csrc/robust_composition.c) through its binding
(controller.configurations.robust.EstimatingNmpc): a restored composition continues bit for bit,
also across the hand-over to the actuator-aware NMPC; a corrupt state is refused by its check;
an exception in an NMPC op gives a finite 0 N command and a status, never a crash."""

from __future__ import annotations

import ctypes
import math
from dataclasses import replace

import numpy as np
import pytest

from controller.configurations.variants import make_nmpc
from controller.nmpc import StepStatus, simulate_closed_loop
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters

NOMINAL = HoppingParameters()
LAGGING = replace(NOMINAL, actuator=ActuatorParameters(time_constant=0.02))


class _Recorder:
    """The measurements the controller saw, one list per sample."""

    def __init__(self) -> None:
        self.measurements: list[list[float]] = []

    def to_controller(self, k, t, values) -> None:
        self.measurements.append(list(values))


@pytest.fixture(scope="module")
def lagging_run():
    """The measurements of a robust run on a plant with an untold 20 ms lag (hand-over at
    sample 26) and the commands the composition gave them."""
    controller = make_nmpc("robust", NOMINAL, deadline=None)
    recorder = _Recorder()
    steps = []
    try:
        simulate_closed_loop(controller, 0.8, params=LAGGING, hooks=[recorder],
                             step_results=steps)
        switched_at = controller.adaptation.switched_at
    finally:
        controller.close()
    return recorder.measurements, [s.actuator_force for s in steps], switched_at


def _replay(controller, measurements):
    return [controller.step(m).actuator_force for m in measurements]


@pytest.mark.parametrize("at", [10, 300])
def test_a_restored_composition_continues_bit_for_bit_also_across_the_hand_over(lagging_run, at):
    """A snapshot before the hand-over (sample 10) and one after it (300), restored into another
    composition built alike, continues with the same commands to the last bit."""
    measurements, commands, switched_at = lagging_run
    assert switched_at is not None and 10 < switched_at < 300
    first = make_nmpc("robust", NOMINAL, deadline=None)
    second = make_nmpc("robust", NOMINAL, deadline=None)
    try:
        assert _replay(first, measurements[:at]) == commands[:at]
        state = first.snapshot()
        _replay(second, measurements[:50])   # somewhere else, then restored
        second.restore(state)
        assert _replay(second, measurements[at:]) == commands[at:]
        assert second.adaptation.switched_at == switched_at
    finally:
        first.close()
        second.close()


def test_a_corrupt_composition_state_is_refused_and_the_state_stays():
    controller = make_nmpc("robust", NOMINAL, deadline=None)
    try:
        controller.step([700.0, 0.35, 0.0, 0.0, 0.0])
        state = controller.snapshot()
        bad = dict(state, composition=state["composition"].copy())
        bad["composition"][0] = 7   # bound is 0 or 1
        with pytest.raises(ValueError, match="composition state"):
            controller.restore(bad)
        adaptation = dict(state["adaptation"])
        raw = adaptation["state"].copy()
        raw[-8:] = np.frombuffer(np.int64(10**9).tobytes(), dtype=np.uint8)   # switched_at
        adaptation["state"] = raw
        with pytest.raises(ValueError, match="adaptation state"):
            controller.restore(dict(state, adaptation=adaptation))
        assert controller.adaptation.switched_at is None
        controller.restore(state)   # the good one still restores
    finally:
        controller.close()


def test_an_exception_in_an_nmpc_op_gives_0_N_and_a_status_never_a_crash(lagging_run, monkeypatch):
    measurements, commands, _ = lagging_run
    controller = make_nmpc("robust", NOMINAL, deadline=None)
    try:
        _replay(controller, measurements[:120])   # calibrated, probed: the NMPC solves now
        nmpc = controller.nmpc

        def broken_step(*args, **kwargs):
            raise ZeroDivisionError("a bug in the NMPC")

        nmpc.step = broken_step
        result = controller.step(measurements[120])
        assert result.actuator_force == 0.0 and math.isfinite(result.actuator_force)
        assert result.status == StepStatus.SOLVER_FAILURE
        assert isinstance(controller.error, ZeroDivisionError)
        del nmpc.step   # the NMPC's own method again: the composition goes on

        def broken_reading(self):
            raise AttributeError("acting_force is unreadable")

        with monkeypatch.context() as patch:   # the read op raises before the solve
            patch.setattr(type(nmpc), "acting_force", property(broken_reading))
            result = controller.step(measurements[121])
        assert result.status == StepStatus.SOLVER_FAILURE and result.actuator_force == 0.0
        assert isinstance(controller.error, AttributeError)
        for m in measurements[122:200]:
            result = controller.step(m)
            assert math.isfinite(result.actuator_force)
        assert result.status == StepStatus.OK
    finally:
        controller.close()


def _without_probe(controller):
    """``controller`` with a 0 N probe (``force``, the first field of the C probe settings): the
    actuator is then identified from the first hop's push, after the hops have started."""
    ctypes.c_double.from_address(controller.adaptation.probe.c_arguments[0]).value = 0.0
    return controller


def test_a_snapshot_before_a_hand_over_during_the_hops_continues_bit_for_bit():
    """The actuator-aware NMPC waiting in reserve has seen the hops (its excitation forecast):
    a snapshot a few samples before a hand-over in the first hop carries it, and the restored
    composition continues with the same commands (without it: up to 893 N apart)."""
    recorder, steps = _Recorder(), []
    controller = _without_probe(make_nmpc("robust", NOMINAL, deadline=None))
    try:
        simulate_closed_loop(controller, 0.8, params=LAGGING, hooks=[recorder], step_results=steps)
        switched_at = controller.adaptation.switched_at
    finally:
        controller.close()
    assert switched_at is not None and switched_at > 100   # in the first hop (onset 50 ms)
    commands, measurements = [s.actuator_force for s in steps], recorder.measurements
    at = switched_at - 5
    first = _without_probe(make_nmpc("robust", NOMINAL, deadline=None))
    second = _without_probe(make_nmpc("robust", NOMINAL, deadline=None))
    try:
        assert _replay(first, measurements[:at]) == commands[:at]
        second.restore(first.snapshot())
        assert _replay(second, measurements[at:]) == commands[at:]
    finally:
        first.close()
        second.close()


def test_the_hand_over_keeps_the_compositions_own_model_beside_another_composition(lagging_run):
    """The actuator-aware NMPC takes over the model of its own composition's first NMPC, with
    the identified lag, also while another composition of another subject lives in the same
    process (each NMPC's ops carry their own context, the address the C code passes back)."""
    measurements, commands, switched_at = lagging_run
    own = make_nmpc("robust", NOMINAL, deadline=None)
    other = make_nmpc("robust", replace(NOMINAL, body_weight=900.0), deadline=None)
    try:
        assert _replay(own, measurements[:switched_at + 5]) == commands[:switched_at + 5]
        assert own.adaptation.switched_at == switched_at
        taken = own.adaptation.lag_controller.model
        assert taken.actuator.time_constant > 0.0     # the identified lag, not the ideal one
        assert taken == replace(own.nmpc.model, actuator=taken.actuator)
        assert taken.body_weight == 700.0 and other.nmpc.model.body_weight == 900.0
    finally:
        own.close()
        other.close()
