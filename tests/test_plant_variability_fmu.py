"""Issue 26 on both plant FMUs (MtuLegPlant, MtuLegPlantNative): irregular hops
(hop_period_variability, excitation_amplitude_variability, variability_seed) and the rate-limited
actuator (actuator_force_rate_limit), against each other and against the plant library."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from cosim.master.cosimulation import CoSimulation
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters
from tests.fmu_stepping import SteppedFmu

VARIABLE = {"hop_period_variability": 0.1, "excitation_amplitude_variability": 0.2,
            "variability_seed": 12345}
#: A command of steps up and down [N] (what a bang-bang controller sends), 1 ms apart.
COMMANDS = np.where((np.arange(600) // 40) % 3 == 1, 1000.0, 0.0)


def _run_plant(fmu: Path, duration: float, **parameters) -> dict[str, np.ndarray]:
    with CoSimulation.from_fmus(fmu, None, parameters=parameters) as sim:
        return sim.run(duration).columns


def _commanded(fmu: Path, **values) -> np.ndarray:
    """[tendon_force, applied_actuator_force] per 1 ms step of ``fmu`` driven by COMMANDS."""
    p = SteppedFmu(fmu, "plant", logging_on=False).start(values_before_initialisation=True,
                                                         **values)
    rows = []
    for k, command in enumerate(COMMANDS):
        p.set(actuator_force=float(command))
        p.step(k * 1e-3, 1e-3)
        rows.append(p.get("tendon_force", "applied_actuator_force"))
    assert p.errors() == []
    p.free()
    return np.array(rows)


def test_native_and_pythonfmu_plants_draw_the_same_hops(native_plant_fmu, plant_fmu):
    """Same seed, same hops: the excitation bit for bit, the tendon force within 1e-6 N, and
    both are the library's pulse train of the same parameters."""
    native = _run_plant(native_plant_fmu, 4.0, **VARIABLE)
    twin = _run_plant(plant_fmu, 4.0, **VARIABLE)
    assert np.array_equal(native["excitation"], twin["excitation"])
    assert np.max(np.abs(native["tendon_force"] - twin["tendon_force"])) <= 1e-6
    pulses = PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=12345)
    library = hopping.simulate_rk4(HoppingParameters(), 4.0, excitation=pulses)
    assert np.array_equal(twin["excitation"], library.excitation)
    assert np.max(np.abs(twin["tendon_force"] - library.tendon_force)) <= 1e-6
    onsets = hopping.pulse_onsets(native["excitation"])
    assert len(set(np.diff(onsets))) > 1                      # the hops are irregular
    other = _run_plant(native_plant_fmu, 4.0, **{**VARIABLE, "variability_seed": 7})
    assert not np.array_equal(other["excitation"], native["excitation"])


@pytest.mark.parametrize("tau, rate", [(0.0, 2e4), (0.02, 2e4), (0.01, 1e5)])
def test_both_plants_apply_the_rate_limit(native_plant_fmu, plant_fmu, tau, rate):
    values = {"actuator_time_constant": tau, "actuator_force_rate_limit": rate}
    native = _commanded(native_plant_fmu, **values)
    twin = _commanded(plant_fmu, **values)
    assert np.max(np.abs(native - twin)) <= 1e-6
    applied = np.concatenate(([0.0], native[:, 1]))
    assert np.max(np.abs(np.diff(applied))) <= rate * 1e-3 * (1 + 1e-12)
    schedule = np.append(COMMANDS, 0.0)
    library = hopping.simulate_rk4(HoppingParameters(actuator=ActuatorParameters(
        time_constant=tau, force_rate_limit=rate)), 0.6,
        actuator=lambda t, x: schedule[round(t / 1e-3)])
    assert np.max(np.abs(twin[:, 1] - library.applied_actuator_force[1:])) <= 1e-9
    assert np.max(np.abs(twin[:, 0] - library.tendon_force[1:])) <= 1e-6


def test_defaults_keep_the_metronome_and_the_ideal_actuator(native_plant_fmu):
    """The new parameters at their start values: the old plant (the library's defaults)."""
    native = _commanded(native_plant_fmu)
    assert np.array_equal(native[:, 1], COMMANDS)
    run = _run_plant(native_plant_fmu, 2.0)
    assert np.array_equal(run["excitation"], hopping.simulate_rk4(HoppingParameters(),
                                                                  2.0).excitation)


@pytest.mark.parametrize("name, value, allowed", [
    ("hop_period_variability", 0.6, r"\[0, 0.5\]"),
    ("hop_period_variability", -0.1, r"\[0, 0.5\]"),
    ("excitation_amplitude_variability", 1.5, r"\[0, 1\]"),
    ("variability_seed", -1, r"\[0, 2147483647\]"),
    ("actuator_force_rate_limit", -1.0, r"\[0, (1e\+07|10000000)\] N/s"),
    ("actuator_force_rate_limit", 2e7, r"\[0, (1e\+07|10000000)\] N/s"),
])
@pytest.mark.parametrize("which", ["pythonfmu", "native"])
def test_out_of_range_values_are_refused_by_name(native_plant_fmu, plant_fmu, which, name, value,
                                                  allowed):
    """fmi2Set* (or initialisation) refuses the value with fmi2Error and a log line naming the
    variable, the value and the XML's range; the XML has that min/max."""
    from fmpy import read_model_description
    from fmpy.fmi1 import FMICallException

    fmu = native_plant_fmu if which == "native" else plant_fmu
    variable = next(v for v in read_model_description(str(fmu)).modelVariables if v.name == name)
    low, high = (float(variable.min), float(variable.max))
    assert not low <= value <= high
    p = SteppedFmu(fmu, "probe").setup().enter_initialisation()
    with pytest.raises(FMICallException) as refused:
        p.set(**{name: value})
        p.exit_initialisation()
    assert int(refused.value.status) >= 3                   # fmi2Error
    assert any(f"{name} = " in m and re.search(allowed, m) for m in p.errors()), p.errors()
    p.free()
