"""Validation study (issue 6): storage reader, geometry, tasks, models against references, OpenSim.

Tests that need the CEINMS-RT recordings read them from the copy shipped with the package
(``cosim/studies/validation/data/ceinms-rt-lowerlimb``, or ``$TFNMPC_DATA``); they never skip.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.studies.validation import tasks as vtasks
from cosim.studies.validation.errors import ValidationInputError
from cosim.studies.validation.metrics import compare
from cosim.studies.validation.storage import StorageFormatError, parse_storage, read_storage


def main(argv: list[str]) -> int:
    """``python -m cosim validate ARGV``, in this process."""
    from cosim.cli import main as cli_main

    return cli_main(["validate", *argv])

DATA = vtasks.default_data_dir()

GOOD = """Coordinates
version=1
nRows=3
nColumns=3
inDegrees=yes
endheader
time\tknee_angle_r\tankle_angle_r
0.00\t-10.0\t5.0
0.01\t-11.0\t 6.0
0.02  -12.0   7.0
"""


# --------------------------------------------------------------------------------------------
# Storage reader
# --------------------------------------------------------------------------------------------

def test_storage_parses_header_labels_and_mixed_separators():
    table = parse_storage(GOOD)
    assert table.name == "Coordinates"
    assert table.in_degrees
    assert table.labels == ("time", "knee_angle_r", "ankle_angle_r")
    np.testing.assert_allclose(table.column("ankle_angle_r"), [5.0, 6.0, 7.0])
    np.testing.assert_allclose(table.time, [0.0, 0.01, 0.02])
    assert table.sample_rate == pytest.approx(100.0)


@pytest.mark.parametrize("text, message", [
    (GOOD.replace("endheader\n", ""), "endheader"),
    (GOOD.replace("nRows=3", "nRows=4"), "header says 4 rows"),
    (GOOD.replace("nColumns=3", "nColumns=2"), "header says 2 columns"),
    (GOOD.replace("0.01\t-11.0\t 6.0", "0.01\t-11.0"), ":9: 2 values, expected 3"),
    (GOOD.replace("-12.0", "abc"), "'abc' is not a number"),
    (GOOD.replace("0.02  ", "0.005 "), "not strictly increasing"),
    (GOOD.replace("time\t", "frame\t"), "expected 'time'"),
    (GOOD.replace("nRows=3", "nRows=three"), "not an integer"),
    (GOOD.replace("ankle_angle_r\n", "knee_angle_r\n"), "duplicate column labels"),
])
def test_storage_rejects_malformed_input(text, message):
    with pytest.raises(StorageFormatError, match=message):
        parse_storage(text, "bad.sto")


def test_storage_old_mot_header_and_missing_file(tmp_path):
    mot = "motion\ndatacolumns 2\ndatarows 2\nendheader\ntime ankle\n0 1\n1 2\n"
    table = parse_storage(mot)
    assert table.labels == ("time", "ankle") and not table.in_degrees
    with pytest.raises(StorageFormatError, match="header says 2 rows"):
        parse_storage(mot.replace("1 2\n", ""))
    with pytest.raises(ValidationInputError, match="not found"):
        read_storage(tmp_path / "absent.sto")
    with pytest.raises(ValidationInputError, match="column 'hip' not found"):
        table.column("hip")


@pytest.mark.parametrize("trial", ["walk36", "walk45", "run81"])
def test_storage_reads_the_recordings(trial):
    ik = read_storage(DATA / trial / "ik.sto")
    emg = read_storage(DATA / trial / "emgFilt.sto")
    assert ik.in_degrees and not emg.in_degrees
    assert ik.data.shape == (int(ik.header["nRows"]), int(ik.header["nColumns"]))
    assert ik.sample_rate == pytest.approx(100.0, rel=1e-6)
    assert 55.0 < ik.time[-1] < 62.0
    # joint angles in degrees within anatomical ranges; EMG envelopes normalised to 0..1
    assert -130.0 < ik.column("knee_angle_r").min() < ik.column("knee_angle_r").max() < 10.0
    assert -40.0 < ik.column("ankle_angle_r").min() < ik.column("ankle_angle_r").max() < 40.0
    # envelopes are normalised to 0..1 up to small filter over/undershoot (the tasks clip them)
    for channel in ("soleus_r", "med_gas_r", "lat_gas_r", "tib_ant_r"):
        envelope = emg.column(channel)
        assert -0.01 < envelope.min() < 0.1 and 0.1 < envelope.max() < 1.01


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------

def test_nrmse_normalises_by_reference_peak_and_records_divergence():
    t = np.linspace(0.0, 1.0, 101)
    reference = 100.0 * np.sin(np.pi * t)
    good = compare(t, reference + 5.0, reference)
    assert good.nrmse == pytest.approx(0.05) and not good.diverged
    blown = reference.copy()
    blown[60:] = np.nan
    bad = compare(t, blown, reference)
    assert math.isinf(bad.nrmse) and bad.diverged_at == pytest.approx(0.6)
    assert bad.nrmse_finite == pytest.approx(0.0) and bad.finite_fraction == pytest.approx(0.6)
    huge = reference.copy()
    huge[30] = 1e9   # finite but unbounded counts as diverged too
    assert compare(t, huge, reference).diverged_at == pytest.approx(0.3)


# --------------------------------------------------------------------------------------------
# Geometry and tasks
# --------------------------------------------------------------------------------------------

def test_dynamometer_task_geometry_and_activation_stretches():
    task = vtasks.dynamometer_task(DATA, ("SOL", "TA", "MG"), duration=5.0)
    t = task.time
    sol, ta, mg = (task.muscles[m] for m in ("SOL", "TA", "MG"))
    # dorsiflexion (positive ankle angle) stretches the plantarflexors and shortens TA
    dorsi = np.argmax(vtasks.dynamometer_ankle_angle(t))
    plantar = np.argmin(vtasks.dynamometer_ankle_angle(t))
    assert sol.mtu_length[dorsi] > sol.mtu_length[plantar]
    assert ta.mtu_length[dorsi] < ta.mtu_length[plantar]
    # gait2392 moment arms: about 5 cm for SOL, 3-4 cm for TA at neutral -> 0.3 rad swing of 1-2 cm
    assert 0.010 < np.ptp(sol.mtu_length) < 0.020 and 0.008 < np.ptp(ta.mtu_length) < 0.020
    assert np.ptp(mg.mtu_length) > 0.008
    low = (t >= vtasks.NEAR_ZERO_STRETCH[0]) & (t <= vtasks.NEAR_ZERO_STRETCH[1])
    zero = (t >= vtasks.ZERO_STRETCH[0]) & (t <= vtasks.ZERO_STRETCH[1])
    for m in task.muscles.values():
        assert m.activation[low].min() == pytest.approx(0.007, abs=2e-4)
        assert m.activation[low].mean() == pytest.approx(0.010, abs=5e-4)
        assert np.all(m.activation[zero] == 0.0)
        assert m.activation.max() > 0.3


def test_gait_task_from_recordings():
    task = vtasks.gait_task(DATA, "run81", ("SOL", "TA"), duration=2.0)
    assert task.reference == "degroote" and task.speed == 8.1
    assert task.time[0] == 0.0 and task.time[-1] == pytest.approx(2.0)
    for m in task.muscles.values():
        assert np.all((m.activation > 0.0) & (m.activation < 1.0))
        # activation lags excitation: its peak comes later and is lower than the envelope's
        assert m.activation.max() <= m.excitation.max() + 1e-9
        assert 0.25 < m.mtu_length.min() < m.mtu_length.max() < 0.35
    # activation dynamics really ran: a step in excitation is smoothed, not copied
    assert not np.allclose(task.muscles["SOL"].activation, task.muscles["SOL"].excitation, atol=1e-3)


def test_activation_dynamics_rise_and_exact_zero():
    t = np.arange(0.0, 0.5 + 1e-9, 0.01)
    e = np.where(t >= 0.1, 1.0, 0.0)
    a = vtasks.integrate_activation(t, e, initial=0.0)
    assert np.all(a[t < 0.1] == 0.0)          # zero excitation from zero activation stays exactly 0
    assert 0.5 < a[np.searchsorted(t, 0.15)] < 0.999 and a[-1] > 0.999


def test_bad_data_dir_and_names_raise_one_line_errors(tmp_path):
    with pytest.raises(ValidationInputError, match="data directory not found"):
        vtasks.check_data_dir(tmp_path / "nowhere")
    with pytest.raises(ValidationInputError, match="has no gait2392.osim"):
        vtasks.check_data_dir(tmp_path)
    with pytest.raises(ValidationInputError, match="unknown task"):
        vtasks.build_tasks(tmp_path, ["hopscotch"])
    with pytest.raises(ValidationInputError, match="unknown muscle"):
        vtasks.build_tasks(tmp_path, ["dynamometer"], ["XYZ"])


# --------------------------------------------------------------------------------------------
# Models against the references
# --------------------------------------------------------------------------------------------

def _forces(task, muscle: str, models, params=None):
    from cosim.studies.validation.study import muscle_parameters, simulate
    from fmu_src.contraction import ContractionParameters

    params = params or ContractionParameters()
    m = task.muscles[muscle]
    out = {}
    for model in models:
        force, error = simulate(model, muscle_parameters(muscle), task.time, m.mtu_length,
                                m.activation, params)
        assert error is None or model == "undamped", error
        out[model] = force
    return out


@pytest.mark.parametrize("muscle", ["TA", "MG"])
def test_undamped_diverges_near_zero_activation_while_linearised_stays_close(muscle):
    task = vtasks.dynamometer_task(DATA, (muscle,), duration=5.0)
    f = _forces(task, muscle, ("ceinms", "degroote", "undamped", "linearised"))
    start, stop = vtasks.NEAR_ZERO_STRETCH
    ramp = vtasks.STRETCH_RAMP
    undamped = compare(task.time, f["undamped"], f["ceinms"])
    # the baseline is fine while the muscle is active, then leaves its domain in the low stretch
    assert undamped.diverged and start - ramp <= undamped.diverged_at <= stop + ramp
    assert undamped.nrmse_finite < 0.08
    linear = compare(task.time, f["linearised"], f["ceinms"])
    assert not linear.diverged and np.all(np.isfinite(f["linearised"]))
    low = (task.time >= start) & (task.time <= stop)
    zero = (task.time >= vtasks.ZERO_STRETCH[0]) & (task.time <= vtasks.ZERO_STRETCH[1])

    def rms(a, b, where):
        return np.sqrt(np.mean((a[where] - b[where]) ** 2)) / linear.peak_reference

    for stretch in (low, zero):
        # in the stretches the linearised model is as close to CEINMS as the exact De Groote model
        # with the same curves is (what is left is the curves' difference: passive and tendon), and
        # within 1 % of peak of that exact model
        assert rms(f["linearised"], f["ceinms"], stretch) < 0.05
        assert rms(f["linearised"], f["ceinms"], stretch) <= rms(f["degroote"], f["ceinms"],
                                                                 stretch) + 0.005
        assert rms(f["linearised"], f["degroote"], stretch) < 0.01
    assert linear.nrmse < 0.07


def test_linearised_dynamometer_nrmse_within_the_papers_figures():
    from cosim.studies.validation.study import PAPER_DYNAMOMETER

    task = vtasks.dynamometer_task(DATA)
    for muscle, paper in PAPER_DYNAMOMETER["linearised"].items():
        f = _forces(task, muscle, ("ceinms", "linearised"))
        c = compare(task.time, f["linearised"], f["ceinms"])
        assert c.nrmse <= paper, (muscle, c.nrmse, paper)
        assert c.nrmse > 1e-3   # a real comparison: the curves differ (CEINMS splines vs De Groote)


@pytest.mark.parametrize("trial", ["walk36", "run81"])
def test_linearised_gait_nrmse_within_bound(trial):
    from cosim.studies.validation.study import GAIT_BOUND

    task = vtasks.gait_task(DATA, trial, duration=5.0)
    for muscle in vtasks.STUDY_MUSCLES:
        f = _forces(task, muscle, ("degroote", "linearised"))
        c = compare(task.time, f["linearised"], f["degroote"])
        assert 1e-3 < c.nrmse <= GAIT_BOUND, (muscle, c.nrmse)


def test_regression_beats_linearised_where_fitted_and_not_elsewhere():
    from dataclasses import replace

    from cosim.studies.validation.study import muscle_parameters, simulate
    from fmu_src import regression
    from fmu_src.contraction import ContractionParameters

    params = ContractionParameters()
    dyn = vtasks.dynamometer_task(DATA, ("SOL", "TA"), duration=5.0)
    m = dyn.muscles["SOL"]
    f = _forces(dyn, "SOL", ("ceinms", "linearised"))
    fit = regression.fit_regression_coefficients(
        regression.Task("dynamometer", muscle_parameters("SOL"), dyn.time, m.mtu_length,
                        m.activation), f["ceinms"], params, reference_model="ceinms",
        max_evaluations=100)
    fitted = replace(params, regression_coefficients=fit.coefficients)
    own, _ = simulate("regression", muscle_parameters("SOL"), dyn.time, m.mtu_length,
                      m.activation, fitted)
    own_c = compare(dyn.time, own, f["ceinms"])
    assert own_c.nrmse == pytest.approx(fit.nrmse, rel=1e-6)
    assert own_c.nrmse < compare(dyn.time, f["linearised"], f["ceinms"]).nrmse
    # the same coefficients on running: the linearised model, never fitted, does better
    run = vtasks.gait_task(DATA, "run81", ("SOL",), duration=3.0)
    r = run.muscles["SOL"]
    g = _forces(run, "SOL", ("degroote", "linearised"))
    away, _ = simulate("regression", muscle_parameters("SOL"), run.time, r.mtu_length,
                       r.activation, fitted)
    assert compare(run.time, away, g["degroote"]).nrmse > compare(run.time, g["linearised"],
                                                                  g["degroote"]).nrmse


def test_degroote_reference_agrees_with_opensim_degroote_muscle():
    from cosim.studies.validation.opensim_check import check_against_opensim
    from cosim.studies.validation.study import muscle_parameters

    task = vtasks.gait_task(DATA, "walk45", ("SOL",), duration=3.0)
    m = task.muscles["SOL"]
    assert m.activation.min() > 0.05   # OpenSim's explicit mode divides by the activation
    check = check_against_opensim(muscle_parameters("SOL"), task.time, m.mtu_length, m.activation)
    assert 0.2 * check.opensim.max() > check.opensim.min() > 0.0   # a real, varying load
    assert check.nrmse_matched < 1e-3      # same curves, pennation, solve: agreement to rounding
    assert check.nrmse_study < 0.01        # with the study's damping 0.01 and softplus tendon
    assert check.nrmse_study > check.nrmse_matched


def test_the_opensim_check_survives_a_stiff_case():
    """walk36, SOL (``validate --tasks walk36 --muscles SOL`` gave a traceback): the matched
    settings (damping 1e-6, a sharp tendon) leave the fixed-step RK4's physical range there; the
    adaptive solver takes over and the agreement with OpenSim is the same."""
    from cosim.studies.validation.opensim_check import check_against_opensim
    from cosim.studies.validation.study import muscle_parameters

    task = vtasks.gait_task(DATA, "walk36", ("SOL",), duration=1.0)   # it failed at sample 43
    m = task.muscles["SOL"]
    check = check_against_opensim(muscle_parameters("SOL"), task.time, m.mtu_length, m.activation)
    assert np.all(np.isfinite(check.matched)) and np.all(np.isfinite(check.study))
    assert check.nrmse_matched < 1e-3
    assert check.nrmse_study < 0.01


# --------------------------------------------------------------------------------------------
# Command line and outputs
# --------------------------------------------------------------------------------------------

def test_cli_bad_data_path_is_one_line_and_nonzero(tmp_path, capsys):
    code = main(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith("error: data directory not found")
    assert main(["--data", str(tmp_path), "--tasks", "walk99"]) == 1
    assert "unknown task" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0


def test_default_data_dir_honours_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(vtasks.DATA_ENV, str(tmp_path))
    assert vtasks.default_data_dir() == tmp_path
    monkeypatch.delenv(vtasks.DATA_ENV)
    assert vtasks.default_data_dir() == vtasks.PACKAGED_DATA_DIR


def test_cli_writes_json_csv_figures_and_report(tmp_path):
    import csv
    import json

    out = tmp_path / "val"
    assert main(["--data", str(DATA), "--out", str(out), "--quick", "--quiet",
                 "--tasks", "dynamometer", "--muscles", "TA"]) == 0
    summary = json.loads((out / "validation.json").read_text())
    nrmse = summary["nrmse"]
    assert set(nrmse) >= {"undamped", "regression", "linearised", "degroote"}
    assert nrmse["undamped"]["dynamometer"]["TA"] is None          # diverged: labelled, not a number
    assert summary["divergence"]["undamped"]["dynamometer"]["TA"]["diverged_at_s"] > 1.0
    assert 0.0 < nrmse["linearised"]["dynamometer"]["TA"] < 0.07
    assert nrmse["regression"]["dynamometer"]["TA"] == pytest.approx(
        summary["regression"]["fit_nrmse"]["dynamometer"]["TA"], rel=1e-4)
    with (out / "csv" / "dynamometer_TA.csv").open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0][:4] == ["time_s", "mtu_length_m", "activation", "excitation"]
    assert {"tendon_force_ceinms_N", "tendon_force_linearised_N",
            "tendon_force_undamped_N"} <= set(rows[0])
    assert len(rows) == 1 + summary["tasks"]["dynamometer"]["samples"]
    assert "nan" in {r[rows[0].index("tendon_force_undamped_N")] for r in rows[1:]}
    for name in summary["figures"]:
        assert (out / name).stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "0.070" in report and "diverged at" in report   # paper's TA figure beside ours


# --------------------------------------------------------------------------------------------
# The whole study (slow: about 3-4 minutes on two cores)
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def full_study(tmp_path_factory):
    from cosim.studies.validation.study import run_validation

    out = tmp_path_factory.mktemp("validation")
    return run_validation(DATA, out), out


@pytest.mark.slow
def test_full_study_reproduces_the_papers_findings(full_study):
    from cosim.studies.validation.study import GAIT_BOUND, PAPER_DYNAMOMETER

    summary, out = full_study
    nrmse = summary["nrmse"]
    lin, reg, und = nrmse["linearised"], nrmse["regression"], nrmse["undamped"]
    # linearised: within the paper's dynamometer figures, and <= 0.10 on walking and running
    for muscle, paper in PAPER_DYNAMOMETER["linearised"].items():
        assert lin["dynamometer"][muscle] <= paper
    for trial in ("walk36", "walk45", "run81"):
        for muscle in vtasks.STUDY_MUSCLES:
            assert lin[trial][muscle] <= GAIT_BOUND
    # undamped: diverges on the dynamometer for every muscle, inside a low-activation stretch
    for muscle in vtasks.STUDY_MUSCLES:
        assert und["dynamometer"][muscle] is None
        t = summary["divergence"]["undamped"]["dynamometer"][muscle]["diverged_at_s"]
        low, zero = vtasks.NEAR_ZERO_STRETCH, vtasks.ZERO_STRETCH
        ramp = vtasks.STRETCH_RAMP
        assert low[0] - ramp <= t <= low[1] + ramp or zero[0] - ramp <= t <= zero[1] + ramp
    # regression beats the linearised model where it was fitted: on every dynamometer muscle and
    # on most gait pairs (the report lists the exceptions: measured 13 of 16, run81 TA the worst)
    wins = [(t, m) for t in lin for m in lin[t] if reg[t][m] is not None and reg[t][m] < lin[t][m]]
    assert all(("dynamometer", m) in wins for m in vtasks.STUDY_MUSCLES)
    assert len(wins) >= 12
    # ... and loses to it elsewhere (the paper's finding): in at least 80 % of the other pairs
    loses = total = 0
    for train, tested in summary["regression"]["generalisation"].items():
        t_task, t_muscle = train.split("/")
        for task, row in tested.items():
            for muscle, value in row.items():
                if (task, muscle) != (t_task, t_muscle):
                    total += 1
                    loses += value is None or value > lin[task][muscle]
    assert total == 16 * 15 and loses >= 0.8 * total
    # both references on every task, and the OpenSim cross-check
    for reference in ("ceinms", "degroote"):
        assert set(summary["nrmse_by_reference"][reference]["linearised"]) == set(summary["tasks"])
    check = summary["opensim_degroote_check"]
    assert check["nrmse_matched_settings"] < 1e-3 and check["nrmse_study_settings"] < 0.01
    assert max(summary["integration_check"]["max_change_at_double_substeps"].values()) < 1e-3
    assert len(list((out / "csv").glob("*.csv"))) == 16
    report = (out / "report.md").read_text()
    for value in ("0.086", "0.081", "0.150", "0.140"):
        assert value in report
