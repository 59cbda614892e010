"""The plant + NMPC system, unchanged FMUs, run by other co-simulation masters than ours.

Each runner returns a :class:`MasterRun` with the time series of ``tendon_force`` (plant output),
``actuator_force`` (controller output) and ``excitation`` (plant output), sampled after every
communication step
(t = h, 2h, ..., duration):

=================  ==========================================================================
``libcosim-api``   libcosimpy (OSP libcosim): slaves, connections and initial values by API
``libcosim-osp``   libcosimpy from the ``OspSystemStructure.xml`` of :func:`cosim.export.ssp.export_ssp`
``libcosim-ssp``   libcosimpy ``from_ssp_file`` on the ``.ssp``; step from its DefaultExperiment
``fmpy-ssp``       ``fmpy.ssp.simulation.simulate_ssp`` on the ``.ssp``
``ecos-api``       ecospy: simulation structure and parameter set by API
``ecos-ssp``       ecospy from the ``.ssp``
=================  ==========================================================================

All of them step in **Jacobi** order: every FMU steps from the values exchanged at t_k, so the
plant sees the controller output of the previous step (one step, 1 ms, of extra loop delay).
Compare them with ``CoSimulation(..., order="jacobi")``.

Every runner first checks that the master applied each start value of the system (libcosim
only logs a warning for a parameter it cannot set), where the master can read values back.

Crashes of a native master kill the process, so :func:`run_in_subprocess` runs one master in a
child process (``python -m cosim other-master MASTER ...``) and reports its exit code.
:mod:`cosim.master.exit_guard` is installed here: PythonFMU's exit crash (issue #229) does not hit
these processes.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.arguments import DefaultsHelpFormatter, parse_assignment
from cosim.defaults import CONTROLLER_FMU, EXIT_UNAVAILABLE, PLANT_FMU, STEP
from cosim.errors import UserError
from cosim.export.ssp import PARAMETER_SET, osp_start_values, read_ssd, ssd_start_values
from cosim.files import output_file_folder
from cosim.master import exit_guard
from cosim.master.system import CONTROLLER as CONTROLLER_INSTANCE
from cosim.master.system import PLANT as PLANT_INSTANCE
from cosim.master.system import System, describe_system

exit_guard.install()

#: Recorded variable -> the instance whose output it is.
RECORDED = {"tendon_force": PLANT_INSTANCE, "actuator_force": CONTROLLER_INSTANCE,
            "excitation": PLANT_INSTANCE}
API_MASTERS = ("libcosim-api", "ecos-api")
SSP_MASTERS = ("libcosim-ssp", "fmpy-ssp", "ecos-ssp")
OSP_MASTERS = ("libcosim-osp",)
MASTERS = ("libcosim-api", "libcosim-osp", "libcosim-ssp", "fmpy-ssp", "ecos-api", "ecos-ssp")
NS_PER_S = 1_000_000_000           # libcosim's time unit is the nanosecond

StartValues = Mapping[str, Mapping[str, float | int | bool | str]]


class OtherMasterError(UserError, RuntimeError):
    """A run that failed in another master (one line)."""


class MasterUnavailable(OtherMasterError):
    """The master's Python package, or a system library it needs, is not installed."""

    exit_code = EXIT_UNAVAILABLE


@dataclass
class MasterRun:
    """Time series of one run (time first) and how it went."""

    master: str
    columns: dict[str, np.ndarray]
    wall_time: float
    checked_start_values: int = 0

    def peak(self, name: str) -> float:
        return float(np.max(self.columns[name]))


def _steps(duration: float, step: float) -> int:
    n = int(round(duration / step))
    if n < 1 or not math.isclose(n * step, duration, rel_tol=1e-9, abs_tol=1e-12):
        raise OtherMasterError(f"duration = {duration!r} is not a positive multiple of the step {step!r} s")
    return n


def _run_result(master: str, times: Iterable[float], values: Mapping[str, list[float]], wall: float,
                checked: int) -> MasterRun:
    columns = {"time": np.asarray(list(times), dtype=float)}
    columns.update({name: np.asarray(series, dtype=float) for name, series in values.items()})
    return MasterRun(master, columns, wall, checked)


def _same(expected: float | int | bool | str, actual: object) -> bool:
    if isinstance(actual, bytes):
        actual = actual.decode()
    if isinstance(expected, bool):
        return bool(actual) == expected
    if isinstance(expected, (int, float)):
        return math.isclose(float(actual), float(expected), rel_tol=1e-12, abs_tol=0.0)  # type: ignore[arg-type]
    return str(actual) == expected


def _check_start_values(master: str, expected: StartValues,
                        read: Callable[[str, str, float | int | bool | str], object]) -> int:
    """Compare every start value with what the master reads back; returns how many were checked."""
    wrong = []
    count = 0
    for instance, values in expected.items():
        for name, value in values.items():
            actual = read(instance, name, value)
            count += 1
            if not _same(value, actual):
                wrong.append(f"{instance}.{name} = {actual!r} (expected {value!r})")
    if wrong:
        raise OtherMasterError(f"{master} did not apply the start values: " + "; ".join(wrong))
    return count


# ------------------------------------------------------------------------------------ libcosim
def _libcosim():
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except (ImportError, OSError) as exc:
        raise MasterUnavailable(f"libcosimpy is not usable ({exc}); pip install libcosimpy") from None
    log_output_level(CosimLogLevel.WARNING)
    return CosimExecution, CosimObserver, CosimLocalSlave


def _libcosim_last_error() -> str:
    from libcosimpy._internal import get_last_error_message

    try:
        return get_last_error_message() or "no message"
    except Exception:  # noqa: BLE001 - the message is best effort
        return "no message"


def _libcosim_variables(execution, index: int) -> dict[str, int]:
    return {v.name.decode(): v.reference for v in execution.slave_variables(index)}


def _libcosim_run(master: str, execution, duration: float, step: float, expected: StartValues) -> MasterRun:
    _, CosimObserver, _ = _libcosim()
    indices = {}
    for instance in (PLANT_INSTANCE, CONTROLLER_INSTANCE):
        index = execution.slave_index_from_instance_name(instance)
        if index is None or index < 0:
            raise OtherMasterError(f"{master}: no slave named {instance}")
        indices[instance] = index
    references = {instance: _libcosim_variables(execution, index) for instance, index in indices.items()}
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    recorded = {name: (indices[instance], references[instance][name]) for name, instance in RECORDED.items()}
    n = _steps(duration, step)
    times: list[float] = []
    values: dict[str, list[float]] = {name: [] for name in RECORDED}
    start = time.perf_counter()
    for k in range(1, n + 1):
        if not execution.step(1):
            raise OtherMasterError(f"{master}: step {k} (t = {(k - 1) * step:.6f} s) failed: "
                                   f"{_libcosim_last_error()}")
        times.append(k * step)
        for name, (index, reference) in recorded.items():
            values[name].append(observer.last_real_values(index, [reference])[0])
        if k == 1:
            checked = _check_start_values(master, expected, lambda i, v, x: _libcosim_read(
                observer, indices[i], references[i][v], x))
    wall = time.perf_counter() - start
    status = execution.status()
    if status.current_time != n * round(step * NS_PER_S):
        raise OtherMasterError(f"{master}: stopped at {status.current_time} ns, expected "
                               f"{n * round(step * NS_PER_S)} ns")
    return _run_result(master, times, values, wall, checked)


def _libcosim_read(observer, index: int, reference: int, like: float | int | bool | str) -> object:
    if isinstance(like, bool):
        return observer.last_boolean_values(index, [reference])[0]
    if isinstance(like, int):
        return observer.last_integer_values(index, [reference])[0]
    if isinstance(like, float):
        return observer.last_real_values(index, [reference])[0]
    return observer.last_string_values(index, [reference])[0]


def run_libcosim_api(system: System, duration: float) -> MasterRun:
    """libcosim through its API: one local slave per FMU, connections and start values set by call."""
    CosimExecution, _, CosimLocalSlave = _libcosim()
    step_ns = round(system.step * NS_PER_S)
    execution = CosimExecution.from_step_size(step_size=step_ns)
    indices: dict[str, int] = {}
    for component in system.components:
        index = execution.add_local_slave(CosimLocalSlave(fmu_path=str(component.fmu.resolve()),
                                                          instance_name=component.name))
        if index < 0:
            raise OtherMasterError(f"libcosim-api: cannot load {component.fmu}: {_libcosim_last_error()}")
        indices[component.name] = index
    references = {name: _libcosim_variables(execution, index) for name, index in indices.items()}
    from libcosimpy.CosimConstants import success

    for c in system.connections:
        # returns the C status code (0: success), not a bool as the initial-value setters do
        code = execution.connect_real_variables(indices[c.start_element],
                                                references[c.start_element][c.start_connector],
                                                indices[c.end_element],
                                                references[c.end_element][c.end_connector])
        if code != success:
            raise OtherMasterError(f"libcosim-api: cannot connect {c.start_element}.{c.start_connector} "
                                   f"to {c.end_element}.{c.end_connector}: {_libcosim_last_error()}")
    setters = {bool: execution.boolean_initial_value, int: execution.integer_initial_value,
               float: execution.real_initial_value, str: execution.string_initial_value}
    expected = {c.name: dict(c.start_values) for c in system.components}
    for component in system.components:
        for name, value in component.start_values.items():
            if not setters[type(value)](indices[component.name], references[component.name][name], value):
                raise OtherMasterError(f"libcosim-api: cannot set {component.name}.{name} = {value!r}: "
                                       f"{_libcosim_last_error()}")
    return _libcosim_run("libcosim-api", execution, duration, system.step, expected)


def run_libcosim_osp(osp_file: Path, duration: float) -> MasterRun:
    """libcosim from an ``OspSystemStructure.xml`` (FMU sources relative to the file)."""
    CosimExecution, _, _ = _libcosim()
    osp_file = Path(osp_file)
    text = _read_bytes(osp_file)
    try:
        execution = CosimExecution.from_osp_config_file(str(osp_file.resolve()))
    except AssertionError as exc:
        raise OtherMasterError(f"libcosim-osp: cannot load {osp_file}: {exc}") from None
    from xml.etree import ElementTree as ET

    from cosim.export.ssp import OSP_NAMESPACE

    base = ET.fromstring(text).findtext(f"{{{OSP_NAMESPACE}}}BaseStepSize")
    step = float(base) if base else STEP
    return _libcosim_run("libcosim-osp", execution, duration, step, osp_start_values(text))


def run_libcosim_ssp(ssp_file: Path, duration: float) -> MasterRun:
    """libcosim ``from_ssp_file`` on the package; the step comes from its DefaultExperiment
    (OSP fixed-step annotation), so this also checks that annotation."""
    CosimExecution, _, _ = _libcosim()
    ssp_file = Path(ssp_file)
    ssd = _read_ssd(ssp_file)
    try:
        execution = CosimExecution.from_ssp_file(str(ssp_file.resolve()))
    except AssertionError as exc:
        raise OtherMasterError(f"libcosim-ssp: cannot load {ssp_file}: {exc}: "
                               f"{_libcosim_last_error()}") from None
    return _libcosim_run("libcosim-ssp", execution, duration, _ssd_step(ssd), ssd_start_values(ssd))


def _ssd_step(ssd: bytes) -> float:
    from xml.etree import ElementTree as ET

    from cosim.export.ssp import NAMESPACES

    node = ET.fromstring(ssd).find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                                   "osp:FixedStepAlgorithm", NAMESPACES)
    if node is None or node.get("baseStepSize") is None:
        raise OtherMasterError("the SSD has no fixed-step annotation (DefaultExperiment)")
    return float(node.get("baseStepSize"))


def _read_bytes(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise OtherMasterError(f"cannot read {path}: {exc.strerror or exc}") from None


def _read_ssd(ssp_file: Path) -> bytes:
    try:
        return read_ssd(ssp_file)
    except (OSError, KeyError, ValueError) as exc:
        raise OtherMasterError(f"cannot read the SystemStructure.ssd of {ssp_file}: {exc}") from None


# ------------------------------------------------------------------------------------ fmpy.ssp
def fmpy_parameter_set(ssp_file: Path):
    """The inline parameter bindings of the package as one ``fmpy.ssp`` ParameterSet.

    ``simulate_ssp`` does not apply an SSD's bindings by itself; it takes a ParameterSet whose
    names are prefixed with the component name. Its setter cannot set Strings and reads a
    Boolean as ``value != 0.0``, so Booleans are passed as 1.0/0.0 and Strings are refused.
    """
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd

    ssd = read_ssd(str(ssp_file))       # validates against the SSP 1.0 XSD
    parameter_set = ParameterSet(name=PARAMETER_SET)
    for component in find_components(ssd.system):
        for binding in component.parameterBindings:
            for values in binding.parameterValues:
                for p in values.parameters:
                    if p.type == "String":
                        raise OtherMasterError(f"fmpy-ssp cannot set the String parameter "
                                               f"{component.name}.{p.name}")
                    if p.type == "Boolean":
                        value: float | int = 1.0 if str(p.value).strip().lower() in ("true", "1") else 0.0
                    elif p.type == "Integer":
                        value = int(p.value)
                    else:
                        value = float(p.value)
                    parameter_set.parameters.append(
                        Parameter(name=f"{component.name}.{p.name}", type=p.type, value=value))
    return parameter_set


def run_fmpy_ssp(ssp_file: Path, duration: float, step: float | None = None) -> MasterRun:
    """``fmpy.ssp.simulation.simulate_ssp`` on the package.

    fmpy.ssp records each row at the start time of the step it has just taken, with the values
    after the step, and advances time by adding the step (float drift); rows are re-timed to
    the end of their step and cut at ``duration``. Its connectors start at 0.0, so in the first
    step the controller sees zero inputs and the plant a zero actuator force.
    """
    from fmpy.ssp.simulation import simulate_ssp

    ssp_file = Path(ssp_file)
    ssd = _read_ssd(ssp_file)
    step = _ssd_step(ssd) if step is None else step
    n = _steps(duration, step)
    try:
        parameters = fmpy_parameter_set(ssp_file)
    except OtherMasterError:
        raise
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception for schema problems
        raise OtherMasterError(f"fmpy-ssp cannot read {ssp_file}: {exc}") from None
    start = time.perf_counter()
    try:
        rows = simulate_ssp(str(ssp_file), stop_time=duration, step_size=step, parameter_set=parameters)
    except Exception as exc:  # noqa: BLE001 - fmpy reports FMU and SSD problems as Exception
        raise OtherMasterError(f"fmpy-ssp failed: {exc}") from None
    wall = time.perf_counter() - start
    if len(rows) < n:
        raise OtherMasterError(f"fmpy-ssp stopped after {len(rows)} of {n} steps")
    rows = rows[:n]
    values = {name: list(rows[f"{instance}.{name}"]) for name, instance in RECORDED.items()}
    times = [(k + 1) * step for k in range(n)]
    return _run_result("fmpy-ssp", times, values, wall, 0)


# ------------------------------------------------------------------------------------ ecos
def _ecos():
    try:
        from ecospy import EcosSimulation, EcosSimulationStructure
        from ecospy.lib import EcosLib
    except (ImportError, OSError) as exc:
        raise MasterUnavailable(f"ecospy is not usable ({exc}); pip install ecospy, and on "
                                f"Debian/Ubuntu apt-get install libtbb12") from None
    EcosLib.set_log_level("warn")
    return EcosSimulation, EcosSimulationStructure, EcosLib


def _ecos_run(master: str, simulation, duration: float, step: float, expected: StartValues) -> MasterRun:
    _, _, EcosLib = _ecos()
    if not simulation.init(parameter_set=PARAMETER_SET if any(expected.values()) else None):
        raise OtherMasterError(f"{master}: initialisation failed: {EcosLib.get_last_error()}")
    getters = {bool: simulation.get_bool, int: simulation.get_integer, float: simulation.get_real,
               str: simulation.get_string}
    checked = _check_start_values(master, expected,
                                  lambda i, v, x: getters[type(x)](f"{i}::{v}"))
    n = _steps(duration, step)
    identifiers = {name: f"{instance}::{name}" for name, instance in RECORDED.items()}
    times: list[float] = []
    values: dict[str, list[float]] = {name: [] for name in RECORDED}
    start = time.perf_counter()
    try:
        for k in range(1, n + 1):
            simulation.step(1)
            times.append(k * step)
            for name, identifier in identifiers.items():
                values[name].append(simulation.get_real(identifier))
        now = simulation.get_time()
        simulation.terminate()
    except Exception as exc:  # noqa: BLE001 - ecospy raises plain Exception with the library message
        raise OtherMasterError(f"{master} failed: {exc}") from None
    wall = time.perf_counter() - start
    if not math.isclose(now, n * step, rel_tol=1e-9, abs_tol=1e-9):
        raise OtherMasterError(f"{master}: stopped at t = {now} s, expected {n * step} s")
    return _run_result(master, times, values, wall, checked)


def run_ecos_api(system: System, duration: float) -> MasterRun:
    """ecos through its API: models, real connections and one named parameter set."""
    EcosSimulation, EcosSimulationStructure, EcosLib = _ecos()
    expected = {c.name: dict(c.start_values) for c in system.components}
    with EcosSimulationStructure() as structure:
        for component in system.components:
            try:
                structure.add_model(component.name, str(component.fmu.resolve()))
            except Exception as exc:  # noqa: BLE001 - ecospy raises plain Exception
                raise OtherMasterError(f"ecos-api: cannot load {component.fmu}: {exc}") from None
        for c in system.connections:
            structure.make_real_connection(f"{c.start_element}::{c.start_connector}",
                                           f"{c.end_element}::{c.end_connector}")
        parameters = {f"{c.name}::{name}": value for c in system.components
                      for name, value in c.start_values.items()}
        if parameters and not structure.add_parameter_set(PARAMETER_SET, parameters):
            raise OtherMasterError(f"ecos-api: cannot add the parameter set: {EcosLib.get_last_error()}")
        try:
            simulation = EcosSimulation(structure=structure, step_size=system.step)
        except Exception as exc:  # noqa: BLE001
            raise OtherMasterError(f"ecos-api: cannot create the simulation: {exc}") from None
        with simulation:
            return _ecos_run("ecos-api", simulation, duration, system.step, expected)


def run_ecos_ssp(ssp_file: Path, duration: float, step: float | None = None) -> MasterRun:
    """ecos from the package (parameter set selected by name).

    ecos unpacks the package into ``$TMPDIR/ecos_ssp_*`` and never removes it (ecospy 0.7.2), so
    it unpacks into a private temporary folder here that is removed after the run.
    """
    EcosSimulation, _, _ = _ecos()
    ssp_file = Path(ssp_file)
    ssd = _read_ssd(ssp_file)
    step = _ssd_step(ssd) if step is None else step
    with tempfile.TemporaryDirectory(prefix="ecos_ssp_") as private:
        saved = os.environ.get("TMPDIR")
        os.environ["TMPDIR"] = private          # read by the library when it unpacks
        try:
            simulation = EcosSimulation(ssp_path=str(ssp_file.resolve()), step_size=step)
        except Exception as exc:  # noqa: BLE001
            raise OtherMasterError(f"ecos-ssp: cannot load {ssp_file}: {exc}") from None
        finally:
            if saved is None:
                os.environ.pop("TMPDIR", None)
            else:
                os.environ["TMPDIR"] = saved
        with simulation:
            return _ecos_run("ecos-ssp", simulation, duration, step, ssd_start_values(ssd))


# ------------------------------------------------------------------------------------ dispatch
def run_master(master: str, duration: float, *, fmu_dir: Path | None = None,
               parameters: Mapping[str, object] | None = None, step: float = STEP,
               ssp_file: Path | None = None, osp_file: Path | None = None) -> MasterRun:
    """Run ``master`` (one of :data:`MASTERS`) in this process.

    API masters need ``fmu_dir`` (and ``parameters``, ``step``); ``libcosim-osp`` needs
    ``osp_file``; the SSP masters need ``ssp_file``.
    """
    if master in API_MASTERS:
        if fmu_dir is None:
            raise OtherMasterError(f"{master} needs the FMU folder")
        system = describe_system(Path(fmu_dir) / PLANT_FMU, Path(fmu_dir) / CONTROLLER_FMU,
                                 parameters, step=step)
        return (run_libcosim_api if master == "libcosim-api" else run_ecos_api)(system, duration)
    if master in OSP_MASTERS:
        if osp_file is None:
            raise OtherMasterError(f"{master} needs an OspSystemStructure.xml")
        return run_libcosim_osp(Path(osp_file), duration)
    if master in SSP_MASTERS:
        if ssp_file is None:
            raise OtherMasterError(f"{master} needs an .ssp package")
        runners = {"libcosim-ssp": run_libcosim_ssp, "fmpy-ssp": run_fmpy_ssp, "ecos-ssp": run_ecos_ssp}
        return runners[master](Path(ssp_file), duration)
    raise OtherMasterError(f"unknown master {master!r} (allowed: {', '.join(MASTERS)})")


def write_csv(run: MasterRun, path: Path) -> None:
    names = list(run.columns)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for row in zip(*(run.columns[n] for n in names), strict=True):
            writer.writerow([repr(float(v)) for v in row])


def read_csv(path: Path, master: str = "") -> MasterRun:
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    names = rows[0]
    data = np.array([[float(v) for v in row] for row in rows[1:]], dtype=float).reshape(-1, len(names))
    return MasterRun(master, {n: data[:, i] for i, n in enumerate(names)}, math.nan)


@dataclass
class SubprocessRun:
    """One master run in a child process: its exit code, its output and its series."""

    master: str
    returncode: int
    stdout: str
    stderr: str
    run: MasterRun | None = field(default=None)


def run_in_subprocess(master: str, duration: float, *, fmu_dir: Path | None = None,
                      parameters: Mapping[str, object] | None = None, step: float = STEP,
                      ssp_file: Path | None = None, osp_file: Path | None = None,
                      timeout: float = 600.0, env: Mapping[str, str] | None = None) -> SubprocessRun:
    """Run ``master`` in ``python -m cosim.export.other_masters``; a crash shows as a non-zero exit code."""
    with tempfile.TemporaryDirectory(prefix="other_master_") as folder:
        out = Path(folder) / "series.csv"
        command = [sys.executable, "-m", "cosim", "other-master", master, "--duration", repr(duration),
                   "--step", repr(step), "--out", str(out)]
        if fmu_dir is not None:
            command += ["--fmu-dir", str(fmu_dir)]
        if ssp_file is not None:
            command += ["--ssp", str(ssp_file)]
        if osp_file is not None:
            command += ["--osp", str(osp_file)]
        for name, value in (parameters or {}).items():
            command += ["--set", f"{name}={value}"]
        completed = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                                   env=dict(env) if env is not None else None, stdin=subprocess.DEVNULL)
        run = read_csv(out, master) if completed.returncode == 0 and out.is_file() else None
        return SubprocessRun(master, completed.returncode, completed.stdout, completed.stderr, run)




def add_parser(subparsers) -> None:
    # not listed in --help: the child process of run_in_subprocess (a crash of a native master
    # then ends that process, not the caller)
    parser = subparsers.add_parser(
        "other-master", formatter_class=DefaultsHelpFormatter,
        description="Run the plant + NMPC system in another co-simulation master and write time, "
                    "tendon_force and actuator_force to a CSV.")
    parser.add_argument("master", choices=MASTERS)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated time [s] (default 2)")
    parser.add_argument("--step", type=float, default=STEP,
                        help="communication step [s] of the API masters (default 0.001)")
    parser.add_argument("--fmu-dir", type=Path,
                        help="folder with the two FMUs (default: none; the API masters need it)")
    parser.add_argument("--ssp", type=Path,
                        help="the .ssp package (default: none; the SSP masters need it)")
    parser.add_argument("--osp", type=Path,
                        help="the OspSystemStructure.xml (default: none; libcosim-osp needs it)")
    parser.add_argument("--set", dest="assignments", metavar="NAME=VALUE", type=parse_assignment,
                        action="append", default=[],
                        help="a start value (API masters; repeatable; default: none)")
    parser.add_argument("--out", type=Path,
                        help="CSV of the time series (default: none, only the peaks are printed)")
    parser.set_defaults(execute=execute)


def execute(args) -> int:
    if args.out:
        output_file_folder(args.out, "result CSV")
    try:
        run = run_master(args.master, args.duration, fmu_dir=args.fmu_dir,
                         parameters=dict(args.assignments), step=args.step, ssp_file=args.ssp,
                         osp_file=args.osp)
        if args.out:
            write_csv(run, args.out)
    except OSError as exc:
        raise OtherMasterError(str(exc)) from None
    print(f"{run.master}: {len(run.columns['time'])} steps to t = {run.columns['time'][-1]:.6g} s in "
          f"{run.wall_time:.2f} s; peak tendon force {run.peak('tendon_force'):.6g} N, peak actuator "
          f"force {run.peak('actuator_force'):.6g} N; {run.checked_start_values} start values checked")
    return 0
