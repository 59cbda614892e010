"""The robust NMPC in one place: an NMPC and the mechanisms around it, in the order a sample
runs them.

What ``robust`` is (:mod:`controller.configurations.variants`, ``docs/model-mismatch.md`` and
``docs/actuator.md`` have the measurements behind each choice):

Structure of the NLP (:func:`controller.named_configurations.settings_for`,
:func:`controller.named_configurations.runtime_for`; fixed once built):

- the positive-work penalty (``positive_work_penalty``, weight w_P), an impulse-cost term
  (``impulse_cost``, weight w_I), the contact gate (``RuntimeParameters.contact_force``), and
  the NLP parameters of the dF_T/dt offset (``force_rate_offset``) and of the force-velocity
  slope (``force_velocity_slope_parameter``); with a lag it is told, the actuator-aware
  structure (lag state, 38 ms horizon, periodic excitation forecast) instead.

Per sample (:meth:`EstimatingNmpc.step`, each a class with ``reset``, ``snapshot`` and
``restore``):

1. the actuator identification
   (:class:`controller.estimation.actuator_identification.ActuatorAdaptation`): the identifier
   sees the measurement first, and on evidence of a lag or delay the actuator-aware NMPC takes
   over (the NMPC that runs from then on);
2. the standing calibration of the tendon slack length
   (:class:`controller.estimation.calibration.StandingCalibration`): 0 N until it is done, then
   the calibrated inner model (its body weight the standing force where that differs), and the
   measurement noise and the body weight it saw to the identifier
   (:meth:`controller.estimation.actuator_identification.ActuatorIdentifier.set_measurement_noise`)
   and the offset estimators;
3. the actuator probe (:class:`controller.estimation.actuator_identification.ActuatorProbe`):
   one short push right after the calibration, so that the actuator is identified before the
   first hop;
4. the force-velocity slope estimate
   (:class:`controller.estimation.slope.ForceVelocitySlopeEstimator`), given to the NMPC;
5. the slope-scaled positive-work weight (:class:`SlopeScaledWorkWeight`);
6. the dF_T/dt offset estimate (:class:`controller.estimation.offset.ForceRateOffsetEstimator`),
   given to the NMPC (offset-free MPC); with a noisy force the NMPC starts from its filtered
   force;
7. the NMPC's solve (:class:`controller.nmpc.NmpcController`), or the probe's command;
8. the offset estimator's prediction of the next force;
9. the cost switch once a plan binds the threshold (:class:`BindingCostSwitch`);
10. the identifier records the command sent.

Around steps 3-10, on every sample after the calibration, the hop-to-hop peak feedback
(:class:`controller.estimation.peak_feedback.HopPeakFeedback`): the measured force and
excitation before the probe, the command sent after the step; when a hop ends and the margin it
learned from that hop's peak changes, every NMPC of the composition takes the threshold minus
the margin (the standing calibration's force noise sets its dead band).

The order and the rules are C, written once for both controller FMUs
(``controller/clib/csrc/robust_composition.h``): the composition calls the mechanisms' C functions
directly and each NMPC through an ops table (:class:`controller.estimation.nmpc_ops.NmpcOps`,
ctypes callbacks into the :class:`NmpcController` here; the native FMU's own NMPC there). This
module is its binding: the settings and the C state (the cost switch's), the NMPCs' own state
and the results they return.

:func:`controller.configurations.variants.with_estimation` builds the robust set; the other
configurations' ``standing_calibration`` and ``offset_estimation`` use the same composition
with only those.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Mapping, Sequence

import numpy as np

from controller import clib
from controller.estimation.actuator_identification import ActuatorAdaptation
from controller.estimation.calibration import StandingCalibration
from controller.estimation.nmpc_ops import COST_WEIGHT_NAMES, MAX_MEASUREMENT, NmpcOps
from controller.estimation.offset import ForceRateOffsetEstimator
from controller.estimation.peak_feedback import HopPeakFeedback
from controller.estimation.slope import ForceVelocitySlopeEstimator
from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import ControllerStats, NmpcController, StepResult, StepStatus
from fmu_src.leg import HoppingParameters

#: Relative change of w_P below which the slope-scaled w_P keeps the one in use (a new
#: run-time parameter set per sample would cost a validation each).
WORK_WEIGHT_STEP = 0.05
#: A plan binds the threshold when its predicted peak is within this of it [N]
#: (:class:`BindingCostSwitch`).
BINDING_MARGIN = 1.0

_STANDING, _SOLVED, _PROBE, _FAILED = 0, 1, 2, 3   # robust_composition.h's kinds
_ERRORS = {1: "an NMPC op failed", 2: "a mechanism's C code failed",
           3: "a measurement of another length (allowed: 5 to 8 values)"}
_voidp = ctypes.c_void_p


class _WorkWeightRule(ctypes.Structure):
    """``RobustWorkWeight``."""

    _fields_ = [("base_weight", ctypes.c_double), ("library_slope", ctypes.c_double),
                ("exponent", ctypes.c_double)]


class _Settings(ctypes.Structure):
    """``RobustCompositionSettings``."""

    _fields_ = [("start", _voidp), ("adaptation", _voidp), ("adaptation_state", _voidp),
                ("calibration_settings", _voidp), ("calibration", _voidp),
                ("slope_settings", _voidp), ("slope", _voidp), ("slope_regressor", _voidp),
                ("offset_settings", _voidp), ("offset", _voidp), ("offset_next_force", _voidp),
                ("lag_offset_next_force", _voidp), ("work_weight", _WorkWeightRule),
                ("base_work_weight", ctypes.c_double), ("work_weight_step", ctypes.c_double),
                ("binding_margin", ctypes.c_double),
                ("bound_cost", ctypes.c_double * len(COST_WEIGHT_NAMES)),
                ("unbound_cost", ctypes.c_double * len(COST_WEIGHT_NAMES)),
                ("has_work_weight", ctypes.c_int), ("has_cost_switch", ctypes.c_int),
                ("peak_feedback_settings", _voidp), ("peak_feedback", _voidp),
                ("force_threshold", ctypes.c_double)]


class _State(ctypes.Structure):
    """``RobustCompositionState``: a view of the C state's bytes."""

    _fields_ = [("bound", ctypes.c_int), ("reserved", ctypes.c_int)]


class _Output(ctypes.Structure):
    """``RobustStepOutput``."""

    _fields_ = [("command", ctypes.c_double), ("peak", ctypes.c_double),
                ("offset", ctypes.c_double), ("status", ctypes.c_int), ("kind", ctypes.c_int),
                ("error", ctypes.c_int), ("offset_given", ctypes.c_int), ("nmpc", ctypes.c_int),
                ("reserved", ctypes.c_int)]


@functools.cache
def _composition_c() -> dict:
    """The composition's C functions, its structs' sizes checked against the C ones."""
    for name, ours in (("robust_composition_settings", _Settings),
                       ("robust_composition_state", _State), ("robust_step_output", _Output)):
        clib.check_mirror(f"{name}_size", ours)
    c_int, c_double = ctypes.c_int, ctypes.c_double
    return {"step": clib.declare("robust_composition_step", c_int, _voidp, _voidp, _voidp,
                                 c_int, c_double, c_int, _voidp),
            "reset": clib.declare("robust_composition_reset", c_int, _voidp, _voidp),
            "check": clib.declare("robust_composition_state_check", c_int, _voidp, _voidp),
            "work_weight": clib.declare("robust_work_weight", c_double, _voidp, c_double)}


class WorkWeightOfSlope:
    """w_P [1] as a function of the force-velocity slope s [1]:
    ``base_weight min(1, (s / library_slope)^exponent)`` (``robust_work_weight`` in
    ``csrc/robust_composition.c``, the one home of the formula: calling this object calls it).

    Args:
        base_weight: w_P at and above the library slope [1].
        library_slope: s_library [1].
        exponent: [1].
    """

    def __init__(self, base_weight: float, library_slope: float, exponent: float) -> None:
        self.rule = _WorkWeightRule(float(base_weight), float(library_slope), float(exponent))
        self._address = ctypes.addressof(self.rule)

    def __call__(self, slope: float) -> float:
        return _composition_c()["work_weight"](self._address, float(slope))


class SlopeScaledWorkWeight:
    """The positive-work weight w_P [1] as a function of the force-velocity slope in use
    (:func:`controller.configurations.variants.robust_positive_work_weight`); the composition's
    C code gives it to the NMPC when it differs from the one in use by more than
    :data:`WORK_WEIGHT_STEP` of either.

    Args:
        weight_of_slope: w_P for a slope [1], a :class:`WorkWeightOfSlope` (its ``rule`` is what
            the C code evaluates).
        base_weight: the w_P the NMPC was built with (a reset returns to it).
    """

    def __init__(self, weight_of_slope: WorkWeightOfSlope, base_weight: float) -> None:
        if not isinstance(getattr(weight_of_slope, "rule", None), _WorkWeightRule):
            raise ValueError(f"weight_of_slope = {weight_of_slope!r} (allowed: a "
                             "WorkWeightOfSlope, the formula the C composition evaluates)")
        self.weight_of_slope = weight_of_slope
        self.base_weight = float(base_weight)


class BindingCostSwitch:
    """Run-time cost weights (``RuntimeParameters`` field names: those of
    :data:`controller.estimation.nmpc_ops.COST_WEIGHT_NAMES`) that the NMPC takes on the first
    sample whose plan binds the threshold (its predicted peak within :data:`BINDING_MARGIN` of
    it), for good (until a reset); before it, the weights it was built with. Only an NMPC whose
    structure has ``impulse_cost`` takes them (after a hand-over to the actuator-aware NMPC,
    which has none, that one keeps its own). The switch is the composition's C code.

    Args:
        bound: the weights once bound.
        unbound: the weights before (a reset returns to them).
    """

    def __init__(self, bound: Mapping[str, float], unbound: Mapping[str, float]) -> None:
        if set(bound) != set(unbound):
            raise ValueError(f"bound names {sorted(bound)} and unbound names {sorted(unbound)} "
                             "(allowed: the same weights)")
        if set(bound) != set(COST_WEIGHT_NAMES):
            raise ValueError(f"cost weight names {sorted(bound)} (allowed: "
                             f"{', '.join(COST_WEIGHT_NAMES)})")
        self.bound_cost = dict(bound)
        self.unbound_cost = dict(unbound)
        self._state: _State | None = None   # the composition's C state, once it runs it

    def attach(self, state: _State) -> None:
        """Read :attr:`bound` from ``state``, the C state of the composition that runs it."""
        self._state = state

    @property
    def bound(self) -> bool:
        """Whether a plan has bound the threshold (then ``bound_cost`` is in use)."""
        return self._state is not None and bool(self._state.bound)


class EstimatingNmpc:
    """An NMPC with the robust configuration's mechanisms (module docstring), each optional,
    behind the NMPC's ``step`` interface; the sample runs in C (``robust_composition_step``).

    Args:
        controller: the NMPC it starts with (built with ``FormulationSettings(
            force_rate_offset=True)`` if an offset estimator is given).
        offset: the offset estimator of ``controller`` (None: no offset-free MPC).
        calibration: the standing calibration (None: none). Until it is done the command is 0 N
            (no solve); on the sample that completes it the NMPC's model becomes the
            calibrated one (:meth:`NmpcController.update_runtime`: one cold start, while
            standing, before there is anything to do).
        slope: the force-velocity slope estimator (None: the library slope).
        work_weight: the slope-scaled w_P (None: the run-time value stays); needs ``slope`` and
            ``positive_work_penalty`` in the NMPC's settings.
        cost_switch: the cost switch at binding (None: the weights stay).
        adaptation: the actuator identification and the hand-over to the actuator-aware NMPC
            (None: none); its ``controller`` must be ``controller``.
        peak_feedback: the hop-to-hop peak feedback (None: none): the margin it learns is
            taken off ``controller``'s threshold (its run-time value when this is built) in
            every NMPC of the composition.
        record_offsets: keep every sample's offset in :attr:`offsets` (off for long FMU runs).

    Attributes:
        error: the exception of the NMPC op that made the last failed sample fail (a step that
            failed returns 0 N with ``StepStatus.SOLVER_FAILURE``), else None.
    """

    def __init__(self, controller: NmpcController, offset: ForceRateOffsetEstimator | None = None,
                 calibration: StandingCalibration | None = None,
                 slope: ForceVelocitySlopeEstimator | None = None, *,
                 work_weight: SlopeScaledWorkWeight | None = None,
                 cost_switch: BindingCostSwitch | None = None,
                 adaptation: ActuatorAdaptation | None = None,
                 peak_feedback: HopPeakFeedback | None = None,
                 record_offsets: bool = True) -> None:
        if work_weight is not None and not (
                slope is not None and controller.settings.positive_work_penalty):
            raise ValueError("work_weight needs a slope estimator and "
                             "positive_work_penalty = True in the controller's settings")
        if offset is not None and not controller.settings.force_rate_offset:
            raise ValueError("force_rate_offset = False in the controller's settings (allowed: "
                             "True: the NLP needs the offset parameter for offset-free MPC)")
        if adaptation is not None and adaptation.controller is not controller:
            raise ValueError("adaptation starts from another NMPC (allowed: one built for "
                             "this controller)")
        self.controller = controller
        self.offset = offset
        self.calibration = calibration
        self.slope = slope
        self.work_weight = work_weight
        self.cost_switch = cost_switch
        self.adaptation = adaptation
        self.peak_feedback = peak_feedback
        #: the threshold the peak feedback's margin is taken off [N]
        self.force_threshold = float(controller.runtime.force_threshold)
        self.record_offsets = record_offsets
        #: every sample's offset estimate [N/s] (with ``record_offsets``)
        self.offsets: list[float] = []
        self.error: BaseException | None = None
        self._c = _composition_c()
        self._step_c = self._c["step"]
        if adaptation is not None:
            self._ops = [adaptation.start_ops, adaptation.lag_ops]
        else:
            self._ops = [NmpcOps(controller)]
        for ops in self._ops:
            ops.calibration = calibration
        self._sample = self._ops[0].sample
        self._settings = self._c_settings()
        self._state = clib.CState(ctypes.sizeof(_State))
        self._view = _State.from_buffer(self._state.buffer)
        if cost_switch is not None:
            cost_switch.attach(self._view)
        self._output = _Output()
        self._pointers = (ctypes.addressof(self._settings), ctypes.addressof(self._state.buffer))
        self._output_address = ctypes.addressof(self._output)

    def _c_settings(self) -> _Settings:
        """The C settings: the mechanisms' structs, the start NMPC's ops, the rules' values."""
        config = _Settings(start=self._ops[0].address, work_weight_step=WORK_WEIGHT_STEP,
                           binding_margin=BINDING_MARGIN)
        if self.adaptation is not None:
            config.adaptation, config.adaptation_state = self.adaptation.c_arguments
            lag_offset = self.adaptation.lag_offset
            if lag_offset is not None:
                config.lag_offset_next_force = lag_offset.c_next_tendon_force
        if self.calibration is not None:
            config.calibration_settings, config.calibration = self.calibration.c_arguments
        if self.slope is not None:
            config.slope_settings, config.slope, config.slope_regressor = self.slope.c_arguments
        if self.offset is not None:
            config.offset_settings, config.offset = self.offset.c_arguments
            config.offset_next_force = self.offset.c_next_tendon_force
        if self.work_weight is not None:
            config.has_work_weight = 1
            config.work_weight = self.work_weight.weight_of_slope.rule
            config.base_work_weight = self.work_weight.base_weight
        if self.peak_feedback is not None:
            config.peak_feedback_settings, config.peak_feedback = self.peak_feedback.c_arguments
            config.force_threshold = self.force_threshold
        if self.cost_switch is not None:
            config.has_cost_switch = 1
            for i, name in enumerate(COST_WEIGHT_NAMES):
                config.bound_cost[i] = self.cost_switch.bound_cost[name]
                config.unbound_cost[i] = self.cost_switch.unbound_cost[name]
        return config

    # -- what runs now ------------------------------------------------------------------------
    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (``RobustCompositionSettings``, the ctypes mirror; read only):
        a native build writes its numbers into its sources (its pointers are the host's)."""
        return self._settings

    @property
    def nmpc(self) -> NmpcController:
        """The NMPC that runs now: ``controller``, or the actuator-aware one after a hand-over."""
        return self.controller if self.adaptation is None else self.adaptation.running

    @property
    def running_offset(self) -> ForceRateOffsetEstimator | None:
        """The offset estimator of :attr:`nmpc`."""
        return (self.offset if self.adaptation is None
                else self.adaptation.offset_estimator(self.offset))

    @property
    def running_work_weight(self) -> SlopeScaledWorkWeight | None:
        """The w_P rule of :attr:`nmpc` (the actuator-aware NMPC keeps its own w_P)."""
        return self.work_weight if self.nmpc is self.controller else None

    @property
    def settings(self) -> FormulationSettings:
        return self.nmpc.settings

    @property
    def model(self) -> HoppingParameters:
        return self.nmpc.model

    @property
    def runtime(self) -> RuntimeParameters:
        return self.nmpc.runtime

    @property
    def stats(self) -> ControllerStats:
        return self.nmpc.stats

    @property
    def force_rate_offset(self) -> float:
        """The offset d [N/s] the running NMPC predicts with."""
        return self.nmpc.force_rate_offset

    @property
    def threshold_bound(self) -> bool:
        """Whether a plan has bound the threshold (:class:`BindingCostSwitch`)."""
        return self.cost_switch is not None and bool(self._view.bound)

    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """The running NMPC's plan (:meth:`NmpcController.plan`)."""
        return self.nmpc.plan()

    # -- one sample ---------------------------------------------------------------------------
    def step(self, measurement: Sequence[float] | np.ndarray,
             applied_force: float | None = None) -> StepResult:
        """One sample: measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1] -> actuator force [N],
        through the mechanisms in the module docstring's order (``robust_composition_step``).
        ``applied_force``: the force sensor's value, as for :meth:`NmpcController.step`. A
        sample an NMPC op or a mechanism fails is 0 N with ``StepStatus.SOLVER_FAILURE``
        (:attr:`error` keeps why)."""
        sample = self._sample
        buffer = sample.buffer
        n = len(measurement)
        m = min(n, MAX_MEASUREMENT)
        buffer[:m] = [float(x) for x in measurement[:m]]
        sample.measurement = measurement
        sample.result = None
        with_applied = applied_force is not None
        out = self._output
        self._step_c(*self._pointers, sample.address, n,
                        float(applied_force) if with_applied else 0.0, with_applied,
                        self._output_address)
        if self.record_offsets and out.offset_given:
            self.offsets.append(out.offset)
        kind = out.kind
        if kind == _SOLVED or kind == _PROBE:
            return sample.result
        if kind == _STANDING:
            return StepResult(0.0, 0.0, StepStatus.OK, float(measurement[0]))
        self.error = sample.error or RuntimeError(_ERRORS.get(out.error, f"error {out.error}"))
        sample.error = None
        return StepResult(0.0, 0.0, StepStatus.SOLVER_FAILURE, 0.0)

    # -- life cycle ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the start: the first NMPC, no estimate, unbound, nothing identified."""
        if self.adaptation is not None:
            self.adaptation.reset_controllers()
        self.controller.reset()
        if self._c["reset"](*self._pointers):   # the C states, and the start NMPC's values
            error, self._sample.error = self._sample.error, None
            raise RuntimeError("the robust composition's reset failed") from error
        if self.calibration is not None:
            self.calibration.calibrated = None
        self.offsets = []

    def close(self) -> None:
        """Release the solvers."""
        self.controller.close()
        if self.adaptation is not None and self.adaptation.lag_controller is not self.controller:
            self.adaptation.lag_controller.close()

    def snapshot(self) -> dict:
        """Everything that evolves from step to step, as plain data (the running NMPC's
        :meth:`~NmpcController.snapshot`, the waiting actuator-aware NMPC's, the composition's C
        state, each mechanism's), for FMU get/set state; see :meth:`restore`."""
        state: dict = {"controller": self.nmpc.snapshot(), "offsets": list(self.offsets),
                       "composition": self._state.snapshot()}
        reserve = self._reserve()
        if reserve is not None:   # its forecast has seen the hops (a later hand-over needs it)
            state["reserve"] = reserve.snapshot()
        for name, part in self._parts():
            state[name] = part.snapshot()
        offset = self.running_offset
        if offset is not None:
            state["offset"] = offset.snapshot()
        if self.peak_feedback is not None:
            state["peak_feedback"] = self.peak_feedback.snapshot()
        return state

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` of an EstimatingNmpc built alike (ValueError for a
        composition state its C check refuses: the state stays)."""
        before = self._state.snapshot()
        self._state.restore(state["composition"])
        if self._c["check"](*self._pointers):
            self._state.restore(before)
            raise ValueError("composition state: bound out of range (allowed: a snapshot of "
                             "an EstimatingNmpc built alike)")
        if self.adaptation is not None:   # first: it decides which NMPC runs
            self.adaptation.restore(state["adaptation"])
        self.nmpc.restore(state["controller"])   # its run-time weights included
        reserve = self._reserve()
        if reserve is not None and "reserve" in state:
            reserve.restore(state["reserve"])
        self.offsets = list(state["offsets"])
        for name, part in self._parts():
            if name != "adaptation":
                part.restore(state[name])
        offset = self.running_offset
        if offset is not None:
            offset.restore(state["offset"])
        if self.peak_feedback is not None:
            self.peak_feedback.restore(state["peak_feedback"], self.force_threshold)

    def _reserve(self) -> NmpcController | None:
        """The actuator-aware NMPC while it waits for a hand-over (None: none, or it runs)."""
        a = self.adaptation
        if a is None or a.lag_controller is self.controller or a.switched:
            return None
        return a.lag_controller

    def _parts(self) -> list[tuple[str, object]]:
        """The mechanisms with a state of their own, by snapshot key."""
        parts = (("adaptation", self.adaptation), ("calibration", self.calibration),
                 ("slope", self.slope))
        return [(name, part) for name, part in parts if part is not None]


__all__ = ["BINDING_MARGIN", "BindingCostSwitch", "EstimatingNmpc", "SlopeScaledWorkWeight",
           "WORK_WEIGHT_STEP", "WorkWeightOfSlope"]
