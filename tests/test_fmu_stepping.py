"""The tests' FMU-stepping helper (tests/fmu_stepping.py): its teardown follows the FMI 2.0 state
machine, it sets and reads variables as their FMI type, and each instance keeps its own log.

The state machine is checked on the native controller of tests/status_controller_fmu.c, whose
doStep returns fmi2Error or fmi2Fatal after FAIL_TIME and which prints a VIOLATION line to
stderr for every call the standard forbids; the calls themselves are read from fmpy's call log.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException

from tests.fmu_factory import (
    FIRST_ORDER_PLANT,
    PROPORTIONAL_CONTROLLER,
    build_fmu,
    build_status_controller_fmu,
)
from tests.fmu_stepping import SteppedFmu

FAIL_TIME = 0.005   # [s]: the status controller fails at its sixth 1 ms step
STEP = 1e-3         # [s]


def _stepped_until_it_fails(fmu: Path, calls: list[str]) -> SteppedFmu:
    """An instance of the status controller stepped until its doStep fails."""
    controller = SteppedFmu(fmu, "controller", call_logger=calls.append).start()
    with pytest.raises(FMICallException):
        for k in range(100):
            controller.step(k * STEP, STEP)
    return controller


def _names(calls: list[str]) -> list[str]:
    """The FMI function names of fmpy's call-log lines ("fmi2DoStep(...) -> OK")."""
    return [line.split("(", 1)[0] for line in calls]


def test_after_fmi2_error_only_free_instance_is_called(tmp_path, capfd):
    calls: list[str] = []
    controller = _stepped_until_it_fails(build_status_controller_fmu(tmp_path, 3, "StepError", FAIL_TIME),
                                         calls)
    assert controller.state == "error" and not controller.usable
    failed = len(calls)
    controller.free()
    assert _names(calls[failed:]) == ["fmi2FreeInstance"]     # no fmi2Terminate
    assert controller.state == "freed"
    assert "VIOLATION" not in capfd.readouterr().err


def test_after_fmi2_fatal_nothing_is_called(tmp_path, capfd):
    calls: list[str] = []
    controller = _stepped_until_it_fails(build_status_controller_fmu(tmp_path, 4, "StepFatal", FAIL_TIME),
                                         calls)
    assert controller.state == "fatal"
    failed = len(calls)
    with controller:      # the context manager's exit frees as the state machine allows
        pass
    assert calls[failed:] == []                                # not even fmi2FreeInstance
    assert controller.state == "fatal"
    assert "VIOLATION" not in capfd.readouterr().err


def test_an_instance_a_test_freed_by_hand_is_not_freed_again(tmp_path, capfd):
    calls: list[str] = []
    controller = _stepped_until_it_fails(build_status_controller_fmu(tmp_path, 3, "HandFreed",
                                                                     FAIL_TIME), calls)
    controller.fmu.freeInstance()            # fmpy's own call, past the helper
    freed = len(calls)
    controller.free()
    assert calls[freed:] == [] and controller.state == "freed"
    assert "VIOLATION" not in capfd.readouterr().err


def test_a_stepping_instance_is_terminated_then_freed(tmp_path, capfd):
    calls: list[str] = []
    fmu = build_status_controller_fmu(tmp_path, 3, "StepOk", FAIL_TIME)
    with SteppedFmu(fmu, "controller", call_logger=calls.append).start() as controller:
        controller.step(0.0, STEP)
        stepped = len(calls)
    assert _names(calls[stepped:]) == ["fmi2Terminate", "fmi2FreeInstance"]
    assert controller.state == "freed"
    assert "VIOLATION" not in capfd.readouterr().err


def test_an_instance_never_initialised_is_freed_without_terminate(tmp_path, capfd):
    """fmi2Terminate only once fmi2ExitInitializationMode has returned."""
    calls: list[str] = []
    fmu = build_status_controller_fmu(tmp_path, 3, "StepInit", FAIL_TIME)
    controller = SteppedFmu(fmu, "controller", call_logger=calls.append)
    controller.setup().enter_initialisation(tendon_force=700.0)
    entered = len(calls)
    controller.free()
    assert _names(calls[entered:]) == ["fmi2FreeInstance"]
    assert "VIOLATION" not in capfd.readouterr().err


@pytest.fixture(scope="module")
def toys(tmp_path_factory) -> dict[str, Path]:
    """A user's PythonFMU controller (Integer and Boolean outputs) and toy plant (it logs an
    error and refuses the step when tau <= 0)."""
    folder = tmp_path_factory.mktemp("stepping_toys")
    return {"controller": build_fmu(PROPORTIONAL_CONTROLLER, "SteppingToyController", folder,
                                    gain=2.0, setpoint=1000.0, limit=300.0),
            "plant": build_fmu(FIRST_ORDER_PLANT, "SteppingToyPlant", folder)}


def test_values_are_set_and_read_as_their_fmi_type(toys):
    with SteppedFmu(toys["controller"], "typed").start(gain=3.0) as controller:
        controller.set(tendon_force=1200.0)          # 3 (1200 - 1000) = 600 N > limit
        controller.step(0.0, STEP)
        steps, saturated, force = controller.get("saturated_steps", "saturated", "actuator_force")
        assert (steps, saturated, force) == (1, True, 300.0)
        assert type(steps) is int and type(saturated) is bool and type(force) is float
        assert controller.value("gain") == 3.0


def test_each_instance_keeps_its_own_log(toys):
    with SteppedFmu(toys["plant"], "refusing").start(tau=0.0) as refusing, \
            SteppedFmu(toys["plant"], "stepping").start() as stepping:
        stepping.step(0.0, STEP)
        with pytest.raises(FMICallException):
            refusing.step(0.0, STEP)
        assert any("tau = 0.0 s must be > 0 (100 % of steps refused)" in m
                   for m in refusing.errors()), refusing.messages
        assert stepping.errors() == []
    assert refusing.instance_name != stepping.instance_name
