"""What docs/other-tools.md says about C hosts (issue 15, item 17), checked as written there.

- The controller's input CSV for the FMU Compliance Checker (the page's ``write_inputs.py``)
  and its command line (``-o``, not stdout) give 0 errors and every step in the output file; the
  plant's ``result.csv`` as it is (with ``fiber_length``) is refused by the checker.
- The ``rti`` solver in a host without ``gcc`` on its PATH (and nothing cached): initialisation
  is refused with one clear logged message, no traceback; without a writable cache, likewise.

The checker tests skip with a message when the checker (``../shared/tools/fmucheck``, or
``$FMUCHECK``) is absent; the exit status of the checker is ``tests/test_fmucheck.py``'s subject
(issue 15, item 1).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.export.pythonfmu import build_all
from cosim.master import CoSimulation, MasterError
from fmu_src import cache
from tests.c_hosts import c_host_environment

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "other-tools.md"
FMUCHECK = Path(os.environ.get("FMUCHECK") or ROOT / "../shared/tools/fmucheck/fmuCheck.linux64")
NO_COMPILER = ("the controller's C code cannot be built: the NMPC core needs a C compiler: 'gcc' was "
               "not found on PATH")
#: In a process that has loaded the NMPC core already (an earlier controller in a Python host),
#: the first thing to compile is the real-time solver of the structure, and it says so.
NO_COMPILER_FOR_THE_SOLVER = ("solver = 'rti' cannot be set up: the 'rti' solver needs a C compiler: "
                              "'gcc' was not found on PATH")


def documented_block(first_line: str) -> str:
    blocks = re.findall(r"```\w*\n(.*?)```", PAGE.read_text(encoding="utf-8"), re.S)
    chosen = [b for b in blocks if b.splitlines()[0].startswith(first_line)]
    assert len(chosen) == 1, f"one block starting with {first_line!r} in {PAGE.name}"
    return chosen[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with build/fmus/ (the project's FMUs) and the page's inputs.csv."""
    folder = tmp_path_factory.mktemp("c_host")
    build_all(folder / "build" / "fmus")
    (folder / "write_inputs.py").write_text(documented_block("# write_inputs.py"))
    done = subprocess.run([sys.executable, "write_inputs.py"], cwd=folder, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return folder


@pytest.fixture(scope="module")
def checker() -> Path:
    if not FMUCHECK.is_file():
        pytest.skip(f"the FMU Compliance Checker is not at {FMUCHECK} (set FMUCHECK to use another)")
    return FMUCHECK.resolve()


def documented_command(checker: Path) -> list[str]:
    lines = [line for line in documented_block("python write_inputs.py").splitlines()
             if line.startswith("fmuCheck.linux64")]
    assert len(lines) == 1
    return [str(checker), *shlex.split(lines[0])[1:]]


def check(command: list[str], cwd: Path, **env: str) -> tuple[subprocess.CompletedProcess, str]:
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=600,
                          env=c_host_environment(**env), stdin=subprocess.DEVNULL)
    return done, done.stdout + done.stderr


def test_the_documented_inputs_hold_only_controller_inputs(work):
    header = (work / "inputs.csv").read_text().splitlines()[0].split(",")
    assert header == ["time", "tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation"]
    assert len((work / "inputs.csv").read_text().splitlines()) == 2002   # 2 s at 1 ms, and the header


def test_the_documented_command_runs_the_controller_with_0_errors(checker, work):
    command = documented_command(checker)
    assert "-o" in command and command[command.index("-o") + 1] == "nmpc.csv"
    done, log = check(command, work)
    assert "FMU reported:\n\t0 warning(s) and error(s)" in log and "\t0 Error(s)" in log, log[-3000:]
    rows = (work / "nmpc.csv").read_text().splitlines()
    assert rows[0].replace('"', "").split(",")[:2] == ["time", "actuator_force"]
    times = [float(row.split(",")[0]) for row in rows[1:]]
    # every step written by -n 0, none cut off (the checker's accumulated time may add one step)
    assert len(times) >= 2001 and times[0] == 0.0 and times[-1] >= 2.0 - 1e-9, log[-2000:]
    assert max(abs(b - a - 1e-3) for a, b in zip(times[:-1], times[1:], strict=True)) < 1e-9


def test_a_plant_csv_with_fiber_length_is_refused_by_the_checker(checker, work):
    with CoSimulation.from_fmus(work / "build" / "fmus" / "MtuLegPlant.fmu", None) as plant:
        columns = plant.run(0.1).columns
    names = ["time", *[n for n in columns if n != "time"]]
    assert "fiber_length" in names
    (work / "plant.csv").write_text("\n".join(
        [",".join(names)] + [",".join(repr(float(columns[n][k])) for n in names)
                             for k in range(len(columns["time"]))]) + "\n")
    command = documented_command(checker)
    command[command.index("-i") + 1] = "plant.csv"
    command[command.index("-s") + 1] = "0.1"
    done, log = check(command, work)
    assert done.returncode != 0
    assert "Cannot find input variable 'fiber_length' in the model description" in log, log[-3000:]


def test_no_compiler_in_a_c_host_is_one_clear_logged_message(checker, work, tmp_path):
    command = documented_command(checker)
    command[command.index("-s") + 1] = "0.1"
    done, log = check(command, work, PATH=str(tmp_path / "no-bin"),
                      TENDON_FORCE_NMPC_CACHE=str(tmp_path / "empty-cache"))
    assert done.returncode != 0
    assert NO_COMPILER in log, log[-3000:]
    assert "Traceback" not in log, log[-3000:]


def test_no_compiler_under_our_master_is_one_clear_logged_message(work, tmp_path, monkeypatch):
    """The same refusal in a Python host: the FMU's log holds the one message, no traceback."""
    monkeypatch.setenv("PATH", str(tmp_path / "no-bin"))
    monkeypatch.setenv("TENDON_FORCE_NMPC_CACHE", str(tmp_path / "empty-cache"))
    records = []
    fmus = work / "build" / "fmus"
    with pytest.raises(MasterError) as failure:
        with CoSimulation.from_fmus(fmus / "MtuLegPlant.fmu", fmus / "TendonForceNmpc.fmu",
                                    echo_log=records.append) as loop:
            loop.run(0.01)
    message = next((m for m in (NO_COMPILER, NO_COMPILER_FOR_THE_SOLVER) if m in str(failure.value)),
                   None)
    assert message is not None, str(failure.value)
    # the process-unique instance name: "controller", or "controller#2" ... when another
    # instance of that name (a session fixture's) is alive in this test process
    logged = "\n".join(r.message for r in records if r.instance.split("#")[0] == "controller")
    assert message in logged and "Traceback" not in logged, logged


def test_an_unwritable_cache_falls_back_once_then_says_what_to_set(tmp_path, monkeypatch, capfd):
    blocker = tmp_path / "a-file"
    blocker.write_text("")          # a folder below a file cannot be made (also for root)
    monkeypatch.setenv("TENDON_FORCE_NMPC_CACHE", str(blocker / "cache"))
    fallback = tmp_path / "tmp" / "tendon-force-nmpc-user"
    monkeypatch.setattr(cache, "fallback_cache_root", lambda: fallback)
    monkeypatch.setattr(cache, "_FALLBACKS_SAID", set())
    assert cache.cache_root() == fallback
    assert cache.cache_root() == fallback
    err = capfd.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"note: the cache {blocker / 'cache'} cannot "
                                               f"be used") and str(fallback) in err[0], err
    monkeypatch.setattr(cache, "fallback_cache_root", lambda: blocker / "tmp")
    with pytest.raises(cache.CacheError, match="no writable folder for compiled code: .*"
                                               "set TENDON_FORCE_NMPC_CACHE to a writable folder"):
        cache.cache_root()
