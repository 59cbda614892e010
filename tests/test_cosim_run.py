"""`python -m cosim run` end to end, in subprocesses as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.fmu_factory import PROPORTIONAL_CONTROLLER, build_fmu

THRESHOLD = 1500.0
ACTUATOR_LIMIT = 1000.0


def cosim(*args: str, cwd: Path, stdout=None, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, text=True, timeout=timeout,
                          stdout=stdout if stdout is not None else subprocess.PIPE,
                          stderr=subprocess.PIPE)


@pytest.fixture(scope="session")
def default_run(fmu_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    # no solve deadline: a late solve (a loaded machine) would apply the previous plan, and the
    # run would then depend on the load; the comparison with the Python loop needs it fixed
    done = cosim("run", "--duration", "2", "--deadline", "0", "--fmu-dir", str(fmu_dir), "--out",
                 str(out), cwd=out)
    assert done.returncode == 0, done.stderr
    return out


def test_run_keeps_the_tendon_force_under_the_threshold(default_run):
    summary = json.loads((default_run / "summary.json").read_text())
    assert summary["threshold_N"] == THRESHOLD
    assert summary["unassisted"]["peak_tendon_force_N"] > 1650.0
    assert summary["assisted"]["peak_tendon_force_N"] <= 1.01 * THRESHOLD
    assert 0.0 <= summary["assisted"]["min_actuator_force_N"]
    assert summary["assisted"]["max_actuator_force_N"] <= ACTUATOR_LIMIT
    assert summary["controller"]["failures"] == 0
    for key in ("simulated_time_s", "wall_time_s", "real_time_factor"):
        assert summary[key] > 0
    assert set(summary["controller"]["solve_time_us"]) == {"median", "p99", "max"}
    assert (default_run / "hopping.png").stat().st_size > 10_000


def test_result_csv_holds_every_connected_variable(default_run):
    data = np.genfromtxt(default_run / "result.csv", delimiter=",", names=True)
    for name in ("time", "tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation",
                 "fiber_length", "actuator_force", "solve_time", "unassisted_tendon_force"):
        assert name in data.dtype.names
    assert len(data) == 2001
    summary = json.loads((default_run / "summary.json").read_text())
    assert data["tendon_force"].max() == pytest.approx(summary["assisted"]["peak_tendon_force_N"])
    assert data["unassisted_tendon_force"].max() == pytest.approx(
        summary["unassisted"]["peak_tendon_force_N"])


def test_master_equals_the_python_closed_loop(default_run):
    """The FMUs through the master and the library + controller in Python give the same loop."""
    from controller.configurations import variants
    from controller.nmpc import simulate_closed_loop

    data = np.genfromtxt(default_run / "result.csv", delimiter=",", names=True)
    # the controller FMU's default configuration, robust, as the library builds it
    controller = variants.make_nmpc(variants.DEFAULT_CONFIGURATION, hop_frequency=2.5,
                                    deadline=None)
    try:
        loop = simulate_closed_loop(controller, 2.0)
    finally:
        controller.close()
    peak = data["tendon_force"].max()
    assert np.max(np.abs(loop.tendon_force - data["tendon_force"])) <= 0.005 * peak
    assert loop.tendon_force.max() == pytest.approx(peak, rel=0.005)


def test_repeated_runs_exit_zero_with_stdout_to_a_file(fmu_dir, tmp_path):
    """PythonFMU's exit-time use-after-free shows when stdout is a file: the guard must hold."""
    for k in range(20):
        log = tmp_path / f"stdout{k}.txt"
        with log.open("w") as handle:
            done = cosim("run", "--duration", "0.1", "--fmu-dir", str(fmu_dir), "--out",
                         str(tmp_path / "out"), cwd=tmp_path, stdout=handle)
        assert done.returncode == 0, (k, done.stderr)
        assert "assisted peak tendon force" in log.read_text()


def test_a_users_controller_fmu_can_take_the_nmpcs_place(fmu_dir, tmp_path):
    controller = build_fmu(PROPORTIONAL_CONTROLLER, "UserPController", tmp_path / "user",
                           gain=2.0, setpoint=1300.0, limit=ACTUATOR_LIMIT)
    done = cosim("run", "--duration", "1.2", "--fmu-dir", str(fmu_dir), "--controller",
                 str(controller), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    # our NMPC's parameters are not in the user's FMU: defaults the user did not give are no news
    assert "note:" not in done.stderr, done.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["assisted"]["max_actuator_force_N"] > 0.0
    assert summary["assisted"]["peak_tendon_force_N"] < summary["unassisted"]["peak_tendon_force_N"]


def test_plant_alone(fmu_dir, tmp_path):
    done = cosim("run", "--duration", "0.5", "--fmu-dir", str(fmu_dir), "--controller", "none",
                 "--out", str(tmp_path), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "assisted" not in summary
    assert (tmp_path / "result.csv").exists()


@pytest.mark.parametrize("args, message", [
    (["--duration", "-1"], "--duration: -1 is out of range"),
    (["--duration", "abc"], "--duration: 'abc' is not a number"),
    (["--duty-cycle", "1.5"], "--duty-cycle: 1.5 is out of range"),
    (["--threshold", "nan"], "--threshold: nan is out of range"),
    (["--order", "sideways"], "--order: invalid choice"),
    (["--plant", "missing.fmu"], "FMU not found: missing.fmu"),
    (["--solver", "simplex"], "solver"),
    (["--contraction-model", "nope"], "contraction_model"),
    (["--duration", "0.0105"], "not a positive multiple"),
])
def test_bad_options_give_one_line_and_a_nonzero_exit(fmu_dir, tmp_path, args, message):
    done = cosim("run", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path), *args, cwd=tmp_path)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("error:") and message in lines[0]
    assert "Traceback" not in done.stderr


def test_help_lists_the_options(tmp_path):
    done = cosim("run", "--help", cwd=tmp_path)
    assert done.returncode == 0
    for option in ("--duration", "--threshold", "--actuator-limit", "--hop-frequency", "--duty-cycle",
                   "--body-weight", "--solver", "--contraction-model", "--plant", "--controller"):
        assert option in done.stdout
