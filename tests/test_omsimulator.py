"""The exported SSP in OpenModelica's OMSimulator (prebuilt at ../shared/tools/omsimulator).

The unmodified output of ``python -m cosim export-ssp`` (``--native`` for the native pair), run
from OMSimulator's command line with ``--stopTime=4``, 3 times per pair: exit code 0, no error in
its log, and the peaks of our own master's Jacobi run within 1e-6 relative. OMSimulator is
a fixed-step Jacobi master that accumulates ``t += h``: each NMPC logs once that it took a
rounded step as a sample and once that the 3.3e-13 s last step was no sample (warnings).

Every run sets ``solve_deadline = 0`` (no deadline: the results do not depend on the load) and
``input_delay_steps = 1`` (the NMPC compensates the Jacobi master's extra step of delay).
Skipped with a message where OMSimulator is not installed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from cosim.cli import main as cli_main
from cosim.export import omsimulator, ssp
from cosim.master import CoSimulation
from cosim.master.system import Component, Connection, System, Variable
from tests.c_hosts import c_host_environment

ROOT = Path(__file__).resolve().parents[1]
OMS_HOME = ROOT.parent / "shared" / "tools" / "omsimulator"
STOP_TIME = 4.0
STEP = 1e-3
JACOBI = {"solve_deadline": 0.0, "input_delay_steps": 1}
RUNS = 3
PEAKS = ("tendon_force", "actuator_force")
COLUMN = {"tendon_force": "plant.tendon_force", "actuator_force": "controller.actuator_force"}
REMAINDER = "not a new sample"
ROUNDED = "the rounding of the host's communication time"


@pytest.fixture(scope="module")
def home() -> Path:
    try:
        omsimulator.version(OMS_HOME)
    except omsimulator.OmsError as exc:
        pytest.skip(f"OMSimulator is not available here ({exc}); it is expected at "
                    "../shared/tools/omsimulator relative to the repository")
    return OMS_HOME


def export(tmp_path_factory, fmu_dir: Path, native: bool, *extra: str) -> Path:
    """``python -m cosim export-ssp`` in a child process, as a user runs it."""
    out = tmp_path_factory.mktemp("native" if native else "pythonfmu") / "AssistedHopping.ssp"
    command = [sys.executable, "-m", "cosim", "export-ssp", "--fmu-dir", str(fmu_dir),
               "--out", str(out), *[f"--set={k}={v}" for k, v in JACOBI.items()], *extra]
    if native:
        command.append("--native")
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=1200,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[0] == str(out)
    return out


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("oms_fmus")


@pytest.fixture(scope="module")
def packages(home, fmu_dir, tmp_path_factory) -> dict[str, Path]:
    return {"native": export(tmp_path_factory, fmu_dir, True),
            "pythonfmu": export(tmp_path_factory, fmu_dir, False)}


def our_jacobi_peaks(package: Path) -> dict[str, float]:
    """Our master, Jacobi order, on the FMUs inside the package with the same start values."""
    folder = package.parent / "unpacked"
    with zipfile.ZipFile(package) as archive:
        archive.extractall(folder)
    sources = {c.get("name"): c.get("source") for c in ET.fromstring(ssp.read_ssd(package))
               .iterfind("ssd:System/ssd:Elements/ssd:Component", ssp.NAMESPACES)}
    with CoSimulation.from_fmus(folder / sources["plant"], folder / sources["controller"], JACOBI,
                      step=STEP, order="jacobi") as cosim:
        columns = cosim.run(STOP_TIME).columns
    return {name: float(np.max(columns[name])) for name in PEAKS}


def test_ssd_carries_omsimulators_system_annotation():
    """Beside the standard content, the root system holds OMSimulator's annotation with the
    step, and the SSD stays valid against the SSP 1.0 XSD (no OMSimulator needed)."""
    variable = Variable("force", "Real", "output", 0, "N")
    components = [Component(name, Path(f"{name}.fmu"), name, "{guid}", {"force": variable},
                            connectors=[("force", "output")]) for name in ("plant", "controller")]
    components[1].connectors = [("force", "input")]
    system = System(components, [Connection("plant", "force", "controller", "force")], 0.002)
    root = ssp.ssd_tree(system, {"plant": "resources/plant.fmu",
                                 "controller": "resources/controller.fmu"}).getroot()
    assert ssp.validate_ssd(ET.tostring(root)) == []
    annotation = root.find("ssd:System/ssd:Annotations/ssc:Annotation", ssp.NAMESPACES)
    assert annotation.get("type") == "org.openmodelica"
    master = annotation.find("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster",
                             ssp.NAMESPACES)
    assert float(master.get("stepSize")) == 0.002 and master.get("description") == "oms-ma"
    # the libcosim annotation is still where libcosim reads it
    osp = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                    "osp:FixedStepAlgorithm", ssp.NAMESPACES)
    assert float(osp.get("baseStepSize")) == 0.002


def test_export_ssp_takes_the_native_pair_or_any_other_fmus(tmp_path, capsys):
    """``export-ssp --native`` builds and packs the native pair; ``--plant``/``--controller``
    pack the FMUs given (no build)."""
    fmus = tmp_path / "fmus"
    assert cli_main(["export-ssp", "--fmu-dir", str(fmus), "--native", "--out",
                     str(tmp_path / "a.ssp")]) == 0
    native = {c.get("name"): c.get("source") for c in ET.fromstring(ssp.read_ssd(tmp_path / "a.ssp"))
              .iterfind("ssd:System/ssd:Elements/ssd:Component", ssp.NAMESPACES)}
    assert native == {"plant": "resources/MtuLegPlantNative.fmu",
                      "controller": "resources/TendonForceNmpcNative.fmu"}
    assert not (fmus / "MtuLegPlant.fmu").exists()        # the pythonfmu pair was not built
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("MtuLegPlantNative.fmu", "TendonForceNmpcNative.fmu"):
        (copy / name.replace("Native", "Other")).write_bytes((fmus / name).read_bytes())
    out = tmp_path / "b.ssp"
    assert cli_main(["export-ssp", "--fmu-dir", str(tmp_path / "unused"), "--plant",
                     str(copy / "MtuLegPlantOther.fmu"), "--controller",
                     str(copy / "TendonForceNmpcOther.fmu"), "--out", str(out)]) == 0
    with zipfile.ZipFile(out) as archive:
        assert archive.read("resources/TendonForceNmpcOther.fmu") == (
            fmus / "TendonForceNmpcNative.fmu").read_bytes()
    assert not (tmp_path / "unused").exists()
    capsys.readouterr()


#: Peak actuator force [N] of our Jacobi run of each pair (docs/other-tools.md).
JACOBI_ACTUATOR_PEAK = {"native": 1000.0, "pythonfmu": 1000.0}


def environment(pair: str) -> dict[str, str] | None:
    return c_host_environment() if pair == "pythonfmu" else None


@pytest.mark.parametrize("pair", ["native", "pythonfmu"])
def test_the_exported_package_runs_in_omsimulator_3_of_3(home, packages, pair):
    """Exit 0 and a log without errors in each of 3 runs, the peaks of our Jacobi run within
    1e-6 relative, and each NMPC rounding note once per run.

    The pythonfmu pair needs the fix of PythonFMU's exit crash in C hosts (issue #229: a
    segfault after the results are written), which comes with the hardening work."""
    reference = our_jacobi_peaks(packages[pair])
    assert reference["tendon_force"] == pytest.approx(1500.0, abs=0.05)
    # both NMPCs run their start value, robust (the same controller: the same peaks)
    assert reference["actuator_force"] == pytest.approx(JACOBI_ACTUATOR_PEAK[pair], abs=0.05)
    for run_index in range(RUNS):
        run = omsimulator.run_omsimulator(packages[pair], STOP_TIME, home, env=environment(pair))
        assert run.returncode == 0, (run_index, run.returncode, run.log[-5:])
        assert run.errors == [], run_index
        assert run.columns["time"][-1] == STOP_TIME
        for name in PEAKS:
            assert run.peak(COLUMN[name]) == pytest.approx(reference[name], rel=1e-6), name
        notes = [line for line in run.warnings if "controller" in line]
        assert sum(REMAINDER in line for line in notes) == 1
        assert sum(ROUNDED in line for line in notes) == 1


def test_the_command_line_runs_the_native_pair(home, packages, capsys, monkeypatch):
    """``python -m cosim omsimulator PACKAGE --home DIR``, DIR relative to the working
    folder: one summary line with exit code, errors and peaks; exit 0."""
    monkeypatch.chdir(home.parent)
    code = cli_main(["omsimulator", str(packages["native"]), "--home", home.name])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0, out
    assert out[-1].startswith("OMSimulator exit code 0, 0 errors, ")
    # robust, the native build's configuration (our Jacobi run's peaks)
    assert "peak plant.tendon_force 1499.9999" in out[-1]
    assert "peak controller.actuator_force 1000" in out[-1]


def test_omsimulator_reads_the_step_from_the_annotation(home, fmu_dir, tmp_path_factory,
                                                        tmp_path):
    """Without OMSimulator's annotation the package does not load; with it, OMSimulator's own
    listing of the imported system carries the exported step (2 ms here, not its 1 ms
    default)."""
    package = export(tmp_path_factory, fmu_dir, True, "--step", "0.002")
    script = tmp_path / "list.lua"
    script.write_text(f'oms_setTempDirectory("{tmp_path}")\n'
                      f'model, status = oms_importFile("{package}")\n'
                      'text, status = oms_list(model)\nprint(text)\n')
    done = subprocess.run([str(omsimulator.executable(home)), str(script)], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'oms:FixedStepMaster description="oms-ma" stepSize="0.002000"' in done.stdout

    root = ET.fromstring(ssp.read_ssd(package))
    system = root.find("ssd:System", ssp.NAMESPACES)
    system.remove(system.find("ssd:Annotations", ssp.NAMESPACES))
    stripped = tmp_path / "Stripped.ssp"
    rewrite(package, stripped, ET.tostring(root))
    run = omsimulator.run_omsimulator(stripped, 0.01, home)
    assert run.returncode != 0 or run.errors          # OMSimulator cannot load it


def rewrite(package: Path, out: Path, ssd: bytes) -> None:
    with zipfile.ZipFile(package) as source, zipfile.ZipFile(out, "w") as target:
        for item in source.infolist():
            data = ssd if item.filename == ssp.SSD_FILE else source.read(item.filename)
            target.writestr(item, data)


@pytest.mark.parametrize("pair", ["native", "pythonfmu"])
def test_omsimpy_runs_the_package(home, packages, tmp_path, pair):
    """OMSimulator's Python package (lib/x86_64-linux-gnu on PYTHONPATH; it needs lxml) on
    the same packages: the same peaks, exit 0, no error. The PythonFMU FMUs run in the
    interpreter of the Python process itself (no LD_PRELOAD)."""
    script = tmp_path / "omsimpy_run.py"
    result = tmp_path / "omsimpy.csv"
    script.write_text(OMSIMPY_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(home / "lib" / "x86_64-linux-gnu")
    done = subprocess.run([sys.executable, str(script), str(packages[pair]), str(result)],
                          capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path,
                          stdin=subprocess.DEVNULL)
    if done.returncode != 0 and "No module named 'lxml'" in done.stderr:
        pytest.skip("this Python has no lxml, which OMSimPy needs")
    assert done.returncode == 0, done.stderr[-2000:]
    log = omsimulator.log_messages(done.stdout + done.stderr)
    assert [line for line in log if line.startswith("error:")] == []
    columns = omsimulator.read_result(result)
    reference = our_jacobi_peaks(packages[pair])
    for name in PEAKS:
        assert float(np.max(columns[COLUMN[name]])) == pytest.approx(reference[name], rel=1e-6)


#: OMSimPy (OMSimulator 3.0's Python API): load the package, 1 ms, 4 s.
OMSIMPY_SCRIPT = '''\
import sys
from OMSimulator import SSP

model = SSP(sys.argv[1]).instantiate()
model.setFixedStepSize(0.001)
model.setStopTime(4.0)
model.setResultFile(sys.argv[2])
model.initialize()
model.simulate()
model.terminate()
model.delete()
'''
