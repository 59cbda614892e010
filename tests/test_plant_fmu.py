"""The plant FMU MtuLegPlant.fmu: model description, accuracy, FMU state, errors, determinism.

The FMU is the session's (tests/conftest.py); tests talk to it through fmpy's ``simulate_fmu``
and :class:`tests.fmu_stepping.SteppedFmu` in this process, and through a subprocess for the exit
status.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Discard,
    fmi2Fatal,
)
from fmpy.validation import validate_fmu

from cosim.export.pythonfmu import build_plant_fmu, is_up_to_date
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.fmi.slave import read_build_info
from fmu_src.leg import CONTRACTION_MODELS, HoppingParameters
from tests.fmu_stepping import SteppedFmu
from tests.hand_written_model import HandWrittenLeg

OUTPUTS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation",
           "fiber_length", "applied_actuator_force")
EXCITATION = OUTPUTS.index("excitation")
PARAMETERS = ("contraction_model", "body_weight", "hop_frequency", "duty_cycle",
              "excitation_amplitude", "max_isometric_force", "optimal_fiber_length",
              "tendon_slack_length", "pennation_angle", "max_contraction_velocity", "damping",
              "activation_time_constant", "deactivation_time_constant", "degroote_damping",
              "tendon_strain_at_one_norm_force")
ROOT = Path(__file__).resolve().parents[1]


class LogCapture:
    """Every FMU log message of this process, through one logger that lives as long as it.

    fmpy's native logger proxy (``fmpy/logging``: ``static fmi2CallbackLogger s_logger``) keeps
    ONE logger per process, the last one registered, for every instance. ``simulate_fmu(logger=f)``
    registers a ctypes wrapper of ``f`` that is freed when the call returns, so the next message of
    any instance jumps into freed memory (a segfault seen in this file). So never pass ``logger=``;
    register this one once and read :attr:`messages`.
    """

    def __init__(self) -> None:
        from fmpy import calloc, free
        from fmpy.logging import addLoggerProxy

        self.messages: list[str] = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(self.callbacks))

    def _log(self, _env, _instance, _status, _category, message) -> None:
        self.messages.append(message.decode("utf-8", errors="replace"))


@pytest.fixture(scope="session")
def log_capture() -> LogCapture:
    return LOG_CAPTURE


LOG_CAPTURE = LogCapture()   # module level: alive until the interpreter exits


@pytest.fixture(scope="session")
def plant_dir(plant_fmu, tmp_path_factory) -> str:
    """The session's plant FMU extracted (simulate_fmu runs from it: a failed simulate_fmu of the
    archive leaves its own extraction behind)."""
    return extract(str(plant_fmu), unzipdir=str(tmp_path_factory.mktemp("plant_unzipped")))


def _plant(plant_fmu: Path, name: str = "plant", **parameters) -> SteppedFmu:
    """One instance of the plant in initialisation mode with ``parameters``."""
    return SteppedFmu(plant_fmu, name).setup().enter_initialisation(**parameters)


def _outputs(plant: SteppedFmu) -> np.ndarray:
    return np.array(plant.get(*OUTPUTS))


def _run(plant: SteppedFmu, t0: float, n: int, h: float = 1e-3) -> np.ndarray:
    """``n`` steps of ``h`` [s] from ``t0`` [s]; the :data:`OUTPUTS` after each."""
    rows = []
    for k in range(n):
        plant.step(t0 + k * h, h)
        rows.append(_outputs(plant))
    return np.array(rows)


def test_validate_and_model_description(plant_fmu):
    assert validate_fmu(str(plant_fmu)) == []
    md = read_model_description(str(plant_fmu))
    assert md.coSimulation.modelIdentifier == "MtuLegPlant"
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    ex = md.defaultExperiment
    assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (0.0, 4.0, 0.001)
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["actuator_force"].causality == "input"
    assert by_name["actuator_force"].unit == "N"
    assert all(by_name[n].causality == "output" for n in OUTPUTS)
    assert all(by_name[n].causality == "parameter" for n in PARAMETERS)
    assert all(v.description for v in md.modelVariables)
    assert all(v.unit for v in md.modelVariables if v.type == "Real")
    assert [u.variable.name for u in md.initialUnknowns] == list(OUTPUTS)
    root = ET.fromstring(zipfile.ZipFile(plant_fmu).read("modelDescription.xml"))
    assert all(u.get("dependencies") == "" for u in root.find("ModelStructure/Outputs"))
    # initial outputs depend on the parameters (the standing state), not on actuator_force
    names = [v.name for v in md.modelVariables]
    for unknown in root.find("ModelStructure/InitialUnknowns"):
        knowns = {names[int(i) - 1] for i in unknown.get("dependencies").split()}
        assert set(PARAMETERS) <= knowns and "actuator_force" not in knowns
    units = {u.get("name"): u.find("BaseUnit") for u in root.find("UnitDefinitions")}
    assert units["N"].attrib == {"kg": "1", "m": "1", "s": "-2"}
    assert units["m/s"].attrib == {"m": "1", "s": "-1"}
    # defaults are the library's
    defaults = HoppingParameters()
    assert float(by_name["body_weight"].start) == defaults.body_weight
    assert float(by_name["max_isometric_force"].start) == defaults.muscle.max_isometric_force
    assert float(by_name["duty_cycle"].start) == PulseTrain().duty_cycle
    assert by_name["contraction_model"].start == "linearised"


def test_build_is_reused_until_sources_change(plant_fmu, tmp_path):
    info = read_build_info(plant_fmu)
    assert is_up_to_date(plant_fmu, info["digest"])
    assert not is_up_to_date(plant_fmu, "0" * 64)
    stamp = plant_fmu.stat().st_mtime_ns
    assert build_plant_fmu(plant_fmu.parent) == plant_fmu
    assert plant_fmu.stat().st_mtime_ns == stamp          # not rebuilt
    assert "leg.py" in info["bundled"]["fmu_src"]
    names = zipfile.ZipFile(plant_fmu).namelist()
    assert "resources/fmu_src/leg.py" in names and "resources/requirements.txt" in names
    assert not any("__pycache__" in n for n in names)


def test_simulate_fmu_translates_the_library_model(plant_fmu):
    """A translation check (the project against itself): the FMU steps the library's equations,
    so it is within 0.5 % of the peak of the library's own solve_ivp reference and equal to the
    library's RK4 driver to rounding. The independent reference is the next test."""
    result = fmpy.simulate_fmu(str(plant_fmu), stop_time=4.0, step_size=1e-3,
                               output_interval=1e-3, output=list(OUTPUTS))
    params = HoppingParameters()
    reference = hopping.simulate_reference(params, 4.0)
    np.testing.assert_allclose(result["time"], reference.time, atol=1e-12)
    peak = reference.tendon_force.max()
    error = np.abs(result["tendon_force"] - reference.tendon_force).max()
    assert error < 0.005 * peak, f"max error {error:.3g} N of peak {peak:.1f} N"
    # the same fixed-step solution as the library's RK4 driver
    rk4 = hopping.simulate_rk4(params, 4.0)
    np.testing.assert_allclose(result["tendon_force"], rk4.tendon_force, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(result["activation"], rk4.activation, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(result["excitation"], rk4.excitation)


def test_simulate_fmu_matches_a_hand_written_solve_ivp_reference(plant_fmu):
    """The FMU's tendon force over the 4 s default run against solve_ivp (DOP853, rtol 1e-10)
    of the plant written out again in numpy from the published equations
    (tests/hand_written_model.py: no equation of fmu_src). The FMU's 1 ms RK4 with 10 sub-steps
    is within 4e-5 N of it (peak 1885 N); 1e-3 N leaves room for the integrators' error only."""
    result = fmpy.simulate_fmu(str(plant_fmu), stop_time=4.0, step_size=1e-3,
                               output_interval=1e-3, output=["tendon_force"])
    times, force = HandWrittenLeg().simulate(4.0)
    np.testing.assert_allclose(result["time"], times, atol=1e-12)
    assert force.max() > 1800.0                        # it hops
    np.testing.assert_allclose(result["tendon_force"], force, rtol=0, atol=1e-3)


@pytest.mark.parametrize("step", [2e-3, 5e-4])
def test_other_step_sizes(plant_fmu, step):
    result = fmpy.simulate_fmu(str(plant_fmu), stop_time=1.0, step_size=step,
                               output_interval=step, output=["tendon_force"])
    reference = hopping.simulate_reference(HoppingParameters(), 1.0, sample_step=step)
    assert result["time"].size == reference.time.size
    peak = reference.tendon_force.max()
    assert np.abs(result["tendon_force"] - reference.tendon_force).max() < 0.005 * peak


def test_state_round_trip_is_bit_identical(plant_fmu):
    plant = _plant(plant_fmu).exit_initialisation()
    plant.set(actuator_force=150.0)
    _run(plant, 0.0, 60)                      # into the first pulse
    state = plant.get_state()
    first = _run(plant, 0.06, 100)
    plant.set_state(state)
    again = _run(plant, 0.06, 100)
    np.testing.assert_array_equal(first, again)
    blob = plant.serialise_state(state)
    plant.free_state(state)
    _run(plant, 0.16, 10)                     # move away, then restore from bytes
    restored = plant.deserialise_state(blob)
    plant.set_state(restored)
    np.testing.assert_array_equal(first, _run(plant, 0.06, 100))
    # the bytes also restore another instance, including the hidden state and the inputs
    other = _plant(plant_fmu, "other").exit_initialisation()
    other.set_state(other.deserialise_state(blob))
    np.testing.assert_array_equal(first, _run(other, 0.06, 100))
    plant.free()
    other.free()


def test_reset_rebuilds_the_instance(plant_fmu):
    plant = _plant(plant_fmu, "reset", body_weight=650.0).exit_initialisation()
    first = _run(plant, 0.0, 120)
    plant.reset()                             # PythonFMU runs __init__ again: defaults
    plant.setup().enter_initialisation(body_weight=650.0).exit_initialisation()
    np.testing.assert_array_equal(first, _run(plant, 0.0, 120))
    plant.free()


def test_two_instances_identical_and_deterministic(plant_fmu):
    a = _plant(plant_fmu, "a").exit_initialisation()
    b = _plant(plant_fmu, "b").exit_initialisation()
    rows_a, rows_b = [], []
    for k in range(400):                      # interleaved: no shared mutable state
        rows_a.append(_run(a, k * 1e-3, 1)[0])
        rows_b.append(_run(b, k * 1e-3, 1)[0])
    np.testing.assert_array_equal(np.array(rows_a), np.array(rows_b))
    a.free()
    b.free()
    c = _plant(plant_fmu, "c").exit_initialisation()
    np.testing.assert_array_equal(np.array(rows_a), _run(c, 0.0, 400))
    c.free()


def test_external_excitation_replaces_the_pulse_train(plant_fmu):
    pulses = PulseTrain()
    internal = _plant(plant_fmu, "internal").exit_initialisation()
    external = _plant(plant_fmu, "external", use_external_excitation=True).exit_initialisation()
    peak_activation = 0.0
    for k in range(300):
        t = k * 1e-3
        external.set(excitation_input=pulses(t))
        got, want = _run(external, t, 1)[0], _run(internal, t, 1)[0]
        # the excitation output is the last input (the plant cannot know the next one); the
        # internal pulse train reports its value at the new time
        assert got[EXCITATION] == pulses(t)
        assert want[EXCITATION] == pulses(t + 1e-3)
        np.testing.assert_array_equal(np.delete(got, EXCITATION), np.delete(want, EXCITATION))
        peak_activation = max(peak_activation, got[OUTPUTS.index("activation")])
    assert peak_activation > 0.5
    internal.free()
    external.free()


def _expect_refusal(unzipdir: str, start_values: dict, needle: str) -> None:
    LOG_CAPTURE.messages.clear()
    # from the extracted folder: a failed simulate_fmu leaves its own extraction behind
    with pytest.raises(FMICallException) as failure:
        fmpy.simulate_fmu(unzipdir, stop_time=0.01, start_values=start_values,
                          debug_logging=True)
    # PythonFMU maps every Python exception to fmi2Fatal (it has no fmi2Error path)
    assert failure.value.function == "fmi2ExitInitializationMode"
    assert failure.value.status == fmi2Fatal
    lines = [m for m in LOG_CAPTURE.messages if "refused" in m]
    assert lines and needle in lines[0] and "allowed" in lines[0], LOG_CAPTURE.messages
    assert "Traceback" not in lines[0]


@pytest.mark.parametrize("start_values, needle", [
    ({"body_weight": -1.0}, "body_weight = -1.0 is out of range (allowed: (0, 100000] N)"),
    ({"body_weight": math.nan}, "body_weight = nan"),
    ({"duty_cycle": 1.5}, "duty_cycle = 1.5 is out of range (allowed: (0, 1))"),
    ({"contraction_model": "nope"}, "contraction_model = 'nope' is unknown"),
    ({"max_isometric_force": 0.0}, "max_isometric_force = 0.0"),
])
def test_bad_parameter_is_refused_and_the_process_goes_on(plant_dir, start_values, needle):
    _expect_refusal(plant_dir, start_values, needle)
    ok = fmpy.simulate_fmu(plant_dir, stop_time=0.01, output=["tendon_force"])
    assert ok["tendon_force"][0] == pytest.approx(HoppingParameters().body_weight)


def test_failed_instance_can_be_freed_and_bad_inputs_are_discarded(plant_fmu):
    # exception path + fmi2FreeInstance: PythonFMU releases its references twice without
    # the balance in fmi_support; this would crash (segfault seen under PYTHONMALLOC=debug).
    # The raw fmi2FreeInstance after the fatal is the case under test (SteppedFmu.free would
    # call nothing after a fatal, as the standard asks).
    for k in range(3):
        bad = _plant(plant_fmu, f"bad{k}", body_weight=-5.0)
        with pytest.raises(FMICallException):
            bad.exit_initialisation()
        bad.fmu.freeInstance()
    plant = _plant(plant_fmu).exit_initialisation()
    before = _outputs(plant)
    plant.set(actuator_force=math.inf)
    with pytest.raises(FMICallException) as failure:
        plant.step(0.0, 1e-3)
    assert failure.value.status == fmi2Discard
    np.testing.assert_array_equal(before, _outputs(plant))   # the refused step left no trace
    # the instance steps on after a refused step
    plant.set(actuator_force=0.0)
    assert _run(plant, 0.0, 5)[-1, 0] == pytest.approx(before[0], rel=1e-6)
    with pytest.raises(FMICallException) as failure:
        plant.set_state(plant.deserialise_state(b"not a state"))
    assert failure.value.status == fmi2Fatal
    assert _run(plant, 0.005, 5).shape == (5, len(OUTPUTS))      # still usable
    plant.free()


@pytest.mark.parametrize("model", CONTRACTION_MODELS)
def test_contraction_models(plant_fmu, model):
    """Every model of the library runs in the FMU exactly as in the library's RK4 driver;
    the undamped baseline is singular at zero activation, and its first step is refused."""
    if model == "regression":
        pytest.importorskip("fmu_src.regression")
    plant = _plant(plant_fmu, model, contraction_model=model).exit_initialisation()
    if model == "undamped":
        with pytest.raises(FMICallException) as failure:
            _run(plant, 0.0, 1)
        assert failure.value.status == fmi2Discard
        plant.free()
        return
    n = 120
    fmu_rows = _run(plant, 0.0, n)
    plant.free()
    reference = hopping.simulate_rk4(_library_parameters(model), n * 1e-3)
    np.testing.assert_allclose(fmu_rows[:, 0], reference.tendon_force[1:], rtol=1e-9, atol=1e-6)


def test_degroote_damping_reaches_the_degroote_model_and_damping_does_not(plant_fmu):
    """The degroote model's damping is its own parameter: setting it changes the FMU's result
    (to the library's with that damping); ``damping``, as documented, does not touch it."""
    n = 150

    def run(**parameters) -> np.ndarray:
        plant = _plant(plant_fmu, "degroote", contraction_model="degroote",
                       **parameters).exit_initialisation()
        rows = _run(plant, 0.0, n)
        plant.free()
        return rows

    default, changed, other = run(), run(degroote_damping=0.05), run(damping=0.5)
    assert np.max(np.abs(changed[:, 0] - default[:, 0])) > 10.0         # newtons (about 50)
    np.testing.assert_array_equal(other, default)
    from dataclasses import replace

    params = HoppingParameters(contraction_model="degroote")
    params = replace(params, contraction=replace(params.contraction, degroote_damping=0.05))
    reference = hopping.simulate_rk4(params, n * 1e-3)
    np.testing.assert_allclose(changed[:, 0], reference.tendon_force[1:], rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("model", ["linearised", "degroote", "ceinms"])
def test_tendon_strain_reaches_the_plant_and_starts_it_standing(plant_fmu, model):
    """``tendon_strain_at_one_norm_force`` (issue 17: a plant whose tendon is stiffer than the
    controller's, CEINMS's 3.2 % at F0 instead of 4.9 %): the FMU runs the library's plant with
    that tendon, from that plant's own standing equilibrium; ceinms keeps its own spline."""
    from dataclasses import replace

    from fmu_src import curves

    # the curve's meaning: l_T = (1 + strain) l_Ts at F0, whatever the strain
    assert float(curves.tendon_force_length_inverse(1.0, 0.032)) == pytest.approx(1.032, abs=1e-12)
    n = 150
    plant = _plant(plant_fmu, f"stiff-{model}", contraction_model=model,
                   tendon_strain_at_one_norm_force=0.032).exit_initialisation()
    rows = _run(plant, 0.0, n)
    plant.free()
    params = HoppingParameters(contraction_model=model)
    params = replace(params, contraction=replace(params.contraction,
                                                 tendon_strain_at_one_norm_force=0.032))
    reference = hopping.simulate_rk4(params, n * 1e-3)
    np.testing.assert_allclose(rows[:, 0], reference.tendon_force[1:], rtol=1e-9, atol=1e-6)
    # standing before the excitation onset (50 ms): the force stays where it starts
    assert np.ptp(rows[:40, 0]) < 1e-6 * rows[0, 0]
    default = _plant(plant_fmu, f"default-{model}", contraction_model=model).exit_initialisation()
    default_rows = _run(default, 0.0, n)
    default.free()
    difference = np.max(np.abs(rows[:, 0] - default_rows[:, 0]))
    if model == "ceinms":
        assert difference == 0.0
    else:
        assert difference > 1.0   # a stiffer tendon shows


def _library_parameters(model: str) -> HoppingParameters:
    if model != "regression":
        return HoppingParameters(contraction_model=model)
    from dataclasses import replace

    from fmu_src.regression import default_regression_coefficients

    defaults = HoppingParameters()
    contraction = replace(defaults.contraction,
                          regression_coefficients=tuple(default_regression_coefficients()))
    return HoppingParameters(contraction=contraction, contraction_model=model)


#: A fresh process that frees a fatal instance (the PythonFMU double release) with raw fmpy
#: calls on purpose: tests/fmu_stepping.py would call nothing after the fmi2Fatal.
RUNNER = textwrap.dedent("""
    import hashlib, sys
    from cosim.master import exit_guard
    exit_guard.install()
    import fmpy
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    md = fmpy.read_model_description(sys.argv[1])
    unzipdir = fmpy.extract(sys.argv[1], unzipdir=sys.argv[2])
    # a refused initialisation, then fmi2FreeInstance (the double release without the balance)
    bad = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier="MtuLegPlant",
                    instanceName="bad")
    bad.instantiate()
    bad.setupExperiment(startTime=0.0)
    bad.enterInitializationMode()
    bad.setReal([next(v.valueReference for v in md.modelVariables
                      if v.name == "duty_cycle")], [1.5])
    try:
        bad.exitInitializationMode()
        sys.exit("the bad parameter was accepted")
    except FMICallException:
        pass
    bad.freeInstance()
    result = fmpy.simulate_fmu(unzipdir, stop_time=0.5, step_size=1e-3, output_interval=1e-3)
    print("sha256", hashlib.sha256(result.tobytes()).hexdigest())
""")


def test_subprocess_runs_exit_cleanly_and_are_deterministic(plant_fmu, tmp_path):
    digests = set()
    for k in range(5):
        out = tmp_path / f"run{k}.txt"
        with out.open("w") as stdout:   # stdout to a file: the case that aborted without guard
            # PYTHONMALLOC=debug: a use of freed Python memory crashes instead of passing
            rc = subprocess.run([sys.executable, "-c", RUNNER, str(plant_fmu),
                                 str(tmp_path / f"unzipped{k}")], stdout=stdout,
                                stderr=subprocess.STDOUT, cwd=ROOT, timeout=120,
                                env={**os.environ, "PYTHONMALLOC": "debug"}).returncode
        text = out.read_text()
        assert rc == 0, text
        digests.add(next(line for line in text.splitlines() if line.startswith("sha256")))
    assert len(digests) == 1
    assert hashlib.sha256(b"").hexdigest() not in digests
