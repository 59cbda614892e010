"""The case runner of ``python -m cosim compare`` / ``mismatch`` (cosim.studies.cases) and the
two commands: a case through the FMUs against the library closed loop, the figures (harm), the
quick commands' files, bad arguments."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cosim.cli import main
from cosim.studies import figures as run_figures
from cosim.studies.cases.runner import (
    ControllerSpec,
    Loops,
    Scenario,
    figures,
    run_group,
    with_actuator,
)
from cosim.studies.compare import command as compare
from cosim.studies.compare import library as comparison
from cosim.studies.mismatch import command as mismatch
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

#: A case through the FMUs and the library loop on the same case are the same computation (the
#: plant FMU's RK4 is the library's, the controller FMU holds the library's NMPC, the same
#: Gauss-Seidel order): they agree to solver round-off. Stated tolerance of the worst peak [N]
#: and of the impulse per hop [relative].
PEAK_TOLERANCE_N = 0.5
IMPULSE_TOLERANCE = 0.005


@pytest.fixture(scope="module")
def loops(fmu_dir):
    loops = Loops(fmu_dir)
    yield loops
    loops.close()


def _by_name(name: str) -> ControllerSpec:
    return next(c for c in compare.controllers() if c.name == name)


@pytest.mark.parametrize(("controller", "lag", "delay", "known"), [
    ("default", 0.0, 0.0, True),
    ("actuator_aware", 0.020, 0.003, True),
    ("actuator_aware", 0.020, 0.0, False),
    ("predictive_pd", 0.010, 0.0, True),
])
def test_a_case_through_the_fmus_equals_the_library_loop(loops, controller, lag, delay, known):
    scenario = Scenario("case", with_actuator(HoppingParameters(), lag, delay), PulseTrain(),
                        hops=3, actuator_known=known)
    fmu = run_group([scenario], [_by_name(controller)], loops)[0]
    figures_ = fmu["controllers"][controller]
    case = comparison.ComparisonCase(actuator_time_constant=lag, actuator_delay=delay, known=known,
                                     hops=3)
    library = comparison.evaluate(case, comparison.run_case(case, controller),
                                  comparison.run_case(case, None))
    assert fmu["unassisted"]["worst_peak_N"] == pytest.approx(library["unassisted_worst_peak_N"],
                                                             abs=PEAK_TOLERANCE_N)
    assert figures_["worst_peak_N"] == pytest.approx(library["worst_peak_N"], abs=PEAK_TOLERANCE_N)
    assert np.allclose(figures_["hop_peaks_N"], library["hop_peaks_N"], atol=PEAK_TOLERANCE_N)
    assert figures_["impulse_per_hop_Ns"] == pytest.approx(library["impulse_per_hop_Ns"],
                                                           rel=IMPULSE_TOLERANCE, abs=1e-6)
    assert figures_["harm"] == library["harm"]
    assert figures_["applied_force_max_N"] == pytest.approx(library["applied_force_max_N"],
                                                            abs=PEAK_TOLERANCE_N)


def test_unknown_actuator_reaches_the_controller_as_zero(loops, fmu_dir):
    """Known and unknown differ for the actuator-aware NMPC only; the others run once."""
    plant = with_actuator(HoppingParameters(), 0.020, 0.0)
    group = [Scenario("known", plant, hops=3, actuator_known=True),
             Scenario("unknown", plant, hops=3, actuator_known=False)]
    aware, default = _by_name("actuator_aware"), _by_name("default")
    declared = loops.declared(aware.fmu)
    assert aware.fmu_values(group[0], 1500.0, declared)["actuator_time_constant"] == 0.020
    assert aware.fmu_values(group[1], 1500.0, declared)["actuator_time_constant"] == 0.0
    assert default.fmu_values(group[0], 1500.0, declared)["actuator_time_constant"] == 0.0
    assert aware.run_key(group[0]) != aware.run_key(group[1])
    assert default.run_key(group[0]) == default.run_key(group[1])


def _record(force: np.ndarray, applied: float = 100.0) -> run_figures.RunRecord:
    t = np.arange(force.size) * 1e-3
    excitation = np.array([PulseTrain()(x) for x in t])
    return run_figures.RunRecord(t, force, excitation, np.full(t.size, applied),
                                 np.full(t.size, applied), np.full(t.size, -0.1),
                                 solve_time=np.full(t.size, 1e-4))


def _peaked(scenario: Scenario, peaks: list[float]) -> np.ndarray:
    """600 N with one 21-sample triangle of the given height 30 ms into each hop."""
    t = np.arange(int(round(scenario.duration / 1e-3)) + 1) * 1e-3
    force = np.full(t.size, 600.0)
    record = _record(force)
    for h, w in enumerate(run_figures.hops(record)):
        for j in range(-10, 11):
            force[w[0] + 30 + j] = peaks[h] - (peaks[h] - 600.0) * abs(j) / 10
    return force


@pytest.mark.parametrize(("assisted", "harm"), [([1900.0, 1600.0, 1700.0], False),
                                                  ([1300.0, 1700.0, 1700.1], True),
                                                  ([1300.0, 1650.0, 1700.0], False)])
def test_harm_is_the_assisted_worst_peak_after_hop_1_above_the_unassisted(assisted, harm):
    scenario = Scenario("s", hops=3, threshold=1500.0)
    unassisted = run_figures.hop_peaks(_record(_peaked(scenario, [2000.0, 1700.0, 1690.0])))[0]
    worst_unassisted = float(unassisted[1:].max())   # hop 0 (2000 N) is left out: 1700 N
    f = figures(scenario, 1500.0, _record(_peaked(scenario, assisted)), worst_unassisted)
    assert f["hop_peaks_N"] == pytest.approx(assisted)
    assert f["worst_peak_N"] == pytest.approx(max(assisted[1:]))
    assert f["harm"] is harm
    assert f["harm_margin_N"] == pytest.approx(max(assisted[1:]) - 1700.0)
    assert f["worst_peak_ratio"] == pytest.approx(max(assisted[1:]) / 1500.0)
    # 100 N applied over every sample of each full hop period (400 ms at 2.5 Hz)
    assert f["impulse_per_hop_Ns"] == pytest.approx(100.0 * 0.4, rel=1e-6)
    assert f["positive_work_per_hop_J"] == pytest.approx(100.0 * 0.1 * 0.4, rel=1e-6)


def test_relative_threshold_and_the_oracle_at_library_level(loops):
    """The threshold is the fraction of the plant's own unassisted worst peak; the oracle runs
    in Python (no FMU) and skips a lagging actuator."""
    spec = ControllerSpec("oracle", None, nmpc=False)
    scenario = Scenario("lag", with_actuator(HoppingParameters(), 0.010, 0.0), hops=2,
                        threshold_fraction=0.8)
    entry = run_group([scenario], [spec], loops)[0]
    assert entry["threshold_N"] == pytest.approx(0.8 * entry["unassisted"]["worst_peak_N"], abs=0.06)
    assert "skipped" in entry["controllers"]["oracle"]


def test_grids():
    quick = [s for g in compare.groups("quick") for s in g]
    assert len(quick) == 5 and {s.actuator_known for s in quick} == {True, False}
    medium = compare.groups("medium")
    assert len(medium) == 2 * 3 * 8 and sum(len(g) for g in medium) == 6 * (1 + 7 * 2)
    full = compare.groups("full")
    assert len(full) == 9 * 8
    assert len(mismatch.plants()) == 20
    m = [s for g in mismatch.groups("medium") for s in g]
    assert len(m) == 20 * 4
    # the oracle only where the grid says, never on the implicit references in the medium grid
    assert all(not s.oracle for s in m if s.plant.contraction_model in mismatch.IMPLICIT)
    assert any(s.oracle for s in m)
    assert all(s.threshold_fraction == 0.8 for s in m)


def test_quick_compare_writes_its_files(fmu_dir, tmp_path, capsys):
    out = tmp_path / "compare"
    assert main(["compare", "--quick", "--out", str(out), "--fmu-dir", str(fmu_dir)]) == 0
    result = json.loads((out / "compare.json").read_text())
    assert result["controllers"] == ["paper", "default", "actuator_aware", "robust",
                                     "predictive_pd"]
    assert len(result["scenarios"]) == 5
    for s in result["scenarios"]:
        for name in result["controllers"]:
            r = s["controllers"][name]
            assert r["commanded_within_bounds"] and np.isfinite(r["worst_peak_ratio"])
    # the actuator-aware NMPC holds the known 20 ms lag; the ideal-actuator NMPCs do harm there
    lag = next(s for s in result["scenarios"] if s["name"].endswith("lag 20 ms, delay 0 ms, known"))
    assert lag["controllers"]["actuator_aware"]["goal_holds"]
    assert not lag["controllers"]["actuator_aware"]["harm"]
    # the robust NMPC does no harm in any case, told the actuator or not
    assert not any(s["controllers"]["robust"]["harm"] for s in result["scenarios"])
    assert lag["controllers"]["robust"]["goal_holds"]
    report = (out / "report.md").read_text()
    assert "| actuator_aware |" in report and "heatmaps.png" in report
    assert (out / "heatmaps.png").stat().st_size > 10_000
    assert "| controller |" in capsys.readouterr().out


def test_quick_mismatch_writes_its_files_with_the_oracle(fmu_dir, tmp_path):
    out = tmp_path / "mismatch"
    assert main(["mismatch", "--quick", "--out", str(out), "--fmu-dir", str(fmu_dir)]) == 0
    result = json.loads((out / "mismatch.json").read_text())
    assert "oracle" in result["controllers"]
    ran = [s for s in result["scenarios"] if "worst_peak_ratio" in s["controllers"]["oracle"]]
    assert [s["row"] for s in ran] == ["l_Ts +10 %"]
    assert ran[0]["controllers"]["default_estimation"]["impulse_over_oracle"] > 0
    assert "not an FMU" in (out / "report.md").read_text()
    assert (out / "heatmaps.png").exists()


@pytest.mark.parametrize("argv", [["compare", "--workers", "0"], ["mismatch", "--quick", "--medium"],
                                  ["compare", "--bogus"]])
def test_bad_arguments_are_one_line(argv):
    done = subprocess.run([sys.executable, "-m", "cosim", *argv], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and done.stderr.startswith("error")


def test_unwritable_output_folder_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    done = subprocess.run([sys.executable, "-m", "cosim", "mismatch", "--quick", "--out",
                           str(blocker / "out")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert len(done.stderr.strip().splitlines()) == 1 and done.stderr.startswith("error")


def test_dask_gives_the_entries_of_the_in_process_run(fmu_dir):
    """Two groups on a two-process local cluster: the same figures as in this process (solve
    and wall times aside), in the groups' order."""
    from cosim.studies.cases.parallel import run_all

    groups = [[Scenario("ideal", hops=2)],
              [Scenario("lag", with_actuator(HoppingParameters(), 0.010, 0.0), hops=2)]]
    specs = [_by_name("predictive_pd")]
    here = run_all(groups, specs, fmu_dir)
    there = run_all(groups, specs, fmu_dir, dask=True, workers=2)
    assert [e["name"] for e in there] == ["ideal", "lag"]
    for a, b in zip(here, there, strict=True):
        fa, fb = a["controllers"]["predictive_pd"], b["controllers"]["predictive_pd"]
        assert fa["hop_peaks_N"] == fb["hop_peaks_N"]
        assert fa["impulse_per_hop_Ns"] == fb["impulse_per_hop_Ns"]
        assert a["unassisted"]["hop_peaks_N"] == b["unassisted"]["hop_peaks_N"]


def test_ctrl_c_keeps_the_scenarios_done_and_exits_130(fmu_dir, tmp_path):
    """SIGINT to the process group (as a terminal's Ctrl-C) after the first finished scenario:
    exit 130, one line, the finished scenarios in the JSON and the report."""
    import os
    import re
    import signal
    import time

    out = tmp_path / "compare"
    stderr_path = tmp_path / "stderr.txt"
    with open(stderr_path, "w") as stderr:
        process = subprocess.Popen([sys.executable, "-m", "cosim", "compare", "--medium", "--out",
                                    str(out), "--fmu-dir", str(fmu_dir)], stdout=subprocess.PIPE,
                                   stderr=stderr, text=True, start_new_session=True)
        try:
            deadline = time.monotonic() + 300
            # the first scenario's progress line: "<scenario>: paper 1.234, default ..."
            while not re.search(r"\bpaper \d", stderr_path.read_text()):
                assert process.poll() is None and time.monotonic() < deadline
                time.sleep(0.05)
            os.killpg(process.pid, signal.SIGINT)
            process.communicate(timeout=300)
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.communicate()
    text = stderr_path.read_text()
    assert process.returncode == 130 and "Traceback" not in text, text[-3000:]
    errors = [line for line in text.splitlines() if line.startswith("error")]
    assert len(errors) == 1, text[-3000:]
    match = re.match(r"error: interrupted after (\d+) of 90 scenarios; they are in ", errors[0])
    assert match, errors
    result = json.loads((out / "compare.json").read_text())
    assert len(result["scenarios"]) == int(match[1]) >= 1
    assert "Incomplete" in (out / "report.md").read_text()
