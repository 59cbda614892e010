"""``python -m cosim sweep``: Dask sweeps against single runs of the master, resuming, failures,
a separate scheduler and worker, and the one-line errors of a bad grid."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main as cli_main
from cosim.master import CoSimulation
from cosim.studies.sweep.grid import Parameter, parse_axis, parse_grid, with_sweep_defaults
from cosim.studies.sweep.table import TABLE_FILE, Table, _cell
from cosim.studies.sweep.worker import (
    FIGURE_COLUMNS,
    TIMING_COLUMNS,
    actuator_work,
    loop_settings,
    run_figures,
)
from fmu_src.activation import PulseTrain
from fmu_src.hopping import hop_windows

DURATION = 0.8


def main(argv: list[str]) -> int:
    """``python -m cosim sweep ARGV`` in this process; its exit code (also for usage errors)."""
    try:
        return cli_main(["sweep", *argv])
    except SystemExit as exc:
        return int(exc.code)
#: the sweep's default, given explicitly: no wall-clock deadline fallbacks, load-independent figures
FIXED = "solve_deadline=0"


@pytest.fixture(scope="module")
def fmus(plant_fmu, controller_fmu) -> tuple[Path, Path]:
    """The run's plant and NMPC (tests/conftest.py)."""
    return plant_fmu, controller_fmu


def fmu_args(fmus) -> list[str]:
    plant, controller = fmus
    return ["--plant", str(plant), "--controller", str(controller)]


def read_table(out: Path) -> list[dict[str, str]]:
    with open(out / TABLE_FILE, newline="") as handle:
        return list(csv.DictReader(handle))


def single_run_figures(fmus, parameters: dict[str, object], duration: float) -> dict[str, object]:
    """The point through cosim.master.cosimulation on fresh instances, as ``python -m cosim run`` does it."""
    plant, controller = fmus
    with CoSimulation.from_fmus(plant, None, parameters, ignore_missing=True) as alone:
        unassisted = alone.run(duration)
    with CoSimulation.from_fmus(plant, controller, parameters) as loop:
        threshold, limit, solver = loop_settings(loop)
        assisted = loop.run(duration)
    figures = run_figures(unassisted, assisted, threshold=threshold, actuator_limit=limit,
                          solver=solver, step=1e-3)
    # independent of run_figures: straight from the recorded columns
    figures["_peaks"] = (float(np.max(unassisted.columns["tendon_force"])),
                         float(np.max(assisted.columns["tendon_force"])),
                         float(np.max(assisted.columns["actuator_force"])))
    return figures


def assert_row_equals_single_run(row: dict[str, str], fmus, duration: float) -> None:
    parameters = {"force_threshold": float(row["threshold"]),
                  "hop_frequency": float(row["hop_frequency"]),
                  "body_weight": float(row["body_weight"]), "solve_deadline": 0.0}
    expected = single_run_figures(fmus, parameters, duration)
    assert row["status"] == "ok", row["error"]
    for column in FIGURE_COLUMNS:
        if column not in TIMING_COLUMNS:
            assert row[column] == _cell(expected[column]), column
    unassisted_peak, assisted_peak, actuator_peak = expected["_peaks"]
    assert float(row["unassisted_peak_tendon_force_N"]) == unassisted_peak
    assert float(row["assisted_peak_tendon_force_N"]) == assisted_peak
    assert float(row["actuator_peak_N"]) == actuator_peak


# ---------------------------------------------------------------- figures
def test_hops_are_the_complete_excitation_periods():
    time = np.arange(1001) * 1e-3                     # 0 .. 1 s
    pulses = PulseTrain()                             # 2.5 Hz from 0.05 s
    windows = hop_windows(np.array([pulses(t) for t in time]))
    assert len(windows) == 2                          # [0.05, 0.45), [0.45, 0.85); 0.85.. is cut
    assert [w.size for w in windows] == [400, 400]
    assert time[windows[1]][0] == pytest.approx(0.45) and time[windows[1]][-1] == pytest.approx(0.849)
    assert hop_windows(np.zeros(time.size)) == []     # no pulse, no hop


def test_actuator_work_is_force_times_shortening():
    length = np.array([0.30, 0.29, 0.29, 0.31])      # shortens 1 cm, holds, lengthens 2 cm
    force = np.array([100.0, 50.0, 200.0, 999.0])     # held over each step; the last is unused
    assert actuator_work(force, length) == pytest.approx((1.0, -4.0))


# ---------------------------------------------------------------- grid syntax
def test_ranges_lists_and_aliases():
    axis = parse_axis("threshold=1200:1800:7")
    assert (axis.column, axis.variable) == ("threshold", "force_threshold")
    assert axis.values == (1200.0, 1300.0, 1400.0, 1500.0, 1600.0, 1700.0, 1800.0)
    assert parse_axis("hop_frequency=2:3:5").values == (2.0, 2.25, 2.5, 2.75, 3.0)
    assert parse_axis("duty_cycle=0.1:0.3:3").values == (0.1, 0.2, 0.3)
    assert parse_axis("actuator_force_max=800,1000").column == "actuator_limit"
    assert parse_axis("contraction_model=linearised,regression").values == ("linearised",
                                                                           "regression")
    assert len(parse_grid(["threshold=1400", "body_weight=600,700"])) == 2


def test_the_nmpc_deadline_is_off_unless_the_grid_names_it():
    parameters = {"solve_deadline": Parameter("solve_deadline", "Real", 0.001),
                  "body_weight": Parameter("body_weight", "Real", 700.0)}
    added = with_sweep_defaults(parse_grid(["body_weight=600,700"]), parameters)
    assert [(a.column, a.values) for a in added] == [("body_weight", ("600", "700")),
                                                    ("solve_deadline", (0.0,))]
    named = parse_grid(["solve_deadline=0.001"])
    assert with_sweep_defaults(named, parameters) == named
    assert with_sweep_defaults([], {}) == []          # a plant alone has no deadline


@pytest.mark.parametrize("spec", ["threshold", "threshold=", "=1400", "threshold=1200:1800",
                                  "threshold=1200:1800:1", "threshold=a:1800:3",
                                  "threshold=1200:1800:x", "threshold=1200,,1400",
                                  "threshold=1400,1400", "thres hold=1400", "threshold=1:1:3"])
def test_bad_grid_syntax_is_one_line_and_a_usage_error(spec, capsys, tmp_path):
    code = main(["--grid", spec, "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert not (tmp_path / TABLE_FILE).exists()


@pytest.mark.parametrize(("spec", "says"), [("no_such_parameter=1,2", "no FMU has a parameter"),
                                           ("body_weight=heavy", "not a number"),
                                           ("horizon_steps=10.5", "not a whole number"),
                                           ("threshold=1400", "twice")])
def test_bad_grid_values_are_one_line(spec, says, fmus, capsys, tmp_path):
    extra = ["force_threshold=1500"] if says == "twice" else []
    code = main(["--grid", spec, *extra, *fmu_args(fmus), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert says in err and err.count("\n") == 1, err


def test_a_bad_grid_from_the_command_line_prints_no_traceback(tmp_path):
    done = subprocess.run([sys.executable, "-m", "cosim", "sweep", "--grid", "threshold=1:2",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr


# ---------------------------------------------------------------- a local cluster
@pytest.fixture(scope="module")
def local_sweep(fmus, tmp_path_factory) -> tuple[Path, list[str], str]:
    out = tmp_path_factory.mktemp("sweep")
    # no solve_deadline: the sweep's default (none) makes the figures load-independent
    args = ["--grid", "threshold=1400,1600", "hop_frequency=2.5,3",
            "--duration", str(DURATION), "--workers", "2", "--out", str(out), *fmu_args(fmus)]
    started = time.perf_counter()
    code = main(args)
    assert code == 0
    return out, args, f"{time.perf_counter() - started:.1f} s"


def test_a_2x2_sweep_on_2_worker_processes_equals_single_runs(local_sweep, fmus):
    out, _, _ = local_sweep
    rows = read_table(out)
    assert len(rows) == 4
    assert {(r["threshold"], r["hop_frequency"]) for r in rows} == {
        ("1400.0", "2.5"), ("1400.0", "3.0"), ("1600.0", "2.5"), ("1600.0", "3.0")}
    # two worker processes ran them, and each reused its instances (1 = just instantiated)
    assert len({r["worker"] for r in rows}) == 2
    assert all(r["worker"].split(":")[1] != str(os.getpid()) for r in rows)
    assert max(int(r["instance_run"]) for r in rows) >= 2
    assert all(0 < float(r["cpu_time_s"]) < 120 for r in rows)
    for row in rows:
        assert_row_equals_single_run(row, fmus, DURATION)
    # the unswept standard inputs are the FMUs' defaults, the sweep's settings are recorded
    assert {r["body_weight"] for r in rows} == {"700.0"}
    assert {r["solve_deadline"] for r in rows} == {"0.0"}
    assert {r["duration_s"] for r in rows} == {repr(DURATION)}
    # the figures behave: the NMPC holds the threshold, with more help for a lower threshold
    by_threshold = {}
    for row in rows:
        assert float(row["assisted_peak_tendon_force_N"]) <= 1.01 * float(row["threshold"])
        by_threshold.setdefault(row["hop_frequency"], {})[row["threshold"]] = row
    for pair in by_threshold.values():
        low, high = pair["1400.0"], pair["1600.0"]
        # the unassisted run does not see the controller's threshold
        assert low["unassisted_peak_tendon_force_N"] == high["unassisted_peak_tendon_force_N"]
        assert float(low["unassisted_peak_tendon_force_N"]) > 1400.0
        assert (float(low["actuator_impulse_Ns"]) > float(high["actuator_impulse_Ns"]) >= 0)
        assert float(low["actuator_positive_work_J"]) > 0
    meta = json.loads((out / "sweep.json").read_text())
    assert (meta["points"], meta["ok"], meta["failed"], meta["workers"]) == (4, 4, 0, 2)
    assert meta["runs_per_minute"] > 0
    assert (out / "sweep_summary.png").stat().st_size > 20_000


def test_a_second_run_skips_the_points_in_the_table(local_sweep, fmus, capsys):
    out, args, _ = local_sweep
    before = read_table(out)
    capsys.readouterr()
    assert main(args) == 0
    assert "4 points, 4 already in the table, 0 ok, 0 failed" in capsys.readouterr().out
    assert read_table(out) == before
    # a larger grid runs only its new points
    wider = [a if not a.startswith("threshold=") else "threshold=1400,1600,1800" for a in args]
    wider[wider.index("--workers") + 1] = "1"
    assert main(wider) == 0
    assert "6 points, 4 already in the table, 2 ok, 0 failed" in capsys.readouterr().out
    rows = read_table(out)
    assert rows[:4] == before and len(rows) == 6
    assert {r["threshold"] for r in rows[4:]} == {"1800.0"}


def test_a_line_cut_by_a_killed_sweep_is_dropped(tmp_path):
    path = tmp_path / TABLE_FILE
    columns = ["point_id", "status", "value"]
    path.write_text("point_id,status,value\na1,ok,1.5\nb2,ok,2.")   # killed while writing b2
    table = Table(path, columns)
    assert table.done(retry_failed=False) == {"a1"}
    with table.appender() as append:
        append({"point_id": "b2", "status": "ok", "value": 2.25})
    assert [r["point_id"] for r in csv.DictReader(path.open())] == ["a1", "b2"]
    assert path.read_text().splitlines()[1:] == ["a1,ok,1.5", "b2,ok,2.25"]
    with pytest.raises(Exception, match="other columns"):
        Table(path, ["point_id", "status"])


def test_a_failing_point_is_recorded_and_the_others_run(fmus, tmp_path, capsys):
    # valid values (a value outside an FMU's min/max is refused before the sweep starts), but
    # the undamped plant is singular at zero activation: its first step fails
    args = ["--grid", "contraction_model=undamped,linearised", FIXED, "--duration", "0.3",
            "--workers", "1", "--out", str(tmp_path), *fmu_args(fmus)]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "1 ok, 1 failed" in captured.out
    rows = {r["contraction_model"]: r for r in read_table(tmp_path)}
    assert rows["undamped"]["status"] == "failed"
    assert "the undamped model's state became non-finite" in rows["undamped"]["error"]
    assert rows["undamped"]["assisted_peak_tendon_force_N"] == ""  # no figures, not zeros
    assert rows["linearised"]["status"] == "ok" and rows["linearised"]["error"] == ""
    assert float(rows["linearised"]["assisted_peak_tendon_force_N"]) > 0
    # a failed point counts as done; --retry-failed runs it (only it) again
    assert main(args) == 0
    assert "2 already in the table" in capsys.readouterr().out
    assert main([*args, "--retry-failed"]) == 0
    assert "1 already in the table, 0 ok, 1 failed" in capsys.readouterr().out
    table = read_table(tmp_path)
    assert sorted(r["contraction_model"] for r in table) == ["linearised", "undamped"]


def test_a_plant_only_sweep_has_no_assisted_figures(fmus, tmp_path):
    plant, _ = fmus
    assert main(["--grid", "body_weight=600,700", "--duration", "0.3", "--workers", "1",
                 "--plant", str(plant), "--controller", "none", "--out", str(tmp_path),
                 "--quiet"]) == 0
    rows = sorted(read_table(tmp_path), key=lambda r: float(r["body_weight"]))
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert {r["threshold"] for r in rows} == {""}           # no controller, no threshold
    assert {r["assisted_peak_tendon_force_N"] for r in rows} == {"nan"}
    # a heavier body stretches the tendon more
    assert float(rows[0]["unassisted_peak_tendon_force_N"]) < float(
        rows[1]["unassisted_peak_tendon_force_N"])
    assert (tmp_path / "sweep_summary.png").is_file()


def test_every_point_failing_is_an_error(fmus, tmp_path, capsys):
    code = main(["--grid", "contraction_model=undamped", "--duration", "0.1", "--workers", "1",
                 "--out", str(tmp_path), *fmu_args(fmus), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith("error: every point failed") and err.count("\n") == 1


# ---------------------------------------------------------------- a separate scheduler
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _stop(process: subprocess.Popen) -> None:
    """End a process we started and its children (its own session), bounded in time."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=15)


def test_a_sweep_through_a_dask_scheduler_and_worker_on_loopback(fmus, tmp_path, capsys):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    commands = {
        "scheduler": ["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                      str(port), "--no-dashboard"],
        "worker": ["distributed.cli.dask_worker", address, "--host", "127.0.0.1",
                   "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
    }
    started = []
    try:
        for name, command in commands.items():
            with open(tmp_path / f"{name}.log", "w") as log:
                started.append(subprocess.Popen([sys.executable, "-m", *command], stdout=log,
                                                stderr=subprocess.STDOUT, start_new_session=True))
        out = tmp_path / "out"
        code = main(["--scheduler", address, "--grid", "threshold=1400,1600", FIXED,
                     "--duration", "0.4", "--out", str(out), *fmu_args(fmus)])
        assert code == 0, capsys.readouterr().err
        assert "on 1 worker" in capsys.readouterr().out
        rows = read_table(out)
        assert len(rows) == 2
        assert all(r["worker"].split(":")[1] != str(os.getpid()) for r in rows)
        assert [r["instance_run"] for r in rows] == ["1", "2"]
        for row in rows:
            assert_row_equals_single_run(row, fmus, 0.4)
        assert json.loads((out / "sweep.json").read_text())["scheduler"] == address
        # the worker process has the PythonFMU exit guard
        from distributed import Client

        with Client(address, timeout=30) as client:
            guarded = client.run(
                lambda: __import__("cosim.master.exit_guard", fromlist=["x"]).installed())
        assert list(guarded.values()) == [True]
    finally:
        for process in reversed(started):
            _stop(process)
    worker_log = (tmp_path / "worker.log").read_text()
    assert "corrupted" not in worker_log and "Aborted" not in worker_log


def test_an_unreachable_scheduler_is_one_line(fmus, tmp_path, capsys, monkeypatch):
    import cosim.studies.sweep.cluster

    monkeypatch.setattr(cosim.studies.sweep.cluster, "CONNECT_TIMEOUT_S", 2.0)
    code = main(["--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--grid", "threshold=1400",
                 "--out", str(tmp_path), *fmu_args(fmus)])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith("error: cannot connect to the dask scheduler") and err.count("\n") == 1
