"""The controller FMU TendonForceNmpc.fmu: model description, equality with the Python
controller, step-size check, FMU state, and a property test that it never crashes.

The FMU is the session's (tests/conftest.py), stepped by hand in-process with
:class:`tests.fmu_stepping.SteppedFmu`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from controller.nlp.formulation import RuntimeParameters
from controller.nmpc import NmpcController, StepStatus, simulate_closed_loop
from fmu_src import leg
from tests.fmu_stepping import SteppedFmu

INPUTS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")
OUTPUTS = {"actuator_force": "N", "solve_time": "s", "solver_status": "1",
           "predicted_peak_tendon_force": "N"}
PARAMETERS = {"force_threshold": "N", "actuator_force_max": "N", "horizon_steps": None,
              "sample_time": "s", "weight_u": "1", "weight_du": "1", "weight_force": "1",
              "solver": None, "qp_solver": None, "activation_prediction": None, "body_weight": "N",
              "max_isometric_force": "N", "optimal_fiber_length": "m", "tendon_slack_length": "m",
              "pennation_angle": "rad", "max_contraction_velocity": "1/s", "damping": "1",
              "activation_time_constant": "s", "deactivation_time_constant": "s"}


def _controller(controller_fmu: Path, name: str = "nmpc", **parameters) -> SteppedFmu:
    """One instance of the controller in initialisation mode with ``parameters``. The tests here
    check the NMPC itself against :class:`NmpcController`: configuration ``default`` (no
    estimators) unless a test names another (the FMU's default, robust:
    tests/test_controller_configuration.py)."""
    parameters.setdefault("configuration", "default")
    return SteppedFmu(controller_fmu, name).setup().enter_initialisation(**parameters)


def _step(fmu: SteppedFmu, t: float, measurement, h: float = 1e-3) -> tuple[float, float, int, float]:
    """Set the measurement, step from ``t`` [s] over ``h`` [s]; (force, solve time, status, peak)."""
    fmu.set(**dict(zip(INPUTS, measurement, strict=True)))
    fmu.step(t, h)
    force, solve_time, status, peak = fmu.get("actuator_force", "solve_time", "solver_status",
                                              "predicted_peak_tendon_force")
    return force, solve_time, int(status), peak


def test_validate_and_model_description(controller_fmu):
    assert validate_fmu(str(controller_fmu)) == []
    md = read_model_description(str(controller_fmu))
    assert md.coSimulation.modelIdentifier == "TendonForceNmpc"
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False
    assert md.defaultExperiment.stepSize == "0.001" or float(md.defaultExperiment.stepSize) == 1e-3
    variables = {v.name: v for v in md.modelVariables}
    for name in INPUTS:
        assert variables[name].causality == "input"
    for name, unit in OUTPUTS.items():
        assert variables[name].causality == "output"
        assert variables[name].unit == unit
    for name, unit in PARAMETERS.items():
        assert variables[name].causality == "parameter", name
        assert variables[name].unit == unit, name
    assert all(v.description for v in md.modelVariables)
    starts = {n: variables[n].start for n in ("force_threshold", "actuator_force_max",
                                              "horizon_steps", "sample_time", "solver",
                                              "activation_prediction")}
    assert float(starts["force_threshold"]) == 1500.0
    assert float(starts["actuator_force_max"]) == 1000.0
    assert int(starts["horizon_steps"]) == 15 and float(starts["sample_time"]) == 1e-3
    assert starts["solver"] == "rti" and starts["activation_prediction"] == "excitation"
    assert variables["qp_solver"].start == "condensed"
    with zipfile.ZipFile(controller_fmu) as archive:
        names = archive.namelist()
    assert "resources/tendon_force_nmpc.py" in names
    assert "resources/controller/nmpc.py" in names and "resources/fmu_src/leg.py" in names
    # no generated or compiled solver: it is built at run time; the only C is the hand-written
    # kind, compiled at run time too: the condensed solver's driver and QP solver
    # (controller/nlp/csrc) and the robust NMPC's mechanisms (controller/clib/csrc)
    c_folders = ("resources/controller/nlp/csrc/", "resources/controller/clib/csrc/")
    assert not any(n.endswith(".so") and "resources/" in n for n in names)
    assert not any(n.endswith(".c") and "resources/" in n and not n.startswith(c_folders)
                   for n in names)
    assert {"resources/controller/nlp/csrc/nmpc_rti_condensed.c",
            "resources/controller/nlp/csrc/dense_qp.c",
            "resources/controller/clib/csrc/estimation.c",
            "resources/controller/clib/csrc/force_rate_offset.c",
            "resources/controller/clib/csrc/force_velocity_slope.c",
            "resources/controller/clib/csrc/excitation_forecast.c"} <= set(names)
    root = ET.fromstring(zipfile.ZipFile(controller_fmu).read("modelDescription.xml"))
    assert root.find("ModelStructure/InitialUnknowns") is not None


def test_fmu_equals_the_python_controller(controller_fmu):
    """Same measurements -> the same actuator forces as NmpcController in Python (to 1e-9 N).
    No deadline on either side: a timing-dependent fallback would make them differ."""
    model = RuntimeParameters().model
    reference = NmpcController(configuration="default")
    trajectory = simulate_closed_loop(reference, 0.55)   # into the 2nd (limited) hop
    fmu = _controller(controller_fmu, solve_deadline=0.0).exit_initialisation()
    python = NmpcController(configuration="default", deadline=None)
    try:
        worst = 0.0
        for k in range(0, 550):
            m = np.append(leg.fiber_state_to_force_state(trajectory.states[k], model),
                          trajectory.excitation[k])
            force, solve_time, status, peak = _step(fmu, k * 1e-3, m)
            expected = python.step(m)
            assert status == 0 and expected.status == StepStatus.OK
            worst = max(worst, abs(force - expected.actuator_force))
            assert peak == pytest.approx(expected.predicted_peak_tendon_force, abs=1e-6)
            assert 0.0 <= force <= 1000.0 and solve_time > 0.0
        assert worst < 1e-9
        assert max(trajectory.actuator_force) > 100.0
    finally:
        fmu.free()
        python.close()
        reference.close()


def test_wrong_step_size_is_refused(controller_fmu):
    fmu = _controller(controller_fmu).exit_initialisation()
    try:
        with pytest.raises(FMICallException):
            _step(fmu, 0.0, [700.0, 0.374, 0.0, 0.0, 0.0], h=2e-3)
        assert any("sample_time" in m for m in fmu.messages)
    finally:
        fmu.free()


def test_bad_parameter_is_refused_with_its_name(controller_fmu):
    fmu = _controller(controller_fmu, solver="simplex")
    try:
        with pytest.raises(FMICallException):
            fmu.exit_initialisation()
        assert any("solver" in m and "simplex" in m for m in fmu.messages)
    finally:
        fmu.free()


def test_condensed_qp_refuses_a_singular_hessian_by_name(controller_fmu):
    """weight_u = weight_du = 0 are each in range but leave the condensed QP's Hessian singular:
    refused at initialisation with the names, the values and what is allowed; qrqp takes them."""
    fmu = _controller(controller_fmu, weight_u=0.0, weight_du=0.0)
    try:
        with pytest.raises(FMICallException):
            fmu.exit_initialisation()
        assert any("weight_u = 0.0 and weight_du = 0.0" in m
                   and "allowed with the condensed QP solver" in m for m in fmu.messages), \
            fmu.messages
    finally:
        fmu.free()
    fmu = _controller(controller_fmu, weight_u=0.0, weight_du=0.0, qp_solver="qrqp").exit_initialisation()
    fmu.free()


def test_state_round_trip_replays_identically(controller_fmu):
    model = RuntimeParameters().model
    trajectory = simulate_closed_loop(None, 0.3)
    measurements = [np.append(leg.fiber_state_to_force_state(trajectory.states[k], model),
                              trajectory.excitation[k]) for k in range(300)]
    # no deadline: no timing-dependent fallback
    fmu = _controller(controller_fmu, solve_deadline=0.0).exit_initialisation()
    try:
        for k in range(200):
            _step(fmu, k * 1e-3, measurements[k])
        state = fmu.get_state()
        first = [_step(fmu, k * 1e-3, measurements[k])[0] for k in range(200, 260)]
        fmu.set_state(state)
        second = [_step(fmu, k * 1e-3, measurements[k])[0] for k in range(200, 260)]
        fmu.free_state(state)
        assert first == second
    finally:
        fmu.free()


_VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-2.0, 2.0),
                   st.floats(0.0, 3000.0))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(threshold=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(100.0, 3000.0)),
       u_max=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 2000.0)),
       horizon=st.sampled_from([15, 15, 15, 0, -4]),
       inputs=st.lists(st.lists(_VALUE, min_size=5, max_size=5), min_size=1, max_size=6))
def test_property_fmu_never_crashes(controller_fmu, threshold, u_max, horizon, inputs):
    """Random parameters (refused at initialisation if invalid) and random finite or non-finite
    inputs: every call returns, the instance can be freed, and the outputs are finite with the
    actuator force in [0, actuator_force_max]."""
    fmu = _controller(controller_fmu, force_threshold=threshold, actuator_force_max=u_max,
                     horizon_steps=horizon)
    try:
        valid = (math.isfinite(threshold) and 0.0 < threshold <= 1e6 and math.isfinite(u_max)
                 and 0.0 <= u_max <= 1e5 and horizon >= 1)
        try:
            fmu.exit_initialisation()
            initialised = True
        except FMICallException:
            initialised = False
        assert initialised == valid, fmu.messages
        event("initialised" if initialised else "refused")
        if not initialised:
            assert any("refused" in m for m in fmu.messages)
            return
        for k, measurement in enumerate(inputs):
            force, solve_time, status, peak = _step(fmu, k * 1e-3, measurement)
            assert math.isfinite(force) and 0.0 <= force <= u_max
            assert math.isfinite(solve_time) and math.isfinite(peak)
            assert status in tuple(StepStatus)
    finally:
        fmu.free()
