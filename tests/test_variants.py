"""The named NMPC configurations (controller/configurations/variants.py), in particular the default one."""

from __future__ import annotations

from dataclasses import replace

import pytest

from controller.configurations import variants
from controller.configurations.robust import EstimatingNmpc, SlopeScaledWorkWeight
from controller.nmpc import NmpcController, simulate_closed_loop
from cosim.studies.mismatch import library as mismatch
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters
from tests.goal_bounds import assert_goal_held_without_over_assisting

LAGGING = HoppingParameters(actuator=ActuatorParameters(time_constant=0.02))
#: The mismatch study's robust NMPC and predictive PD.
ROBUST = mismatch.StudyController("robust", configuration="robust")
PD = mismatch.StudyController("predictive_pd", configuration=mismatch.PREDICTIVE_PD)


def test_the_default_configuration_is_the_robust_nmpc_with_every_estimator():
    assert variants.DEFAULT_CONFIGURATION in variants.CONFIGURATIONS
    controller = variants.make_nmpc(variants.DEFAULT_CONFIGURATION, deadline=None)
    try:
        assert isinstance(controller, EstimatingNmpc)
        assert controller.calibration is not None
        assert controller.offset is not None
        assert controller.slope is not None
        s = controller.settings
        # an ideal actuator: the paper's 15 x 1 ms horizon, so its own model gives 1500.0 N
        assert (s.horizon_steps, s.coarse_steps, s.actuator_model) == (15, 0, "ideal")
        assert s.positive_work_penalty and s.force_rate_offset and s.force_velocity_slope_parameter
        assert controller.runtime.positive_work_weight == variants.ROBUST_POSITIVE_WORK_WEIGHT
        assert controller.runtime.contact_force > 0.0
    finally:
        controller.close()


def test_nmpc_controller_defaults_to_the_librarys_default_configuration():
    """NmpcController() is the NMPC of robust (its estimators wrap it); configuration names
    another; settings and a configuration together are refused."""
    assert variants.DEFAULT_CONFIGURATION == "robust"
    nmpc = NmpcController(deadline=None, warm_up=False)
    try:
        assert nmpc.settings == variants.settings_for("robust") == variants.ROBUST_SETTINGS
        assert nmpc.runtime == variants.runtime_for("robust")
    finally:
        nmpc.close()
    told = NmpcController(runtime=variants.runtime_for("robust", LAGGING), deadline=None,
                          warm_up=False)   # the structure follows the inner model's actuator
    default = NmpcController(configuration="default", deadline=None, warm_up=False)
    try:
        assert told.settings == variants.settings_for("robust", LAGGING)
        assert told.settings.actuator_model == "lag"
        assert default.settings == variants.DEFAULT_SETTINGS
        assert default.runtime == variants.runtime_for("default")
    finally:
        told.close()
        default.close()
    with pytest.raises(ValueError, match="configuration = 'paper' with settings"):
        NmpcController(variants.DEFAULT_SETTINGS, configuration="paper", warm_up=False)
    with pytest.raises(ValueError, match="fastest"):
        NmpcController(configuration="fastest", warm_up=False)


def test_a_lag_it_is_told_selects_the_actuator_aware_structure():
    s = variants.settings_for("robust", LAGGING)
    assert s.actuator_model == "lag" and s.activation_prediction == "periodic"
    assert s.coarse_steps == variants.AWARE_SETTINGS.coarse_steps
    assert s.force_rate_offset and s.force_velocity_slope_parameter
    runtime = variants.runtime_for("robust", LAGGING)
    assert runtime.positive_work_weight == variants.AWARE_POSITIVE_WORK_WEIGHT
    for name in ("paper", "default", "actuator_aware"):
        assert not isinstance(variants.make_nmpc(name, deadline=None), EstimatingNmpc)


def test_with_estimation_leaves_out_what_the_nlp_cannot_take():
    nmpc = NmpcController(variants.DEFAULT_SETTINGS, deadline=None)
    try:
        wrapped = variants.with_estimation(nmpc)
        assert wrapped.offset is None and wrapped.slope is None
        assert wrapped.calibration is not None
    finally:
        nmpc.close()


@pytest.mark.parametrize("deadline", [None, 5e-3])
def test_the_hand_over_nmpc_is_built_as_the_nmpc_it_replaces(deadline):
    """The actuator-aware NMPC that the actuator identification hands over to gets the options
    of the NMPC it replaces: built with the library's defaults instead, it had a 1 ms deadline
    beside a main NMPC without one, and under load its fallbacks made a run machine-dependent."""
    nmpc = NmpcController(variants.ROBUST_SETTINGS, variants.runtime_for("robust"),
                          deadline=deadline, record_solve_times=False, warm_up=False)
    lag = variants.with_estimation(nmpc).adaptation.lag_controller
    try:
        assert lag is not nmpc and lag.settings.actuator_model == "lag"
        assert lag.deadline == deadline and lag.backend.name == nmpc.backend.name == "rti"
        assert lag.options == nmpc.options and not lag.record_solve_times
    finally:
        lag.close()
        nmpc.close()


def _robust(case: mismatch.MismatchCase) -> tuple[dict, dict]:
    reference = mismatch.unassisted(case)
    return mismatch.run(case, ROBUST, reference), reference


def test_the_default_nmpc_on_its_own_model_keeps_the_headline():
    figures, _ = _robust(mismatch.case_list(quick=True)[0])
    assert figures["worst_peak_after_first_hop_N"] == pytest.approx(1500.0, abs=0.05)


def test_where_the_pd_holds_the_threshold_the_default_nmpc_spends_less_impulse():
    """On its own model the PD peaks at 0.997 x the threshold with 7.24 N s per hop (after hop
    1); with eq. 8's quadratic force, increment and tendon-force costs the robust NMPC held
    1500.0 N with 7.83 N s, with the linear impulse cost 7.07 N s."""
    case = mismatch.case_list(quick=True)[0]
    reference = mismatch.unassisted(case)
    robust = mismatch.run(case, ROBUST, reference)
    pd = mismatch.run(case, PD, reference)
    assert pd["worst_peak_ratio"] <= 1.0 and robust["worst_peak_ratio"] <= 1.0 + 1e-6
    assert robust["impulse_per_hop_Ns"] <= 0.99 * pd["impulse_per_hop_Ns"]


def test_with_nothing_to_do_the_probe_does_no_harm():
    """Amplitude 0.5, 2.5 Hz: the unassisted peak (1431.2 N) is under the 1500 N threshold.
    The standing probe perturbs the hops after it; with the impulse cost from the start the
    NMPC never pushes again and the worst peak was 5.9 N above the unassisted one. Until a plan
    binds the threshold the robust NMPC keeps eq. 8's weights, which shave every peak."""
    case = mismatch.MismatchCase("A 0.5, 2.5 Hz", HoppingParameters(),
                                 pulses=PulseTrain(frequency=2.5, amplitude=0.5),
                                 threshold_fraction=None)
    reference = mismatch.unassisted(case)
    assert reference["worst_peak_after_first_hop_N"] < case.threshold
    controller = mismatch.make_controller(case, ROBUST,
                                          case.threshold)
    try:
        trajectory = simulate_closed_loop(controller, case.duration, params=case.plant,
                                          excitation=case.pulses)
        assert not controller.threshold_bound and controller.runtime.weight_impulse == 0.0
        figures = mismatch.evaluate(case, trajectory, reference, controller.stats, 0.0)
    finally:
        controller.close()
    assert figures["harm_margin_N"] < -5.0


def test_the_impulse_cost_once_the_threshold_binds_and_until_reset():
    controller = variants.make_nmpc("robust", deadline=None)
    try:
        assert controller.runtime.weight_impulse == 0.0 and controller.runtime.weight_u == 1.0
        simulate_closed_loop(controller, 0.6)      # hop 1's plan reaches 1500 N
        assert controller.threshold_bound
        for name, value in variants.ROBUST_COST_WEIGHTS.items():
            assert getattr(controller.runtime, name) == value
        state = controller.snapshot()
        controller.reset()
        assert not controller.threshold_bound and controller.runtime.weight_impulse == 0.0
        controller.restore(state)
        assert controller.threshold_bound and controller.runtime.weight_impulse == 3.0
    finally:
        controller.close()
    # weights a user chose stay his
    nmpc = NmpcController(variants.ROBUST_SETTINGS, replace(variants.runtime_for("robust"),
                                                            weight_u=0.5), deadline=None)
    try:
        assert variants.with_estimation(nmpc, identify_actuator=False).cost_switch is None
    finally:
        nmpc.close()


@pytest.mark.parametrize("name", ["regression", "ceinms W 900 N"])
def test_the_default_nmpc_holds_the_reference_plants(name):
    """Without the slope estimate the regression plant gives 1.21 x the threshold, without the
    offset the CEINMS plant 1.11 x (docs/model-mismatch.md). With them 0.978 x and 1.006 x:
    held, and not under 0.97 x (an NLP that holds 0.9 x the threshold gives 0.88 x and 0.92 x)."""
    case = next(c for c in mismatch.case_list(quick=True) if c.name == name)
    figures, reference = _robust(case)
    assert_goal_held_without_over_assisting(figures["worst_peak_after_first_hop_N"],
                                            reference["threshold_N"],
                                            reference["worst_peak_after_first_hop_N"],
                                            detail=figures["hop_peaks_N"])
    assert not figures["harm"]


@pytest.mark.parametrize("lag", [0.02, 0.03])
def test_the_default_nmpc_does_no_harm_with_an_unmodelled_lag(lag):
    """The plant's actuator lags, the NMPC is told 0: without the positive-work penalty the push
    arrives while the MTU shortens and the peak rises to 2256 N at 20 ms (1884 N unassisted);
    with w_P 1e3 instead of 1e4 to 1910 N at 30 ms. Now the lag is identified and the peak held
    at 0.999 x the threshold at both lags, not under 0.97 x (an NLP that holds 0.9 x: 0.90 x)."""
    figures, reference = _robust(mismatch.lag_case(lag))
    assert figures["worst_peak_after_first_hop_N"] < reference["worst_peak_after_first_hop_N"]
    assert_goal_held_without_over_assisting(figures["worst_peak_after_first_hop_N"],
                                            reference["threshold_N"],
                                            reference["worst_peak_after_first_hop_N"],
                                            detail=figures["hop_peaks_N"])


def test_the_positive_work_weight_follows_the_slope():
    library = HoppingParameters().contraction.force_velocity_slope
    w = variants.ROBUST_POSITIVE_WORK_WEIGHT
    assert variants.robust_positive_work_weight(library) == w
    assert variants.robust_positive_work_weight(3.0 * library) == w
    assert variants.robust_positive_work_weight(0.5 * library) == pytest.approx(
        0.5 ** variants.ROBUST_WORK_SLOPE_EXPONENT * w)
    assert variants.ROBUST_WORK_SLOPE_EXPONENT == 4.0   # the regression plant: docs/model-mismatch.md
    nmpc = NmpcController(variants.DEFAULT_SETTINGS, deadline=None)
    try:
        with pytest.raises(ValueError, match="positive_work_penalty"):
            EstimatingNmpc(nmpc, work_weight=SlopeScaledWorkWeight(
                variants.robust_positive_work_weight, variants.ROBUST_POSITIVE_WORK_WEIGHT))
    finally:
        nmpc.close()


def test_on_a_force_source_the_default_nmpc_lowers_its_work_weight():
    """The regression plant's slope (~0.4) lowers w_P to a few percent, and reset restores it
    and the library slope."""
    case = next(c for c in mismatch.case_list(quick=True) if c.name == "regression")
    reference = mismatch.unassisted(case)
    controller = mismatch.make_controller(case, ROBUST,
                                          reference["threshold_N"])
    try:
        from controller.nmpc import simulate_closed_loop

        simulate_closed_loop(controller, case.duration, params=case.plant, excitation=case.pulses)
        assert controller.slope.slope < 1.0
        assert controller.runtime.positive_work_weight < 0.1 * variants.ROBUST_POSITIVE_WORK_WEIGHT
        assert controller.runtime.positive_work_weight == pytest.approx(
            variants.robust_positive_work_weight(controller.slope.slope), rel=0.06)
        assert controller.nmpc.estimated_force_velocity_slope == controller.slope.slope
        controller.reset()
        assert controller.runtime.positive_work_weight == variants.ROBUST_POSITIVE_WORK_WEIGHT
        # and the library slope again, as in a fresh controller
        assert controller.nmpc.estimated_force_velocity_slope is None
    finally:
        controller.close()


def test_the_studies_build_the_robust_nmpc_and_the_pd():
    from controller.baselines.predictive_pd import PredictivePdController
    from cosim.studies.compare import library as comparison

    case = comparison.ComparisonCase(1.0, 2.5, 0.02, 0.0, True)
    controller = comparison.make_controller("robust", case)
    try:
        assert isinstance(controller, EstimatingNmpc)
        assert controller.settings.actuator_model == "lag"   # it is told the lag
        assert controller.model.actuator.time_constant == 0.02
    finally:
        controller.close()
    pd = mismatch.make_controller(mismatch.case_list(quick=True)[0],
                                  PD, 1400.0)
    assert isinstance(pd, PredictivePdController)
    assert pd.settings.force_threshold == 1400.0
