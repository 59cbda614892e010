"""What ``python -m cosim run`` writes, as a researcher reads it: summary.json records the scenario
and is strict JSON, result.csv has clean times and documented units, the figures are honest
(time over threshold, the actuator limit, the peak after the first hop), a user's plant without
``activation`` is plotted, and an unusable ``--out`` is refused before any work (also by the
other commands)."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from cosim import results
from cosim.master import RunResult
from tests.fmu_factory import FIRST_ORDER_PLANT, PROPORTIONAL_CONTROLLER, build_fmu

STEP = 1e-3


def cosim(*args: str, cwd: Path, module: str = "cosim", timeout: float = 900
          ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, text=True,
                          capture_output=True, timeout=timeout)


def strict_json(path: Path) -> dict:
    """The file's JSON, refusing NaN and Infinity (which RFC 8259 does not allow)."""
    def refuse(constant: str):
        raise ValueError(f"{path.name} holds {constant}: not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def users(tmp_path_factory) -> dict[str, Path]:
    """A user's proportional controller (no actuator_force_max, no solve_time) that commands up
    to 1000 N, and a user's first-order plant (tendon_force only: no activation)."""
    folder = tmp_path_factory.mktemp("user_fmus")
    return {"controller": build_fmu(PROPORTIONAL_CONTROLLER, "StiffController", folder,
                                    gain=5.0, setpoint=1000.0, limit=1000.0),
            "plant": build_fmu(FIRST_ORDER_PLANT, "ToyPlant", folder)}


@pytest.fixture(scope="module")
def heavier_run(fmu_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("heavier")
    done = cosim("run", "--duration", "2", "--deadline", "0", "--body-weight", "750",
                 "--fmu-dir", str(fmu_dir), "--out", str(out), cwd=out)
    assert done.returncode == 0, done.stderr
    return out


# ------------------------------------------------------------------------------------------------
# summary.json (item 11)
# ------------------------------------------------------------------------------------------------

def test_summary_records_the_scenario_the_changed_parameters_fmus_and_versions(heavier_run,
                                                                               fmu_dir):
    summary = strict_json(heavier_run / "summary.json")
    for key in ("threshold_N", "actuator_limit_N", "simulated_time_s", "wall_time_s",
                "real_time_factor", "unassisted", "assisted", "controller"):   # DESIGN.md's
        assert key in summary
    assert summary["scenario"] == {"duration_s": 2.0, "step_s": STEP, "order": "gauss-seidel",
                                   "hop_frequency_Hz": 2.5, "duty_cycle": 0.1,
                                   "body_weight_N": 750.0, "contraction_model": "linearised"}
    changed = summary["changed_parameters"]
    assert changed["plant"] == {"body_weight": {"value": 750.0, "default": 700.0}}
    # the master copies the plant's body weight to the NMPC's inner model; no deadline was given
    assert changed["controller"] == {"body_weight": {"value": 750.0, "default": 700.0},
                                     "solve_deadline": {"value": 0.0, "default": 0.001}}
    for name, file in (("plant", "MtuLegPlant.fmu"), ("controller", "TendonForceNmpc.fmu")):
        record = summary["fmus"][name]
        assert Path(record["path"]) == fmu_dir / file
        assert record["sha256"] == hashlib.sha256((fmu_dir / file).read_bytes()).hexdigest()
        assert record["model_name"] == file.removesuffix(".fmu") and record["guid"]
    versions = summary["versions"]
    assert versions["python"] == sys.version.split()[0]
    for package in ("fmpy", "pythonfmu", "casadi", "numpy"):
        assert versions[package], package


def test_summary_reports_the_peak_after_the_first_hop(heavier_run):
    summary = strict_json(heavier_run / "summary.json")
    data = np.genfromtxt(heavier_run / "result.csv", delimiter=",", names=True)
    onset, period = 0.05, 1 / 2.5      # the plant's first pulse and hop period
    time = data["time"]
    for key, column in (("assisted", "tendon_force"), ("unassisted", "unassisted_tendon_force")):
        hops = [data[column][(time >= onset + k * period - 1e-9)
                             & (time < onset + (k + 1) * period - 1e-9)].max()
                for k in range(1, int((time[-1] - onset) / period + 1e-9))]
        assert len(hops) >= 3
        assert summary[key]["peak_after_first_hop_N"] == pytest.approx(max(hops), rel=1e-12)
        assert summary[key]["peak_after_first_hop_N"] <= summary[key]["peak_tendon_force_N"]


def test_result_csv_times_are_clean_and_every_column_has_a_unit(heavier_run):
    with open(heavier_run / "result.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    header = rows[0]
    assert header[0] == "time" and "tendon_force" in header   # the variable names, as before
    for k, row in enumerate(rows[1:]):
        assert row[0] == repr(round(k * STEP, 12)), (k, row[0])   # 1.974, not 1.9740000000000002
    units = strict_json(heavier_run / "summary.json")["column_units"]
    assert set(header) <= set(units)
    assert units["time"] == "s" and units["tendon_force"] == "N" and units["mtu_length"] == "m"
    assert units["unassisted_tendon_force"] == "N" and units["activation"] == "1"
    with open(heavier_run / "unassisted.csv", newline="") as handle:
        unassisted_header = next(csv.reader(handle))
    assert set(unassisted_header) <= set(units)


def _result(force: np.ndarray, actuator: np.ndarray | None = None) -> RunResult:
    n = len(force) - 1
    columns = {"time": np.arange(n + 1) * STEP, "tendon_force": force}
    if actuator is not None:
        columns["actuator_force"] = actuator
    return RunResult(columns, n * STEP, 1.0)


def test_time_over_threshold_counts_the_steps_not_the_samples():
    """A 4 s run at 1 ms over the threshold throughout: 4000 ms (4000 steps), not 4001."""
    force = np.full(4001, 2000.0)
    summary = results.summarise(_result(force, np.zeros(4001)), _result(force), 1500.0, 1000.0,
                                "none", STEP)
    assert summary["assisted"]["time_over_threshold_s"] == pytest.approx(4.0, abs=1e-12)
    force[:1000] = 1000.0                 # the first second under it
    summary = results.summarise(_result(force, np.zeros(4001)), _result(force), 1500.0, 1000.0,
                                "none", STEP)
    assert summary["assisted"]["time_over_threshold_s"] == pytest.approx(3.0, abs=1e-12)


def test_solves_over_the_sample_are_not_printed_as_deadline_misses():
    """The contract's ``deadline_misses`` counts the solves slower than the sample, enforced
    deadline or not (``--deadline 0``): the table calls them what they are."""
    force = np.full(11, 1000.0)
    assisted = _result(force, np.zeros(11))
    assisted.columns["solve_time"] = np.array([5e-4, 2e-3, 1e-3, 3e-3, *[1e-4] * 6, 9.0])
    assisted.columns["solver_status"] = np.zeros(11)
    summary = results.summarise(assisted, _result(force), 1500.0, 1000.0, "rti", STEP)
    summary["scenario"] = {"step_s": STEP}
    assert summary["controller"]["deadline_misses"] == 2   # the last row is no step: not 9 s
    table = results.format_table(summary).splitlines()
    assert any(line.split("  ")[0] == "solves over the 1 ms sample" and line.split()[-1] == "2"
               for line in table), table
    assert not any("deadline" in line for line in table), table


# ------------------------------------------------------------------------------------------------
# a user's controller: no solve_time (NaN), no actuator_force_max (item 5); a user's plant (12)
# ------------------------------------------------------------------------------------------------

def test_a_controller_beyond_the_actuator_limit_is_flagged_and_json_stays_strict(fmu_dir, users,
                                                                                tmp_path):
    done = cosim("run", "--controller", str(users["controller"]), "--actuator-limit", "300",
                 "--duration", "1.5", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path),
                 cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = strict_json(tmp_path / "summary.json")      # no NaN from the missing solve_time
    assisted = summary["assisted"]
    assert assisted["max_actuator_force_N"] == pytest.approx(1000.0)
    assert assisted["actuator_limit_exceeded"] is True
    assert summary["controller"]["solve_time_us"] == {"median": None, "p99": None, "max": None}
    line = next(line for line in done.stdout.splitlines() if line.startswith("actuator force"))
    assert "limit 300 N EXCEEDED by 700.0 N" in line, line
    assert "note: no FMU has a parameter actuator_force_max" in done.stderr


def test_the_nmpc_within_its_limit_is_not_flagged(heavier_run):
    assert strict_json(heavier_run / "summary.json")["assisted"]["actuator_limit_exceeded"] is False


@pytest.mark.parametrize("controller", ["none", "user"])
def test_a_plant_without_activation_is_plotted(users, tmp_path, controller):
    done = cosim("run", "--plant", str(users["plant"]), "--controller",
                 "none" if controller == "none" else str(users["controller"]),
                 "--duration", "0.5", "--out", str(tmp_path), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "hopping.png").stat().st_size > 10_000
    summary = strict_json(tmp_path / "summary.json")
    assert summary["unassisted"]["peak_after_first_hop_N"] is None   # no hop timing


# ------------------------------------------------------------------------------------------------
# an output folder that cannot be written (item 13)
# ------------------------------------------------------------------------------------------------

def _cannot_write(folder: Path) -> bool:
    try:
        handle, probe = tempfile.mkstemp(dir=folder)
    except OSError:
        return True
    os.close(handle)
    os.unlink(probe)
    return False


@pytest.fixture
def read_only(tmp_path) -> Path:
    """A folder this process cannot write to: a read-only one (as root, which ignores the mode,
    one of sysfs, where no file can be created)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    if _cannot_write(folder):
        yield folder
        folder.chmod(0o755)
        return
    folder.chmod(0o755)
    for candidate in (Path("/sys/kernel"), Path("/sys")):
        if candidate.is_dir() and _cannot_write(candidate):
            yield candidate
            return
    pytest.skip("no folder that this process cannot write to")


@pytest.mark.parametrize("command", [
    ("cosim", "run"), ("cosim", "build"), ("cosim", "robustness", "--quick"),
    ("cosim", "sweep", "--grid", "threshold=1400,1500"), ("cosim", "validate", "--quick"),
    ("cosim", "export-ssp"), ("benchmarks", "--quick")])
def test_an_unwritable_output_folder_is_one_line_before_any_work(read_only, tmp_path, command):
    module, *args = command
    fmu_dir = tmp_path / "fmus"            # nothing may be built there: the check comes first
    if module == "benchmarks":
        args += ["--out", str(read_only / "results.json")]
    elif args[0] == "build":
        args += ["--out", str(read_only)]
    elif args[0] == "export-ssp":
        args += ["--out", str(read_only / "system.ssp"), "--fmu-dir", str(fmu_dir)]
    elif args[0] == "validate":
        args += ["--out", str(read_only)]
    else:
        args += ["--out", str(read_only), "--fmu-dir", str(fmu_dir)]
    done = cosim(*args, cwd=tmp_path, module=module, timeout=300)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, (done.returncode, done.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: ") and "not writable" in lines[0], lines
    assert str(read_only) in lines[0]
    assert not fmu_dir.exists() or not any(fmu_dir.iterdir())


def test_an_output_path_that_is_a_file_is_refused(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("x")
    done = cosim("run", "--out", str(taken), "--fmu-dir", str(tmp_path / "fmus"), cwd=tmp_path)
    assert done.returncode == 1
    assert done.stderr.strip() == f"error: output folder {taken} is a file, not a folder"
    assert taken.read_text() == "x"       # untouched
