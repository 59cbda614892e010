"""The native FMUs as FMI 3.0 co-simulation FMUs (issue 28): the layout and the three platforms'
binaries, fmpy's validation and simulation, fmusim, our master on FMI 3.0 and mixed pairs,
bad input, the FMU state, and the closed loop of the aarch64-linux binaries under qemu-aarch64
and of the x86_64-windows DLLs under Wine (a C host, ``tests/fmi3_c_host.c``), each against the
x86_64-linux loop.

Skips with the reason where a tool is missing: the cross compilers and emulators (``.ci/run``
installs Debian's ``gcc-aarch64-linux-gnu``, ``qemu-user``, ``libc6-dev-arm64-cross``,
``gcc-mingw-w64-x86-64`` and ``wine64``), fmusim (``../shared/tools/fmusim/bin/fmusim``
relative to the repository, or ``$FMUSIM``) and OMSimulator (``../shared/tools/omsimulator``).
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from cosim.export import omsimulator, ssp
from cosim.export.native import CONTROLLER_ID, PLANT_ID, build_native_fmus, platforms
from cosim.export.native.build import fmi_headers_dir
from cosim.master import CoSimulation
from fmu_src.fmi.slave import read_build_info
from tests.conftest import _build_shared
from tests.test_native_win64 import (  # noqa: F401 - wine: the Wine fixture
    DURATION,
    OBJDUMP,
    SIGNALS,
    STEP,
    _extract,
    _host_arguments,
    _wine_loader,
    wine,
)

ROOT = Path(__file__).resolve().parents[1]
FMUSIM = Path(os.environ.get("FMUSIM", ROOT.parent / "shared" / "tools" / "fmusim" / "bin"
                             / "fmusim"))
OMS_HOME = ROOT.parent / "shared" / "tools" / "omsimulator"
HOST_SOURCE = Path(__file__).with_name("fmi3_c_host.c")
QEMU = "qemu-aarch64"
AARCH64_SYSROOT = Path("/usr/aarch64-linux-gnu")
AARCH64_NM = "aarch64-linux-gnu-nm"
NO_DEADLINE = {"solve_deadline": 0.0}
ELF_MACHINE_AARCH64 = 183


def fmi3_functions() -> set[str]:
    """Every function fmi3Functions.h declares (the FMI 3.0.1 header fmpy ships)."""
    text = (fmi_headers_dir() / "fmi3Functions.h").read_text()
    return set(re.findall(r"^FMI3_Export\s+\w+TYPE\s+(fmi3\w+);", text, re.MULTILINE))


@pytest.fixture(scope="module")
def fmi3(tmp_path_factory) -> dict[str, Path]:
    """This run's FMI 3.0 native FMUs (``build_native_fmus(..., fmi_version=3)``; the cache
    makes it a copy unless a source changed)."""
    built = _build_shared(tmp_path_factory, "session_native_fmi3_fmus",
                          lambda folder: build_native_fmus(folder, fmi_version=3))
    fmus = {p.stem: p for p in built}
    if CONTROLLER_ID not in fmus:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    return fmus


@pytest.fixture(scope="module")
def fmi2(native_fmus) -> dict[str, Path]:
    if CONTROLLER_ID not in native_fmus:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    return native_fmus


def _closed_loop(plant: Path, controller: Path) -> dict[str, np.ndarray]:
    with CoSimulation.from_fmus(plant, controller, parameters=NO_DEADLINE) as sim:
        return sim.run(DURATION).columns


# ---------------------------------------------------------------------------------------------
# The FMUs
# ---------------------------------------------------------------------------------------------

def test_fmi3_fmus_have_three_platforms_and_the_fmi2_twins_variables(fmi3, fmi2, tmp_path):
    """fmiVersion 3.0, an instantiation token of its own, binaries for the three platform
    tuples (the ARM one an aarch64 ELF), sources/ with the FMI 3.0 wrapper and the shared core,
    and the FMI 2.0 twin's variables: names, value references, units, min/max, start values,
    descriptions (plus the independent variable time)."""
    built = [t.folder(3) for t in platforms.selected_toolchains(3)]   # all three where installed
    assert built[0] == "x86_64-linux"
    for name, fmu in fmi3.items():
        md3, md2 = read_model_description(str(fmu)), read_model_description(str(fmi2[name]))
        assert md3.fmiVersion == "3.0" and md3.guid and md3.guid != md2.guid
        with zipfile.ZipFile(fmu) as archive:
            names = set(archive.namelist())
            build = archive.read("sources/buildDescription.xml").decode()
            if "aarch64-linux" in built:
                elf = archive.read(f"binaries/aarch64-linux/{name}.so")[:20]
                assert elf[:4] == b"\x7fELF"
                assert int.from_bytes(elf[18:20], "little") == ELF_MACHINE_AARCH64
        suffix = {"x86_64-windows": ".dll"}
        assert {n for n in names if n.startswith("binaries/")} == {
            f"binaries/{f}/{name}{suffix.get(f, '.so')}" for f in built}
        assert {"sources/fmi3_cs.c", "sources/adapter.c", "sources/model.h"} <= names
        assert "sources/fmi2_cs.c" not in names
        assert 'name="fmi3_cs.c"' in build and 'name="adapter.c"' in build
        info = read_build_info(fmu)
        assert set(info["platforms"]) == set(built) and info["fmi_version"] == "3.0"
        twin = {v.name: v for v in md2.modelVariables}
        variables = {v.name: v for v in md3.modelVariables}
        independent = [v for v in md3.modelVariables if v.causality == "independent"]
        assert [v.name for v in independent] == ["time"]
        assert set(variables) - {"time"} == set(twin)
        kinds = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
        for vname, v2 in twin.items():
            v3 = variables[vname]
            assert v3.type == kinds[v2.type], vname
            for attribute in ("valueReference", "causality", "description", "unit", "min",
                              "max"):
                assert getattr(v3, attribute) == getattr(v2, attribute), (vname, attribute)
            if v2.type == "Real" and v2.start is not None:
                assert float(v3.start) == float(v2.start) or (
                    np.isnan(float(v3.start)) and np.isnan(float(v2.start))), vname
        assert md3.coSimulation.canGetAndSetFMUstate and md3.coSimulation.canSerializeFMUstate
        for unknowns in ("outputs", "initialUnknowns"):   # translated from positions to VRs
            assert _structure(getattr(md3, unknowns)) == _structure(getattr(md2, unknowns))


def _structure(unknowns) -> set[tuple[str, tuple[str, ...]]]:
    return {(u.variable.name, tuple(sorted(d.name for d in (u.dependencies or []))))
            for u in unknowns}


def test_every_binary_exports_all_75_fmi3_functions_and_nothing_else(fmi3, tmp_path):
    """FMI 3.0.1 requires every function of fmi3Functions.h (hosts such as fmpy resolve all of
    them); the model exchange, scheduled execution and clock ones return fmi3Error."""
    expected = fmi3_functions()
    assert len(expected) == 75
    tools = {"x86_64-linux": "nm", "aarch64-linux": AARCH64_NM}
    for name, fmu in fmi3.items():
        folder = _extract(fmu, tmp_path / name)
        for platform, nm in tools.items():
            if shutil.which(nm) is None:
                continue
            out = subprocess.run([nm, "-D", "--defined-only",
                                  str(folder / "binaries" / platform / f"{name}.so")],
                                 capture_output=True, text=True, check=True).stdout
            exported = {line.split()[-1] for line in out.splitlines() if " T " in line}
            assert exported == expected, (platform, exported ^ expected)
        if shutil.which(OBJDUMP):
            out = subprocess.run([OBJDUMP, "-p", str(folder / "binaries" / "x86_64-windows"
                                                     / f"{name}.dll")],
                                 capture_output=True, text=True, check=True).stdout
            table = out.split("[Ordinal/Name Pointer] Table", 1)[1].split("\n\n", 1)[0]
            assert set(re.findall(r"\[\s*\d+\]\s+(\S+)", table)) == expected
            assert {i.lower() for i in re.findall(r"DLL Name: (\S+)", out)} == {"kernel32.dll",
                                                                               "msvcrt.dll"}


def test_fmpy_validates_and_simulates_each_fmu_alone(fmi3):
    """``fmpy.validation`` finds no problem; ``fmpy.simulate_fmu`` runs each FMU by itself (the
    plant hops unassisted: its peak is the FMI 2.0 twin's, 1881.06 N in the first second)."""
    for fmu in fmi3.values():
        assert validate_fmu(str(fmu)) == []
    plant = simulate_fmu(str(fmi3[PLANT_ID]), stop_time=1.0, output_interval=STEP)
    assert len(plant) == 1001
    assert float(np.max(plant["tendon_force"])) == pytest.approx(1881.063304, abs=1e-5)
    controller = simulate_fmu(str(fmi3[CONTROLLER_ID]), stop_time=0.2, output_interval=STEP,
                              start_values=NO_DEADLINE)
    forces = controller["actuator_force"]
    assert np.all(np.isfinite(forces)) and np.all(forces >= 0.0)


@pytest.mark.skipif(not os.access(FMUSIM, os.X_OK), reason=f"no fmusim at {FMUSIM}")
def test_fmusim_runs_each_fmu_with_exit_0(fmi3, fmi2, tmp_path):
    """The Modelica Association's reference simulator, 1 s at 1 ms, each FMU alone: exit 0, and
    the plant's trajectory equals fmusim's run of the FMI 2.0 twin."""
    results = {}
    for version, fmus in (("3", fmi3), ("2", fmi2)):
        for name, fmu in fmus.items():
            out = tmp_path / f"{name}{version}.csv"
            done = subprocess.run([str(FMUSIM), "--interface-type", "cs", "--output-interval",
                                   repr(STEP), "--stop-time", "1", "--output-file", str(out),
                                   str(fmu)], capture_output=True, text=True, timeout=600,
                                  stdin=subprocess.DEVNULL)
            assert done.returncode == 0, (name, version, done.stdout[-1000:], done.stderr[-1000:])
            results[name, version] = np.genfromtxt(out, delimiter=",", names=True)
    three, two = results[PLANT_ID, "3"], results[PLANT_ID, "2"]
    assert np.array_equal(three["tendon_force"], two["tendon_force"])


@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_the_sources_rebuild_with_fmpys_cmake_project(fmi3, tmp_path):
    """``sources/`` and ``buildDescription.xml`` are enough for a host to compile the FMU: fmpy's
    CMake project rebuilds the plant's x86_64-linux binary (all 75 functions), which gives the
    shipped binary's trajectory."""
    from fmpy.build import build_platform_binary

    unzipdir = _extract(fmi3[PLANT_ID], tmp_path / "fmu").resolve()
    library = unzipdir / "binaries" / "x86_64-linux" / f"{PLANT_ID}.so"
    library.unlink()
    (tmp_path / "cmake").mkdir()
    build_platform_binary(str(unzipdir), str(tmp_path / "cmake"))
    assert library.is_file()
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as archive:
        for path in sorted(unzipdir.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(unzipdir).as_posix())
    shipped = simulate_fmu(str(fmi3[PLANT_ID]), stop_time=0.3, output_interval=STEP)
    again = simulate_fmu(str(rebuilt), stop_time=0.3, output_interval=STEP)
    assert np.max(np.abs(again["tendon_force"] - shipped["tendon_force"])) < 1e-9


# ---------------------------------------------------------------------------------------------
# Our master
# ---------------------------------------------------------------------------------------------

def test_fmi3_and_mixed_pairs_equal_the_fmi2_pair_at_every_sample(fmi3, fmi2):
    """The default run (deadline off) of the FMI 3.0 pair, and of both mixed pairs, gives the
    FMI 2.0 native pair's tendon and actuator force at every sample within 1e-6 N (peak 1500.0 N)."""
    reference = _closed_loop(fmi2[PLANT_ID], fmi2[CONTROLLER_ID])
    assert round(float(reference["tendon_force"].max()), 1) == 1500.0
    pairs = {"fmi3": (fmi3[PLANT_ID], fmi3[CONTROLLER_ID]),
             "fmi2 plant, fmi3 controller": (fmi2[PLANT_ID], fmi3[CONTROLLER_ID]),
             "fmi3 plant, fmi2 controller": (fmi3[PLANT_ID], fmi2[CONTROLLER_ID])}
    for label, (plant, controller) in pairs.items():
        columns = _closed_loop(plant, controller)
        assert np.array_equal(columns["time"], reference["time"]), label
        for signal in ("tendon_force", "actuator_force"):
            error = float(np.max(np.abs(columns[signal] - reference[signal])))
            assert error <= 1e-6, (label, signal, error)


def test_the_run_command_takes_fmi3_fmus_and_records_their_version(fmi3, fmi2, tmp_path):
    """``python -m cosim run --plant <fmi3> --controller <fmi2>``: exit 0, peak 1500.0 N, and
    the summary's ``fmus`` record names each FMU's FMI version."""
    import json

    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cosim", "run", "--plant", str(fmi3[PLANT_ID]),
                           "--controller", str(fmi2[CONTROLLER_ID]), "--deadline", "0",
                           "--out", str(out), "--quiet"], capture_output=True, text=True,
                          cwd=ROOT, timeout=900, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-2000:]
    summaries = list(out.rglob("*.json"))
    records = [json.loads(p.read_text()).get("fmus") for p in summaries]
    fmus = next(r for r in records if r)
    assert fmus["plant"]["fmi_version"] == "3.0" and fmus["controller"]["fmi_version"] == "2.0"


def test_the_ssp_export_packs_an_fmi3_pair(fmi3, tmp_path):
    """``export_ssp`` serves FMI 3.0 FMUs as FMI 2.0 ones: a valid SSD, the FMUs stored."""
    exported = ssp.export_ssp(tmp_path / "fmi3.ssp", tmp_path, NO_DEADLINE,
                              plant_fmu=fmi3[PLANT_ID], controller_fmu=fmi3[CONTROLLER_ID])
    assert ssp.validate_ssd(ssp.read_ssd(exported.ssp)) == []
    with zipfile.ZipFile(exported.ssp) as archive:
        assert archive.read(f"resources/{PLANT_ID}.fmu") == fmi3[PLANT_ID].read_bytes()
    assert [c.fmi_version for c in exported.system.components] == ["3.0", "3.0"]


def test_omsimulator_runs_the_fmi3_pair_from_an_exported_ssp(fmi3, tmp_path):
    """OMSimulator's FMI 3.0 co-simulation on the exported package (Jacobi, as OMSimulator
    steps): exit 0, no error, the peaks of our Jacobi run on the same FMUs within 1e-6 relative."""
    try:
        omsimulator.version(OMS_HOME)
    except omsimulator.OmsError as exc:
        pytest.skip(f"OMSimulator is not available here ({exc})")
    jacobi = {**NO_DEADLINE, "input_delay_steps": 1}
    exported = ssp.export_ssp(tmp_path / "fmi3.ssp", tmp_path, jacobi,
                              plant_fmu=fmi3[PLANT_ID], controller_fmu=fmi3[CONTROLLER_ID])
    run = omsimulator.run_omsimulator(exported.ssp, DURATION, OMS_HOME)
    assert run.returncode == 0 and run.errors == [], run.log[-5:]
    with CoSimulation.from_fmus(fmi3[PLANT_ID], fmi3[CONTROLLER_ID], jacobi,
                                order="jacobi") as sim:
        ours = sim.run(DURATION).columns
    assert run.peak("plant.tendon_force") == pytest.approx(ours["tendon_force"].max(), rel=1e-6)
    assert run.peak("controller.actuator_force") == pytest.approx(ours["actuator_force"].max(),
                                                                  rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Bad input, call sequence, FMU state
# ---------------------------------------------------------------------------------------------

class _Instance:
    """One FMU3Slave with its log (the library stays loaded until the test's end)."""

    def __init__(self, fmu: Path, folder: Path) -> None:
        md = read_model_description(str(fmu))
        self.variables = {v.name: v for v in md.modelVariables}
        self.log: list[tuple[int, str]] = []
        self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(_extract(fmu, folder)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
        self.fmu.instantiate(loggingOn=True, logMessage=self._log)

    def _log(self, _env, status, _category, message) -> None:
        self.log.append((int(status), message.decode()))

    def vr(self, name: str) -> list[int]:
        return [self.variables[name].valueReference]

    def initialise(self) -> None:
        self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def last(self) -> str:
        return self.log[-1][1] if self.log else ""


def test_a_bad_value_is_refused_naming_variable_value_and_range(fmi3, tmp_path):
    """Out of min/max: fmi3Discard, one log line with the variable, the value and the allowed
    range, the value not applied and the instance usable; a String value the FMU does not
    support likewise."""
    plant = _Instance(fmi3[PLANT_ID], tmp_path / "plant")
    vr = plant.vr("body_weight")
    before = plant.fmu.getFloat64(vr)
    with pytest.raises(FMICallException) as refused:
        plant.fmu.setFloat64(vr, [-5.0])
    assert refused.value.status == 2      # fmi3Discard
    assert re.search(r"body_weight = -5 is out of range \(allowed: \(0, .*\bN\)", plant.last()), \
        plant.last()
    assert plant.fmu.getFloat64(vr) == before
    with pytest.raises(FMICallException):
        plant.fmu.setString(plant.vr("contraction_model"), ["degroote"])
    assert "contraction_model = 'degroote' is not supported" in plant.last()
    plant.initialise()                    # still usable
    plant.fmu.doStep(0.0, STEP)
    assert plant.fmu.getFloat64(plant.vr("time")) == [STEP]


def test_calls_out_of_sequence_fail_without_crashing(fmi3, tmp_path):
    """fmi3Error with a log line for calls out of the FMI 3.0 sequence; after an error and after
    fmi3Terminate the instance is Terminated (only Get, FMU state, Reset, FreeInstance), and
    a Reset makes it usable again; the model-exchange entry points refuse with a log line."""
    plant = _Instance(fmi3[PLANT_ID], tmp_path / "plant")
    with pytest.raises(FMICallException) as before:
        plant.fmu.doStep(0.0, STEP)
    assert before.value.status == 3
    assert "fmi3DoStep must not be called in state 'Instantiated'" in plant.last()
    with pytest.raises(FMICallException):         # the error left it Terminated
        plant.fmu.enterInitializationMode()
    assert "in state 'Terminated'" in plant.last()
    plant.fmu.reset()
    plant.initialise()
    with pytest.raises(FMICallException):
        plant.fmu.getFloat64([99999])
    assert "unknown value reference 99999" in plant.log[-1][1]
    plant.fmu.reset()
    plant.initialise()
    plant.fmu.doStep(0.0, STEP)
    plant.fmu.terminate()
    for call in (lambda: plant.fmu.doStep(STEP, STEP), plant.fmu.terminate,
                 lambda: plant.fmu.setFloat64(plant.vr("actuator_force"), [1.0]),
                 plant.fmu.enterEventMode, lambda: plant.fmu.fmi3SetTime(plant.fmu.component, 0.0),
                 plant.fmu.exitInitializationMode):
        with pytest.raises(FMICallException):
            call()
        assert plant.log[-1][0] == 3 and plant.log[-1][1]
    assert plant.fmu.getFloat64(plant.vr("time")) == [STEP]   # Get stays allowed
    # a NULL instance, and the other interface types
    dll, flag, time = plant.fmu.dll, ctypes.c_bool(), ctypes.c_double()
    assert dll.fmi3Terminate(None) == 3 and dll.fmi3SetDebugLogging(None, True, 0, None) == 3
    assert dll.fmi3DoStep(None, 0.0, STEP, True, *[ctypes.byref(x) for x in (flag, flag, flag,
                                                                            time)]) == 3
    dll.fmi3FreeInstance(None)
    me = plant.fmu.dll.fmi3InstantiateModelExchange
    me.restype = ctypes.c_void_p
    assert me(b"me", plant.fmu.guid.encode(), b"", False, True, None, plant.fmu.logMessage) is None
    assert "co-simulation only" in plant.last()
    plant.fmu.freeInstance()


def test_fmu_state_serialises_and_restores_the_trajectory(fmi3, tmp_path):
    """Get, serialise, deserialise and set the FMU state: the steps after it repeat exactly;
    corrupted bytes are refused with the failed check."""
    plant = _Instance(fmi3[PLANT_ID], tmp_path / "plant")
    plant.initialise()
    vr = plant.vr("tendon_force")
    t = 0.0
    for _ in range(200):
        plant.fmu.doStep(t, STEP)
        t += STEP
    state = plant.fmu.getFMUState()
    data = plant.fmu.serializeFMUState(state)
    plant.fmu.freeFMUState(state)
    first = []
    for k in range(100):
        plant.fmu.doStep(t + k * STEP, STEP)
        first.append(plant.fmu.getFloat64(vr)[0])
    restored = plant.fmu.deserializeFMUState(data)
    plant.fmu.setFMUState(restored)
    again = []
    for k in range(100):
        plant.fmu.doStep(t + k * STEP, STEP)
        again.append(plant.fmu.getFloat64(vr)[0])
    assert again == first and max(first) > 700.0
    corrupted = bytearray(data)
    corrupted[200] ^= 0xFF
    with pytest.raises(FMICallException):
        plant.fmu.deserializeFMUState(bytes(corrupted))
    assert "checksum: the state is corrupted" in plant.last()


# ---------------------------------------------------------------------------------------------
# Other platforms: the C host under qemu-aarch64 and Wine
# ---------------------------------------------------------------------------------------------


def _compare_with_linux(stdout: str, fmus: dict[str, Path], label: str) -> None:
    lines = stdout.strip().splitlines()
    summary = dict(item.split("=") for item in lines[-1].split())
    host = np.loadtxt(lines[:-1], ndmin=2)
    linux = _closed_loop(fmus[PLANT_ID], fmus[CONTROLLER_ID])
    assert host.shape == (round(DURATION / STEP) + 1, 3)
    assert np.array_equal(host[:, 0], linux["time"])
    tendon_error = float(np.max(np.abs(host[:, 1] - linux["tendon_force"])))
    actuator_error = float(np.max(np.abs(host[:-1, 2] - linux["actuator_force"][:-1])))
    print(f"{label}: peak tendon force {float(summary['peak_tendon_force']):.6f} N, peak "
          f"actuator force {float(summary['peak_actuator_force']):.6f} N; max differences from "
          f"x86_64-linux {tendon_error:.2e} N, {actuator_error:.2e} N")
    assert tendon_error < 1e-6 and actuator_error < 1e-6
    assert linux["actuator_force"].max() > 100.0     # the actuator works: not a trivial loop


def test_the_c_host_on_x86_64_linux_equals_our_master(fmi3, tmp_path):
    """The host itself, natively: the same closed loop as the fmpy master (checks the host
    before it is trusted on the emulated platforms)."""
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.skip("no C compiler")
    host = tmp_path / "fmi3_c_host"
    subprocess.run([compiler, "-std=c99", "-O2", "-Wall", "-Werror", f"-I{fmi_headers_dir()}",
                    "-o", str(host), str(HOST_SOURCE), "-ldl"], check=True)
    done = subprocess.run([str(host), *_host_arguments(fmi3, tmp_path)], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    _compare_with_linux(done.stdout, fmi3, "x86_64-linux C host")


@pytest.mark.skipif(not platforms.AARCH64.available() or shutil.which(QEMU) is None
                    or not AARCH64_SYSROOT.is_dir(),
                    reason="no aarch64-linux-gnu-gcc / qemu-aarch64 (Debian: gcc-aarch64-linux-gnu, "
                           "qemu-user, libc6-dev-arm64-cross)")
def test_closed_loop_under_qemu_aarch64_matches_x86_64_linux(fmi3, tmp_path):
    """The C host cross-compiled for aarch64 runs the aarch64-linux binaries of both FMUs under
    qemu-aarch64: tendon and actuator force within 1e-6 N of the x86_64-linux loop at every
    step."""
    host = tmp_path / "fmi3_c_host_aarch64"
    subprocess.run([platforms.AARCH64.cc, "-std=c99", "-O2", "-Wall", "-Werror",
                    f"-I{fmi_headers_dir()}", "-o", str(host), str(HOST_SOURCE), "-ldl"],
                   check=True)
    done = subprocess.run([QEMU, "-L", str(AARCH64_SYSROOT), str(host),
                           *_host_arguments(fmi3, tmp_path)], capture_output=True, text=True,
                          timeout=1200, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-2000:]
    _compare_with_linux(done.stdout, fmi3, "qemu-aarch64")


@pytest.mark.skipif(not platforms.WIN64.available() or _wine_loader() is None,
                    reason="no x86_64-w64-mingw32-gcc / Wine (Debian: gcc-mingw-w64-x86-64, wine64)")
def test_closed_loop_under_wine_matches_x86_64_linux(fmi3, wine, tmp_path):  # noqa: F811
    """The C host for win64 runs the x86_64-windows DLLs under Wine: within 1e-6 N of the
    x86_64-linux loop at every step."""
    loader, env = wine
    exe = tmp_path / "fmi3_c_host.exe"
    subprocess.run([platforms.WIN64.cc, "-std=c99", "-O2", "-Wall", "-Werror",
                    "-D__USE_MINGW_ANSI_STDIO=1", "-static-libgcc", f"-I{fmi_headers_dir()}",
                    "-o", str(exe), str(HOST_SOURCE)], check=True)
    args = _host_arguments(fmi3, tmp_path, lambda path: "Z:" + path.resolve().as_posix())
    done = subprocess.run([loader, str(exe), *args], env=env, capture_output=True, text=True,
                          timeout=1200, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-2000:]
    _compare_with_linux(done.stdout, fmi3, "Wine")
