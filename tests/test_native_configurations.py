"""The native controller FMU built for the configurations other than robust (one per build):
the same controller as the PythonFMU one told the same configuration (translation checks, both
FMUs run the same C core on NLPs generated from the same Formulation), refusing by name what its
build does not serve. robust, the default build: tests/test_native_robust.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.export.native import nmpc_fmu
from cosim.export.native.build import build_native_fmu
from cosim.master.cosimulation import CoSimulation
from tests.fmu_stepping import SteppedFmu

TOLERANCE = 0.01   # [N], issue 27


@pytest.fixture(scope="module")
def native_aware_fmu(tmp_path_factory) -> Path:
    """TendonForceNmpcNative.fmu for configuration actuator_aware, told an ideal actuator."""
    return build_native_fmu(nmpc_fmu.spec({"configuration": "actuator_aware"}),
                            tmp_path_factory.mktemp("native_aware"))


def _loop(plant_fmu: Path, controller_fmu: Path, plant: dict, told: float,
          configuration: str) -> dict[str, np.ndarray]:
    with CoSimulation.from_fmus(plant_fmu, controller_fmu,
                                parameters={"solve_deadline": 0.0, "configuration": configuration},
                                component_parameters={"plant": plant, "controller": {
                                    "actuator_time_constant": told}}) as sim:
        return sim.run(2.0).columns


@pytest.mark.parametrize("plant", [{}, {"actuator_time_constant": 0.02},
                                   {"hop_period_variability": 0.1,
                                    "excitation_amplitude_variability": 0.2,
                                    "variability_seed": 5}],
                         ids=["nominal", "unmodelled 20 ms lag", "irregular hops"])
def test_native_actuator_aware_equals_the_pythonfmu_one(plant, plant_fmu, native_aware_fmu,
                                                        controller_fmu):
    native = _loop(plant_fmu, native_aware_fmu, plant, 0.0, "actuator_aware")
    python = _loop(plant_fmu, controller_fmu, plant, 0.0, "actuator_aware")
    for name in ("tendon_force", "actuator_force"):
        assert np.max(np.abs(native[name] - python[name])) <= TOLERANCE, name
    assert native["actuator_force"].max() > 100.0   # it assists: not two idle controllers


def test_the_ideal_actuator_aware_build_refuses_a_told_lag_by_name(native_aware_fmu):
    with SteppedFmu(native_aware_fmu, "told", logging_on=False) as instance:
        with pytest.raises(Exception):   # noqa: B017 (fmpy's FMICallException)
            instance.start(values_before_initialisation=True, actuator_time_constant=0.02)
        assert any("actuator_time_constant = 0.02" in m and "allowed" in m
                   for m in instance.errors()), instance.errors()


@pytest.mark.slow
def test_native_actuator_aware_told_a_lag_equals_the_pythonfmu_one(plant_fmu, controller_fmu,
                                                                   tmp_path):
    fmu = build_native_fmu(nmpc_fmu.spec({"configuration": "actuator_aware",
                                          "actuator_time_constant": 0.02}), tmp_path)
    plant = {"actuator_time_constant": 0.02}
    native = _loop(plant_fmu, fmu, plant, 0.02, "actuator_aware")
    python = _loop(plant_fmu, controller_fmu, plant, 0.02, "actuator_aware")
    for name in ("tendon_force", "actuator_force"):
        assert np.max(np.abs(native[name] - python[name])) <= TOLERANCE, name
    with SteppedFmu(fmu, "ideal", logging_on=False) as instance:
        with pytest.raises(Exception):   # noqa: B017
            instance.start(values_before_initialisation=True, actuator_time_constant=0.0)
        assert any("actuator_time_constant = 0" in m for m in instance.errors())
