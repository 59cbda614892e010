"""The controller FMU's parameter values -> the library objects of the NMPC it runs.

``configuration`` names a configuration of :mod:`controller.configurations.variants` ("paper", "default",
"actuator_aware", "robust"): its structural settings
(:func:`controller.configurations.variants.settings_for`) and run-time values
(:func:`controller.configurations.variants.runtime_for`: threshold, limit, the positive-work weight, the
contact gate, the forecast's expected period from ``hop_frequency``) are the base.
Every row of the FMU's table sourced in ``settings`` or ``runtime``
(:data:`controller.fmu.parameters.CONFIGURED_ROOTS`: horizon, sample time, activation prediction,
inner model, weights, slack penalties) that the user left unset takes the configuration's
value; a value the user set (``chosen``: the FMU's host set it before initialisation,
:attr:`fmu_src.fmi.slave.SafeSlave.host_set`) overrides it, even one equal to the start value.
So ``configuration = paper`` gives the paper's held activation although
``activation_prediction`` reads "excitation", ``activation_prediction = excitation`` set with
``paper`` gives the excitation, and ``horizon_steps = 10`` with ``actuator_aware`` gives 10 fine
intervals before its coarse ones. With ``robust``, a cost weight set (any of
:data:`controller.fmu.parameters.ROBUST_SWITCHED_WEIGHTS`) holds throughout: no switch to the
impulse cost when a plan binds the threshold.

The inner model (``model`` rows) is always the FMU's values: its muscle and body (the plant's,
copied by the master) and what the controller is told of the actuator
(``actuator_time_constant``, ``actuator_delay``). A lag > 0 needs a configuration that models
it: the others are refused by name (they would ignore it). The delay must be a whole number of
``sample_time`` (refused by name otherwise). What it is told of the actuator's force rate limit
(``actuator_force_rate_limit``) is the FMU's value too, whatever the configuration: a value > 0
adds the NLP's command-change bounds (``actuator_rate_limit``), the hand-over NMPC's too.

Estimation (:mod:`controller.estimation`): ``robust`` always estimates (the standing
calibration, the dF_T/dt offset and the force-velocity slope, :func:`controller.configurations.variants.
with_estimation`); for the others ``standing_calibration`` (the tendon slack length from the
first relaxed standing samples) and ``offset_estimation`` (offset-free MPC: the NLP gets the
offset parameter) switch them on, each with the library's default tuning. A parameter that the
configuration does not use (:data:`controller.fmu.parameters.USED_BY`) says so in its description;
set, the two switches with ``robust`` (:data:`controller.fmu.parameters.WARNED_WHEN_UNUSED`) are
ignored with a warning that names them (:attr:`Configuration.warnings`), as are robust's switched
cost weights, which then hold throughout. Neither is refused: a Modelica tool's or Simulink's FMU
import sets every parameter at its start value.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from controller.configurations import variants
from controller.configurations.robust import EstimatingNmpc
from controller.fmu.parameters import (
    CONFIGURED_ROOTS,
    CONTROLLER,
    ROBUST_SWITCHED_WEIGHTS,
    UNUSED_BECAUSE,
    USED_BY,
    WARNED_WHEN_UNUSED,
)
from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController
from fmu_src.fmi.table import get_path
from fmu_src.leg import HoppingParameters


@dataclass(frozen=True)
class Configuration:
    """What the controller FMU runs.

    Attributes:
        variant: the :mod:`controller.configurations.variants` name.
        settings: the NLP's structure (``force_rate_offset`` on with ``offset_estimation``).
        runtime: threshold, limit, weights and the inner model.
        standing_calibration: calibrate l_Ts while standing.
        offset_estimation: estimate the dF_T/dt offset.
        chosen: the parameters the user set (FMU names), which override the configuration.
        warnings: what the FMU logs as warnings at initialisation: the parameters set that the
            configuration ignores, and robust's cost switch turned off by a weight set.
    """

    variant: str
    settings: FormulationSettings
    runtime: RuntimeParameters
    standing_calibration: bool = False
    offset_estimation: bool = False
    chosen: frozenset[str] = field(default_factory=frozenset)
    warnings: tuple[str, ...] = ()

    @property
    def model(self) -> HoppingParameters:
        return self.runtime.model


def _configured(values: Mapping[str, Any], root: str, base: Any,
                chosen: Collection[str]) -> dict[str, Any]:
    """``values`` with each row of ``root`` that is not ``chosen`` replaced by ``base``'s."""
    resolved = dict(values)
    for row in CONTROLLER.parameters(root):
        if row.name not in chosen:
            resolved[row.name] = get_path(base, row.path)
    return resolved


def unused_warnings(variant: str, values: Mapping[str, Any],
                    chosen: Collection[str]) -> tuple[str, ...]:
    """A warning for each parameter of :data:`controller.fmu.parameters.WARNED_WHEN_UNUSED` that is
    ``chosen`` although configuration ``variant`` does not use it (its value, the configuration,
    why, the configurations that use it), and one if robust's switched weights are chosen."""
    warnings = [f"{name} = {values[name]!r} is ignored: configuration {variant!r} does not use it "
                f"({UNUSED_BECAUSE[variant, name]}; used by: {', '.join(USED_BY[name])})"
                for name in WARNED_WHEN_UNUSED if name in chosen and variant not in USED_BY[name]]
    weights = [name for name in ROBUST_SWITCHED_WEIGHTS if name in chosen]
    if variant in variants.ESTIMATING_CONFIGURATIONS and weights:
        warnings.append(f"{', '.join(weights)} set: configuration {variant!r} keeps the set cost "
                        "weights throughout (no switch to its impulse cost once a plan binds the "
                        "threshold)")
    return tuple(warnings)


def configure(values: Mapping[str, Any], *, chosen: Collection[str]) -> Configuration:
    """The configuration of the FMU parameter values ``values`` (by name, every parameter of
    :data:`controller.fmu.parameters.CONTROLLER`), of which the user set ``chosen`` (the others
    of :data:`controller.fmu.parameters.CONFIGURED_ROOTS` take the configuration's values); a
    ValueError names a refused value."""
    CONTROLLER.check(values, ["configuration"])
    variant = str(values["configuration"])
    chosen = frozenset(chosen)
    model = CONTROLLER.build("model", values)
    base_settings = variants.settings_for(variant, model)
    if model.actuator.has_lag and base_settings.actuator_model != "lag":
        raise ValueError(
            f"actuator_time_constant = {model.actuator.time_constant!r} s: configuration "
            f"{variant!r} models an ideal actuator and would ignore the lag (allowed: 0 with "
            f"{variant!r}; a lag > 0 with a configuration that models it: "
            f"{', '.join(_lag_configurations())}; an unmodelled lag: tell the controller 0)")
    resolved = _configured(values, "settings", base_settings, chosen)
    settings = CONTROLLER.build("settings", resolved, base_settings)
    # with a configuration that does not use it (robust: it always estimates), ignored (warned)
    offset = bool(values["offset_estimation"]) and variant in USED_BY["offset_estimation"]
    if offset:
        settings = replace(settings, force_rate_offset=True)
    model.actuator.delay_steps(settings.sample_time)   # a whole number of samples, by name
    pulses = CONTROLLER.build("pulses", values)   # validates hop_frequency, by name
    base_runtime = variants.runtime_for(variant, model, float(values["force_threshold"]),
                                        float(values["actuator_force_max"]), pulses.frequency)
    resolved = _configured(resolved, "runtime", base_runtime, chosen)
    # the told rate limit is the FMU's value whatever the configuration, as the threshold
    runtime = CONTROLLER.build("runtime", resolved, base_runtime, model=model,
                               actuator_force_rate_limit=float(values["actuator_force_rate_limit"]))
    if runtime.actuator_force_rate_limit > 0.0:   # the NLP's command-change rows
        settings = variants.rate_limited_settings(variant, settings)
    calibration = bool(values["standing_calibration"]) and variant in USED_BY["standing_calibration"]
    return Configuration(variant, settings, runtime, calibration, offset, chosen,
                         unused_warnings(variant, values, chosen))


def _lag_configurations() -> list[str]:
    lag = HoppingParameters(actuator=replace(HoppingParameters().actuator, time_constant=0.01))
    return [v for v in variants.CONFIGURATIONS
            if variants.settings_for(v, lag).actuator_model == "lag"]


def make_controller(configuration: Configuration, **options: Any) -> NmpcController | EstimatingNmpc:
    """The controller of ``configuration``: an :class:`NmpcController` (``options`` are its
    keyword arguments: solver, deadline, input_delay_steps ...), wrapped in an
    :class:`EstimatingNmpc` (offsets not recorded: an FMU may run for hours) when it estimates."""
    nmpc = NmpcController(configuration.settings, configuration.runtime, **options)
    if configuration.variant in variants.ESTIMATING_CONFIGURATIONS:
        # its estimators, each with its tuning; the actuator-aware NMPC it may hand over to is
        # built as this one is; cost weights the user set hold throughout
        chose_weights = bool(configuration.chosen & set(ROBUST_SWITCHED_WEIGHTS))
        return variants.with_estimation(nmpc, controller_options=options,
                                        cost_switch=not chose_weights, record_offsets=False)
    if not (configuration.standing_calibration or configuration.offset_estimation):
        return nmpc
    # the switches' estimators, by the same composition (the NLP has the offset parameter
    # exactly when offset_estimation is on: configure)
    return variants.with_estimation(nmpc, calibration=configuration.standing_calibration,
                                    offset=configuration.offset_estimation, slope=False,
                                    identify_actuator=False, cost_switch=False,
                                    record_offsets=False, peak_feedback=False)


assert set(CONFIGURED_ROOTS) <= set(CONTROLLER.defaults)
assert set(ROBUST_SWITCHED_WEIGHTS) == set(variants.ROBUST_COST_WEIGHTS) - {"weight_impulse"}

__all__ = ["Configuration", "configure", "make_controller", "unused_warnings"]
