"""The controller FMU's parameter values -> the library objects of the NMPC it runs.

``configuration`` names a configuration of :mod:`controller.variants` ("paper", "default",
"actuator_aware", "robust"): its structural settings
(:func:`controller.variants.settings_for`) and run-time values
(:func:`controller.variants.runtime_for`: threshold, limit, the positive-work weight, the
contact gate, the forecast's expected period from ``hop_frequency``) are the base.
Every row of the FMU's table sourced in ``settings`` or ``runtime``
(:data:`controller.parameters.CONFIGURED_ROOTS`: horizon, sample time, activation prediction,
inner model, weights, slack penalties) that is left at its start value takes the
configuration's value; any other value overrides it. So ``configuration = paper`` gives the
paper's held activation although ``activation_prediction`` reads "excitation", and
``horizon_steps = 10`` with ``actuator_aware`` gives 10 fine intervals before its coarse ones.
A value equal to the start value cannot override a configuration (``activation_prediction =
excitation`` with ``paper`` stays held: that is the ``default`` configuration).

The inner model (``model`` rows) is always the FMU's values: its muscle and body (the plant's,
copied by the master) and what the controller is told of the actuator
(``actuator_time_constant``, ``actuator_delay``). A lag > 0 needs a configuration that models
it: the others are refused by name (they would ignore it). The delay must be a whole number of
``sample_time`` (refused by name otherwise).

Estimation (:mod:`controller.estimation`): ``robust`` always estimates (the standing
calibration, the dF_T/dt offset and the force-velocity slope, :func:`controller.variants.
with_estimation`); for the others ``standing_calibration`` (the tendon slack length from the
first relaxed standing samples) and ``offset_estimation`` (offset-free MPC: the NLP gets the
offset parameter) switch them on, each with the library's default tuning.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from controller import variants
from controller.estimation import ForceRateOffsetEstimator, StandingCalibration
from controller.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController
from controller.parameters import CONFIGURED_ROOTS, CONTROLLER
from controller.robust import EstimatingNmpc
from fmu_src.fmi.table import get_path
from fmu_src.leg import HoppingParameters


@dataclass(frozen=True)
class Configuration:
    """What the controller FMU runs.

    Attributes:
        variant: the :mod:`controller.variants` name.
        settings: the NLP's structure (``force_rate_offset`` on with ``offset_estimation``).
        runtime: threshold, limit, weights and the inner model.
        standing_calibration: calibrate l_Ts while standing.
        offset_estimation: estimate the dF_T/dt offset.
    """

    variant: str
    settings: FormulationSettings
    runtime: RuntimeParameters
    standing_calibration: bool = False
    offset_estimation: bool = False

    @property
    def model(self) -> HoppingParameters:
        return self.runtime.model


def _configured(values: Mapping[str, Any], root: str, base: Any) -> dict[str, Any]:
    """``values`` with each row of ``root`` left at its start value replaced by ``base``'s."""
    resolved = dict(values)
    for row in CONTROLLER.parameters(root):
        if row.typed(values[row.name]) == row.start:
            resolved[row.name] = get_path(base, row.path)
    return resolved


def configure(values: Mapping[str, Any]) -> Configuration:
    """The configuration of the FMU parameter values ``values`` (by name, every parameter of
    :data:`controller.parameters.CONTROLLER`); a ValueError names a refused value."""
    CONTROLLER.check(values, ["configuration"])
    variant = str(values["configuration"])
    model = CONTROLLER.build("model", values)
    base_settings = variants.settings_for(variant, model)
    if model.actuator.has_lag and base_settings.actuator_model != "lag":
        raise ValueError(
            f"actuator_time_constant = {model.actuator.time_constant!r} s: configuration "
            f"{variant!r} models an ideal actuator and would ignore the lag (allowed: 0 with "
            f"{variant!r}; a lag > 0 with a configuration that models it: "
            f"{', '.join(_lag_configurations())}; an unmodelled lag: tell the controller 0)")
    resolved = _configured(values, "settings", base_settings)
    settings = CONTROLLER.build("settings", resolved, base_settings)
    offset = bool(values["offset_estimation"])
    if offset:
        settings = replace(settings, force_rate_offset=True)
    model.actuator.delay_steps(settings.sample_time)   # a whole number of samples, by name
    pulses = CONTROLLER.build("pulses", values)   # validates hop_frequency, by name
    base_runtime = variants.runtime_for(variant, model, float(values["force_threshold"]),
                                        float(values["actuator_force_max"]), pulses.frequency)
    resolved = _configured(resolved, "runtime", base_runtime)
    runtime = CONTROLLER.build("runtime", resolved, base_runtime, model=model)
    return Configuration(variant, settings, runtime, bool(values["standing_calibration"]), offset)


def _lag_configurations() -> list[str]:
    lag = HoppingParameters(actuator=replace(HoppingParameters().actuator, time_constant=0.01))
    return [v for v in variants.NMPC_VARIANTS
            if variants.settings_for(v, lag).actuator_model == "lag"]


def make_controller(configuration: Configuration, **options: Any) -> NmpcController | EstimatingNmpc:
    """The controller of ``configuration``: an :class:`NmpcController` (``options`` are its
    keyword arguments: solver, deadline, input_delay_steps ...), wrapped in an
    :class:`EstimatingNmpc` (offsets not recorded: an FMU may run for hours) when it estimates."""
    nmpc = NmpcController(configuration.settings, configuration.runtime, **options)
    if configuration.variant in variants.ESTIMATING_VARIANTS:
        # its estimators, each with its tuning; the actuator-aware NMPC it may hand over to is
        # built as this one is
        estimating = variants.with_estimation(nmpc, controller_options=options)
        estimating.record_offsets = False
        return estimating
    if not (configuration.standing_calibration or configuration.offset_estimation):
        return nmpc
    offset = ForceRateOffsetEstimator(nmpc) if configuration.offset_estimation else None
    calibration = StandingCalibration() if configuration.standing_calibration else None
    return EstimatingNmpc(nmpc, offset, calibration, record_offsets=False)


assert set(CONFIGURED_ROOTS) <= set(CONTROLLER.defaults)

__all__ = ["Configuration", "configure", "make_controller"]
