"""Ctrl-C, as a terminal sends it (SIGINT to the whole process group): every command exits with
130 and one line ``error: interrupted ...``, no process of ours ends by the signal, the interrupt
never lands inside an FMU's code, and every row computed so far is on disk, intact.

The commands run as a user runs them, each in its own process group (``start_new_session``); a
test waits until the phase it interrupts is writing rows, then signals the group. The default
runs repeat each case a few times; the ``slow`` ones ten times (the issue's "10 of 10").
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INTERRUPTED = 130
STEP = 1e-3


def _data_rows(path: Path) -> int:
    """Complete lines after the header (0 if the file does not exist yet)."""
    try:
        return max(path.read_bytes().count(b"\n") - 1, 0)
    except OSError:
        return 0


def interrupt(args: list[str], cwd: Path, ready: Callable[[int], bool], timeout: float = 240
              ) -> subprocess.CompletedProcess:
    """Run ``python ARGS`` in a new process group (stderr to ``cwd/stderr.txt``, which ``ready``
    may read), send SIGINT to the group once ``ready(pid)``, and return its outcome
    (``returncode`` < 0: it ended by a signal)."""
    stderr_path = cwd / "stderr.txt"
    with open(stderr_path, "w") as stderr:
        process = subprocess.Popen([sys.executable, *args], cwd=cwd, stdout=subprocess.PIPE,
                                   stderr=stderr, text=True, start_new_session=True)
        deadline = time.monotonic() + timeout
        try:
            while not ready(process.pid):
                if process.poll() is not None:
                    raise AssertionError(f"ended (exit {process.returncode}) before it could be "
                                         f"interrupted:\n{stderr_path.read_text()[-3000:]}")
                if time.monotonic() > deadline:
                    raise AssertionError("never became ready to be interrupted")
                time.sleep(0.01)
            os.killpg(process.pid, signal.SIGINT)
            out, _ = process.communicate(timeout=timeout)
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.communicate()
    return subprocess.CompletedProcess(process.args, process.returncode, out,
                                       stderr_path.read_text())


def one_interrupted_line(done: subprocess.CompletedProcess) -> str:
    """The single ``error: interrupted`` line of an interrupted command (asserting exit 130)."""
    assert done.returncode == INTERRUPTED, (done.returncode, done.stderr[-3000:])
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(errors) == 1 and errors[0].startswith("error: interrupted"), done.stderr[-3000:]
    return errors[0]


def intact_rows(path: Path) -> list[list[float]]:
    """Every data row of a result CSV, asserting that each is complete and numeric and that the
    time column is 0, h, 2h, ..."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    header, data = rows[0], rows[1:]
    assert header[0] == "time"
    values = []
    for k, row in enumerate(data):
        assert len(row) == len(header), (k, row)
        numbers = [float(cell) for cell in row]
        assert numbers[0] == pytest.approx(k * STEP, abs=1e-9), (k, numbers[0])
        values.append(numbers)
    return values


def run_args(fmu_dir: Path, out: Path) -> list[str]:
    return ["-m", "cosim", "run", "--duration", "30", "--fmu-dir", str(fmu_dir), "--out",
            str(out), "--quiet"]


def _interrupt_run(fmu_dir: Path, tmp_path: Path, phase: str) -> None:
    out = tmp_path / "out"
    csv_path = out / ("unassisted.csv" if phase == "unassisted" else "result.csv")

    def ready(_pid: int) -> bool:   # rows of this phase are being written (every 100 steps)
        return _data_rows(csv_path) >= 200

    done = interrupt(run_args(fmu_dir, out), tmp_path, ready)
    line = one_interrupted_line(done)
    match = re.fullmatch(r"error: interrupted after t = ([0-9.e+-]+) s \((\d+) rows kept in "
                         r"(.+)\)", line)
    assert match, line
    t, kept, path = float(match[1]), int(match[2]), Path(match[3])
    assert path.name == csv_path.name
    rows = intact_rows(csv_path)
    assert len(rows) == kept and kept >= 200
    assert t == pytest.approx(kept * STEP)
    if phase == "unassisted":
        assert not (out / "result.csv").exists()   # the assisted run never started
    else:
        assert len(intact_rows(out / "unassisted.csv")) == 30_001   # the whole unassisted run
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("phase", ["unassisted", "assisted"])
@pytest.mark.parametrize("repetition", range(2))
def test_ctrl_c_during_run_keeps_every_row_and_exits_130(fmu_dir, tmp_path, phase, repetition):
    _interrupt_run(fmu_dir, tmp_path, phase)


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["unassisted", "assisted"])
@pytest.mark.parametrize("repetition", range(10))
def test_ctrl_c_during_run_ten_times(fmu_dir, tmp_path, phase, repetition):
    _interrupt_run(fmu_dir, tmp_path, phase)


# ------------------------------------------------------------------------------------------------
# sweep: the dask workers are in the same process group
# ------------------------------------------------------------------------------------------------

def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def _ignores_sigint(pid: int) -> bool:
    """SIGINT blocked (or ignored) in every thread of process ``pid``: it never reaches it."""
    bit = 1 << (signal.SIGINT - 1)
    tasks = list(Path(f"/proc/{pid}/task").iterdir())
    for task in tasks:
        fields = dict(line.split(":", 1) for line in (task / "status").read_text().splitlines()
                      if ":" in line)
        if not (int(fields["SigBlk"], 16) | int(fields["SigIgn"], 16)) & bit:
            return False
    return bool(tasks)


def _interrupt_sweep(fmu_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    table = out / "sweep.csv"
    args = ["-m", "cosim", "sweep", "--grid", "threshold=1200:1800:24", "--workers", "2",
            "--duration", "0.6", "--fmu-dir", str(fmu_dir), "--out", str(out), "--quiet"]
    workers: dict[int, bool] = {}    # the sweep's child processes: is SIGINT kept from them?

    def ready(pid: int) -> bool:   # two points in the table, the others running or queued
        if _data_rows(table) < 2:
            return False
        for child in _children(pid):
            try:
                workers.setdefault(child, _ignores_sigint(child))
            except OSError:
                pass
        return True

    done = interrupt(args, tmp_path, ready)
    line = one_interrupted_line(done)
    match = re.fullmatch(r"error: interrupted after (\d+) of 24 points \((\d+) ok, (\d+) failed; "
                         r"the table (.+) keeps them\): run the same command again to resume",
                         line)
    assert match, line
    ran, ok = int(match[1]), int(match[2])
    assert 2 <= ran < 24 and ok == ran
    with open(table, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == ran and all(row["status"] == "ok" for row in rows)
    assert all(None not in row and None not in row.values() for row in rows)
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["interrupted"] is True and meta["ok"] == ok
    # the signal never reached the worker processes (the command stopped them); none is left
    assert len(workers) >= 2 and all(workers.values()), workers
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{pid}").exists() for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in workers if Path(f"/proc/{pid}").exists()]


@pytest.mark.parametrize("repetition", range(2))
def test_ctrl_c_during_sweep_keeps_the_finished_points_and_exits_130(fmu_dir, tmp_path,
                                                                      repetition):
    _interrupt_sweep(fmu_dir, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("repetition", range(10))
def test_ctrl_c_during_sweep_ten_times(fmu_dir, tmp_path, repetition):
    _interrupt_sweep(fmu_dir, tmp_path)


# ------------------------------------------------------------------------------------------------
# robustness, validate, benchmarks
# ------------------------------------------------------------------------------------------------

def _stderr_says(path: Path, text: str) -> Callable[[int], bool]:
    return lambda _pid: path.exists() and text in path.read_text(errors="replace")


def test_ctrl_c_during_robustness_writes_the_cases_done(tmp_path):
    out = tmp_path / "robustness"
    # the study prints a line per finished case on stderr: interrupt after the first
    done = interrupt(["-m", "cosim", "robustness", "--quick", "--no-fmu", "--out", str(out)],
                     tmp_path, _stderr_says(tmp_path / "stderr.txt", "worst peak"))
    assert done.returncode == INTERRUPTED and "Traceback" not in done.stderr, done.stderr[-3000:]
    lines = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, done.stderr[-3000:]
    match = re.fullmatch(r"error: interrupted after (\d+) of (\d+) cases; the cases done are in "
                         r".+", lines[0])
    assert match, lines
    report = json.loads((out / "robustness.json").read_text())
    assert len(report["cases"]) == int(match[1]) >= 1
    assert "Incomplete" in (out / "robustness.md").read_text()


def test_ctrl_c_during_benchmarks_keeps_the_sections_done(tmp_path):
    out = tmp_path / "bench" / "results.json"
    done = interrupt(["-m", "benchmarks", "--quick", "--only", "model", "nmpc", "--out",
                      str(out)], tmp_path,
                     _stderr_says(tmp_path / "stderr.txt", "[benchmarks] nmpc"))
    assert done.returncode == INTERRUPTED and "Traceback" not in done.stderr, done.stderr[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert errors == [f"error: interrupted in section nmpc; the sections done (model) are in "
                      f"{out}"], done.stderr[-3000:]
    results = json.loads(out.read_text())
    assert list(results["sections"]) == ["model"] and results["interrupted"] == "in section nmpc"


def test_ctrl_c_during_validate_keeps_the_pairs_done(tmp_path):
    from cosim.studies.validation import tasks as vtasks

    data = vtasks.default_data_dir()
    if not (data / "gait2392.osim").is_file():
        pytest.skip(f"CEINMS-RT data set not found at {data}")
    out = tmp_path / "validation"
    csv_dir = out / "csv"

    def ready(_pid: int) -> bool:    # the first task/muscle pair is on disk
        return csv_dir.is_dir() and any(csv_dir.glob("*.csv"))

    done = interrupt(["-m", "cosim", "validate", "--quick", "--tasks", "dynamometer",
                      "--muscles", "SOL,TA,MG,LG", "--data", str(data), "--out", str(out)],
                     tmp_path, ready)
    line = one_interrupted_line(done)
    match = re.fullmatch(r"error: interrupted after (\d+) task/muscle pairs?; their time series "
                         r"are in (.+) \(validation.json and report.md are written at the end\)",
                         line)
    assert match, line
    written = sorted(csv_dir.glob("*.csv"))
    assert len(written) == int(match[1]) >= 1
    for path in written:            # each complete: the header's columns in every row
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
        assert len(rows) > 100 and all(len(row) == len(rows[0]) for row in rows)
    assert not (out / "validation.json").exists()
