"""The native controller FMU as a column of the studies (issue 27, ``--native``): the twin runs
beside its PythonFMU controller on the same cases, the report compares the two sample by sample
(``native vs PythonFMU``), and a case the native FMU refuses at initialisation is "not served"
without hiding the PythonFMU results.

The twins here are of the robust NMPC, the configuration the native build serves (the same C
core, mechanisms and composition in both FMUs, so they agree far inside 0.01 N)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import build_parser, main
from cosim.defaults import CONTROLLER_FMU, PLANT_FMU
from cosim.studies.cases import twins
from cosim.studies.cases.native import NATIVE_FMU, native_twin, with_native_columns
from cosim.studies.cases.runner import ControllerSpec, Loops, Scenario, run_group, with_actuator
from cosim.studies.figures import RunRecord
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

#: Issue 27: the two controllers give the same tendon force and command at every sample [N].
TWIN_TOLERANCE_N = 0.01
ROBUST = ControllerSpec("robust", CONTROLLER_FMU, (("configuration", "robust"),))


@pytest.fixture(scope="module")
def study_fmus(fmu_dir, native_nmpc_fmu, tmp_path_factory) -> Path:
    """One FMU folder with the PythonFMU plant and controller and the native controller (links
    to this run's builds: nothing is written into theirs)."""
    folder = tmp_path_factory.mktemp("study_fmus")
    for name in (PLANT_FMU, CONTROLLER_FMU):
        (folder / name).symlink_to(fmu_dir / name)
    (folder / NATIVE_FMU).symlink_to(native_nmpc_fmu)
    return folder


@pytest.fixture(scope="module")
def loops(study_fmus):
    loops = Loops(study_fmus)
    yield loops
    loops.close()


def test_the_native_robust_column_equals_the_pythonfmu_robust(loops):
    specs = with_native_columns([ROBUST], ("robust",))
    assert [s.name for s in specs] == ["robust", "robust_native"]
    assert specs[1].fmu == NATIVE_FMU and specs[1].parameters == ROBUST.parameters
    entry = run_group([Scenario("ideal", hops=3)], specs, loops)[0]
    native, pythonfmu = entry["controllers"]["robust_native"], entry["controllers"]["robust"]
    assert native["commanded_within_bounds"] and pythonfmu["commanded_within_bounds"]
    twin = entry["native_vs_pythonfmu"]["robust_native"]
    assert twin["pythonfmu"] == "robust"
    assert twin["max_tendon_force_difference_N"] < TWIN_TOLERANCE_N
    assert twin["max_command_difference_N"] < TWIN_TOLERANCE_N
    # the assistance moved the force: a zero difference is not two unassisted runs
    assert native["commanded_force_max_N"] > 100.0
    assert twin["same_verdicts"]
    assert twin["verdicts"]["native"] == {"goal_holds": native["goal_holds"],
                                          "harm": native["harm"]}
    assert twin["verdicts"]["pythonfmu"] == {"goal_holds": pythonfmu["goal_holds"],
                                             "harm": pythonfmu["harm"]}
    assert native["worst_peak_N"] == pytest.approx(pythonfmu["worst_peak_N"], abs=TWIN_TOLERANCE_N)


def test_a_case_the_native_fmu_refuses_is_not_served_and_the_pythonfmu_run_stays(loops):
    """The native twin told a rate limit it refuses (its line names the variable, the value and
    the allowed range); the PythonFMU controller's run is whole, and the native column goes on
    with the next case on a fresh instance."""
    refused = replace(native_twin(ROBUST),
                      parameters=(*ROBUST.parameters, ("actuator_force_rate_limit", 1e4)))
    entry = run_group([Scenario("ideal", hops=3)], [ROBUST, refused], loops)[0]
    assert "worst_peak_ratio" in entry["controllers"]["robust"]
    line = entry["controllers"]["robust_native"]["not_served"]
    assert "actuator_force_rate_limit = 10000" in line and "allowed" in line
    assert "error" not in entry["controllers"]["robust_native"]
    assert entry["native_vs_pythonfmu"]["robust_native"] == {"pythonfmu": "robust",
                                                              "not_served": line}
    # a twin told the plant's lag where it is known, and not told it where it is not: both served
    told = with_native_columns([replace(ROBUST, name="told", actuator_aware=True)], ("robust",))
    lag = with_actuator(HoppingParameters(), 0.02, 0.0)
    known, unknown = run_group([Scenario("known", lag, hops=3),
                                Scenario("unknown", lag, hops=3, actuator_known=False)], told, loops)
    for entry in (known, unknown):
        served = entry["native_vs_pythonfmu"]["told_native"]
        assert served["max_tendon_force_difference_N"] < TWIN_TOLERANCE_N and served["same_verdicts"]


def test_a_refusal_is_an_error_for_a_controller_that_is_no_twin(loops):
    """"Not served" is the native column's; any other controller's refusal stays a failed run."""
    alone = ControllerSpec("native_alone", NATIVE_FMU,
                           (("configuration", "robust"), ("actuator_force_rate_limit", 1e4)))
    entry = run_group([Scenario("ideal", hops=2)], [alone], loops)[0]
    assert "actuator_force_rate_limit" in entry["controllers"]["native_alone"]["error"]
    assert "native_vs_pythonfmu" not in entry


def _record(tendon_force, commanded) -> RunRecord:
    """Two hops of a made-up run (the pulse train's own excitation cuts the hops)."""
    t = np.arange(tendon_force.size) * 1e-3
    excitation = np.array([PulseTrain()(x) for x in t])
    return RunRecord(t, tendon_force, excitation, commanded, commanded, np.zeros_like(t),
                     1500.0, 1000.0)


def test_the_comparison_reports_the_largest_differences_and_different_verdicts():
    n = int(round(PulseTrain().hop_onset(3) / 1e-3)) + 1
    t = np.arange(n) * 1e-3
    force = 1400.0 + 100.0 * np.sin(2 * np.pi * 2.5 * t)
    command = np.full(n, 200.0)
    above = force.copy()
    above[n // 2] += 700.0               # a peak above 1.03 x threshold and above unassisted
    moved = command.copy()
    moved[10] -= 3.5
    a, b = _record(force, command), _record(above, moved)
    c = twins.twin_comparison(a, b, unassisted_worst_peak=1600.0)
    assert c["max_tendon_force_difference_N"] == pytest.approx(700.0)
    assert c["max_command_difference_N"] == pytest.approx(3.5)
    assert c["verdicts"]["native"] == {"goal_holds": True, "harm": False}
    assert c["verdicts"]["pythonfmu"] == {"goal_holds": False, "harm": True}
    assert not c["same_verdicts"]
    same = twins.twin_comparison(a, _record(force.copy(), command.copy()), 1600.0)
    assert same["same_verdicts"] and same["max_tendon_force_difference_N"] == 0.0
    summary = twins.summary([("one", {"x_native": {"pythonfmu": "x", **c}}),
                             ("two", {"x_native": {"pythonfmu": "x", "not_served": "refused"}})])
    assert summary["x_native"]["compared"] == 1 and summary["x_native"]["same_verdicts"] == 0
    assert summary["x_native"]["different_verdicts"] == ["one"]
    assert summary["x_native"]["not_served"] == 1
    assert summary["x_native"]["max_tendon_force_difference_N"] == pytest.approx(700.0)


@pytest.mark.parametrize("study", ["compare", "mismatch", "population"])
def test_native_is_an_option_of_the_studies(study):
    assert build_parser().parse_args([study, "--native"]).native
    assert not build_parser().parse_args([study]).native
    done = subprocess.run([sys.executable, "-m", "cosim", study, "--help"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and "--native" in done.stdout


def test_quick_compare_with_the_native_column(study_fmus, tmp_path):
    """``compare --quick --native``: the robust NMPC's native column beside every other one,
    each of its cases compared or not served, and the report's section."""
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for f in study_fmus.iterdir():
        (fmus / f.name).write_bytes(f.read_bytes())   # the study builds into its own folder
    out = tmp_path / "compare"
    assert main(["compare", "--quick", "--native", "--out", str(out), "--fmu-dir", str(fmus)]) == 0
    result = json.loads((out / "compare.json").read_text())
    assert result["controllers"] == ["paper", "default", "actuator_aware", "robust",
                                     "robust_native", "predictive_pd"]
    summary = result["native_vs_pythonfmu"]["robust_native"]
    assert summary["compared"] + summary["not_served"] + summary["not_compared"] == 5
    # every case served: the ideal actuator, the lags the controller is told and those it is not
    assert (summary["compared"], summary["not_served"]) == (5, 0)
    assert summary["same_verdicts"] == summary["compared"]
    for s in result["scenarios"]:
        assert "worst_peak_ratio" in s["controllers"]["robust"]
        twin = s["native_vs_pythonfmu"]["robust_native"]
        if "not_served" in twin:
            assert "TendonForceNmpcNative" in twin["not_served"]
        else:
            assert twin["max_tendon_force_difference_N"] < TWIN_TOLERANCE_N
    report = (out / "report.md").read_text()
    assert "## Native vs PythonFMU" in report and "| robust_native | robust |" in report
    assert (fmus / "MtuLegPlantNative.fmu").is_file()


# ----------------------------------------------------------------------------- the population
def _subject_task(hops: int = 3):
    """The first subject of the population: its options, pulses, duration, unassisted worst
    peak and threshold [N]."""
    from controller.nmpc import simulate_closed_loop
    from cosim.studies import figures
    from cosim.studies.population.run import PopulationOptions, duration_of, pulses_of
    from cosim.studies.population.subjects import draw_subjects

    options = PopulationOptions(subjects=1, hops=hops)
    subject = draw_subjects(1, options.seed, 0.0)[0]
    pulses = pulses_of(subject, options)
    duration = duration_of(pulses, hops)
    reference = RunRecord.of_trajectory(simulate_closed_loop(None, duration, subject.plant, pulses))
    unassisted = figures.peak_after_first_hop(reference)
    return options, subject, pulses, duration, unassisted, round(0.85 * unassisted, 1)


def test_the_population_native_robust_equals_the_library_robust(native_nmpc_fmu):
    """The native FMU stepped in the population's loop against the library controller it is the
    twin of (both ``configuration = robust``): the same run."""
    from cosim.studies.population.run import closed_loop, native_run, robust_controller, twin_row

    options, subject, pulses, duration, unassisted, threshold = _subject_task()
    options = replace(options, native_fmu=str(native_nmpc_fmu))
    native = native_run(subject, pulses, duration, threshold, options, configuration="robust")
    library = robust_controller(subject, threshold, options.actuator_force_max, "robust")
    try:
        twin = closed_loop(library, subject, pulses, duration, threshold, options)
    finally:
        library.close()
    row = twin_row(native, twin, unassisted)
    assert row["max_tendon_force_difference_N"] < TWIN_TOLERANCE_N
    assert row["max_command_difference_N"] < TWIN_TOLERANCE_N
    assert row["same_verdicts"] and row["twin_of"] == "robust"
    assert native.commanded_force.max() > 100.0 and native.commanded_force.min() >= 0.0


def test_the_population_native_fmu_refuses_a_told_rate_limit_by_name(native_nmpc_fmu):
    from cosim.studies.population.native import FmuController, NotServed, start_values

    _options, subject, *_rest, threshold = _subject_task()
    values = {**start_values(subject, threshold, 1000.0, "robust"),
              "actuator_force_rate_limit": 1e4}
    with pytest.raises(NotServed, match=r"actuator_force_rate_limit = 10000.*allowed"):
        FmuController(native_nmpc_fmu, values, 1e-3)


def test_population_with_the_native_column(native_nmpc_fmu, tmp_path):
    """``population --native`` on one subject: the native rows (compared, or not served with the
    FMU's line) beside the others, whole; the summary's and the report's section."""
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    out = tmp_path / "population"
    assert main(["population", "--quick", "--subjects", "1", "--native", "--out", str(out),
                 "--fmu-dir", str(fmus)]) == 0
    assert (fmus / NATIVE_FMU).is_file()
    import csv

    with open(out / "subjects.csv", newline="", encoding="utf-8") as handle:
        rows = {r["controller"]: r for r in csv.DictReader(handle)}
    assert set(rows) == {"robust", "predictive_pd", "yardstick", "robust_native"}
    assert rows["robust"]["status"] == "ok"
    native = rows["robust_native"]
    assert native["status"] == "ok" and native["same_verdicts"] == "true"
    assert float(native["max_tendon_force_difference_N"]) < TWIN_TOLERANCE_N
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    s = summary["native_vs_pythonfmu"]["robust_native"]
    assert s["compared"] + s["not_served"] == 1
    assert "## Native vs PythonFMU" in (out / "report.md").read_text(encoding="utf-8")


def test_a_population_folder_made_without_native_refuses_the_native_rows(tmp_path):
    from cosim.errors import UserError
    from cosim.studies.population.command import table_columns
    from cosim.studies.population.run import COLUMNS, TWIN_COLUMNS

    table = tmp_path / "subjects.csv"
    assert table_columns(table, False) == COLUMNS
    assert table_columns(table, True) == COLUMNS + TWIN_COLUMNS
    table.write_text(",".join(COLUMNS) + "\n", encoding="utf-8")
    assert table_columns(table, False) == COLUMNS
    with pytest.raises(UserError, match="made without --native"):
        table_columns(table, True)
    table.write_text(",".join(COLUMNS + TWIN_COLUMNS) + "\n", encoding="utf-8")
    assert table_columns(table, False) == COLUMNS + TWIN_COLUMNS   # resumed without --native
