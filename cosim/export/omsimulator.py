"""The exported SSP in OpenModelica's OMSimulator, from its command line.

OMSimulator is a C++ program; it is not a dependency of the project (its pip package downloads
prebuilt binaries while it builds). Point :func:`run_omsimulator` at an installation folder (the
one holding ``bin/OMSimulator``); it runs

    OMSimulator SYSTEM.ssp --stopTime=T --resultFile=RESULT.csv --tempDir=... --workingDir=...

in a child process and returns its exit code, its log (errors and warnings picked out) and the
recorded series. OMSimulator's exit status stays 0 when an FMU refuses a step: read the log
(:attr:`OmsRun.errors`), not only the status.

OMSimulator loads the package through the ``org.openmodelica`` annotation that
:mod:`cosim.export.ssp` writes (a fixed-step, weakly coupled system: Jacobi order, so set
``input_delay_steps = 1`` on the NMPC). It accumulates ``t += h`` and ends on the stop time, so
its last step at ``--stopTime=4`` is 3.3e-13 s long: the NMPC FMUs take it as a rounding
remainder of their sample grid (:mod:`controller.fmu.sample_grid`) and say so once in the log.

PythonFMU FMUs need a Python runtime in the C++ process (:func:`python_host_environment`:
``LD_PRELOAD`` of the shared libpython, ``PYTHONHOME``, ``PYTHONPATH``); the native FMUs need
nothing.

Its result CSV names each variable ``MODEL.SYSTEM.INSTANCE.VARIABLE`` and holds two rows per
communication point (before and after the outputs are passed on); :class:`OmsRun` keys the
series by ``INSTANCE.VARIABLE``. Values are written with 10 significant digits.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import subprocess
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.arguments import DefaultsHelpFormatter, number
from cosim.defaults import EXIT_FAILURE
from cosim.errors import UserError
from cosim.export.c_host import python_host_environment
from cosim.files import output_file_folder

EXECUTABLE = Path("bin") / "OMSimulator"
#: OMSimulator's message prefixes: "error:   ...", "warning: ...", "info:    ..."
_LEVEL = re.compile(r"^(error|warning|info):\s")


class OmsError(UserError, RuntimeError):
    """OMSimulator is missing, or its run cannot be read (one line)."""


def executable(home: Path | str) -> Path:
    """``HOME/bin/OMSimulator``; OmsError if it is not there."""
    path = Path(home) / EXECUTABLE
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise OmsError(f"no OMSimulator executable at {path}")
    return path.resolve()   # absolute: the run's working folder is a temporary one


def version(home: Path | str) -> str:
    """``OMSimulator --version``; OmsError if it does not start (e.g. libxerces-c missing)."""
    program = executable(home)
    try:
        done = subprocess.run([str(program), "--version"], capture_output=True, text=True,
                              timeout=60, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise OmsError(f"{program} does not start: {exc}") from None
    if done.returncode != 0:
        detail = (done.stderr or done.stdout).strip().splitlines()
        raise OmsError(f"{program} does not start (exit {done.returncode}): "
                       f"{detail[-1] if detail else 'no message'}")
    return done.stdout.strip()


@dataclass
class OmsRun:
    """One OMSimulator run: exit code, log and the recorded series (``INSTANCE.VARIABLE``)."""

    returncode: int
    log: list[str]
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def errors(self) -> list[str]:
        """The log's ``error:`` messages."""
        return [line for line in self.log if line.startswith("error:")]

    @property
    def warnings(self) -> list[str]:
        return [line for line in self.log if line.startswith("warning:")]

    def peak(self, name: str) -> float:
        return float(np.max(self.columns[name]))


def log_messages(text: str) -> list[str]:
    """The log as messages: a line without a level prefix continues the one before."""
    messages: list[str] = []
    for line in text.splitlines():
        if _LEVEL.match(line) or not messages:
            messages.append(line)
        else:
            messages[-1] += "\n" + line
    return messages


def read_result(path: Path) -> dict[str, np.ndarray]:
    """OMSimulator's result CSV: ``time`` and each ``INSTANCE.VARIABLE`` (the model and
    system prefix dropped)."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    if len(rows) < 2:
        raise OmsError(f"{path} holds no results")
    names = [name.strip('"') for name in rows[0]]
    data = np.array([[float(v) for v in row] for row in rows[1:]], dtype=float)
    columns = {}
    for i, name in enumerate(names):
        parts = name.split(".")
        columns[name if len(parts) < 2 else ".".join(parts[-2:])] = data[:, i]
    return columns


def run_omsimulator(ssp_file: Path | str, stop_time: float, home: Path | str, *,
                    env: Mapping[str, str] | None = None, timeout: float = 900.0,
                    result_file: Path | str | None = None) -> OmsRun:
    """Run ``HOME/bin/OMSimulator`` on ``ssp_file`` until ``stop_time`` [s] in a child process
    (temporary files in a private folder, removed afterwards). ``env``: the child's environment
    (:func:`python_host_environment` for PythonFMU FMUs). ``result_file``: keep the CSV there."""
    if not (math.isfinite(stop_time) and stop_time > 0):
        raise OmsError(f"stop time = {stop_time!r} is out of range (allowed: > 0 s)")
    program = executable(home)
    ssp_file = Path(ssp_file).resolve()
    if not ssp_file.is_file():
        raise OmsError(f"no such package: {ssp_file}")
    with tempfile.TemporaryDirectory(prefix="omsimulator_") as folder:
        result = Path(result_file).resolve() if result_file else Path(folder) / "result.csv"
        command = [str(program), str(ssp_file), f"--stopTime={stop_time!r}",
                   f"--resultFile={result}", f"--tempDir={folder}", f"--workingDir={folder}"]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                              env=dict(env) if env is not None else None, stdin=subprocess.DEVNULL,
                              cwd=folder)
        log = log_messages(done.stdout + done.stderr)
        columns = read_result(result) if result.is_file() else {}
    return OmsRun(done.returncode, log, columns)


# ------------------------------------------------------------------------------------ command line
def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "omsimulator", help="run an exported SSP in OpenModelica's OMSimulator",
        formatter_class=DefaultsHelpFormatter, description=(
            "Run an SSP package written by 'python -m cosim export-ssp' in OMSimulator and print "
            "its exit code, its errors and the peaks of plant.tendon_force and "
            "controller.actuator_force."))
    parser.add_argument("ssp", type=Path, help="the .ssp package")
    parser.add_argument("--home", type=Path, required=True,
                        help="the OMSimulator installation (the folder holding bin/OMSimulator)")
    parser.add_argument("--stop-time", type=number(0, 1e9, unit="s"), default=4.0,
                        help="stop time [s] (default 4)")
    parser.add_argument("--python-fmus", action="store_true",
                        help="set up this Python for PythonFMU FMUs (LD_PRELOAD, PYTHONHOME, "
                             "PYTHONPATH)")
    parser.add_argument("--out", type=Path, help="keep OMSimulator's result CSV here (default: not kept)")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    if args.out is not None:
        output_file_folder(args.out, "result CSV")
    env = python_host_environment() if args.python_fmus else None
    try:
        run = run_omsimulator(args.ssp, args.stop_time, args.home, env=env, result_file=args.out)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise OmsError(f"OMSimulator did not run: {exc}") from None
    for line in run.errors + run.warnings:
        print(line)
    peaks = ", ".join(f"peak {name} {run.peak(name):.10g}"
                      for name in ("plant.tendon_force", "controller.actuator_force")
                      if name in run.columns)
    print(f"OMSimulator exit code {run.returncode}, {len(run.errors)} errors, "
          f"{len(run.warnings)} warnings; {peaks or 'no results'}")
    return 0 if run.returncode == 0 and not run.errors else EXIT_FAILURE
