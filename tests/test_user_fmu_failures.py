"""A user's controller FMU that fails in the middle of ``python -m cosim run``.

Three failures at the first step after 0.05 s: a plain pythonfmu controller whose ``do_step``
raises (PythonFMU: fmi2Fatal, after it has released its references to the instance: a master
that then calls fmi2Terminate/fmi2FreeInstance corrupts the heap and segfaults at exit), and a
native controller (``tests/status_controller_fmu.c``) returning fmi2Error or fmi2Fatal, which
also reports every call that FMI 2.0 forbids after that status (after fmi2Fatal none, after
fmi2Error only fmi2Reset and fmi2FreeInstance). Each ``run``, 10 times: exit status 1 (no
signal), one ``error:`` line naming the step, no forbidden call, and result.csv with every row
up to the failure. The runs use Python's debug allocator (``PYTHONMALLOC=debug``), which fills
freed memory: a use of a released Python object then crashes every time, not just with an
unlucky heap layout.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from tests.fmu_factory import RAISING_CONTROLLER, build_fmu, build_status_controller_fmu

RUNS = 10
FAIL_TIME = 0.05
DURATION = 0.1
STEP = 1e-3


@pytest.fixture(scope="module")
def plant(plant_fmu) -> Path:
    """The run's plant (tests/conftest.py)."""
    return plant_fmu


@pytest.fixture(scope="module")
def controllers(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("user_controllers")
    return {
        "raises": build_fmu(RAISING_CONTROLLER, "Raiser", folder / "raiser", fail_time=FAIL_TIME),
        "error": build_status_controller_fmu(folder, 3, "ErrorController", FAIL_TIME),
        "fatal": build_status_controller_fmu(folder, 4, "FatalController", FAIL_TIME),
    }


STATUS = {"raises": "status 4 (fatal): RuntimeError('the user controller fails on purpose')",
          "error": "status 3 (error): the user controller fails on purpose at t = 0.051 s",
          "fatal": "status 4 (fatal): the user controller fails on purpose at t = 0.051 s"}


def run(plant: Path, controller: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", "run", "--plant", str(plant),
                           "--controller", str(controller), "--duration", repr(DURATION),
                           "--out", str(out), "--quiet"], capture_output=True, text=True,
                          timeout=600, stdin=subprocess.DEVNULL,
                          env={**os.environ, "PYTHONMALLOC": "debug"})


@pytest.mark.parametrize("kind", ["raises", "error", "fatal"])
def test_a_failing_user_controller_ends_the_run_with_one_line(plant, controllers, kind, tmp_path):
    outs = [tmp_path / f"run{k}" for k in range(RUNS)]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda out: run(plant, controllers[kind], out), outs))
    expected = f"error: controller.doStep at t = 0.051000 s returned fmi2DoStep failed with {STATUS[kind]}"
    for k, (done, out) in enumerate(zip(results, outs, strict=True)):
        assert done.returncode == 1, f"run {k + 1}: exit status {done.returncode}\n{done.stderr[-2000:]}"
        # "note:" lines say which of our parameters this controller lacks (not errors)
        lines = [line for line in done.stderr.splitlines() if not line.startswith("note: ")]
        assert lines == [expected], done.stderr
        with (out / "result.csv").open() as handle:
            rows = list(csv.reader(handle))
        data = np.array(rows[1:], dtype=float)
        time = data[:, rows[0].index("time")]
        n = round(FAIL_TIME / STEP) + 1            # t = 0 .. 0.05 s: every complete row
        assert data.shape[0] == n and np.all(np.isfinite(data))
        np.testing.assert_allclose(time, np.arange(n) * STEP, atol=1e-12)


def test_an_fmu_refused_in_initialisation_mode_is_freed_without_terminate(plant, controllers, capfd):
    """The plant refuses its initialisation while the controller is still in initialisation
    mode: the controller gets fmi2FreeInstance, not fmi2Terminate (allowed only once initialised;
    the native controller reports the call otherwise)."""
    from cosim.master import CoSimulation, MasterError

    with pytest.raises(MasterError, match="body_weight = -1.0 is out of range"):
        CoSimulation.from_fmus(plant, controllers["error"], {"body_weight": -1.0},
                               ignore_missing=True)
    assert "VIOLATION" not in capfd.readouterr().err
