"""The unchanged FMUs in other masters (libcosim, fmpy.ssp, ecos) and the SSP / OSP export.

Each master runs in a child process (``python -m cosim.export.other_masters``), so a crash, also one
at interpreter exit, shows as a non-zero exit code. They all step in Jacobi order; our own
master in Jacobi order is the like-for-like reference, Gauss-Seidel the one users run.

The rti NMPC back-end applies the previous plan when a solve overruns its 1 ms deadline, which
depends on the machine's load; every run here sets ``solve_deadline = 0`` (no deadline) so that
runs are deterministic and comparable.
"""

from __future__ import annotations

import os
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from cosim.cli import main as cli_main
from cosim.defaults import CONTROLLER_FMU, PLANT_FMU
from cosim.export import other_masters, ssp
from cosim.master import CoSimulation, MasterError, describe_system
from fmu_src.fmi.lifetime import EXIT_REPORT_VARIABLE
from tests.c_hosts import c_host_environment, compile_c_host

DURATION = 2.0
STEP = 1e-3
DETERMINISTIC = {"solve_deadline": 0.0}
#: Jacobi masters apply each command one step late: the NMPC compensates (input_delay_steps = 1)
JACOBI = {**DETERMINISTIC, "input_delay_steps": 1}
JACOBI_TOLERANCE = 0.005
GAUSS_SEIDEL_TOLERANCE = 0.03
PEAKS = ("tendon_force", "actuator_force")
#: Start values of every FMI type, none of which makes the NMPC compile a new solver.
TYPED_START_VALUES = {"solve_deadline": 0.0, "force_threshold": 1400.0, "solver": "ipopt",
                      "sqp_iterations": 3, "use_external_excitation": True, "excitation_input": 0.2}


@pytest.fixture(scope="session")
def exported(fmu_dir, tmp_path_factory) -> ssp.ExportedSystem:
    return ssp.export_ssp(tmp_path_factory.mktemp("system") / "AssistedHopping.ssp", fmu_dir,
                          JACOBI, STEP)


@pytest.fixture(scope="session")
def ours(fmu_dir) -> dict[str, dict[str, np.ndarray]]:
    """Our master on the same FMUs: Jacobi with and without the NMPC's delay compensation, and
    Gauss-Seidel (no delay to compensate)."""
    runs = {}
    for key, order, start in (("jacobi", "jacobi", JACOBI),
                              ("jacobi-uncompensated", "jacobi", DETERMINISTIC),
                              ("gauss-seidel", "gauss-seidel", DETERMINISTIC)):
        with CoSimulation.from_fmus(fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU, start, step=STEP,
                          order=order) as cosim:
            runs[key] = cosim.run(DURATION).columns
    return runs


@pytest.fixture(scope="session")
def master_run(fmu_dir, exported):
    """Each master's 2 s run, once per session (a child process each)."""
    cache: dict[str, other_masters.SubprocessRun] = {}

    def get(master: str) -> other_masters.SubprocessRun:
        if master not in cache:
            cache[master] = other_masters.run_in_subprocess(
                master, DURATION, fmu_dir=fmu_dir, parameters=JACOBI, step=STEP,
                ssp_file=exported.ssp, osp_file=exported.osp)
        result = cache[master]
        if result.returncode == other_masters.EXIT_UNAVAILABLE:
            pytest.skip(f"{master} is not usable here: {result.stderr.strip().splitlines()[-1]}")
        return result

    return get


def _relative(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


# ------------------------------------------------------------------------------------ runs
@pytest.mark.parametrize("master", other_masters.MASTERS)
def test_master_runs_two_seconds_of_assisted_hopping_and_exits_0(master_run, master):
    result = master_run(master)
    assert result.returncode == 0, result.stderr
    assert result.stderr.strip() == ""
    columns = result.run.columns
    assert len(columns["time"]) == round(DURATION / STEP)
    assert columns["time"][-1] == pytest.approx(DURATION, abs=1e-9)
    assert np.all(np.diff(columns["time"]) > 0)
    for name in PEAKS:
        assert np.all(np.isfinite(columns[name]))
    assert master in result.stdout


@pytest.mark.parametrize("master", other_masters.MASTERS)
@pytest.mark.parametrize("name", PEAKS)
def test_peak_agrees_with_our_jacobi_run(master_run, ours, master, name):
    result = master_run(master)
    assert result.returncode == 0, result.stderr
    reference = float(np.max(ours["jacobi"][name]))
    assert _relative(result.run.peak(name), reference) <= JACOBI_TOLERANCE


@pytest.mark.parametrize("master", other_masters.MASTERS)
def test_peak_tendon_force_agrees_with_our_gauss_seidel_run(master_run, ours, master):
    result = master_run(master)
    assert result.returncode == 0, result.stderr
    reference = float(np.max(ours["gauss-seidel"]["tendon_force"]))
    assert _relative(result.run.peak("tendon_force"), reference) <= GAUSS_SEIDEL_TOLERANCE


@pytest.mark.parametrize("master", other_masters.MASTERS)
def test_peak_actuator_force_agrees_with_our_gauss_seidel_run(master_run, ours, master):
    """Jacobi masters apply the controller output one step (1 ms) late. The robust NMPC (the
    controller FMU's default) predicts the state over that delay (input_delay_steps = 1); its
    pushes reach the 1000 N limit in both orders (its impulse cost), so the peaks agree, and the
    impulse is compared below. (The default configuration's peak actuator force stays about
    5 % above its Gauss-Seidel run's: docs/other-tools.md.)"""
    result = master_run(master)
    assert result.returncode == 0, result.stderr
    reference = float(np.max(ours["gauss-seidel"]["actuator_force"]))
    assert _relative(result.run.peak("actuator_force"), reference) <= GAUSS_SEIDEL_TOLERANCE


def _impulse(columns: dict[str, np.ndarray]) -> float:
    """The commanded actuator impulse [N s]: the robust NMPC's pushes reach the actuator limit
    in every run, so its peak no longer tells the runs apart."""
    return float(np.sum(columns["actuator_force"][:-1]) * STEP)


def test_our_jacobi_run_differs_from_gauss_seidel_by_the_loop_delay_only(ours):
    """One step of delay, the same tendon force peak; the late command costs a little more
    impulse (measured 31.91 against 31.88 N s)."""
    jacobi, gauss_seidel = ours["jacobi"], ours["gauss-seidel"]
    assert _relative(np.max(jacobi["tendon_force"]), np.max(gauss_seidel["tendon_force"])) < 0.001
    assert _impulse(jacobi) > _impulse(gauss_seidel)


def test_delay_compensation_brings_jacobi_closer_to_gauss_seidel(ours):
    """Compensated, the impulse is the Gauss-Seidel run's to 0.1 %; uncompensated, 53 % more."""
    gauss_seidel = ours["gauss-seidel"]
    figures = {"tendon_force": lambda c: float(np.max(c["tendon_force"])),
               "actuator impulse": _impulse}
    for name, figure in figures.items():
        reference = figure(gauss_seidel)
        compensated = _relative(figure(ours["jacobi"]), reference)
        uncompensated = _relative(figure(ours["jacobi-uncompensated"]), reference)
        assert compensated < uncompensated, name
    # uncompensated, the tendon force peak sits visibly below the threshold (the NMPC acts late
    # and so earlier than needed); compensated, it reaches the Gauss-Seidel run's
    assert _relative(float(np.max(ours["jacobi"]["tendon_force"])),
                     float(np.max(gauss_seidel["tendon_force"]))) < 1e-4


@pytest.mark.parametrize("master", other_masters.MASTERS)
def test_series_follow_our_jacobi_run(master_run, ours, master):
    """Not only the peaks: the whole series, aligned as each master samples them.

    A master samples after its k-th step: the plant's outputs at t_k and the controller output of
    its step from t_(k-1); our master's row k holds the plant outputs at t_k and the controller
    output of its step from t_k.

    fmpy.ssp starts every connection at 0 (fmpy/ssp/simulation.py): its controller's first step
    sees 0 N and 0 m, so the robust NMPC's 20-sample standing calibration, and the actuator
    probe after it, end one sample later than in a master that passes the plant's initial
    outputs first. For it the commands are compared from the excitation onset (50 ms) on, and
    the probe one sample late.
    """
    result = master_run(master)
    assert result.returncode == 0, result.stderr
    theirs, reference = result.run.columns, ours["jacobi"]
    tendon = reference["tendon_force"][1:]
    actuator = reference["actuator_force"][:-1]
    assert np.max(np.abs(theirs["tendon_force"] - tendon)) <= JACOBI_TOLERANCE * np.max(tendon)
    skip = round(0.05 / STEP) if master == "fmpy-ssp" else 0
    if skip:
        assert np.max(np.abs(theirs["actuator_force"][1:skip] - actuator[:skip - 1])) < 1e-9
    # fmpy.ssp's state differs by that sample, and the robust NMPC's near bang-bang pushes
    # (its impulse cost) carry it into the commands: measured 0.57 % of the largest
    tolerance = 2 * JACOBI_TOLERANCE if skip else JACOBI_TOLERANCE
    assert np.max(np.abs(theirs["actuator_force"][skip:] - actuator[skip:])) <= (
        tolerance * np.max(actuator))


# ------------------------------------------------------------------------------------ start values
@pytest.fixture(scope="session")
def typed_system(fmu_dir, tmp_path_factory) -> ssp.ExportedSystem:
    return ssp.export_ssp(tmp_path_factory.mktemp("typed") / "Typed.ssp", fmu_dir, TYPED_START_VALUES)


def private_tmpdir(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """A fresh TMPDIR for a child process, to see what a master leaves behind."""
    folder = tmp_path / "tmpdir"
    folder.mkdir()
    return folder, {**os.environ, "TMPDIR": str(folder)}


@pytest.mark.parametrize("master", [m for m in other_masters.MASTERS if m != "fmpy-ssp"])
def test_start_values_of_every_type_reach_the_master(fmu_dir, typed_system, master, tmp_path):
    """Each runner reads every start value back and fails on a mismatch (libcosim only logs one
    it could not apply); the external excitation shows that the plant got its values. No master
    leaves unpacked FMUs or packages behind (ecos would, unless redirected)."""
    temporary, env = private_tmpdir(tmp_path)
    result = other_masters.run_in_subprocess(master, 0.01, fmu_dir=fmu_dir,
                                             parameters=TYPED_START_VALUES, ssp_file=typed_system.ssp,
                                             osp_file=typed_system.osp, env=env)
    if result.returncode == other_masters.EXIT_UNAVAILABLE:
        pytest.skip(f"{master} is not usable here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    checked = int(result.stdout.split(" start values checked")[0].rsplit(";", 1)[-1])
    expected = sum(len(c.start_values) for c in typed_system.system.components)
    assert checked == expected > len(TYPED_START_VALUES)
    assert np.allclose(result.run.columns["excitation"], 0.2)
    assert list(temporary.iterdir()) == []


def test_fmpy_ssp_applies_the_start_values(fmu_dir, tmp_path):
    values = {k: v for k, v in TYPED_START_VALUES.items() if not isinstance(v, str)}
    exported = ssp.export_ssp(tmp_path / "NoStrings.ssp", fmu_dir, values)
    parameter_set = other_masters.fmpy_parameter_set(exported.ssp)
    by_name = {p.name: p.value for p in parameter_set.parameters}
    assert by_name["plant.use_external_excitation"] == 1.0     # fmpy.ssp tests value != 0.0
    assert by_name["controller.sqp_iterations"] == 3
    assert by_name["controller.body_weight"] == 700.0          # copied from the plant
    temporary, env = private_tmpdir(tmp_path)
    result = other_masters.run_in_subprocess("fmpy-ssp", 0.01, ssp_file=exported.ssp, env=env)
    assert result.returncode == 0, result.stderr
    assert np.allclose(result.run.columns["excitation"], 0.2)
    assert list(temporary.iterdir()) == []


def test_fmpy_ssp_refuses_string_parameters_in_one_line(typed_system):
    result = other_masters.run_in_subprocess("fmpy-ssp", 0.01, ssp_file=typed_system.ssp)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "error: fmpy-ssp cannot set the String parameter controller.solver"]


# ------------------------------------------------------------------------------------ the package
def test_ssd_validates_against_the_ssp_1_0_schema(exported):
    ssd = ssp.read_ssd(exported.ssp)
    assert ssp.validate_ssd(ssd) == []
    root = ET.fromstring(ssd)
    assert root.tag == f"{{{ssp.NAMESPACES['ssd']}}}SystemStructureDescription"
    assert root.get("version") == "1.0"


def test_schema_check_finds_a_broken_ssd(exported):
    root = ET.fromstring(ssp.read_ssd(exported.ssp))
    connection = root.find("ssd:System/ssd:Connections/ssd:Connection", ssp.NAMESPACES)
    del connection.attrib["endConnector"]
    problems = ssp.validate_ssd(ET.tostring(root))
    assert problems and "endConnector" in problems[0]


def test_package_holds_the_ssd_and_both_fmus_unchanged(exported, fmu_dir):
    with zipfile.ZipFile(exported.ssp) as archive:
        names = set(archive.namelist())
        assert names == {"SystemStructure.ssd", f"resources/{PLANT_FMU}", f"resources/{CONTROLLER_FMU}"}
        for fmu in (PLANT_FMU, CONTROLLER_FMU):
            assert archive.read(f"resources/{fmu}") == (fmu_dir / fmu).read_bytes()
    root = ET.fromstring(ssp.read_ssd(exported.ssp))
    sources = {c.get("name"): c.get("source")
               for c in root.iterfind("ssd:System/ssd:Elements/ssd:Component", ssp.NAMESPACES)}
    assert sources == {"plant": f"resources/{PLANT_FMU}", "controller": f"resources/{CONTROLLER_FMU}"}


def test_ssd_wires_and_parameterises_the_system_as_our_master(exported, fmu_dir):
    root = ET.fromstring(ssp.read_ssd(exported.ssp))
    keys = ("startElement", "startConnector", "endElement", "endConnector")
    connections = {tuple(c.get(k) for k in keys)
                   for c in root.iterfind("ssd:System/ssd:Connections/ssd:Connection", ssp.NAMESPACES)}
    values = ssp.ssd_start_values(ssp.read_ssd(exported.ssp))
    with CoSimulation.from_fmus(fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU, DETERMINISTIC,
                                step=STEP) as cosim:
        expected = {("plant", n, "controller", n) for n in cosim.system.to_controller}
        expected |= {("controller", n, "plant", n) for n in cosim.system.to_plant}
        assert connections == expected
        controller = cosim.controller
        assert cosim.system.shared_parameters
        for name in cosim.system.shared_parameters + ["solve_deadline", "sample_time"]:
            held = controller.get_value(name)
            assert values["controller"][name] == held, name
    assert values["controller"]["sample_time"] == STEP
    assert values["plant"] == {}
    step = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                     "osp:FixedStepAlgorithm", ssp.NAMESPACES)
    assert float(step.get("baseStepSize")) == STEP


def test_osp_structure_matches_the_ssd(exported, fmu_dir):
    osp = exported.osp.read_bytes()
    assert exported.osp.parent == exported.ssp.parent
    assert ssp.osp_start_values(osp) == ssp.ssd_start_values(ssp.read_ssd(exported.ssp))
    ns = {"osp": ssp.OSP_NAMESPACE}
    root = ET.fromstring(osp)
    assert float(root.findtext("osp:BaseStepSize", namespaces=ns)) == STEP
    assert root.findtext("osp:Algorithm", namespaces=ns) == "fixedStep"
    fmus = {"plant": PLANT_FMU, "controller": CONTROLLER_FMU}
    for simulator in root.iterfind("osp:Simulators/osp:Simulator", ns):
        fmu = (exported.osp.parent / simulator.get("source")).resolve()
        assert fmu == (fmu_dir / fmus[simulator.get("name")]).resolve()
    pairs = {tuple((v.get("simulator"), v.get("name")) for v in c.iterfind("osp:Variable", ns))
             for c in root.iterfind("osp:Connections/osp:VariableConnection", ns)}
    ssd_pairs = {((c.start_element, c.start_connector), (c.end_element, c.end_connector))
                 for c in exported.system.connections}
    assert pairs == ssd_pairs


# ------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(("parameters", "message"), [
    ({"no_such_parameter": 1.0}, "no FMU has a parameter or input named no_such_parameter"),
    ({"force_threshold": "high"}, "controller.force_threshold: 'high' is not a number"),
    ({"sqp_iterations": 1.5}, "controller.sqp_iterations: 1.5 is not a whole number"),
    ({"use_external_excitation": "maybe"}, "is not a Boolean"),
])
def test_export_refuses_bad_start_values(fmu_dir, tmp_path, parameters, message):
    with pytest.raises(MasterError) as caught:
        ssp.export_ssp(tmp_path / "x.ssp", fmu_dir, parameters)
    assert message in str(caught.value)
    assert not (tmp_path / "x.ssp").exists()


def test_export_refuses_a_name_that_libcosim_would_not_unpack(fmu_dir, tmp_path):
    with pytest.raises(ssp.SspError, match="must end in .ssp"):
        ssp.export_ssp(tmp_path / "x.zip", fmu_dir)


def test_export_ssp_command(fmu_dir, tmp_path, capsys):
    out = tmp_path / "dist" / "Hopping.ssp"
    code = cli_main(["export-ssp", "--fmu-dir", str(fmu_dir), "--out", str(out), "--set",
                     "force_threshold=1450", "--stop-time", "4"])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert printed.out.split() == [str(out), str(out.parent / ssp.OSP_FILE)]
    ssd = ssp.read_ssd(out)
    assert ssp.ssd_start_values(ssd)["controller"]["force_threshold"] == 1450.0
    assert ssp.osp_start_values((out.parent / ssp.OSP_FILE).read_bytes()) == ssp.ssd_start_values(ssd)
    assert ET.fromstring(ssd).find("ssd:DefaultExperiment", ssp.NAMESPACES).get("stopTime") == "4.0"
    assert ssp.validate_ssd(ssd) == []


@pytest.mark.parametrize(("argv", "code", "message"), [
    (["--set", "nope=1"], 1, "error: no FMU has a parameter or input named nope"),
    (["--set", "force_threshold"], 2, "is not NAME=VALUE"),
    (["--step", "-1"], 2, "out of range"),
    (["--out", "package.zip"], 1, "must end in .ssp"),
])
def test_export_ssp_command_bad_input_is_one_line(fmu_dir, tmp_path, capsys, argv, code, message):
    argv = ["--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "a.ssp"), *argv]
    try:
        result = cli_main(["export-ssp", *argv])
    except SystemExit as exc:      # argparse errors exit with the usage code
        result = exc.code
    assert result == code
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


# ------------------------------------------------------------------------------------ non-Python host
C_HOST_SOURCE = Path(__file__).with_name("pythonfmu_c_host.c")


@pytest.fixture(scope="session")
def c_host(tmp_path_factory) -> Path:
    return compile_c_host(C_HOST_SOURCE, tmp_path_factory.mktemp("c_host"))


def c_host_command(c_host: Path, fmu_dir: Path, folder: Path, duration: float,
                   controller_reals: dict[str, float]) -> list[str]:
    from fmpy import read_model_description

    system = describe_system(fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU, controller_reals,
                             step=STEP)
    args = [str(c_host), str(round(duration / STEP)), repr(STEP)]
    vrs = {}
    for component in system.components:
        description = read_model_description(str(component.fmu))
        target = folder / component.name
        with zipfile.ZipFile(component.fmu) as archive:
            archive.extractall(target)
        args += [str(target), component.model_identifier, description.guid]
        vrs[component.name] = {v.name: v.valueReference for v in description.modelVariables}
    to_controller = [c for c in system.connections if c.end_element == "controller"]
    to_plant = [c for c in system.connections if c.end_element == "plant"]
    assert to_controller[0].start_connector == "tendon_force" and len(to_plant) == 1
    args.append(str(len(to_controller)))
    for c in to_controller:
        args += [str(vrs["plant"][c.start_connector]), str(vrs["controller"][c.end_connector])]
    feed = to_plant[0]
    args += [str(vrs["controller"][feed.start_connector]), str(vrs["plant"][feed.end_connector]),
             str(vrs["plant"]["tendon_force"]), str(len(controller_reals))]
    for name, value in controller_reals.items():
        args += [str(vrs["controller"][name]), repr(float(value))]
    return args


def test_fmus_run_in_a_non_python_host_with_the_documented_environment(c_host, fmu_dir, ours, tmp_path):
    """A C host (Gauss-Seidel, as our master) with LD_PRELOAD, PYTHONHOME and PYTHONPATH:
    the same peaks as our Gauss-Seidel run, and exit code 0."""
    command = c_host_command(c_host, fmu_dir, tmp_path, DURATION, DETERMINISTIC)
    done = subprocess.run(command, capture_output=True, text=True, env=c_host_environment(),
                          timeout=600, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr
    fields = dict(item.split("=") for item in done.stdout.split())
    assert int(fields["steps"]) == round(DURATION / STEP)
    reference = ours["gauss-seidel"]
    for name in PEAKS:
        assert float(fields[f"peak_{name}"]) == pytest.approx(float(np.max(reference[name])), rel=1e-9)


#: the exit report when the FMUs' exit handler finalised the interpreter (fmu_src.fmi.lifetime)
EARLY = "finalised inside exit(), before the static destructors (finalizePythonInterpreter)"


@pytest.mark.parametrize(("options", "report"), [
    (["--no-finalize"], "0 CasADi objects alive, 0 of 2 FMU instances live; " + EARLY),
    (["--no-finalize", "--abandon"], "2 of 2 FMU instances live; " + EARLY),
    ([], "0 CasADi objects alive, 0 of 2 FMU instances live; finalised before exit()"),
], ids=["no-finalize", "no-finalize-abandoned", "finalized-by-the-host"])
def test_a_c_host_exits_cleanly_however_python_is_finalised(c_host, fmu_dir, ours, tmp_path, options,
                                                           report):
    """A C host that never calls finalizePythonInterpreter (Simulink, Dymola, OMSimulator, the
    FMU Compliance Checker): left to PythonFMU, the interpreter would be finalised inside exit()
    after CasADi's static destructors, and PythonFMU's unload hook would then write into freed
    memory (its issue #229). The FMUs make exit() finalise it first, before the static
    destructors. Both FMUs in one process: exit code 0, the same peaks, and (the FMUs' exit
    report) no CasADi object left for that finalisation and the finalisation at that point. With
    --abandon the host neither terminates nor frees (as FMI 2.0 demands after fmi2Fatal): the
    objects are still alive at exit and are destroyed while CasADi still works. A host that
    calls finalizePythonInterpreter finalises before exit(), while everything still works."""
    command = c_host_command(c_host, fmu_dir, tmp_path, DURATION, DETERMINISTIC)
    command[1:1] = options
    env = {**c_host_environment(), EXIT_REPORT_VARIABLE: "1"}
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-3000:]
    fields = dict(item.split("=") for item in done.stdout.split())
    assert int(fields["steps"]) == round(DURATION / STEP)
    for name in PEAKS:
        assert float(fields[f"peak_{name}"]) == pytest.approx(
            float(np.max(ours["gauss-seidel"][name])), rel=1e-9)
    lines = [line for line in done.stderr.splitlines() if line.startswith("fmu_src.fmi.lifetime")]
    assert len(lines) == 1 and report in lines[0], done.stderr[-3000:]
    if "--abandon" in options:   # kept alive, not destroyed: there were some to keep
        alive = int(lines[0].split(" at interpreter exit ")[1].split()[0])
        assert alive > 0, lines[0]


def test_non_python_host_without_libpython_fails_at_load(c_host, fmu_dir, tmp_path):
    command = c_host_command(c_host, fmu_dir, tmp_path, 0.01, DETERMINISTIC)
    env = {k: v for k, v in c_host_environment().items() if k != "LD_PRELOAD"}
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 1
    assert "undefined symbol: _Py" in done.stderr
