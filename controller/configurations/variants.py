"""The NMPC configurations the studies compare, by name, and one factory for them.

- ``paper``: the paper's formulation: 15 x 1 ms, activation held over the horizon, ideal actuator.
- ``default``: the project's default (:class:`~controller.nlp.formulation.FormulationSettings`
  defaults): 15 x 1 ms, activation predicted from the measured excitation, ideal actuator.
- ``actuator_aware``: the NMPC that knows its actuator and does no harm by design
  (``docs/actuator.md`` has the measurements behind each choice):

  * the actuator's lag is a state of the inner model (``actuator_model = "lag"`` when the lag
    it is told is > 0), its transport delay is predicted through with the commands already sent;
  * a horizon of 8 x 1 ms + 6 x 5 ms (38 ms), with the excitation forecast from its last
    period (``activation_prediction = "periodic"``): with a lagging actuator the force has to be
    built up before the pulse that needs it;
  * the actuator's positive power into the body is penalised (``positive_work_penalty``,
    weight :data:`AWARE_POSITIVE_WORK_WEIGHT`): force that arrives late, while the MTU shortens,
    pumps energy into the bounce, which raises the next landing and the next peak;
  * below half the body weight in tendon force the command is limited in proportion
    (``contact_force``): with a slack tendon the inner model no longer holds, and an actuator
    that pushes then can lift the body off (measured with a plant whose tendon is 10 % longer
    than the inner model's: the 38 ms prediction saw 42 kN at standing and pushed 1000 N);
  * activation and previous command are substituted, not decision variables
    (``eliminate_states``): the same predictions with a smaller QP, so the longer horizon and
    the extra state stay within the real-time budget.

- ``robust``: the configuration for a plant that is not the inner model (issue 17) and an actuator
  that may be slower than the controller is told (issue 16), :data:`DEFAULT_CONFIGURATION`
  (``docs/model-mismatch.md`` has the measurements):

  * with an ideal actuator (the lag it is told is 0) the paper's 15 x 1 ms horizon with the
    predicted activation (on its own model: the nominal 1500.0 N) plus the positive-work penalty
    and the contact gate of ``actuator_aware`` (do no harm: an unmodelled lag must not pump the
    bounce); with a lag it is told, the ``actuator_aware`` structure (lag state, 38 ms horizon,
    periodic excitation forecast), which a lagging actuator needs;
  * once a plan binds the threshold, a cost linear in the actuator force (the impulse) in
    place of most of eq. 8's quadratic terms (:data:`ROBUST_COST_WEIGHTS`): it pushes where a
    newton second unloads the peak most; before it, eq. 8's weights;
  * estimation from what an exoskeleton measures (:mod:`controller.estimation`,
    :mod:`controller.estimation.slope`): the standing calibration of the tendon slack length,
    the offset on dF_T/dt (offset-free MPC) and the force-velocity slope (the muscle's
    resistance to a velocity change, which decides how much the actuator can unload it).

:func:`make_nmpc` builds any of them for an inner model (its actuator included) and a threshold
(``robust`` as an :class:`~controller.configurations.robust.EstimatingNmpc` around the NMPC: the composition
that lists its mechanisms in the order a sample runs them).
"""

from __future__ import annotations

from dataclasses import replace

from controller.configurations.robust import (
    BindingCostSwitch,
    EstimatingNmpc,
    SlopeScaledWorkWeight,
    WorkWeightOfSlope,
)
from controller.estimation.actuator_identification import (
    ActuatorAdaptation,
    ActuatorIdentifier,
    ActuatorProbe,
)
from controller.estimation.calibration import StandingCalibration
from controller.estimation.offset import ForceRateOffsetEstimator
from controller.estimation.peak_feedback import HopPeakFeedback
from controller.estimation.slope import ForceVelocitySlopeEstimator
from controller.excitation import ForecastSettings
from controller.named_configurations import (
    AWARE_CONTACT_FRACTION,
    AWARE_POSITIVE_WORK_WEIGHT,
    AWARE_SETTINGS,
    CONFIGURATIONS,
    DEFAULT_CONFIGURATION,
    DEFAULT_SETTINGS,
    PAPER_SETTINGS,
    ROBUST_SETTINGS,
    hand_over_settings,
    runtime_for,
    settings_for,
)
from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController
from fmu_src.leg import HoppingParameters

#: Configurations whose controller estimates from the measurements (an EstimatingNmpc).
ESTIMATING_CONFIGURATIONS = ("robust",)

#: The robust NMPC's cost weights with an ideal actuator: the actuator impulse, linear in the
#: force (w_I; the force is >= 0), in place of most of eq. 8's quadratic force and increment
#: terms, and no cost on the tendon force below the threshold. Why: a quadratic force cost
#: spreads the push over the horizon and an increment cost smooths it, and both spend impulse
#: where it unloads the peak least (a 1 N s push unloads the nominal peak by 54 N 20 ms before
#: it, by 19 N 5 ms before it: docs/model-mismatch.md); the linear cost spends it where it
#: unloads most. Measured on the medium mismatch grid (library loops, 80 cases): the cases where
#: the predictive PD holds the threshold with less impulse 38 -> 15 of 46, impulse / the PD's
#: median 1.16 -> 0.95, held 79 / 80 either way, no harm. The small w_u, w_du > 0 keep the
#: condensed QP strictly convex.
#: It takes them on the first sample whose plan binds the threshold
#: (:class:`controller.configurations.robust.BindingCostSwitch`); until then eq. 8's weights (and w_I = 0),
#: whose quadratic force cost shaves a little off every peak. Why: where nothing needs doing,
#: the actuator probe while
#: standing perturbs the hops that follow by a few newtons either way (amplitude 0.5, 2.5 Hz,
#: 1500 N: +5.9 N on the unassisted peak with the impulse cost from the start, harm), and eq.
#: 8's shaving (-13.9 N, 1.0 N s per hop) keeps every peak under the unassisted one.
ROBUST_COST_WEIGHTS = {"weight_u": 0.01, "weight_du": 0.01, "weight_force": 0.0,
                       "weight_impulse": 3.0}
_EQ8_RUNTIME = RuntimeParameters()
#: w_P of the robust NMPC with an ideal actuator at the library's force-velocity slope (the
#: actuator-aware one); :func:`robust_positive_work_weight` lowers it with the estimated slope.
ROBUST_POSITIVE_WORK_WEIGHT = AWARE_POSITIVE_WORK_WEIGHT
#: The exponent of that scaling, (s / s_library)^4, clipped to at most 1. Measured on the
#: medium mismatch grid (library loops): the regression plant's four cases 1.027 / 1.047 /
#: 0.982 / 1.023 x the threshold at exponent 2, 1.012 / 1.026 / 0.978 / 1.008 at 4 (80 of 80
#: held; no other case changed by more than 0.05 N s per hop); its oracle holds the 0.75, 3 Hz
#: case at 1.000.
ROBUST_WORK_SLOPE_EXPONENT = 4.0
#: The robust NMPC's excitation forecast (its actuator-aware NMPC's, :mod:`controller.excitation`):
#: the next pulse forecast 2 standard deviations of the measured period early (5 % CV assumed
#: until three periods are measured), over the last 6 periods, the current pulse at its measured
#: amplitude. Why: with a lag the force has to be built before the pulse, and a hop that comes
#: earlier than the last one's period was pushed too late (the metronome forecast). Tuned on the
#: field study's TUNE seeds (docs/field-conditions.md): hops with period CV 10 % and amplitude
#: CV 20 %, a told 20 ms lag, worst 1622 / 1587 / 1568 N -> 1498 / 1499 / 1498 N at k = 2 (k = 1:
#: 1605 / 1504 / 1572 N); periodic hops are forecast as before from the third hop on (the
#: measured deviation is 0). The prior CV: 10 % at first, then 5 %, from the full compare grid
#: (periodic hops through the FMUs, 1500 N): at 10 % the early forecast of hops 2 and 3 made
#: the NMPC push against a phantom peak where the leg alone stays under the threshold, harm in 9
#: of 135 cases (amplitude 1, 2 Hz, a lag or delay: up to +28 N); at 5 % none. On the TUNE hop
#: cases the two priors hold the same number (10 of 12).
ROBUST_EXCITATION_FORECAST = ForecastSettings(timing_sigmas=2.0, prior_period_variability=0.05,
                                              periods_kept=6, scale_to_current_pulse=True)


class _RobustPositiveWorkWeight(WorkWeightOfSlope):
    """:func:`robust_positive_work_weight`'s rule for the library model, with a model's slope
    as an option."""

    def __call__(self, slope: float, model: HoppingParameters | None = None) -> float:
        if model is None:
            return super().__call__(slope)
        return WorkWeightOfSlope(ROBUST_POSITIVE_WORK_WEIGHT, model.contraction.force_velocity_slope,
                                 ROBUST_WORK_SLOPE_EXPONENT)(slope)


#: w_P [1] of the robust NMPC for the force-velocity slope s in use [1] (and optionally the
#: ``model`` whose slope is s_library, default the library's):
#: ``ROBUST_POSITIVE_WORK_WEIGHT min(1, (s / s_library)^ROBUST_WORK_SLOPE_EXPONENT)``, evaluated by
#: the composition's C code (``robust_work_weight``), which this object calls.
#:
#: Why: on a muscle that is nearly a force source (small s) the actuator unloads the tendon
#: only by pushing while the MTU shortens, which is positive work, and a weight that keeps a
#: late push from pumping the bounce (an actuator slower than the controller is told) keeps it
#: from unloading at all. Measured (docs/model-mismatch.md), a fixed w_P 0 / 1e2 / 1e3 / 3e3 /
#: 1e4: regression plant (s ~ 0.4) 0.953 / 0.984 / 1.000 / 1.039 / 1.094 x the threshold; the
#: nominal plant with an unmodelled 30 ms lag 1910 N (harm at 1e3) / 1827 (3e3) / 1751 (1e4)
#: against 1884 N unassisted. The estimate is the library slope on the nominal muscle (within
#: the deadband), so the nominal plant keeps 1e4.
robust_positive_work_weight = _RobustPositiveWorkWeight(
    ROBUST_POSITIVE_WORK_WEIGHT, HoppingParameters().contraction.force_velocity_slope,
    ROBUST_WORK_SLOPE_EXPONENT)


#: The robust NMPC's structure with an ideal actuator and a told rate limit: the actuator-aware
#: horizon (8 x 1 ms + 6 x 5 ms, the excitation forecast) with the command-change rows and robust's
#: estimation parameters. Why: a push that may rise by at most R T_s per sample has to start
#: earlier than the 15 ms horizon sees. Tuned on the field study's TUNE seeds
#: (docs/field-conditions.md): told 10 kN/s 1777 N -> 1501 N, 20 kN/s 1698 N -> 1497 N.
ROBUST_RATE_LIMITED_SETTINGS = replace(AWARE_SETTINGS, force_rate_offset=True,
                                       force_velocity_slope_parameter=True,
                                       actuator_rate_limit=True)


def rate_limited_settings(configuration: str, settings: FormulationSettings
                          ) -> FormulationSettings:
    """The NLP structure of ``configuration`` with a told rate limit: ``settings`` with the
    command-change rows (``actuator_rate_limit``); robust's ideal-actuator structure
    (:data:`ROBUST_SETTINGS`, not one a user changed) becomes
    :data:`ROBUST_RATE_LIMITED_SETTINGS`."""
    if configuration == "robust" and settings == ROBUST_SETTINGS:
        return ROBUST_RATE_LIMITED_SETTINGS
    return replace(settings, actuator_rate_limit=True)


def make_nmpc(configuration: str, model: HoppingParameters | None = None,
              force_threshold: float = 1500.0, actuator_force_max: float = 1000.0,
              hop_frequency: float | None = None, actuator_force_rate_limit: float = 0.0,
              **controller_options) -> NmpcController | EstimatingNmpc:
    """An :class:`NmpcController` of ``configuration`` (rti back-end unless ``solver`` says
    otherwise), for :data:`ESTIMATING_CONFIGURATIONS` wrapped with its estimators
    (:func:`with_estimation`). ``actuator_force_rate_limit`` [N/s] > 0: the NLP bounds every
    command change by it (the ``actuator_rate_limit`` structure), the hand-over NMPC too.

    The paper's and the default NMPC model an ideal actuator: a model with a lag is refused by
    name (``actuator_time_constant``); its delay, if any, is predicted through by all.
    ``controller_options`` go to :class:`NmpcController` (``deadline``, ``solver`` ...)."""
    model = model or HoppingParameters()
    settings = settings_for(configuration, model)
    runtime = runtime_for(configuration, model, force_threshold, actuator_force_max, hop_frequency)
    if actuator_force_rate_limit > 0.0:
        settings = rate_limited_settings(configuration, settings)
        runtime = replace(runtime, actuator_force_rate_limit=actuator_force_rate_limit)
    nmpc = NmpcController(settings, runtime, **controller_options)
    if configuration not in ESTIMATING_CONFIGURATIONS:
        return nmpc
    return with_estimation(nmpc, controller_options=controller_options)


def with_estimation(nmpc: NmpcController, calibration: bool = True, offset: bool = True,
                    slope: bool = True, identify_actuator: bool = True,
                    controller_options: dict | None = None,
                    cost_switch: bool = True, record_offsets: bool = True,
                    peak_feedback: bool = True) -> EstimatingNmpc:
    """``nmpc`` with the robust configuration's mechanisms (:mod:`controller.configurations.robust` lists them
    in the order a sample runs them), each where its NLP parameter or term exists and it is
    asked for: the standing calibration, the dF_T/dt offset, the force-velocity slope with the
    slope-scaled w_P (:func:`robust_positive_work_weight`, structures with the positive-work
    penalty and an ideal actuator), the cost switch to :data:`ROBUST_COST_WEIGHTS` once a plan
    binds the threshold (a structure with ``impulse_cost`` whose weights are eq. 8's, unless
    ``cost_switch`` is False: weights a user chose, even eq. 8's, hold throughout), and
    (``identify_actuator``) the identification of the actuator's lag and delay with the
    actuator probe and the hand-over to the actuator-aware structure
    (:func:`actuator_adaptation`; its NMPC is built as ``nmpc`` was, ``controller_options``
    changing some: solver, deadline, input_delay_steps ...), and (``peak_feedback``) the
    hop-to-hop peak feedback (:class:`controller.estimation.peak_feedback.HopPeakFeedback`).
    ``record_offsets``: keep the offset estimates of every sample (not in an FMU, which may run
    for hours)."""
    s = nmpc.settings
    slope_estimator = (ForceVelocitySlopeEstimator(nmpc)
                       if slope and s.force_velocity_slope_parameter else None)
    work_weight = None
    if slope_estimator is not None and s.positive_work_penalty and not s.actuator_model == "lag":
        work_weight = SlopeScaledWorkWeight(robust_positive_work_weight,
                                            nmpc.runtime.positive_work_weight)
    offset_estimator = ForceRateOffsetEstimator(nmpc) if offset and s.force_rate_offset else None
    adaptation = (actuator_adaptation(nmpc, offset_estimator, controller_options)
                  if identify_actuator else None)
    if adaptation is not None:   # hops vary: the forecast of every NMPC that forecasts
        adaptation.lag_controller.excitation_forecast_settings = ROBUST_EXCITATION_FORECAST
        if nmpc.formulation.periodic:
            nmpc.excitation_forecast_settings = ROBUST_EXCITATION_FORECAST
    # the impulse cost once the threshold binds, unless the weights were chosen otherwise
    unbound = {name: getattr(nmpc.runtime, name) for name in ROBUST_COST_WEIGHTS}
    switch = (BindingCostSwitch(ROBUST_COST_WEIGHTS, unbound)
              if s.impulse_cost and cost_switch and all(
                  value == getattr(_EQ8_RUNTIME, name) for name, value in unbound.items())
              else None)
    feedback = HopPeakFeedback(s.sample_time) if peak_feedback else None
    return EstimatingNmpc(nmpc, offset_estimator, StandingCalibration() if calibration else None,
                          slope_estimator, work_weight=work_weight, cost_switch=switch,
                          adaptation=adaptation, peak_feedback=feedback,
                          record_offsets=record_offsets)


def actuator_adaptation(nmpc: NmpcController, offset: ForceRateOffsetEstimator | None,
                        controller_options: dict | None = None) -> ActuatorAdaptation:
    """The identification of ``nmpc``'s actuator (:mod:`controller.estimation.actuator_identification`,
    the lag it is told as the prior), the actuator probe, and the NMPC that takes over once a
    lag or delay is found: ``nmpc`` itself if it models a lag, else the actuator-aware
    structure (lag state, 38 ms horizon, periodic forecast, positive-work penalty
    :data:`AWARE_POSITIVE_WORK_WEIGHT`) with ``nmpc``'s estimation hooks and run-time values,
    built now (compiled before the first step) with ``nmpc``'s options
    (:attr:`NmpcController.options`: the same solver and deadline, so a hand-over changes the
    structure, not how it is solved), ``controller_options`` changing some. ``offset``:
    ``nmpc``'s dF_T/dt offset estimator (None: none); the actuator-aware NMPC built here gets
    its own, ``nmpc`` itself keeps this one."""
    s = nmpc.settings
    if s.actuator_model == "lag":
        lag = nmpc
    else:
        lag_settings = hand_over_settings(s)
        # the actuator-aware structure's own cost (it has no impulse term): eq. 8's weights
        aware_cost = {name: getattr(_EQ8_RUNTIME, name) for name in ROBUST_COST_WEIGHTS}
        lag = NmpcController(lag_settings, replace(
            nmpc.runtime, positive_work_weight=AWARE_POSITIVE_WORK_WEIGHT, **aware_cost),
            **{**nmpc.options, **(controller_options or {})})
    model = nmpc.model
    identifier = ActuatorIdentifier(s.sample_time, model.body_weight, model.gravity,
                                    model.actuator.time_constant)
    lag_offset = offset
    if lag is not nmpc and offset is not None:
        lag_offset = ForceRateOffsetEstimator(lag)
    return ActuatorAdaptation(identifier, nmpc, lag, lag_offset, nmpc.delay_steps,
                              ActuatorProbe())


__all__ = ["AWARE_CONTACT_FRACTION", "AWARE_POSITIVE_WORK_WEIGHT", "AWARE_SETTINGS", "CONFIGURATIONS",
           "DEFAULT_CONFIGURATION", "DEFAULT_SETTINGS", "ESTIMATING_CONFIGURATIONS", "PAPER_SETTINGS",
           "ROBUST_COST_WEIGHTS", "ROBUST_EXCITATION_FORECAST", "ROBUST_RATE_LIMITED_SETTINGS",
           "ROBUST_POSITIVE_WORK_WEIGHT", "ROBUST_SETTINGS", "ROBUST_WORK_SLOPE_EXPONENT",
           "actuator_adaptation", "make_nmpc", "rate_limited_settings",
           "robust_positive_work_weight", "runtime_for",
           "settings_for", "with_estimation"]
