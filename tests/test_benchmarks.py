"""``python -m benchmarks --quick`` runs and writes a well-formed results file.

The benchmark is not a test: no timing is asserted, only that every section ran, that the JSON
has the documented structure, and that every figure is finite and positive.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("model", "nmpc", "cosim", "scaling", "solvers")
FIGURE_KEYS = {"id", "label", "unit", "median", "p99", "max", "repetitions", "warm_up", "baseline",
               "load_average"}


COMMITTED = ROOT / "benchmarks" / "results.json"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``python -m benchmarks --quick`` without ``--out``, from an empty working directory."""
    cwd = tmp_path_factory.mktemp("bench")
    committed = COMMITTED.read_bytes()
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--quick"],
                          cwd=cwd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {"cwd": cwd, "stdout": proc.stdout, "committed_before": committed,
            "committed_after": COMMITTED.read_bytes()}


@pytest.fixture(scope="module")
def quick_results(quick_run: dict) -> tuple[dict, str]:
    out = quick_run["cwd"] / "results" / "benchmarks" / "results.json"
    return json.loads(out.read_text(encoding="utf-8")), quick_run["stdout"]


def test_a_run_writes_to_the_output_folder_not_the_committed_file(quick_run: dict) -> None:
    """Issue 15 item 9: results go to ``results/benchmarks/`` of the working directory; the
    committed file (inside site-packages after a regular install) is left alone."""
    assert (quick_run["cwd"] / "results" / "benchmarks" / "results.json").is_file()
    assert quick_run["committed_after"] == quick_run["committed_before"]
    assert f"written to {Path('results/benchmarks/results.json')}" in quick_run["stdout"]


def test_only_an_explicit_flag_targets_the_committed_file() -> None:
    import benchmarks
    from benchmarks.__main__ import COMMITTED_RESULTS, DEFAULT_OUT, parse_arguments

    assert COMMITTED_RESULTS == Path(benchmarks.__file__).resolve().parent / "results.json"
    assert parse_arguments(["--quick"]).out == DEFAULT_OUT == Path("results/benchmarks/results.json")
    assert parse_arguments(["--out", "x.json"]).out == Path("x.json")
    assert parse_arguments(["--update-committed"]).out == COMMITTED_RESULTS
    with pytest.raises(SystemExit):
        parse_arguments(["--update-committed", "--out", "x.json"])


def _positive(value: object) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def test_every_section_ran(quick_results: tuple[dict, str]) -> None:
    results, stdout = quick_results
    assert results["quick"] is True
    assert results["schema_version"] == 1
    assert set(results["sections"]) == set(SECTIONS)
    for name, section in results["sections"].items():
        assert section["figures"], name
        assert {"config", "figures", "scalars", "goals", "elapsed_s", "load_average_start",
                "load_average_end"} <= set(section), name
    assert "### Goals (issue 7)" in stdout


def test_figures_are_finite_and_positive(quick_results: tuple[dict, str]) -> None:
    results, _ = quick_results
    ids = set()
    for section in results["sections"].values():
        ids |= {f["id"] for f in section["figures"]} | {s["id"] for s in section["scalars"]}
        for f in section["figures"]:
            assert set(f) == FIGURE_KEYS, f["id"]
            for key in ("median", "p99", "max"):
                assert _positive(f[key]), (f["id"], key, f[key])
            assert f["median"] <= f["p99"] <= f["max"], f["id"]
            assert isinstance(f["repetitions"], int) and f["repetitions"] > 0, f["id"]
        for s in section["scalars"]:
            assert _positive(s["value"]), (s["id"], s["value"])
    for section in results["sections"].values():
        for f in section["figures"]:
            assert f["baseline"] is None or f["baseline"] in ids, (f["id"], f["baseline"])


def test_expected_figures_and_goals(quick_results: tuple[dict, str]) -> None:
    results, _ = quick_results
    ids = {f["id"] for s in results["sections"].values() for f in s["figures"]}
    for model in ("linearised", "regression", "undamped", "full_range"):
        assert {f"model.{model}.{way}" for way in ("scalar", "map", "compiled")} <= ids
    assert {"nmpc.ipopt.solve", "nmpc.rti.solve", "cosim.python.step", "cosim.python.plant_doStep",
            "cosim.python.controller_doStep", "cosim.trivial.step",
            "cosim.python_robust.controller_doStep", "cosim.python_robust.nmpc_solve"} <= ids
    goals = {g["id"]: g for g in results["goals"]}
    assert {"model.linearised.batched", "nmpc.rti.median", "nmpc.rti.p99", "nmpc.rti.max",
            "nmpc.rti.speedup", "cosim.python.rtf", "cosim.python_robust.rtf",
            "cosim.python_robust.controller_doStep"} <= set(goals)
    for goal in goals.values():
        assert isinstance(goal["met"], bool) and _positive(goal["value"]) and _positive(goal["limit"])
    nmpc = results["sections"]["nmpc"]
    assert nmpc["config"]["deadline"] is None
    for run in nmpc["runs"].values():
        assert run["fallbacks"] == 0 and run["deadline_misses_counted_by_controller"] == 0


def test_machine_is_recorded(quick_results: tuple[dict, str]) -> None:
    machine = quick_results[0]["machine"]
    assert machine["nproc"] >= 1
    assert len(machine["load_average_start"]) == 3 and len(machine["load_average_end"]) == 3
    assert machine["versions"]["casadi"] and machine["python"]


def test_report_reprints_the_summary(quick_results: tuple[dict, str], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks import report

    path = tmp_path / "results.json"
    path.write_text(json.dumps(quick_results[0]), encoding="utf-8")
    assert report.main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "NMPC rti solve" in out and "### Goals (issue 7)" in out
