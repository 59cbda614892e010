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

:func:`controller.configurations.variants.with_estimation` builds the robust set; the other
configurations' ``standing_calibration`` and ``offset_estimation`` use the same composition
with only those.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from controller.estimation.actuator_identification import ActuatorAdaptation
from controller.estimation.calibration import StandingCalibration
from controller.estimation.offset import ForceRateOffsetEstimator
from controller.estimation.slope import ForceVelocitySlopeEstimator
from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import ControllerStats, NmpcController, StepResult, StepStatus
from fmu_src.leg import HoppingParameters

#: Relative change of w_P below which :class:`SlopeScaledWorkWeight` keeps the one in use (a
#: new run-time parameter set per sample would cost a validation each).
WORK_WEIGHT_STEP = 0.05
#: A plan binds the threshold when its predicted peak is within this of it [N]
#: (:class:`BindingCostSwitch`).
BINDING_MARGIN = 1.0


class SlopeScaledWorkWeight:
    """The positive-work weight w_P [1] as a function of the force-velocity slope in use
    (:func:`controller.configurations.variants.robust_positive_work_weight`).

    Args:
        weight_of_slope: w_P for a slope [1].
        base_weight: the w_P the NMPC was built with (:meth:`reset` returns to it).
    """

    def __init__(self, weight_of_slope: Callable[[float], float], base_weight: float) -> None:
        self.weight_of_slope = weight_of_slope
        self.base_weight = float(base_weight)

    def update(self, nmpc: NmpcController, slope: float) -> None:
        """Give ``nmpc`` the weight of ``slope`` [1] when it differs from the one in use by more
        than :data:`WORK_WEIGHT_STEP` of either."""
        weight = float(self.weight_of_slope(slope))
        current = nmpc.runtime.positive_work_weight
        if abs(weight - current) > WORK_WEIGHT_STEP * max(weight, current):
            nmpc.update_runtime(positive_work_weight=weight)

    def reset(self, nmpc: NmpcController) -> None:
        """``nmpc`` back to the base weight."""
        if nmpc.runtime.positive_work_weight != self.base_weight:
            nmpc.update_runtime(positive_work_weight=self.base_weight)


class BindingCostSwitch:
    """Run-time cost weights (``RuntimeParameters`` field names) that the NMPC takes on the first
    sample whose plan binds the threshold (its predicted peak within :data:`BINDING_MARGIN` of
    it), for good (until :meth:`reset`); before it, the weights it was built with. Only an NMPC
    whose structure has ``impulse_cost`` takes them (after a hand-over to the actuator-aware
    NMPC, which has none, that one keeps its own).

    Args:
        bound: the weights once bound.
        unbound: the weights before (:meth:`reset` returns to them).
    """

    def __init__(self, bound: Mapping[str, float], unbound: Mapping[str, float]) -> None:
        if set(bound) != set(unbound):
            raise ValueError(f"bound names {sorted(bound)} and unbound names {sorted(unbound)} "
                             "(allowed: the same weights)")
        self.bound_cost = dict(bound)
        self.unbound_cost = dict(unbound)
        #: whether a plan has bound the threshold (then ``bound_cost`` is in use)
        self.bound = False

    def update(self, nmpc: NmpcController, result: StepResult) -> None:
        """After ``nmpc``'s step: switch once its plan binds the threshold (from the next
        sample's solve on)."""
        if (not self.bound and result.predicted_peak_tendon_force
                >= nmpc.runtime.force_threshold - BINDING_MARGIN):
            self.bound = True
            if nmpc.settings.impulse_cost:
                nmpc.update_runtime(**self.bound_cost)

    def reset(self, nmpc: NmpcController) -> None:
        """Unbound again, ``nmpc`` with the weights it was built with."""
        if self.bound and nmpc.settings.impulse_cost:
            nmpc.update_runtime(**self.unbound_cost)
        self.bound = False

    def snapshot(self) -> dict:
        return {"bound": self.bound}

    def restore(self, state: dict) -> None:
        self.bound = bool(state["bound"])


class EstimatingNmpc:
    """An NMPC with the robust configuration's mechanisms (module docstring), each optional,
    behind the NMPC's ``step`` interface.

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
        record_offsets: keep every sample's offset in :attr:`offsets` (off for long FMU runs).
    """

    def __init__(self, controller: NmpcController, offset: ForceRateOffsetEstimator | None = None,
                 calibration: StandingCalibration | None = None,
                 slope: ForceVelocitySlopeEstimator | None = None, *,
                 work_weight: SlopeScaledWorkWeight | None = None,
                 cost_switch: BindingCostSwitch | None = None,
                 adaptation: ActuatorAdaptation | None = None,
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
        self.record_offsets = record_offsets
        #: every sample's offset estimate [N/s] (with ``record_offsets``)
        self.offsets: list[float] = []

    # -- what runs now ------------------------------------------------------------------------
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
        return self.cost_switch is not None and self.cost_switch.bound

    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """The running NMPC's plan (:meth:`NmpcController.plan`)."""
        return self.nmpc.plan()

    # -- one sample ---------------------------------------------------------------------------
    def step(self, measurement: Sequence[float] | np.ndarray,
             applied_force: float | None = None) -> StepResult:
        """One sample: measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1] -> actuator force [N],
        through the mechanisms in the module docstring's order. ``applied_force``: the force
        sensor's value, as for :meth:`NmpcController.step`."""
        adaptation = self.adaptation
        if adaptation is not None:                             # 1. identification, hand-over
            adaptation.update(measurement)
        nmpc = self.nmpc
        result = self._standing(nmpc, measurement, applied_force)   # 2. standing calibration
        if result is None:
            result = self._assist(nmpc, measurement, applied_force)   # 3.-9.
        if adaptation is not None:                             # 10. the command sent
            adaptation.record(result.actuator_force)
        return result

    def _standing(self, nmpc: NmpcController, measurement: Sequence[float] | np.ndarray,
                  applied_force: float | None) -> StepResult | None:
        """The standing calibration's sample: the result while it waits (0 N), else None."""
        calibration = self.calibration
        if calibration is None or calibration.done:
            return None
        calibrated = calibration.update(measurement, nmpc.model)
        if calibrated is not None:
            nmpc.update_runtime(model=calibrated)
            self._set_measurement_noise(calibration.noise)
            if self.adaptation is not None:   # the weight standing showed (a carried load)
                self.adaptation.identifier.set_body_weight(calibrated.body_weight)
            return None
        if calibration.done:
            return None
        if not all(math.isfinite(float(v)) for v in measurement[:5]):
            # the NMPC's own handling: counted, reported as INVALID_INPUT, 0 N (no plan)
            return nmpc.step(measurement, applied_force)
        return StepResult(0.0, 0.0, StepStatus.OK, float(measurement[0]))

    def _set_measurement_noise(self, noise: Sequence[float]) -> None:
        """The noise standing showed [F_T N, L_MT m, V_MT m/s, a, e]: the identifier's window and
        allowance, the offset estimators' force filter."""
        if self.adaptation is not None:
            self.adaptation.identifier.set_measurement_noise(noise[0], noise[2])
        offsets = [self.offset]
        if self.adaptation is not None and self.adaptation.lag_offset is not self.offset:
            offsets.append(self.adaptation.lag_offset)
        for offset in offsets:
            if offset is not None:
                offset.set_measurement_noise(noise[0])

    def _assist(self, nmpc: NmpcController, measurement: Sequence[float] | np.ndarray,
                applied_force: float | None) -> StepResult:
        probe = None                                           # 3. the actuator probe
        if self.adaptation is not None:
            calibrated = self.calibration is not None and self.calibration.calibrated is not None
            probe = self.adaptation.probe_command(calibrated)
        if self.slope is not None:                             # 4. the slope estimate
            slope = self.slope.update(measurement, nmpc.model_vector)
            if slope != nmpc.estimated_force_velocity_slope:
                nmpc.force_velocity_slope = slope
            work_weight = self.running_work_weight             # 5. w_P of the slope
            if work_weight is not None:
                work_weight.update(nmpc, slope)
        offset = self.running_offset
        if offset is not None:                                 # 6. the offset estimate
            nmpc.force_rate_offset = offset.update(measurement)
            if self.record_offsets:
                self.offsets.append(nmpc.force_rate_offset)
            if offset.force_gain < 1.0:   # a noisy force: the NMPC starts from the filtered
                measurement = np.array(measurement, dtype=float)
                measurement[0] = offset.filtered_force
        if probe is None:                                      # 7. the solve
            result = nmpc.step(measurement, applied_force)
        else:   # the probe: its command, the NMPC's bookkeeping
            nmpc.observe_excitation(float(measurement[4]))
            force = float(measurement[0])
            result = nmpc.send(probe, force if math.isfinite(force) else 0.0)
        if offset is not None:                                 # 8. the next force's prediction
            offset.predict(measurement, nmpc.acting_force, nmpc.model_vector,
                           nmpc.applied_at_sample_start)
        if self.cost_switch is not None:                       # 9. the cost switch
            self.cost_switch.update(nmpc, result)
        return result

    # -- life cycle ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the start: the first NMPC, no estimate, unbound, nothing identified."""
        if self.adaptation is not None:   # first: it decides which NMPC runs
            self.adaptation.reset()
        c = self.controller
        c.reset()
        if self.offset is not None:
            self.offset.reset()
        if self.calibration is not None:
            self.calibration.reset()
        if self.slope is not None:
            self.slope.reset()
            c.force_velocity_slope = None   # the model's until the first estimate
        if self.work_weight is not None:
            self.work_weight.reset(c)
        if self.cost_switch is not None:
            self.cost_switch.reset(c)
        self.offsets = []

    def close(self) -> None:
        """Release the solvers."""
        self.controller.close()
        if self.adaptation is not None and self.adaptation.lag_controller is not self.controller:
            self.adaptation.lag_controller.close()

    def snapshot(self) -> dict:
        """Everything that evolves from step to step, as plain data (the running NMPC's
        :meth:`~NmpcController.snapshot`, each mechanism's), for FMU get/set state; see
        :meth:`restore`."""
        state: dict = {"controller": self.nmpc.snapshot(), "offsets": list(self.offsets)}
        for name, part in self._parts():
            state[name] = part.snapshot()
        offset = self.running_offset
        if offset is not None:
            state["offset"] = offset.snapshot()
        return state

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` of an EstimatingNmpc built alike."""
        if self.adaptation is not None:   # first: it decides which NMPC runs
            self.adaptation.restore(state["adaptation"])
        self.nmpc.restore(state["controller"])   # its run-time weights included
        self.offsets = list(state["offsets"])
        for name, part in self._parts():
            if name != "adaptation":
                part.restore(state[name])
        offset = self.running_offset
        if offset is not None:
            offset.restore(state["offset"])

    def _parts(self) -> list[tuple[str, object]]:
        """The mechanisms with a state of their own, by snapshot key."""
        parts = (("adaptation", self.adaptation), ("calibration", self.calibration),
                 ("slope", self.slope), ("cost_switch", self.cost_switch))
        return [(name, part) for name, part in parts if part is not None]


__all__ = ["BINDING_MARGIN", "BindingCostSwitch", "EstimatingNmpc", "SlopeScaledWorkWeight",
           "WORK_WEIGHT_STEP"]
