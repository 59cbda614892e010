"""The Python mismatch study (cosim.studies.mismatch.library): its cases, figures and command line."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.nmpc import ControllerStats
from cosim.studies.mismatch import library as mismatch
from fmu_src.activation import PulseTrain
from fmu_src.hopping import Trajectory


def test_cases_and_thresholds():
    cases = {c.name: c for c in mismatch.case_list()}
    assert {"nominal", "ceinms W 900 N", "degroote", "regression", "l_Ts +10 %", "vmax 13/s",
            "F0 -20 %", "F0 +20 %", "l_Ts -20 %", "l_Ts +20 %", "vmax 4/s", "vmax 15/s"} <= set(cases)
    ceinms = cases["ceinms W 900 N"]
    assert ceinms.plant.contraction_model == "ceinms" and ceinms.plant.body_weight == 900.0
    assert ceinms.nmpc_model.contraction_model == "linearised"       # told the weight, not the model
    assert ceinms.nmpc_model.body_weight == 900.0
    assert cases["vmax 13/s"].plant.muscle.max_contraction_velocity == 13.0
    assert cases["vmax 13/s"].nmpc_model.muscle.max_contraction_velocity == 10.0
    short = replace(cases["l_Ts +10 %"], hops=2)
    reference = mismatch.unassisted(short)
    assert reference["threshold_N"] == pytest.approx(0.8 * reference["worst_peak_after_first_hop_N"])
    assert reference["initial_tendon_force_N"] == pytest.approx(700.0)
    nominal = mismatch.unassisted(replace(cases["nominal"], hops=2))
    assert nominal["threshold_N"] == 1500.0


def _trajectory(force: np.ndarray, actuator: np.ndarray) -> Trajectory:
    """The default pulse train's excitation (its onsets cut the hops), no states."""
    n = force.size
    t = np.arange(n) * 1e-3
    excitation = np.array([PulseTrain()(x) for x in t])
    return Trajectory(t, np.zeros((n, 4)), force, excitation, actuator)


def test_figures_of_a_loop():
    """Peaks per hop after the first, harm against the unassisted worst, impulse, saturation."""
    pulses = PulseTrain()
    case = mismatch.MismatchCase("synthetic", mismatch.case_list()[0].plant, hops=3)
    n = int(round(case.duration / 1e-3)) + 1
    t = np.arange(n) * 1e-3
    force = 500.0 + 1000.0 * np.exp(-((t - pulses.onset) % pulses.period - 0.08) ** 2 / 2e-4)
    force[(t > 0.45) & (t < 0.85)] *= 1.3          # hop 2 is the worst
    actuator = np.where((t > 0.50) & (t < 0.53), 1000.0, 0.0)
    reference = {"threshold_N": 1500.0, "worst_peak_after_first_hop_N": 1900.0}
    figures = mismatch.evaluate(case, _trajectory(force, actuator), reference, ControllerStats(), 0.0)
    worst = float(np.max(force[(t >= 0.45) & (t < 0.85)]))
    assert figures["worst_peak_after_first_hop_N"] == pytest.approx(worst)
    assert figures["worst_peak_ratio"] == pytest.approx(worst / 1500.0)
    assert figures["harm"] == (worst > 1900.0) and not figures["goal_holds"]
    assert figures["impulse_Ns"] == pytest.approx(np.sum(actuator[:-1]) * 1e-3)
    # per hop: the mean over hops 1 and 2 (hop 0 starts from standing)
    assert figures["impulse_per_hop_Ns"] == pytest.approx(
        np.sum(actuator[:-1][t[:-1] >= 0.45]) * 1e-3 / 2)
    assert figures["saturated_before_worst_peak"]
    figures = mismatch.evaluate(case, _trajectory(force, actuator),
                                {**reference, "worst_peak_after_first_hop_N": 1700.0},
                                ControllerStats(), 0.0)
    assert figures["harm"] and figures["harm_margin_N"] == pytest.approx(worst - 1700.0)


def test_nominal_loop_holds_the_task():
    case = replace(mismatch.case_list()[0], hops=2)
    reference = mismatch.unassisted(case)
    default = next(c for c in mismatch.controller_catalogue() if c.name == "default")
    figures = mismatch.run(case, default, reference)
    assert figures["worst_peak_after_first_hop_N"] == pytest.approx(1500.0, abs=0.5)
    assert not figures["harm"] and figures["failures"] == 0 and figures["impulse_Ns"] > 1.0


def test_the_robust_variant_hands_over_to_an_nmpc_without_a_deadline():
    """The study runs every NMPC without a deadline (reproducible on a loaded machine): the
    actuator-aware NMPC that the robust one may hand over to too."""
    case = mismatch.case_list(quick=True)[0]
    robust = mismatch.StudyController("robust", configuration="robust")
    controller = mismatch.make_controller(case, robust, 1500.0)
    lag = controller.adaptation.lag_controller
    try:
        assert controller.nmpc.deadline is None and lag is not controller.nmpc
        assert lag.deadline is None and lag.options == controller.nmpc.options
    finally:
        lag.close()
        controller.close()


def test_command_line_refuses_unknown_names_in_one_line(capsys, tmp_path):
    assert mismatch.main(["--cases", "moon", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "case 'moon' is unknown" in err[0]
    with pytest.raises(SystemExit) as exc:
        mismatch.main(["--bogus"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
