"""The named NMPC configurations' NLP structures and run-time values, by name: data, no
controller object (what :class:`controller.nmpc.NmpcController` takes for a configuration's name,
and what :mod:`controller.configurations.variants` composes with the estimators; the configurations themselves
are described there).
"""

from __future__ import annotations

from dataclasses import replace

from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from fmu_src.leg import HoppingParameters

CONFIGURATIONS = ("paper", "default", "actuator_aware", "robust")
#: The configuration a controller (the FMU, a study) uses unless it is told another: one of
#: :data:`CONFIGURATIONS`.
DEFAULT_CONFIGURATION = "robust"

PAPER_SETTINGS = FormulationSettings(activation_prediction="held")
DEFAULT_SETTINGS = FormulationSettings()
#: The actuator-aware NMPC's structure for an ideal actuator ("lag" replaces "ideal" for a lag).
AWARE_SETTINGS = FormulationSettings(horizon_steps=8, coarse_steps=6, coarse_sample_time=0.005,
                                     coarse_integrator_steps=1, activation_prediction="periodic",
                                     positive_work_penalty=True, eliminate_states=True)
#: w_P of the positive-power cost (P_s = 100 W): 10 W of positive power over 1 ms costs as much
#: as 10 N of threshold violation at one node.
AWARE_POSITIVE_WORK_WEIGHT = 1e4
#: Contact gate: below this fraction of the body weight in tendon force the command is limited
#: in proportion (``RuntimeParameters.contact_force``): no pushing off a slack tendon.
AWARE_CONTACT_FRACTION = 0.5
#: The robust NMPC's structure for an ideal actuator: 15 x 1 ms, predicted activation, the
#: positive-work penalty, the NLP parameters of the offset and of the force-velocity slope, and
#: the impulse-cost term.
ROBUST_SETTINGS = FormulationSettings(positive_work_penalty=True, force_rate_offset=True,
                                      force_velocity_slope_parameter=True, impulse_cost=True)



def hand_over_settings(settings: FormulationSettings) -> FormulationSettings:
    """The structure of the actuator-aware NMPC that the robust NMPC of ``settings`` (an ideal
    actuator) hands over to once a lag or delay is identified: :data:`AWARE_SETTINGS` with the
    "lag" actuator model, and ``settings``' sample time, inner model, estimation hooks (offset,
    slope) and rate-limit rows (:func:`controller.configurations.variants.actuator_adaptation`)."""
    return replace(AWARE_SETTINGS, actuator_model="lag", sample_time=settings.sample_time,
                   inner_model=settings.inner_model, force_rate_offset=settings.force_rate_offset,
                   force_velocity_slope_parameter=settings.force_velocity_slope_parameter,
                   actuator_rate_limit=settings.actuator_rate_limit)

def settings_for(configuration: str,
                 model: HoppingParameters | None = None) -> FormulationSettings:
    """The structural settings of ``configuration`` for an inner model (whose actuator lag decides the
    actuator model of ``actuator_aware``)."""
    model = model or HoppingParameters()
    if configuration == "paper":
        return PAPER_SETTINGS
    if configuration == "default":
        return DEFAULT_SETTINGS
    if configuration == "actuator_aware":
        return replace(AWARE_SETTINGS,
                       actuator_model="lag" if model.actuator.has_lag else "ideal")
    if configuration == "robust":
        if model.actuator.has_lag:
            return replace(AWARE_SETTINGS, actuator_model="lag", force_rate_offset=True,
                           force_velocity_slope_parameter=True)
        return ROBUST_SETTINGS
    raise ValueError(f"configuration = {configuration!r} is unknown "
                     f"(allowed: {', '.join(CONFIGURATIONS)})")


#: The longest expected excitation period the forecast takes [s] (its parameter's range).
MAX_EXPECTED_PERIOD = 2.0


def runtime_for(configuration: str, model: HoppingParameters | None = None,
                force_threshold: float = 1500.0, actuator_force_max: float = 1000.0,
                hop_frequency: float | None = None) -> RuntimeParameters:
    """Run-time parameters of ``configuration``: the inner model, threshold and actuator limit, and
    for ``actuator_aware`` the positive-work weight and the expected excitation period
    (1 / ``hop_frequency`` [Hz]; None: learnt from the excitation alone)."""
    model = model or HoppingParameters()
    settings_for(configuration, model)   # validates the name
    extra = {}
    if configuration in ("actuator_aware", "robust"):
        extra["positive_work_weight"] = AWARE_POSITIVE_WORK_WEIGHT
        extra["contact_force"] = AWARE_CONTACT_FRACTION * model.body_weight
        if hop_frequency:
            # hops slower than the forecast's longest period (2 s) start from that period: the
            # forecast then measures the real one from the excitation
            extra["expected_excitation_period"] = min(1.0 / hop_frequency, MAX_EXPECTED_PERIOD)
    return RuntimeParameters(force_threshold=force_threshold,
                             actuator_force_max=actuator_force_max, model=model, **extra)


__all__ = ["AWARE_CONTACT_FRACTION", "AWARE_POSITIVE_WORK_WEIGHT", "AWARE_SETTINGS",
           "DEFAULT_CONFIGURATION", "DEFAULT_SETTINGS", "MAX_EXPECTED_PERIOD", "CONFIGURATIONS",
           "PAPER_SETTINGS", "ROBUST_SETTINGS", "hand_over_settings", "runtime_for",
           "settings_for"]
