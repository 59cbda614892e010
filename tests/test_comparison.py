"""The comparison harness (cosim.studies.compare.library): cases, figures, the study loop."""

from __future__ import annotations

import numpy as np
import pytest

from controller.baselines.predictive_pd import PredictivePdController
from cosim.studies.compare import library as comparison
from cosim.studies.compare.library import (
    ComparisonCase,
    comparison_grid,
    evaluate,
    resolve_threshold,
    run_comparison,
)
from cosim.studies.figures import RunRecord, hops


def test_grid_sizes():
    # ideal actuator once, every other (lag, delay) known and unknown
    assert len(comparison_grid()) == 3 * 3 * (1 + (4 * 2 - 1) * 2)
    quick = comparison_grid(quick=True)
    assert len(quick) == 2 * 2 * (1 + 3 * 2)
    assert {c.hops for c in quick} == {4}


def test_case_validation_names_the_parameter():
    with pytest.raises(ValueError, match="actuator_delay"):
        ComparisonCase(actuator_delay=0.0025)
    with pytest.raises(ValueError, match="hop_frequency"):
        ComparisonCase(hop_frequency=-1.0)
    with pytest.raises(ValueError, match="threshold_fraction"):
        ComparisonCase(threshold_fraction=0.0)


def _synthetic(case: ComparisonCase, peaks: list[float], command_peak: float,
               applied: float = 100.0) -> RunRecord:
    """A record with a 20 ms triangular force pulse of the given height 30 ms into each hop,
    a constant applied force (100 N) and the MTU velocity -0.1 m/s (positive power 10 W)."""
    t = np.arange(int(round(case.duration / 1e-3)) + 1) * 1e-3
    force = np.full(t.size, 600.0)
    excitation = np.array([case.pulses(x) for x in t])
    record = RunRecord(t, force, excitation, np.full(t.size, command_peak),
                       np.full(t.size, applied), np.full(t.size, -0.1),
                       solve_time=np.full(t.size, 1e-4))
    for h, window in enumerate(hops(record)):
        top = window[0] + 30
        for j in range(-10, 11):
            force[top + j] = peaks[h] - (peaks[h] - 600.0) * abs(j) / 10
    return record


def test_figures_of_a_known_record():
    case = ComparisonCase(hops=3)
    record = _synthetic(case, [1400.0, 1600.0, 1550.0], 1000.0)
    baseline = _synthetic(case, [1300.0, 1580.0, 1580.0], 0.0)
    e = evaluate(case, record, baseline)
    assert e["worst_peak_N"] == 1600.0 and e["hop_peaks_N"] == [1400.0, 1600.0, 1550.0]
    assert e["worst_peak_ratio"] == pytest.approx(1600.0 / 1500.0)
    # samples above 1500 N: 1600 peak -> |j| < 10 * 100/1000 -> 7 samples (j=-3..3) ... counted
    over = sum(1 for peak in (1600.0, 1550.0) for j in range(-10, 11)
               if peak - (peak - 600.0) * abs(j) / 10 > 1500.0)
    assert e["time_over_threshold_s"] == pytest.approx(over * 1e-3)
    assert e["impulse_per_hop_Ns"] == pytest.approx(100.0 * 0.4)
    assert e["positive_work_per_hop_J"] == pytest.approx(10.0 * 0.4)
    assert e["negative_work_per_hop_J"] == 0.0
    assert e["harm"] and e["unassisted_worst_peak_N"] == 1580.0
    # saturated is the applied force at the limit: a command at the limit is not enough
    assert not e["saturated_before_worst_peak"] and not e["goal_holds"]
    assert e["verdict"].startswith("missed")
    at_limit = evaluate(case, _synthetic(case, [1400.0, 1600.0, 1550.0], 1000.0, applied=990.0),
                        baseline)
    assert at_limit["saturated_before_worst_peak"] and at_limit["verdict"].startswith("cannot hold")
    e2 = evaluate(case, _synthetic(case, [1400.0, 1500.0, 1540.0], 500.0), baseline)
    assert e2["goal_holds"] and not e2["harm"] and not e2["saturated_before_worst_peak"]


def test_relative_threshold():
    case = ComparisonCase(threshold_fraction=0.8, hops=3)
    baseline = _synthetic(case, [1300.0, 1580.0, 1500.0], 0.0)
    assert resolve_threshold(case, baseline).force_threshold == pytest.approx(0.8 * 1580.0)
    assert resolve_threshold(ComparisonCase(), baseline).force_threshold == 1500.0


def test_study_runs_each_distinct_loop_once(monkeypatch):
    """Known and unknown are the same run for a controller that models no actuator: simulated
    once; the unassisted plant once per amplitude and frequency."""
    calls = []
    real = comparison.run_case

    def counting(case, controller):
        calls.append((controller if isinstance(controller, str) or controller is None else "obj",
                      case.actuator_time_constant, case.known))
        return real(case, controller)

    monkeypatch.setattr(comparison, "run_case", counting)
    cases = [ComparisonCase(actuator_time_constant=0.01, known=k, hops=2) for k in (True, False)]
    result = run_comparison(cases, ["predictive_pd"])
    assert calls == [(None, 0.01, True), ("predictive_pd", 0.01, True)]
    a, b = result["results"]
    assert a["worst_peak_N"] == b["worst_peak_N"] and a["case"]["known"] != b["case"]["known"]
    assert comparison.summary_rows(result)[0]["cases"] == 2
    assert "predictive_pd" in comparison.format_report(result)


def test_controllers_by_name_and_their_parameters():
    case = ComparisonCase(actuator_time_constant=0.02, actuator_delay=0.003)
    assert isinstance(comparison.make_controller("predictive_pd", case), PredictivePdController)
    with pytest.raises(ValueError, match="controller"):
        comparison.make_controller("bang_bang", case)
    told = comparison.controller_parameters("actuator_aware", case)
    assert told["actuator_time_constant"] == 0.02 and told["actuator_delay"] == 0.003
    untold = comparison.controller_parameters("default", case)
    assert untold["actuator_time_constant"] == 0.0
    blind = comparison.controller_parameters("actuator_aware",
                                             ComparisonCase(actuator_time_constant=0.02, known=False))
    assert blind["actuator_time_constant"] == 0.0
    assert case.plant_parameters()["actuator_time_constant"] == 0.02


def test_every_study_labels_a_configuration_by_its_name():
    """One name per configuration: the FMU's ``configuration`` values label the NMPCs of the
    library comparison, of the FMU studies (compare, mismatch) and of the library mismatch
    study wherever a configuration runs unchanged."""
    from controller.configurations.variants import CONFIGURATIONS
    from cosim.studies.compare import command as compare
    from cosim.studies.mismatch import command as mismatch_command
    from cosim.studies.mismatch import library as mismatch

    assert [c for c in comparison.CONTROLLERS if c != "predictive_pd"] == list(CONFIGURATIONS)
    assert [comparison.configuration_of(c) for c in CONFIGURATIONS] == list(CONFIGURATIONS)
    assert comparison.configuration_of("predictive_pd") is None
    for specs in (compare.controllers(), mismatch_command.controllers()):
        unchanged = {s.name: dict(s.parameters)["configuration"] for s in specs
                     if len(s.parameters) == 1}
        assert unchanged and all(name == value for name, value in unchanged.items()), unchanged
    library = {c.name: c.configuration for c in mismatch.controller_catalogue()
               if c.configuration in CONFIGURATIONS and not c.changes and not c.calibration
               and c.estimators == ("calibration", "offset", "slope")}
    assert set(library) == set(CONFIGURATIONS)
    assert all(name == configuration for name, configuration in library.items()), library
