"""Estimation from what an exoskeleton measures, for the NMPC's inner model: each estimator a
class with ``reset``, ``snapshot`` and ``restore``, run per sample by
:class:`controller.configurations.robust.EstimatingNmpc`.

Public face:

- :mod:`controller.estimation.calibration`: the standing calibration of the tendon slack length
  (:class:`~controller.estimation.calibration.StandingCalibration`).
- :mod:`controller.estimation.offset`: offset-free MPC, the dF_T/dt offset
  (:class:`~controller.estimation.offset.ForceRateOffsetEstimator`).
- :mod:`controller.estimation.slope`: the force-velocity slope
  (:class:`~controller.estimation.slope.ForceVelocitySlopeEstimator`).
- :mod:`controller.estimation.actuator_identification`: the actuator's lag and delay
  (:class:`~controller.estimation.actuator_identification.ActuatorIdentifier`), the probe while
  standing and the hand-over to the actuator-aware NMPC
  (:class:`~controller.estimation.actuator_identification.ActuatorAdaptation`).
- :mod:`controller.estimation.noise`: the white-noise level of a measured signal from its own
  second differences (:func:`~controller.estimation.noise.noise_sigma`), which the standing
  calibration measures and the identifier and the offset estimator are set from.
- :mod:`controller.estimation.peak_feedback`: the hop-to-hop peak feedback, a margin on the
  NMPC's threshold learned from each hop's measured peak
  (:class:`~controller.estimation.peak_feedback.HopPeakFeedback`).
- :mod:`controller.estimation.nmpc_ops`: an NMPC as the robust composition's C code sees it
  (:class:`~controller.estimation.nmpc_ops.NmpcOps`, the ops table of
  ``csrc/robust_composition.h``, ctypes callbacks into an NmpcController).


Each estimator's arithmetic is C (:mod:`controller.clib`, ``controller/clib/csrc``: one source
for both controller FMUs); the classes here are its bindings.

The estimators use the NMPC (:mod:`controller.nmpc`) and the NLP (:mod:`controller.nlp`), never
a configuration or an FMU. The modules are imported by name, not re-exported here.
"""
