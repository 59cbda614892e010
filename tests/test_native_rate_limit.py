"""The native controller FMU built for a told actuator force rate limit against the PythonFMU
controller told the same limit: one controller (issue 27).

A told rate limit is a structure chosen at build time (``nmpc_fmu.spec({"actuator_force_rate_limit":
R})``): the NLPs get the command-change rows (robust: ``variants.ROBUST_RATE_LIMITED_SETTINGS``
and its hand-over NLP) and the FMU serves every told R > 0 at run time, as the PythonFMU
controller, whose NLP has the same rows once it is told R > 0. Each closed loop runs both
controllers on the same PythonFMU plant through our master (deadline off); the tendon force and
the command must agree at every sample within 0.01 N, and no command may change by more than
R sample_time from the one before.
"""

from __future__ import annotations

import csv
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cosim.export.native import nmpc_fmu
from cosim.master.cosimulation import CoSimulation
from tests.fmu_stepping import SteppedFmu

ROOT = Path(__file__).resolve().parents[1]
FMUCHECK = Path(os.environ.get("FMUCHECK") or ROOT / "../shared/tools/fmucheck/fmuCheck.linux64")
TOLERANCE = 0.01   # [N], issue 27
SAMPLE_TIME = 1e-3   # [s], the controller's
BUILT_RATE_LIMIT = 1e4   # [N/s], the build's start value (any R > 0 builds the same NLPs)


@pytest.fixture(scope="module")
def rate_limited_nmpc_fmu(tmp_path_factory) -> Path:
    """TendonForceNmpcNative.fmu built for a told rate limit (robust), in a folder of its own."""
    from cosim.export.native.build import build_native_fmu

    folder = tmp_path_factory.mktemp("native_rate_limited_nmpc")
    return build_native_fmu(nmpc_fmu.spec({"actuator_force_rate_limit": BUILT_RATE_LIMIT}),
                            folder)


def _loop(plant_fmu: Path, controller_fmu: Path, plant: dict, told: dict) -> dict[str, np.ndarray]:
    controller = {"actuator_time_constant": 0.0, **told}
    with CoSimulation.from_fmus(plant_fmu, controller_fmu, parameters={"solve_deadline": 0.0},
                                component_parameters={"plant": plant,
                                                      "controller": controller}) as sim:
        return sim.run(2.0).columns


CASES = {
    "plant 10 kN/s, told 10 kN/s": ({"actuator_force_rate_limit": 1e4},
                                    {"actuator_force_rate_limit": 1e4}),
    "plant 10 kN/s and an untold 20 ms lag, told 10 kN/s": (
        {"actuator_force_rate_limit": 1e4, "actuator_time_constant": 0.02},
        {"actuator_force_rate_limit": 1e4}),
    "plant 20 kN/s, told 20 kN/s": ({"actuator_force_rate_limit": 2e4},
                                    {"actuator_force_rate_limit": 2e4}),
    # robust told a lag and a rate limit: the actuator-aware NLP with the rate rows from the start
    "plant 10 kN/s and 20 ms lag, told both": (
        {"actuator_force_rate_limit": 1e4, "actuator_time_constant": 0.02},
        {"actuator_force_rate_limit": 1e4, "actuator_time_constant": 0.02}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_native_rate_limited_pair_equals_the_pythonfmu_pair(case, plant_fmu, rate_limited_nmpc_fmu,
                                                            controller_fmu):
    plant, told = CASES[case]
    native = _loop(plant_fmu, rate_limited_nmpc_fmu, plant, told)
    python = _loop(plant_fmu, controller_fmu, plant, told)
    force = float(np.max(np.abs(native["tendon_force"] - python["tendon_force"])))
    command = float(np.max(np.abs(native["actuator_force"] - python["actuator_force"])))
    assert force <= TOLERANCE and command <= TOLERANCE, (case, force, command)
    # the loop did assist (two idle controllers would agree and prove nothing)
    assert native["actuator_force"].max() > 100.0
    # every command within R T of the one before (the first against 0 N, the start's)
    largest = told["actuator_force_rate_limit"] * SAMPLE_TIME
    for columns in (native, python):
        changes = np.abs(np.diff(np.concatenate(([0.0], columns["actuator_force"]))))
        assert changes.max() <= largest * (1.0 + 1e-12), (case, changes.max(), largest)


def _refusal(fmu: Path, rate_limit: float) -> list[str]:
    with SteppedFmu(fmu, "refused", logging_on=False) as instance:
        with pytest.raises(Exception):   # noqa: B017 (fmpy's FMICallException)
            instance.start(values_before_initialisation=True,
                           actuator_force_rate_limit=rate_limit)
        return instance.errors()


def test_the_rate_limited_build_refuses_no_limit_by_name(rate_limited_nmpc_fmu):
    errors = _refusal(rate_limited_nmpc_fmu, 0.0)
    assert any("actuator_force_rate_limit = 0" in line and "allowed" in line
               for line in errors), errors


def test_the_default_build_refuses_a_told_limit_naming_the_build_that_serves_it(native_nmpc_fmu):
    errors = _refusal(native_nmpc_fmu, 2e4)
    assert any("actuator_force_rate_limit = 20000" in line and "allowed" in line
               and "nmpc_fmu.spec" in line for line in errors), errors


def test_the_rate_limited_build_starts_with_its_limit_and_says_what_it_serves(
        rate_limited_nmpc_fmu):
    from fmpy import read_model_description

    variable = {v.name: v for v in read_model_description(str(rate_limited_nmpc_fmu))
                .modelVariables}["actuator_force_rate_limit"]
    assert float(variable.start) == BUILT_RATE_LIMIT
    assert nmpc_fmu.RATE_LIMITED_NOTE in variable.description


def test_the_checker_runs_the_rate_limited_build_to_a_clean_exit(rate_limited_nmpc_fmu,
                                                                 plant_fmu, tmp_path):
    """The FMU Compliance Checker (a C host; it runs the FMU on its start values: told
    BUILT_RATE_LIMIT) driven by the inputs of a closed loop of our master on a plant with that
    limit: exit 0, 0 errors, every step written, every command in [0, u_max] and within R T of
    the one before."""
    from fmpy import read_model_description

    if not FMUCHECK.is_file():
        pytest.skip(f"the FMU Compliance Checker is not at {FMUCHECK} (set FMUCHECK to use another)")
    duration = 1.0
    recorded = _loop(plant_fmu, rate_limited_nmpc_fmu,
                     {"actuator_force_rate_limit": BUILT_RATE_LIMIT},
                     {"actuator_force_rate_limit": BUILT_RATE_LIMIT})
    variables = read_model_description(str(rate_limited_nmpc_fmu)).modelVariables
    inputs = [v.name for v in variables if v.causality == "input" and v.name in recorded]
    outputs = [v.name for v in variables if v.causality == "output"]
    samples = round(duration / SAMPLE_TIME)
    with (tmp_path / "inputs.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time", *inputs])
        for k in range(samples + 1):
            writer.writerow([repr(float(recorded[name][k])) for name in ("time", *inputs)])
    out = tmp_path / "out.csv"
    done = subprocess.run([str(FMUCHECK), "-h", repr(SAMPLE_TIME), "-s", repr(duration), "-l", "3",
                           "-n", "0", "-i", str(tmp_path / "inputs.csv"), "-o", str(out), "-t",
                           str(tmp_path), str(rate_limited_nmpc_fmu)], capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL)
    log = done.stdout + done.stderr
    assert done.returncode == 0, f"exit status {done.returncode}\n{log[-3000:]}"
    assert "\t0 Error(s)" in log and "FMU reported:\n\t0 warning(s) and error(s)" in log, log
    with out.open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["time", *outputs]
    values = np.array(rows[1:], dtype=float)
    assert values.shape == (samples + 1, len(outputs) + 1)
    command = values[:, rows[0].index("actuator_force")]
    assert np.all((command >= 0.0) & (command <= 1000.0)) and command.max() > 100.0
    changes = np.abs(np.diff(np.concatenate(([0.0], command))))
    assert changes.max() <= BUILT_RATE_LIMIT * SAMPLE_TIME * (1.0 + 1e-12)


@pytest.mark.slow   # a second native build (~1.5 min)
@pytest.mark.parametrize("rate_limit", [1e4, 2e4])
def test_native_default_rate_limited_pair_equals_the_pythonfmu_pair(tmp_path_factory, plant_fmu,
                                                                    controller_fmu, rate_limit):
    """configuration default built for a told rate limit (its NLP with the command-change rows,
    one NMPC, no estimator) against the PythonFMU controller told the same."""
    from cosim.export.native.build import build_native_fmu

    fmu = build_native_fmu(nmpc_fmu.spec({"configuration": "default",
                                          "actuator_force_rate_limit": BUILT_RATE_LIMIT}),
                           tmp_path_factory.mktemp("native_default_rate_limited"))
    told = {"configuration": "default", "actuator_force_rate_limit": rate_limit}
    plant = {"actuator_force_rate_limit": rate_limit}
    native, python = _loop(plant_fmu, fmu, plant, told), _loop(plant_fmu, controller_fmu, plant, told)
    assert np.max(np.abs(native["tendon_force"] - python["tendon_force"])) <= TOLERANCE
    assert np.max(np.abs(native["actuator_force"] - python["actuator_force"])) <= TOLERANCE
    assert native["actuator_force"].max() > 100.0
    changes = np.abs(np.diff(np.concatenate(([0.0], native["actuator_force"]))))
    assert changes.max() <= rate_limit * SAMPLE_TIME * (1.0 + 1e-12)
