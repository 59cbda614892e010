"""Validation study (issue 6): storage reader, geometry, tasks, models against references, OpenSim.

Tests that need the CEINMS-RT recordings read them from ``../shared/data/ceinms-rt-lowerlimb``
beside the checkout (or ``$TFNMPC_DATA``) and skip, saying so, when they are absent.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.validation import tasks as vtasks
from cosim.validation.errors import ValidationInputError
from cosim.validation.metrics import compare
from cosim.validation.storage import StorageFormatError, parse_storage, read_storage

DATA = vtasks.default_data_dir()
needs_data = pytest.mark.skipif(not (DATA / "gait2392.osim").is_file(),
                                reason=f"CEINMS-RT data set not found at {DATA} "
                                       f"(set {vtasks.DATA_ENV} or put it beside the checkout)")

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


@needs_data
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

@needs_data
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


@needs_data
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
