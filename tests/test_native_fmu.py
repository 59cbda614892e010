"""The native (Python-free) FMUs MtuLegPlantNative.fmu and TendonForceNmpcNative.fmu.

Built once per run (tests/conftest.py: ``cosim.export.native.build_native_fmus``; finished FMUs
are cached by input digest outside the repository, so a rebuild only happens when a source
changed), with the run's pythonfmu twins for the comparisons and the mixed pairs. Instances are
stepped by hand with :class:`tests.fmu_stepping.SteppedFmu`.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from controller.fmu.parameters import FMU_DEFAULT_CONFIGURATION
from cosim.export.native import CONTROLLER_ID, PLANT_ID, build_native_fmus, nmpc_fmu, plant
from cosim.master.cosimulation import CoSimulation
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.fmi.slave import read_build_info
from fmu_src.leg import HoppingParameters
from tests.fmu_stepping import SteppedFmu

# deterministic comparisons on a loaded machine, and the configuration of the native NMPC these
# tests run (the native build of configuration default, ``native_default_nmpc_fmu``; the default
# build is robust, tests/test_native_robust.py)
NO_DEADLINE = {"solve_deadline": 0.0, "configuration": "default"}


def _native(fmu: Path, name: str = "native", **options) -> SteppedFmu:
    """One instance as these tests have always made it: ``loggingOn`` off (errors are logged
    anyway), start values set before initialisation mode (:func:`_start`)."""
    return SteppedFmu(fmu, name, logging_on=False, **options)


def _start(instance: SteppedFmu, **values) -> SteppedFmu:
    """setupExperiment, ``values`` in the instantiated state, then initialisation."""
    return instance.start(values_before_initialisation=True, **values)


def _model_variables(fmu: Path) -> dict[str, dict]:
    with zipfile.ZipFile(fmu) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
    out = {}
    for element in root.find("ModelVariables"):
        kind = next(child for child in element)
        out[element.get("name")] = {**element.attrib, "type": kind.tag, **kind.attrib}
    return out


# ---------------------------------------------------------------------------------------------
# Model description, binary, build
# ---------------------------------------------------------------------------------------------

def test_fmpy_validate_finds_no_problems(native_plant_fmu, native_nmpc_fmu):
    assert validate_fmu(str(native_plant_fmu)) == []
    assert validate_fmu(str(native_nmpc_fmu)) == []


@pytest.mark.parametrize("which", ["plant", "nmpc"])
def test_variables_are_the_pythonfmu_twins(which, native_plant_fmu, native_nmpc_fmu, plant_fmu,
                                           controller_fmu):
    native_fmu, twin = ((native_plant_fmu, plant_fmu) if which == "plant"
                        else (native_nmpc_fmu, controller_fmu))
    mine, theirs = _model_variables(native_fmu), _model_variables(twin)
    assert list(mine) == list(theirs)
    for name, attributes in theirs.items():
        expected = dict(attributes)
        got = dict(mine[name])
        # the model choice lists what this native FMU supports; a reference model's parameter
        # says that it is unused here
        if name == "contraction_model" or name in plant.UNUSED_PARAMETERS:
            assert got.pop("description").startswith(expected.pop("description"))
        if name in plant.FIXED_PARAMETERS:   # compiled in: its start value is its only value
            assert got.pop("description").startswith(expected.pop("description"))
            assert got.pop("min") == got.pop("max") == expected["start"]
            expected.pop("min"), expected.pop("max")
        if which == "nmpc" and name in nmpc_fmu.NATIVE_NOTES:   # what the native build does
            assert got.pop("description") == (f"{expected.pop('description')}; "
                                              f"{nmpc_fmu.NATIVE_NOTES[name]}")
        if name == "configuration":   # the native NMPC runs the one it is built for
            assert got.pop("start") == nmpc_fmu.NATIVE_CONFIGURATION
            assert expected.pop("start") == FMU_DEFAULT_CONFIGURATION
        assert got == expected, name


def test_sources_and_binary(native_plant_fmu, native_nmpc_fmu):
    for fmu, identifier in ((native_plant_fmu, PLANT_ID), (native_nmpc_fmu, CONTROLLER_ID)):
        with zipfile.ZipFile(fmu) as archive:
            names = archive.namelist()
        assert f"binaries/linux64/{identifier}.so" in names
        assert {"sources/fmi2_cs.c", "sources/model.h", "sources/config.h",
                "sources/buildDescription.xml"} <= set(names)
        assert not any(n.startswith("sources/fmi2Function") for n in names)   # headers: the tool's


def test_ldd_shows_no_libpython(native_plant_fmu, native_nmpc_fmu):
    for fmu in (native_plant_fmu, native_nmpc_fmu):
        md = read_model_description(str(fmu))
        library = (Path(extract(str(fmu))) / "binaries" / "linux64"
                   / f"{md.coSimulation.modelIdentifier}.so")
        out = subprocess.run(["ldd", str(library)], capture_output=True, text=True, check=True)
        assert "python" not in out.stdout.lower(), out.stdout
        assert "casadi" not in out.stdout.lower(), out.stdout


def test_runs_in_a_c_host_without_python(native_plant_fmu, native_nmpc_fmu):
    """benchmarks/c/c_host_loop.c: dlopen both binaries from a plain C program and close the loop."""
    from benchmarks.c_host import c_host_loop

    result = c_host_loop(native_plant_fmu, native_nmpc_fmu, 0.3)
    loop = _closed_loop(native_plant_fmu, native_nmpc_fmu, 0.3, "robust")
    assert result["steps"] == 300
    assert abs(result["peak_tendon_force_N"] / loop["tendon_force"].max() - 1) < 0.005


@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_sources_rebuild_with_fmpys_cmake_project(native_plant_fmu, tmp_path):
    """sources/ is complete: fmpy's own build (CMake, its FMI headers) makes a working binary."""
    from fmpy.build import build_platform_binary

    unzipdir = Path(extract(str(native_plant_fmu), unzipdir=str(tmp_path / "fmu")))
    library = unzipdir / "binaries" / "linux64" / f"{PLANT_ID}.so"
    library.unlink()
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipdir, tmp_path / "cmake")
    assert library.is_file()
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as archive:
        for path in sorted(unzipdir.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(unzipdir).as_posix())
    original = _run_plant(native_plant_fmu, 0.5)["tendon_force"]
    again = _run_plant(rebuilt, 0.5)["tendon_force"]
    assert _relative(again, original) < 1e-12


def test_nmpc_carries_its_condensed_solver_sources(native_nmpc_fmu):
    """The default (robust, qp_solver condensed) native NMPC is self-contained: the dense QP
    solver, the NMPC core, the mechanisms and their composition (controller/clib/csrc), the
    native NMPC and, per NLP, the generated condensing, the driver compiled under the NLP's
    prefix and its descriptor travel in sources/; every .c there is in buildDescription.xml, and
    nothing else is in sources/."""
    from controller import clib

    with zipfile.ZipFile(native_nmpc_fmu) as archive:
        names = set(archive.namelist())
        build = archive.read("sources/buildDescription.xml").decode()
    sources = {n[len("sources/"):] for n in names if n.startswith("sources/") and not n.endswith("/")}
    hand_written = {"nmpc_rti_condensed.h", "dense_qp.c", "dense_qp.h", "nmpc_core.c",
                    "nmpc_core.h", *nmpc_fmu.NATIVE_C_FILES,
                    *(path.name for path in clib.source_files())}
    per_nlp = {f"{prefix}_{part}" for prefix in (nmpc_fmu.START_PREFIX, nmpc_fmu.LAG_PREFIX)
               for part in ("casadi.c", "casadi.h", "rti_constants.h", "rti.c", "nlp.c")}
    generated = {*per_nlp, "native_functions.c", "native_functions.h", "native_nlps.h",
                 "native_robust.c", "native_robust.h", "config.h", "buildDescription.xml"}
    adapter = {*nmpc_fmu.ADAPTER_FILES, nmpc_fmu.MODEL_C}
    assert hand_written | generated | adapter == sources
    for name in sources:
        if name.endswith(".c"):
            assert f'name="{name}"' in build, name


@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_nmpc_sources_rebuild_with_fmpys_cmake_project(native_plant_fmu, native_nmpc_fmu, tmp_path):
    """The NMPC's sources/ (generated condensing, driver, dense QP solver) rebuild with fmpy's
    CMake project into a binary that gives the same closed loop."""
    from fmpy.build import build_platform_binary

    unzipdir = Path(extract(str(native_nmpc_fmu), unzipdir=str(tmp_path / "fmu")))
    library = unzipdir / "binaries" / "linux64" / f"{CONTROLLER_ID}.so"
    library.unlink()
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipdir, tmp_path / "cmake")
    assert library.is_file()
    out = subprocess.run(["ldd", str(library)], capture_output=True, text=True, check=True)
    assert "python" not in out.stdout.lower() and "casadi" not in out.stdout.lower()
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as archive:
        for path in sorted(unzipdir.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(unzipdir).as_posix())
    original = _closed_loop(native_plant_fmu, native_nmpc_fmu, 0.3, "robust")["tendon_force"]
    again = _closed_loop(native_plant_fmu, rebuilt, 0.3, "robust")["tendon_force"]
    assert np.max(np.abs(again - original)) < 1e-6


def test_build_is_reused_when_up_to_date(native_plant_fmu):
    before = read_build_info(native_plant_fmu)["digest"]
    mtime = native_plant_fmu.stat().st_mtime_ns
    again = build_native_fmus(native_plant_fmu.parent)
    assert native_plant_fmu in again
    assert native_plant_fmu.stat().st_mtime_ns == mtime
    assert read_build_info(native_plant_fmu)["digest"] == before


# ---------------------------------------------------------------------------------------------
# Plant numerics
# ---------------------------------------------------------------------------------------------

def _run_plant(fmu: Path, duration: float, **parameters) -> dict[str, np.ndarray]:
    with CoSimulation.from_fmus(fmu, None, parameters=parameters) as sim:
        return sim.run(duration).columns


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_native_plant_matches_the_library_over_4_s(native_plant_fmu):
    native = _run_plant(native_plant_fmu, 4.0)
    reference = hopping.simulate_rk4(HoppingParameters(), 4.0)
    assert _relative(native["tendon_force"], reference.tendon_force) < 1e-6
    assert np.array_equal(native["excitation"], reference.excitation)
    assert _relative(native["mtu_length"], reference.mtu_length) < 1e-9


def test_native_plant_matches_the_pythonfmu_plant_over_4_s(native_plant_fmu, plant_fmu):
    native = _run_plant(native_plant_fmu, 4.0)
    twin = _run_plant(plant_fmu, 4.0)
    for name in ("tendon_force", "mtu_length", "mtu_velocity", "activation", "fiber_length"):
        assert _relative(native[name], twin[name]) < 1e-6, name
    assert np.array_equal(native["excitation"], twin["excitation"])


def test_runtime_parameters_need_no_rebuild(native_plant_fmu):
    changes = {"body_weight": 820.0, "damping": 0.15, "max_isometric_force": 5200.0,
               "pennation_angle": 0.3, "activation_time_constant": 0.02, "hop_frequency": 2.0,
               "duty_cycle": 0.15, "excitation_amplitude": 0.8}
    native = _run_plant(native_plant_fmu, 1.5, **changes)
    d = HoppingParameters()
    params = HoppingParameters(
        muscle=d.muscle.with_(max_isometric_force=5200.0, pennation_angle=0.3),
        contraction=d.contraction.__class__(damping=0.15),
        activation=d.activation.__class__(activation_time_constant=0.02),
        body_weight=820.0)
    pulses = PulseTrain(frequency=2.0, duty_cycle=0.15, amplitude=0.8)
    reference = hopping.simulate_rk4(params, 1.5, excitation=pulses)
    assert _relative(native["tendon_force"], reference.tendon_force) < 1e-6


def test_regression_model_matches_the_pythonfmu_plant(native_plant_fmu, plant_fmu):
    if "regression" not in plant.supported_models():
        pytest.skip("no default regression coefficients in this library")
    native = _run_plant(native_plant_fmu, 1.0, contraction_model="regression")
    twin = _run_plant(plant_fmu, 1.0, contraction_model="regression")
    assert _relative(native["tendon_force"], twin["tendon_force"]) < 1e-6


def test_external_excitation_and_variable_steps(native_plant_fmu):
    p = _start(_native(native_plant_fmu), use_external_excitation=True)
    x0 = p.get("tendon_force")[0]
    t = 0.0
    for h in (1e-3, 2.5e-4, 2e-3):
        p.set(excitation_input=0.7)
        p.step(t, h)
        t += h
    assert p.get("excitation") == [0.7]
    assert p.get("activation")[0] > 0.0 and p.get("tendon_force")[0] != x0
    p.set(excitation_input=1.5)
    with pytest.raises(FMICallException):
        p.step(t, 1e-3)
    assert any("excitation_input = 1.5" in m and "allowed: [0, 1]" in m for m in p.errors())
    p.free()


def test_fmu_state_round_trip(native_plant_fmu):
    p = _start(_native(native_plant_fmu))
    for k in range(100):
        p.step(k * 1e-3, 1e-3)
    state = p.get_state()
    blob = p.serialise_state(state)
    first = []
    for k in range(100, 200):
        p.step(k * 1e-3, 1e-3)
        first.append(p.get("tendon_force")[0])
    p.set_state(p.deserialise_state(blob))
    second = []
    for k in range(100, 200):
        p.step(k * 1e-3, 1e-3)
        second.append(p.get("tendon_force")[0])
    assert first == second
    p.free_state(state)
    p.free()


# ---------------------------------------------------------------------------------------------
# Errors: bad parameters, call sequence
# ---------------------------------------------------------------------------------------------

def test_bad_parameter_is_refused_with_a_log_line(native_plant_fmu, native_default_nmpc_fmu):
    p = _native(native_plant_fmu)
    with pytest.raises(FMICallException, match="fmi2SetReal"):
        p.set(body_weight=-1.0)
    assert any("body_weight = -1" in m and "allowed: (0, 100000] N" in m for m in p.errors())
    with pytest.raises(FMICallException, match="fmi2SetString"):
        p.set(contraction_model="ceinms")
    assert any("contraction_model = 'ceinms'" in m and "linearised" in m for m in p.errors())
    p.free()

    c = _native(native_default_nmpc_fmu)
    with pytest.raises(FMICallException, match="fmi2SetReal"):
        c.set(body_weight=-1.0)    # inner-model parameters are range-checked as in the library
    assert any("body_weight = -1" in m and "allowed: (0, 100000] N" in m for m in c.errors())
    c.setup()
    c.set(horizon_steps=10)        # in range, but not the horizon the solver was generated for
    c.enter_initialisation()
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
        c.exit_initialisation()
    assert any("horizon_steps = 10" in m and "allowed: 15" in m for m in c.errors())
    c.free()


def test_native_condensed_nmpc_refuses_weights_without_a_strictly_convex_qp(native_default_nmpc_fmu):
    """The condensed QP solver needs a positive-definite Hessian: weight_u = weight_du = 0 (each
    within its declared range [0, 1e9]) leaves the input block singular and is refused at
    fmi2ExitInitializationMode with the variables, their values and what is allowed
    (controller.nlp.condensing.convexity_problem, as the pythonfmu controller does);
    slack_weight_quadratic = 0 is outside its declared range (0, 1e9] and refused when set."""
    c = _native(native_default_nmpc_fmu)
    c.setup()
    with pytest.raises(FMICallException, match="fmi2SetReal"):
        c.set(slack_weight_quadratic=0.0)
    assert any("slack_weight_quadratic = 0 is out of range (allowed: (0, 1000000000])" in m
               for m in c.errors()), c.errors()
    c.set(weight_u=0.0, weight_du=0.0)
    c.enter_initialisation()
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
        c.exit_initialisation()
    assert any("weight_u = 0 and weight_du = 0" in m
               and "allowed with this native NMPC's condensed QP solver" in m
               for m in c.errors()), c.errors()
    c.free()


def test_out_of_sequence_calls_are_refused(native_plant_fmu):
    p = _native(native_plant_fmu)
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        p.step(0.0, 1e-3)
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
        p.exit_initialisation()
    with pytest.raises(FMICallException, match="fmi2GetReal"):
        p.get("tendon_force")            # outputs exist from initialisation on
    assert p.fmu.getReal([p.vr["body_weight"]]) == [700.0]   # parameters may be read
    p.start()
    with pytest.raises(FMICallException, match="fmi2SetupExperiment"):
        p.setup()
    with pytest.raises(FMICallException, match="fmi2SetReal"):
        p.set(body_weight=710.0)         # fixed after initialisation
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        p.step(0.5, 1e-3)        # not contiguous
    with pytest.raises(FMICallException, match="fmi2SetReal"):
        p.set(tendon_force=1.0)          # an output
    assert any("must not be called in state 'instantiated'" in m for m in p.errors())
    assert any("steps must be contiguous" in m for m in p.errors())
    p.step(0.0, 1e-3)            # still usable after refused calls
    p.terminate()
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        p.step(1e-3, 1e-3)
    p.reset()
    p.start()
    p.step(0.0, 1e-3)
    p.free()


# ---------------------------------------------------------------------------------------------
# NMPC
# ---------------------------------------------------------------------------------------------

def test_native_nmpc_matches_the_python_controller(native_plant_fmu, native_default_nmpc_fmu):
    """Same solver, same warm start and fallback logic: the all-native loop reproduces the
    library's closed loop (controller.nmpc.simulate_closed_loop) to solver rounding."""
    from controller.nmpc import NmpcController, simulate_closed_loop

    loop = _closed_loop(native_plant_fmu, native_default_nmpc_fmu, 1.0)
    reference = simulate_closed_loop(NmpcController(configuration="default",
                                                    deadline=None, warm_up=False), 1.0)
    assert np.max(np.abs(loop["actuator_force"][:-1] - reference.actuator_force[:-1])) < 1e-5
    assert np.max(np.abs(loop["tendon_force"] - reference.tendon_force)) < 1e-5


def test_native_nmpc_takes_inner_model_parameters_at_run_time(native_plant_fmu, native_default_nmpc_fmu):
    """The inner model's constants are NLP parameters of the one generated solver: a body weight
    or F0 other than the build's defaults is accepted and the all-native loop reproduces the
    library's closed loop for them (the solver was generated for none of these values)."""
    from controller.nlp.formulation import RuntimeParameters
    from controller.nmpc import NmpcController, simulate_closed_loop

    d = HoppingParameters()
    cases = ({"body_weight": 800.0},
             {"max_isometric_force": 5200.0, "tendon_slack_length": 0.31, "damping": 0.15})
    for values in cases:
        with CoSimulation.from_fmus(native_plant_fmu, native_default_nmpc_fmu,
                                    parameters={**values, **NO_DEADLINE}) as sim:
            loop = sim.run(0.5).columns
        muscle = d.muscle.with_(**{k: v for k, v in values.items()
                                   if k in ("max_isometric_force", "tendon_slack_length")})
        contraction = replace(d.contraction, damping=values.get("damping", d.contraction.damping))
        model = HoppingParameters(muscle=muscle, contraction=contraction,
                                  body_weight=values.get("body_weight", d.body_weight))
        controller = NmpcController(configuration="default",
                                    runtime=RuntimeParameters(model=model), deadline=None,
                                    warm_up=False)
        reference = simulate_closed_loop(controller, 0.5)
        controller.close()
        assert reference.actuator_force.max() > 100.0, values   # the actuator works
        assert np.max(np.abs(loop["actuator_force"][:-1] - reference.actuator_force[:-1])) < 1e-5
        assert np.max(np.abs(loop["tendon_force"] - reference.tendon_force)) < 1e-5


MEASUREMENTS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_native_nmpc_predicts_over_the_input_delay_as_the_library(native_plant_fmu, native_default_nmpc_fmu,
                                                                  delay):
    """input_delay_steps is a run-time value of the native NMPC: fed the measurements of a
    Jacobi run, it gives the commands of the default configuration's NmpcController with
    input_delay_steps=delay (same cold
    start, no warm-up), and the delay changes them (the prediction is not skipped)."""
    from controller.nmpc import NmpcController

    values = {**NO_DEADLINE, "input_delay_steps": delay}
    with CoSimulation.from_fmus(native_plant_fmu, native_default_nmpc_fmu, parameters=values,
                                order="jacobi") as sim:
        loop = sim.run(1.0).columns
    measurements = np.column_stack([loop[n] for n in MEASUREMENTS])[:-1]
    commands = {}
    for d in sorted({0, delay}):
        c = _start(_native(native_default_nmpc_fmu), **{**NO_DEADLINE, "input_delay_steps": d})
        forces = []
        for k, m in enumerate(measurements):
            c.set(**dict(zip(MEASUREMENTS, m, strict=True)))
            c.step(k * 1e-3, 1e-3)
            forces.append(c.get("actuator_force")[0])
        assert c.errors() == []
        c.free()
        commands[d] = np.array(forces)
    library = NmpcController(configuration="default", deadline=None, warm_up=False, input_delay_steps=delay)
    expected = np.array([library.step(m).actuator_force for m in measurements])
    library.close()
    assert expected.max() > 100.0
    assert np.max(np.abs(commands[delay] - expected)) < 1e-6
    if delay:
        assert np.max(np.abs(commands[delay] - commands[0])) > 1.0


@pytest.mark.parametrize("delay", [0, 1])
def test_native_nmpc_jacobi_run_equals_the_pythonfmu_nmpcs(native_plant_fmu, native_default_nmpc_fmu,
                                                           plant_fmu, controller_fmu, delay):
    """Under a Jacobi master (our --order jacobi), native and pythonfmu pair give the same
    closed loop for delay 0 and 1: the peaks and the series within 1e-6 N once the first
    iterate is forgotten (the pythonfmu NMPC starts warm from a converged standing solve, the
    native one cold: up to 5e-5 N apart in the first 0.5 s, 4e-6 N at the first hop's peak,
    whatever the delay).
    With input_delay_steps = 1 both reach the Jacobi figures of docs/other-tools.md."""
    values = {**NO_DEADLINE, "input_delay_steps": delay}
    runs = {}
    for name, (plant_path, controller_path) in {"native": (native_plant_fmu, native_default_nmpc_fmu),
                                                "pythonfmu": (plant_fmu, controller_fmu)}.items():
        with CoSimulation.from_fmus(plant_path, controller_path, parameters=values,
                                    order="jacobi") as sim:
            runs[name] = sim.run(2.0).columns
    native, twin = runs["native"], runs["pythonfmu"]
    for name in ("tendon_force", "actuator_force"):
        assert abs(native[name].max() - twin[name].max()) < 1e-6, name
        late = native["time"] >= 1.0
        assert np.max(np.abs(native[name][late] - twin[name][late])) < 1e-6, name
        assert np.max(np.abs(native[name] - twin[name])) < 1e-4, name
    # every hop's peak after the first (the first hop still sees the first iterate: 4e-6 N)
    assert np.max(np.abs(_peaks(native)[1:] - _peaks(twin)[1:])) < 1e-6
    if delay == 1:
        assert round(native["tendon_force"].max(), 1) == 1500.0
        assert round(native["actuator_force"].max(), 1) == 580.2


def test_native_plant_refuses_a_tendon_it_does_not_have(native_plant_fmu):
    """The tendon curve is compiled in: the library's strain at F0 is accepted, another value
    is refused when it is set, by name and range (the pythonfmu plant takes it)."""
    c = _native(native_plant_fmu)
    c.setup()
    c.set(tendon_strain_at_one_norm_force=0.049)
    with pytest.raises(FMICallException, match="fmi2SetReal"):
        c.set(tendon_strain_at_one_norm_force=0.032)
    assert any("tendon_strain_at_one_norm_force = 0.032" in m and "[0.0490000" in m
               for m in c.errors()), c.errors()
    c.free()


def test_native_nmpc_refuses_an_input_delay_it_does_not_implement(native_default_nmpc_fmu):
    """A value outside the declared range is refused when it is set, by name and range."""
    c = _native(native_default_nmpc_fmu)
    c.setup()
    with pytest.raises(FMICallException, match="fmi2SetInteger"):
        c.set(input_delay_steps=11)
    assert any("input_delay_steps = 11" in m and "[0, 10]" in m for m in c.errors()), c.errors()
    c.free()


def test_closed_loop_native_vs_pythonfmu_for_another_body_weight(native_plant_fmu, native_default_nmpc_fmu,
                                                                 plant_fmu, controller_fmu):
    """body_weight = 800 N on plant and controller (the native NMPC was generated for 700 N):
    the native pair and the pythonfmu pair give the same closed loop."""
    values = {"body_weight": 800.0, **NO_DEADLINE}
    with CoSimulation.from_fmus(native_plant_fmu, native_default_nmpc_fmu, parameters=values) as sim:
        native = sim.run(0.5).columns
    with CoSimulation.from_fmus(plant_fmu, controller_fmu, parameters=values) as sim:
        twin = sim.run(0.5).columns
    default = _closed_loop(native_plant_fmu, native_default_nmpc_fmu, 0.5)
    assert np.max(np.abs(native["actuator_force"] - default["actuator_force"])) > 10.0
    assert abs(native["tendon_force"].max() / twin["tendon_force"].max() - 1) < 0.005
    assert np.max(np.abs(native["actuator_force"] - twin["actuator_force"])) < 1e-3


def test_nmpc_output_is_safe_for_bad_inputs(native_default_nmpc_fmu):
    c = _start(_native(native_default_nmpc_fmu), **NO_DEADLINE)
    good = {"tendon_force": 1400.0, "mtu_length": 0.376, "mtu_velocity": 0.3, "activation": 0.6,
            "excitation": 1.0}
    c.set(**good)
    c.step(0.0, 1e-3)
    assert c.get("solver_status") == [0.0]
    plan_force = c.get("actuator_force")[0]
    for k, bad in enumerate((float("nan"), float("inf"), -float("inf")), start=1):
        c.set(**{**good, "mtu_velocity": bad})
        c.step(k * 1e-3, 1e-3)
        force, status, invalid = c.get("actuator_force", "solver_status", "invalid_inputs")
        assert np.isfinite(force) and 0.0 <= force <= 1000.0
        assert status == 3.0 and invalid == k
    c.set(**{**good, "tendon_force": -5.0})   # below the model's domain: clipped, still solves
    c.step(4e-3, 1e-3)
    assert np.isfinite(c.get("actuator_force")[0])
    with pytest.raises(FMICallException):   # the NMPC plans on its own sample grid
        c.step(5e-3, 2e-3)
    assert any("sample_time" in m for m in c.errors())
    assert np.isfinite(plan_force)
    c.free()


def test_nmpc_fmu_state_includes_the_warm_start(native_default_nmpc_fmu):
    c = _start(_native(native_default_nmpc_fmu), **NO_DEADLINE)
    rng = np.random.default_rng(3)

    def inputs(k: int) -> dict[str, float]:
        return {"tendon_force": 1300.0 + 300.0 * np.sin(0.05 * k), "mtu_length": 0.376,
                "mtu_velocity": 0.2 * np.cos(0.05 * k), "activation": 0.5, "excitation": 1.0}

    def run(start: int, count: int) -> list[float]:
        out = []
        for k in range(start, start + count):
            c.set(**inputs(k))
            c.step(k * 1e-3, 1e-3)
            out += c.get("actuator_force", "predicted_peak_tendon_force", "solver_status")
        return out

    run(0, int(rng.integers(20, 40)))
    k0 = int(round(c.fmu.getRealStatus(2) / 1e-3))   # fmi2LastSuccessfulTime
    state = c.get_state()
    first = run(k0, 30)
    c.set_state(state)
    assert run(k0, 30) == first
    c.free_state(state)
    c.free()


def test_nmpc_instances_step_in_parallel_threads(native_default_nmpc_fmu):
    """Several instances of one loaded library, stepped from threads at once (ctypes releases
    the GIL), give the results of a serial run."""
    unzipdir = extract(str(native_default_nmpc_fmu))

    def run(instance: SteppedFmu) -> list[float]:
        out = []
        for k in range(150):
            instance.set(tendon_force=1300.0 + 300.0 * np.sin(0.05 * k), mtu_length=0.376,
                         mtu_velocity=0.2 * np.cos(0.05 * k), activation=0.5, excitation=1.0)
            instance.step(k * 1e-3, 1e-3)
            out += instance.get("actuator_force", "solver_status")
        return out

    instances = [_start(_native(native_default_nmpc_fmu, f"nmpc{i}", unzipdir=unzipdir), **NO_DEADLINE)
                 for i in range(5)]
    serial = run(instances[0])
    with ThreadPoolExecutor(max_workers=4) as pool:
        parallel = list(pool.map(run, instances[1:]))
    assert all(result == serial for result in parallel)
    for instance in instances:
        instance.fmu.fmi2FreeInstance(instance.fmu.component)   # the library stays loaded
    instances[0].fmu.freeLibrary()


def _closed_loop(plant_fmu: Path, controller_fmu: Path, duration: float,
                 configuration: str = "default") -> dict[str, np.ndarray]:
    """The pair through our master, the deadline off, the controller's ``configuration`` (the
    native default build: robust)."""
    parameters = {**NO_DEADLINE, "configuration": configuration}
    with CoSimulation.from_fmus(plant_fmu, controller_fmu, parameters=parameters) as sim:
        return sim.run(duration).columns


def _peaks(columns: dict[str, np.ndarray]) -> np.ndarray:
    return hopping.hop_peaks(columns["tendon_force"], columns["excitation"])


def test_closed_loop_native_vs_pythonfmu_short(native_plant_fmu, native_default_nmpc_fmu, plant_fmu,
                                               controller_fmu):
    native = _closed_loop(native_plant_fmu, native_default_nmpc_fmu, 0.5)
    twin = _closed_loop(plant_fmu, controller_fmu, 0.5)
    assert abs(native["tendon_force"].max() / twin["tendon_force"].max() - 1) < 0.005
    assert np.max(np.abs(native["actuator_force"] - twin["actuator_force"])) < 1e-3


@pytest.mark.slow
def test_closed_loop_native_vs_pythonfmu_peaks_over_4_s(native_plant_fmu, native_default_nmpc_fmu, plant_fmu,
                                                        controller_fmu):
    native = _peaks(_closed_loop(native_plant_fmu, native_default_nmpc_fmu, 4.0))
    twin = _peaks(_closed_loop(plant_fmu, controller_fmu, 4.0))
    assert len(native) == len(twin) >= 9
    assert np.max(np.abs(native / twin - 1)) < 0.005


@pytest.mark.parametrize("pair", ["native plant + pythonfmu NMPC", "pythonfmu plant + native NMPC"])
def test_mixed_pairs(pair, native_plant_fmu, native_default_nmpc_fmu, plant_fmu, controller_fmu):
    plant_path, controller_path = ((native_plant_fmu, controller_fmu) if pair.startswith("native")
                                   else (plant_fmu, native_default_nmpc_fmu))
    mixed = _closed_loop(plant_path, controller_path, 0.5)
    native = _closed_loop(native_plant_fmu, native_default_nmpc_fmu, 0.5)
    assert np.all(np.isfinite(mixed["actuator_force"]))
    assert abs(mixed["tendon_force"].max() / native["tendon_force"].max() - 1) < 0.005


# ---------------------------------------------------------------------------------------------
# Memory: instantiate / step / free cycles
# ---------------------------------------------------------------------------------------------

def _rss_kib() -> int:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def cycle_rss(fmu: Path, cycles: int, steps: int = 10) -> tuple[int, int]:
    """RSS [KiB] after 20 warm-up cycles and after ``cycles`` more instantiate / initialise /
    step / terminate / free cycles of one loaded library."""
    instance = _native(fmu, instantiate=False)

    def cycle() -> None:
        _start(instance.instantiate(), **({"solve_deadline": 0.0} if "solve_deadline"
                                          in instance.vr else {}))
        for k in range(steps):
            instance.step(k * 1e-3, 1e-3)
        instance.terminate()
        instance.fmu.fmi2FreeInstance(instance.fmu.component)   # the library stays loaded

    for _ in range(20):
        cycle()
    before = _rss_kib()
    for _ in range(cycles):
        cycle()
    after = _rss_kib()
    instance.fmu.freeLibrary()
    return before, after


@pytest.mark.parametrize("which", [PLANT_ID, CONTROLLER_ID])
def test_instantiate_step_free_cycles_do_not_grow(which, native_fmus, native_default_nmpc_fmu):
    before, after = cycle_rss(native_fmus[which], 200)
    assert after - before < 1024, f"RSS {before} -> {after} KiB"


@pytest.mark.slow
@pytest.mark.parametrize("which", [PLANT_ID, CONTROLLER_ID])
def test_1000_instantiate_step_free_cycles_do_not_grow(which, native_fmus, native_default_nmpc_fmu):
    before, after = cycle_rss(native_fmus[which], 1000)
    print(f"{which}: RSS before {before} KiB, after 1000 cycles {after} KiB")
    assert after - before < 1024, f"RSS {before} -> {after} KiB"


# ---------------------------------------------------------------------------------------------
# The actuator (issue 16) and the controller configuration (issues 16, 17) in the native FMUs
# ---------------------------------------------------------------------------------------------

#: A command that changes every step, so that a delay of n steps shows sample by sample [N].
COMMANDS = 300.0 + 250.0 * np.sin(np.arange(400) * 0.07) + 40.0 * np.cos(np.arange(400) * 1.3)


def _commanded_plant(fmu: Path, step: float = 1e-3, **values) -> np.ndarray:
    """[tendon_force, applied_actuator_force] per step of ``fmu`` driven by :data:`COMMANDS`."""
    p = _start(_native(fmu), **values)
    rows = []
    for k, command in enumerate(COMMANDS):
        p.set(actuator_force=command)
        p.step(k * step, step)
        rows.append(p.get("tendon_force", "applied_actuator_force"))
    assert p.errors() == []
    p.free()
    return np.array(rows)


@pytest.mark.parametrize(("tau", "delay"), [(0.0, 0.003), (0.02, 0.0), (0.02, 0.003)])
def test_native_plant_applies_the_lag_and_delay_of_the_pythonfmu_plant(native_plant_fmu, plant_fmu,
                                                                       tau, delay):
    values = {"actuator_time_constant": tau, "actuator_delay": delay}
    native = _commanded_plant(native_plant_fmu, **values)
    twin = _commanded_plant(plant_fmu, **values)
    assert _relative(native[:, 0], twin[:, 0]) < 1e-9
    assert np.max(np.abs(native[:, 1] - twin[:, 1])) < 1e-6
    ideal = _commanded_plant(native_plant_fmu)
    assert np.array_equal(ideal[:, 1], COMMANDS)   # ideal: the applied force is the command
    n = round(delay / 1e-3)
    if tau == 0.0:   # a pure delay: the command of n steps earlier
        assert np.array_equal(native[n:, 1], COMMANDS[:-n]) and set(native[:n, 1]) == {0.0}
    assert np.max(np.abs(native[:, 0] - ideal[:, 0])) > 1.0


def test_native_plant_runs_the_full_range_model(native_plant_fmu, plant_fmu):
    native = _run_plant(native_plant_fmu, 1.0, contraction_model="full_range")
    twin = _run_plant(plant_fmu, 1.0, contraction_model="full_range")
    assert _relative(native["tendon_force"], twin["tendon_force"]) < 1e-6
    assert _relative(native["tendon_force"], _run_plant(native_plant_fmu, 1.0)["tendon_force"]) > 1e-4


def test_native_plant_state_carries_the_pending_commands_and_the_applied_force(native_plant_fmu):
    p = _start(_native(native_plant_fmu), actuator_time_constant=0.02,
                                                  actuator_delay=0.005)
    for k in range(100):
        p.set(actuator_force=COMMANDS[k])
        p.step(k * 1e-3, 1e-3)
    blob = p.serialise_state(p.get_state())
    runs = []
    for _ in range(2):
        rows = []
        for k in range(100, 130):
            p.set(actuator_force=COMMANDS[k])
            p.step(k * 1e-3, 1e-3)
            rows.append(p.get("tendon_force", "applied_actuator_force"))
        runs.append(rows)
        p.set_state(p.deserialise_state(blob))
    assert runs[0] == runs[1]
    p.free()


@pytest.mark.parametrize(("step", "delay", "needles"), [
    (1e-3, 0.0025, ("actuator_delay = 0.0025", "whole number")),
    (5e-5, 0.1, ("actuator_delay = 0.1", "at most 1000 steps")),
])
def test_native_plant_refuses_a_delay_it_cannot_serve_by_name(native_plant_fmu, step, delay, needles):
    p = _start(_native(native_plant_fmu), actuator_delay=delay)
    with pytest.raises(FMICallException):
        p.step(0.0, step)
    assert any(all(n in m for n in needles) for m in p.errors()), p.errors()
    p.free()


def test_native_plant_refuses_a_step_change_while_commands_are_pending(native_plant_fmu):
    p = _start(_native(native_plant_fmu), actuator_delay=0.003)
    p.step(0.0, 1e-3)
    with pytest.raises(FMICallException):
        p.step(1e-3, 5e-4)
    assert any("actuator_delay" in m and "constant step" in m for m in p.errors()), p.errors()
    p.free()


def test_native_nmpc_predicts_through_the_told_actuator_delay(native_plant_fmu, native_default_nmpc_fmu):
    """actuator_delay = 3 ms on both FMUs: the native NMPC gives the commands of the library's
    NMPC told of the same delay (cold start), and the delay changes them."""
    from controller.nlp.formulation import RuntimeParameters
    from controller.nmpc import NmpcController
    from fmu_src.actuator import ActuatorParameters

    values = {**NO_DEADLINE, "actuator_delay": 0.003}
    with CoSimulation.from_fmus(native_plant_fmu, native_default_nmpc_fmu, parameters=values) as sim:
        loop = sim.run(0.8).columns
    assert loop["applied_actuator_force"].max() > 100.0
    measurements = np.column_stack([loop[n] for n in MEASUREMENTS])[:-1]
    commands = {}
    for delay in (0.0, 0.003):
        c = _start(_native(native_default_nmpc_fmu), **{**NO_DEADLINE, "actuator_delay": delay})
        forces = []
        for k, m in enumerate(measurements):
            c.set(**dict(zip(MEASUREMENTS, m, strict=True)))
            c.step(k * 1e-3, 1e-3)
            forces.append(c.get("actuator_force")[0])
        assert c.errors() == []
        c.free()
        commands[delay] = np.array(forces)
    model = replace(HoppingParameters(), actuator=ActuatorParameters(delay=0.003))
    library = NmpcController(configuration="default",
                             runtime=RuntimeParameters(model=model), deadline=None, warm_up=False)
    expected = np.array([library.step(m).actuator_force for m in measurements])
    library.close()
    assert np.max(np.abs(commands[0.003] - expected)) < 1e-6
    assert np.max(np.abs(commands[0.003] - commands[0.0])) > 1.0
    assert round(loop["tendon_force"][loop["time"] > 0.45].max(), 0) <= 1501.0


@pytest.mark.parametrize(("values", "needle"), [
    ({"actuator_time_constant": 0.02}, "actuator_time_constant = 0.02"),
    ({"actuator_delay": 0.0025}, "actuator_delay = 0.0025"),
    ({"standing_calibration": True}, "standing_calibration"),
    ({"offset_estimation": True}, "offset_estimation"),
    ({"actuator_force_rate_limit": 20000.0}, "actuator_force_rate_limit = 20000"),
])
def test_native_nmpc_refuses_what_it_cannot_serve_by_name(native_default_nmpc_fmu, values, needle):
    c = _native(native_default_nmpc_fmu)
    with pytest.raises(FMICallException):
        c.start(**values)
    assert any(needle in m and "allowed" in m for m in c.errors()), c.errors()
    c.free()


@pytest.mark.parametrize(("name", "value"), [("configuration", "actuator_aware"),
                                             ("inner_model", "full_range")])
def test_native_nmpc_accepts_only_its_built_configuration(native_default_nmpc_fmu, name, value):
    c = _native(native_default_nmpc_fmu)
    c.setup()
    with pytest.raises(FMICallException):
        c.set(**{name: value})
    assert any(name in m and value in m for m in c.errors()), c.errors()
    c.start(hop_frequency=2.0)   # accepted and unused
    c.free()


@pytest.mark.parametrize(("changes", "needle"), [
    ({"configuration": "actuator_aware", "offset_estimation": True}, "offset_estimation"),
    ({"offset_estimation": True}, "offset_estimation"),
    ({"standing_calibration": True}, "standing_calibration"),
    ({"actuator_time_constant": 0.02}, "actuator_time_constant = 0.02"),
])
def test_native_nmpc_generation_refuses_configurations_by_name(changes, needle):
    from controller.fmu.configuration import configure
    from controller.fmu.parameters import CONTROLLER
    from cosim.export.native import nmpc_fmu

    values = {**{row.name: row.start for row in CONTROLLER.parameters()},
              "configuration": "default"}
    for served in nmpc_fmu.SERVED_CONFIGURATIONS:
        for inner in ("linearised", "full_range"):
            # a told rate limit too: a build for it has the rate-limited NLPs
            for rate_limit in (0.0, 1e4):
                nmpc_fmu.check_served(configure(
                    {**values, "configuration": served, "inner_model": inner,
                     "actuator_force_rate_limit": rate_limit},
                    chosen={"configuration", "inner_model"}))
    with pytest.raises(ValueError, match=needle):
        nmpc_fmu.check_served(configure({**values, **changes},
                                        chosen={"configuration", *changes}))


def test_the_build_digest_does_not_depend_on_where_the_checkout_is(tmp_path, monkeypatch):
    """The native cache is keyed by the sources' content and their paths inside the repository:
    a clone elsewhere with the same sources reuses the cached FMUs."""
    from cosim.export.native import build

    spec_files = [build.ROOT / "fmu_src" / "leg.py"]
    digest = build.input_digest(spec_files)
    copy = tmp_path / "elsewhere"
    for source in [*sorted(build.C_DIR.glob("*.[ch]")), *sorted(build.PACKAGE_DIR.glob("*.py")),
                   *spec_files]:
        target = copy / source.relative_to(build.ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(source.read_bytes())
    package = copy / build.PACKAGE_DIR.relative_to(build.ROOT)
    monkeypatch.setattr(build, "ROOT", copy)
    monkeypatch.setattr(build, "PACKAGE_DIR", package)
    monkeypatch.setattr(build, "C_DIR", package / "c")
    assert build.input_digest([copy / "fmu_src" / "leg.py"]) == digest
    (copy / "fmu_src" / "leg.py").write_text("# changed\n")
    assert build.input_digest([copy / "fmu_src" / "leg.py"]) != digest
