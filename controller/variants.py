"""The NMPC configurations the studies compare, by name, and one factory for them.

- ``paper``: the paper's formulation: 15 x 1 ms, activation held over the horizon, ideal actuator.
- ``default``: the project's default (:class:`~controller.formulation.FormulationSettings`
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

:func:`make_nmpc` builds any of them for an inner model (its actuator included) and a threshold.
"""

from __future__ import annotations

from dataclasses import replace

from controller.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController
from fmu_src.leg import HoppingParameters

NMPC_VARIANTS = ("paper", "default", "actuator_aware")
#: The library's default NMPC (what ``NmpcController()`` builds); the controller FMU's default
#: ``configuration``.
DEFAULT_VARIANT = "default"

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


def settings_for(variant: str, model: HoppingParameters | None = None) -> FormulationSettings:
    """The structural settings of ``variant`` for an inner model (whose actuator lag decides the
    actuator model of ``actuator_aware``)."""
    model = model or HoppingParameters()
    if variant == "paper":
        return PAPER_SETTINGS
    if variant == "default":
        return DEFAULT_SETTINGS
    if variant == "actuator_aware":
        return replace(AWARE_SETTINGS,
                       actuator_model="lag" if model.actuator.has_lag else "ideal")
    raise ValueError(f"nmpc variant = {variant!r} is unknown (allowed: {', '.join(NMPC_VARIANTS)})")


def runtime_for(variant: str, model: HoppingParameters | None = None,
                force_threshold: float = 1500.0, actuator_force_max: float = 1000.0,
                hop_frequency: float | None = None) -> RuntimeParameters:
    """Run-time parameters of ``variant``: the inner model, threshold and actuator limit, and
    for ``actuator_aware`` the positive-work weight and the expected excitation period
    (1 / ``hop_frequency`` [Hz]; None: learnt from the excitation alone)."""
    model = model or HoppingParameters()
    settings_for(variant, model)   # validates the name
    extra = {}
    if variant == "actuator_aware":
        extra["positive_work_weight"] = AWARE_POSITIVE_WORK_WEIGHT
        extra["contact_force"] = AWARE_CONTACT_FRACTION * model.body_weight
        if hop_frequency:
            extra["expected_excitation_period"] = 1.0 / hop_frequency
    return RuntimeParameters(force_threshold=force_threshold,
                             actuator_force_max=actuator_force_max, model=model, **extra)


def make_nmpc(variant: str, model: HoppingParameters | None = None,
              force_threshold: float = 1500.0, actuator_force_max: float = 1000.0,
              hop_frequency: float | None = None, **controller_options) -> NmpcController:
    """An :class:`NmpcController` of ``variant`` (rti back-end unless ``solver`` says otherwise).

    The paper's and the default NMPC model an ideal actuator: a model with a lag is refused by
    name (``actuator_time_constant``); its delay, if any, is predicted through by all three.
    ``controller_options`` go to :class:`NmpcController` (``deadline``, ``solver`` ...)."""
    model = model or HoppingParameters()
    return NmpcController(settings_for(variant, model),
                          runtime_for(variant, model, force_threshold, actuator_force_max,
                                      hop_frequency), **controller_options)


__all__ = ["AWARE_CONTACT_FRACTION", "AWARE_POSITIVE_WORK_WEIGHT", "AWARE_SETTINGS",
           "DEFAULT_SETTINGS", "DEFAULT_VARIANT", "NMPC_VARIANTS", "PAPER_SETTINGS", "make_nmpc",
           "runtime_for", "settings_for"]
