"""The native controller FMU with configuration robust (the default build) against the
PythonFMU controller: one controller (issue 27).

These are translation checks: both FMUs run the same C (the NMPC core, the mechanisms, their
composition) with settings made by the same Python factories, the native one with NLPs and
settings generated at build time. Each closed loop runs both controllers on the same plant FMU
(the PythonFMU plant, so the plant is not what differs) through our master, the deadline off;
the tendon force and the command must agree at every sample within 0.01 N. The plants differ
from the controllers' inner model where the case says so (an unmodelled lag, other contraction
models, noise, irregular hops): the mechanisms then act (calibration, identification and
hand-over, slope, offset, cost switch) and are compared too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.export.native import CONTROLLER_ID, nmpc_fmu
from cosim.master.cosimulation import CoSimulation
from cosim.master.noise import MeasurementNoise
from tests.fmu_stepping import SteppedFmu

TOLERANCE = 0.01   # [N], issue 27
NO_DEADLINE = {"solve_deadline": 0.0}


def _loop(plant_fmu: Path, controller_fmu: Path, duration: float, plant: dict | None = None,
          noise: tuple[float, int] | None = None, told: dict | None = None
          ) -> dict[str, np.ndarray]:
    # the controller is told an ideal actuator whatever the plant has (an unmodelled lag),
    # unless the case tells it
    controller = {"actuator_time_constant": 0.0, **(told or {})}
    with CoSimulation.from_fmus(plant_fmu, controller_fmu, parameters=dict(NO_DEADLINE),
                                component_parameters={"plant": dict(plant or {}),
                                                      "controller": controller}) as sim:
        hooks = ([MeasurementNoise(noise[0], noise[1], names=sim.system.to_controller)]
                 if noise else [])
        return sim.run(duration, hooks=hooks).columns


def _pair(plant_fmu, native_nmpc_fmu, controller_fmu, duration, **case):
    native = _loop(plant_fmu, native_nmpc_fmu, duration, **case)
    python = _loop(plant_fmu, controller_fmu, duration, **case)
    return native, python


def _agree(native, python) -> tuple[float, float]:
    force = float(np.max(np.abs(native["tendon_force"] - python["tendon_force"])))
    command = float(np.max(np.abs(native["actuator_force"] - python["actuator_force"])))
    return force, command


def test_the_default_native_build_is_robust(native_nmpc_fmu):
    assert nmpc_fmu.NATIVE_CONFIGURATION == "robust"
    with SteppedFmu(native_nmpc_fmu, "robust", logging_on=False) as instance:
        assert instance.value("configuration") == "robust"


CASES = {
    "nominal": {},
    "unmodelled 20 ms lag": {"plant": {"actuator_time_constant": 0.02}},
    "ceinms plant": {"plant": {"contraction_model": "ceinms"}},
    "degroote plant": {"plant": {"contraction_model": "degroote"}},
    "1 % sensor noise": {"noise": (0.01, 3)},
    "told 20 ms lag": {"plant": {"actuator_time_constant": 0.02},
                       "told": {"actuator_time_constant": 0.02}},
    "told 10 ms lag, plant 30 ms and 3 ms delay": {
        "plant": {"actuator_time_constant": 0.03, "actuator_delay": 0.003},
        "told": {"actuator_time_constant": 0.01}},
    "irregular hops, 30 ms lag": {"plant": {"hop_period_variability": 0.1,
                                            "excitation_amplitude_variability": 0.2,
                                            "variability_seed": 5,
                                            "actuator_time_constant": 0.03}},
}


@pytest.mark.parametrize("case", list(CASES))
def test_native_robust_pair_equals_the_pythonfmu_pair(case, plant_fmu, native_nmpc_fmu,
                                                      controller_fmu):
    native, python = _pair(plant_fmu, native_nmpc_fmu, controller_fmu, 2.0, **CASES[case])
    force, command = _agree(native, python)
    assert force <= TOLERANCE and command <= TOLERANCE, (case, force, command)
    # the loop did assist (a comparison of two idle controllers would prove nothing)
    assert native["actuator_force"].max() > 100.0


def _stepped_run(instance: SteppedFmu, plant: SteppedFmu, start: int, count: int) -> list:
    """``count`` samples of a hand-made Gauss-Seidel loop from sample ``start``: the plant's
    measurement to the controller, its command back; returns the commands."""
    names = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")
    commands = []
    for k in range(start, start + count):
        t = k * 1e-3
        instance.set(**dict(zip(names, plant.get(*names), strict=True)))
        instance.step(t, 1e-3)
        command = instance.value("actuator_force")
        plant.set(actuator_force=command)
        plant.step(t, 1e-3)
        commands.append(command)
    return commands


def test_native_robust_state_restores_every_mechanism_bit_for_bit(native_nmpc_fmu, native_plant_fmu):
    """fmi2GetFMUstate / SetFMUstate and their serialisation carry the NMPCs, the mechanisms and
    the composition: a run restored mid-way (after the calibration, the probe and the first hop's
    solves) continues with exactly the commands of the run that was not interrupted."""
    with SteppedFmu(native_plant_fmu, "plant", logging_on=False) as plant, \
            SteppedFmu(native_nmpc_fmu, "nmpc", logging_on=False) as nmpc:
        plant.start(actuator_time_constant=0.02)   # the lag the identifier finds, untold
        nmpc.start(**NO_DEADLINE)
        _stepped_run(nmpc, plant, 0, 700)
        controller_state, plant_state = nmpc.get_state(), plant.get_state()
        data = nmpc.serialise_state(controller_state)
        first = _stepped_run(nmpc, plant, 700, 300)
        nmpc.set_state(controller_state)
        plant.set_state(plant_state)
        again = _stepped_run(nmpc, plant, 700, 300)
        nmpc.set_state(nmpc.deserialise_state(data))
        plant.set_state(plant_state)
        restored = _stepped_run(nmpc, plant, 700, 300)
    assert max(first) > 100.0
    assert first == again == restored


@pytest.mark.parametrize(("values", "needle"), [
    ({"actuator_force_rate_limit": 1e4}, "actuator_force_rate_limit = 10000"),
    ({"actuator_time_constant": 1.5}, "actuator_time_constant"),
])
def test_native_robust_refuses_what_it_cannot_serve_by_name(native_nmpc_fmu, values, needle):
    with SteppedFmu(native_nmpc_fmu, "refused", logging_on=False) as instance:
        with pytest.raises(Exception):   # noqa: B017 (fmpy's FMICallException)
            instance.start(values_before_initialisation=True, **values)
        assert any(needle in line for line in instance.errors()), instance.errors()


def test_the_native_build_names_its_nlps(native_nmpc_fmu):
    import zipfile

    with zipfile.ZipFile(native_nmpc_fmu) as archive:
        names = set(archive.namelist())
    for name in ("start_nlp.c", "lag_nlp.c", "native_robust.c", "robust_composition.c",
                 "native_nmpc.c", "nmpc_core.c"):
        assert f"sources/{name}" in names, name
    assert CONTROLLER_ID
