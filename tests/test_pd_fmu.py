"""The predictive PD controller FMU TendonForcePd.fmu (issue 16 item 4): built by ``python -m cosim
build`` beside the NMPC, the NMPC's contract, the library controller's numbers, refusals by name,
and ``python -m cosim run --controller build/fmus/TendonForcePd.fmu``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from controller.baselines.predictive_pd import DEFAULT_GAINS, PdGains, PdSettings, PredictivePdController
from controller.nlp.formulation import MEASUREMENT_NAMES
from controller.nmpc import StepStatus, simulate_closed_loop
from cosim.defaults import CONTROLLER_FMU, PD_FMU
from cosim.export.pythonfmu import FMU_BUILDERS
from fmu_src import leg
from fmu_src.leg import HoppingParameters
from tests.fmu_stepping import SteppedFmu


def _pd(pd_fmu: Path, **parameters) -> SteppedFmu:
    """One TendonForcePd instance in initialisation mode with ``parameters``."""
    return SteppedFmu(pd_fmu, "pd").setup().enter_initialisation(**parameters)


def _step(fmu: SteppedFmu, k: int, measurement, h: float = 1e-3) -> tuple[float, int, float]:
    """Sample ``k``: the measurement, one step of ``h`` [s]; (force, status, predicted force)."""
    fmu.set(**dict(zip(MEASUREMENT_NAMES, measurement, strict=True)))
    fmu.step(k * 1e-3, h)
    force, status, predicted = fmu.get("actuator_force", "solver_status", "predicted_tendon_force")
    return force, int(status), predicted


def test_the_build_registers_it_beside_the_nmpc(fmu_dir):
    assert list(FMU_BUILDERS)[:3] == ["MtuLegPlant", "TendonForceNmpc", "TendonForcePd"]
    # the session's folder is what `python -m cosim build` (build_all) makes
    assert (fmu_dir / PD_FMU).is_file() and (fmu_dir / CONTROLLER_FMU).is_file()


def test_it_has_the_nmpcs_contract(fmu_dir):
    fmu = fmu_dir / PD_FMU
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    nmpc = read_model_description(str(fmu_dir / CONTROLLER_FMU))
    assert md.coSimulation.modelIdentifier == "TendonForcePd"
    variables = {v.name: v for v in md.modelVariables}
    # the NMPC's required inputs (its optional sensor input aside), its output, its limit names
    required = [v.name for v in nmpc.modelVariables
                if v.causality == "input" and v.start is not None and not math.isnan(float(v.start))]
    assert [v.name for v in md.modelVariables if v.causality == "input"] == required
    assert variables["actuator_force"].causality == "output"
    for name in ("force_threshold", "actuator_force_max", "sample_time", "proportional_gain",
                 "derivative_gain", "prediction_time", "rate_filter_time"):
        assert variables[name].causality == "parameter", name
    assert float(variables["proportional_gain"].start) == DEFAULT_GAINS.proportional_gain
    assert float(variables["prediction_time"].start) == DEFAULT_GAINS.prediction_time


def test_fmu_equals_the_library_pd(pd_fmu):
    """Same measurements (a NaN among them) -> the library's commands, to 1e-9 N."""
    model = HoppingParameters()
    trajectory = simulate_closed_loop(None, 0.5)
    gains = PdGains(proportional_gain=2.0, derivative_gain=0.004, prediction_time=0.015,
                    rate_filter_time=0.002)
    settings = PdSettings(force_threshold=1400.0, actuator_force_max=800.0)
    library = PredictivePdController(gains, settings)
    fmu = _pd(pd_fmu, force_threshold=1400.0, actuator_force_max=800.0, proportional_gain=2.0,
             derivative_gain=0.004, prediction_time=0.015, rate_filter_time=0.002).exit_initialisation()
    try:
        commanded = []
        for k in range(500):
            m = np.append(leg.fiber_state_to_force_state(trajectory.states[k], model),
                          trajectory.excitation[k])
            if k == 300:
                m[0] = math.nan
            force, status, predicted = _step(fmu, k, m)
            expected = library.step(m)
            assert force == pytest.approx(expected.actuator_force, abs=1e-9), k
            assert status == int(expected.status)
            assert predicted == pytest.approx(expected.predicted_peak_tendon_force, abs=1e-9)
            assert 0.0 <= force <= 800.0
            commanded.append(force)
        assert library.stats.invalid_inputs == 1
        assert max(commanded) > 100.0
        assert int(fmu.value("invalid_inputs")) == 1
        assert expected.status == StepStatus.OK
    finally:
        fmu.free()


@pytest.mark.parametrize(("name", "value"), [("proportional_gain", -1.0),
                                             ("prediction_time", 0.5),
                                             ("actuator_force_max", -5.0)])
def test_a_bad_parameter_is_refused_by_name(pd_fmu, name, value):
    fmu = _pd(pd_fmu)
    try:
        with pytest.raises(FMICallException):
            fmu.set(**{name: value})
            fmu.exit_initialisation()
        assert any(name in m for m in fmu.messages), fmu.messages
    finally:
        fmu.free()


def test_a_step_off_the_sample_grid_is_refused(pd_fmu):
    fmu = _pd(pd_fmu).exit_initialisation()
    try:
        with pytest.raises(FMICallException):
            _step(fmu, 0, [700.0, 0.374, 0.0, 0.0, 0.0], h=2e-3)
        assert any("sample_time" in m for m in fmu.messages), fmu.messages
    finally:
        fmu.free()


def test_cosim_run_takes_it_as_the_controller(fmu_dir, tmp_path):
    out = tmp_path / "pd"
    done = subprocess.run([sys.executable, "-m", "cosim", "run", "--quiet", "--duration", "1.2",
                           "--fmu-dir", str(fmu_dir), "--controller", str(fmu_dir / PD_FMU),
                           "--out", str(out)], cwd=tmp_path, text=True, capture_output=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller_fmu"].endswith(PD_FMU)
    assisted, unassisted = summary["assisted"], summary["unassisted"]
    assert assisted["peak_after_first_hop_N"] < 1.02 * 1500.0 < unassisted["peak_after_first_hop_N"]
    assert 0.0 <= assisted["min_actuator_force_N"] <= assisted["max_actuator_force_N"] <= 1000.0
