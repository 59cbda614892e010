"""The FMU Compliance Checker (a C host that knows nothing of PythonFMU) on all four FMUs.

Each FMU is driven by inputs recorded from a closed loop of our master (the plant gets the
NMPC's commands, the controllers get the plant's outputs), stepped at 1 ms with every step
written (``-n 0``) to an output file (``-o``: on stdout a crash at exit would truncate it).
Every run must exit with status 0 (a segfault at exit is status 139 even after a clean summary),
report 0 errors and write every row. The PythonFMU FMUs must also leave no CasADi object for
the interpreter's finalisation (``fmu_src.fmi.lifetime``'s exit report): in a C host that
finalisation runs after CasADi's static destructors, and destroying a CasADi object then is
the segfault. Skipped with a message when the checker (``../shared/tools/fmucheck``, or
``$FMUCHECK``) is absent.
"""

from __future__ import annotations

import csv
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.master import CoSimulation
from fmu_src.fmi.lifetime import EXIT_REPORT_VARIABLE
from tests.c_hosts import c_host_environment

ROOT = Path(__file__).resolve().parents[1]
FMUCHECK = Path(os.environ.get("FMUCHECK") or ROOT / "../shared/tools/fmucheck/fmuCheck.linux64")
STEP = 1e-3
DURATION = 1.0     # two and a half hops: stance, push-off, flight
RUNS = 5
PYTHONFMU_FMUS = ("MtuLegPlant", "TendonForceNmpc", "TendonForcePd")
NATIVE_FMUS = ("MtuLegPlantNative", "TendonForceNmpcNative")


@pytest.fixture(scope="module")
def checker() -> Path:
    if not FMUCHECK.is_file():
        pytest.skip(f"the FMU Compliance Checker is not at {FMUCHECK} (set FMUCHECK to use another)")
    return FMUCHECK.resolve()


@pytest.fixture(scope="module")
def fmus(plant_fmu, controller_fmu, pd_fmu, native_fmus) -> dict[str, Path]:
    """The run's FMUs by name, PythonFMU and native (tests/conftest.py)."""
    return {**{p.stem: p for p in (plant_fmu, controller_fmu, pd_fmu)}, **native_fmus}


@pytest.fixture(scope="module")
def recorded(fmus) -> dict[str, np.ndarray]:
    """A closed loop of our master (pythonfmu plant + NMPC, no solve deadline: deterministic)."""
    with CoSimulation.from_fmus(fmus["MtuLegPlant"], fmus["TendonForceNmpc"],
                                {"solve_deadline": 0.0}, step=STEP) as loop:
        return loop.run(DURATION).columns


def write_inputs(fmu: Path, recorded: dict[str, np.ndarray], path: Path) -> list[str]:
    """The FMU's inputs that the closed loop recorded, as the checker's input CSV."""
    inputs = [v.name for v in read_model_description(str(fmu)).modelVariables
              if v.causality == "input" and v.name in recorded]
    assert inputs, f"{fmu.name}: no recorded input"
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time", *inputs])
        for k in range(len(recorded["time"])):
            writer.writerow([repr(float(recorded[name][k])) for name in ("time", *inputs)])
    return inputs


def read_output(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.mark.parametrize("name", PYTHONFMU_FMUS + NATIVE_FMUS)
def test_the_checker_runs_each_fmu_to_a_clean_exit(checker, fmus, recorded, name, tmp_path):
    fmu = fmus[name]
    inputs = tmp_path / "inputs.csv"
    write_inputs(fmu, recorded, inputs)
    outputs = [v.name for v in read_model_description(str(fmu)).modelVariables
               if v.causality == "output"]
    n = round(DURATION / STEP)
    for run in range(RUNS):
        out = tmp_path / f"out{run}.csv"
        done = subprocess.run([str(checker), "-h", repr(STEP), "-s", repr(DURATION), "-l", "3",
                               "-n", "0", "-i", str(inputs), "-o", str(out), "-t", str(tmp_path),
                               str(fmu)], capture_output=True, text=True, timeout=300,
                              env=c_host_environment(**{EXIT_REPORT_VARIABLE: "1"}), stdin=subprocess.DEVNULL)
        log = done.stdout + done.stderr
        assert done.returncode == 0, f"run {run + 1}: exit status {done.returncode}\n{log[-3000:]}"
        assert "\t0 Error(s)" in log and "FMU reported:\n\t0 warning(s) and error(s)" in log, log
        if name in PYTHONFMU_FMUS:
            report = [line for line in log.splitlines() if line.startswith("fmu_src.fmi.lifetime")]
            assert len(report) == 1 and report[0].startswith(
                "fmu_src.fmi.lifetime: at interpreter exit 0 CasADi objects alive, 0 of 1 FMU "
                "instances live; finalised inside exit(), before the static destructors "
                "(finalizePythonInterpreter)"), log[-3000:]
        header, rows = read_output(out)
        assert header == ["time", *outputs]
        assert rows.shape == (n + 1, len(header))                 # every step, nothing cut off
        np.testing.assert_allclose(rows[:, 0], np.arange(n + 1) * STEP, rtol=0, atol=1e-9)
        assert np.all(np.isfinite(rows))
    if name.startswith("MtuLegPlant"):
        # driven by the loop's commands, the plant retraces the loop (both step at the same
        # points with the same held inputs; the checker accumulates its time)
        column = header.index("tendon_force")
        np.testing.assert_allclose(rows[:, column], recorded["tendon_force"], rtol=1e-6, atol=1e-6)
    else:
        command = rows[:, header.index("actuator_force")]
        assert np.all((command >= 0.0) & (command <= 1000.0))
        assert command.max() > 0.0          # it acted on the recorded hops


# ------------------------------------------------------------------------------------------------
# valgrind
# ------------------------------------------------------------------------------------------------

def valgrind_errors(log: str) -> list[str]:
    """The error blocks of a valgrind log (each: the "Invalid ..." line and its stack)."""
    blocks, current = [], None
    for line in log.splitlines():
        text = line.split("== ", 1)[-1] if line.startswith("==") else line
        if text.startswith(("Invalid ", "Jump to the invalid", "Conditional jump", "Use of uninit",
                            "Mismatched free", "Syscall param")):
            current = [text]
            blocks.append(current)
        elif current is not None and text.strip():
            current.append(text)
        else:
            current = None
    return ["\n".join(block) for block in blocks]


@pytest.mark.slow
@pytest.mark.parametrize("name", PYTHONFMU_FMUS)
def test_the_checker_under_valgrind_sees_no_invalid_access(
        checker, fmus, recorded, name, tmp_path):
    """Under valgrind (PYTHONMALLOC=malloc) the checker's run of a PythonFMU FMU touches no freed
    or invalid memory: not CasADi's destroyed statics, not the second release of scipy's _uarray
    exception type (its static destructor, then its module's m_free), not PythonFMU's own #229
    (its unload hook assigning to the destroyed shared_ptr<PyState>): the FMUs have exit()
    finalise the interpreter before any of those static destructors."""
    import shutil

    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed")
    inputs = tmp_path / "inputs.csv"
    write_inputs(fmus[name], recorded, inputs)
    log = tmp_path / "valgrind.log"
    done = subprocess.run(["valgrind", f"--log-file={log}",
                           "--suppressions=" + str(ROOT / "tests" / "valgrind-python.supp"),
                           str(checker), "-h", repr(STEP), "-s", "0.02", "-l", "3", "-n", "0",
                           "-i", str(inputs), "-o", str(tmp_path / "out.csv"), "-t", str(tmp_path),
                           str(fmus[name])], capture_output=True, text=True, timeout=3600,
                          env=c_host_environment(**{EXIT_REPORT_VARIABLE: "1", "PYTHONMALLOC": "malloc"}),
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, (done.returncode, done.stdout[-2000:], done.stderr[-2000:])
    errors = valgrind_errors(log.read_text())
    assert not errors, "\n\n".join(errors[:5])
