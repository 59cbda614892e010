"""The variable tables: the inner-model rows shared by both FMUs, and the plant FMU's table.

:data:`MODEL` holds the hopping model's constants that the plant and the controller both have
(the controller's inner model takes the plant's values under the same names, and
:mod:`fmu_src.symbolic` makes them the parameter vector of generated code, in this order).
:data:`PLANT` is the variable table of ``MtuLegPlant`` (value-reference order): its rows are
sourced in ``model`` (a :class:`fmu_src.leg.HoppingParameters`) and ``pulses`` (a
:class:`fmu_src.activation.PulseTrain`); the controller's table is ``controller.fmu.parameters``.

Every model's constants are settable and none is silently ignored: a row's description says
which contraction models (or settings) use it.
"""

from __future__ import annotations

import math

from fmu_src.activation import PulseTrain
from fmu_src.checks import Range
from fmu_src.fmi.table import Table, Variable, input_variable, output_variable, parameter
from fmu_src.leg import CONTRACTION_MODELS, HoppingParameters

#: The inner-model constants of both FMUs, by name, in the order of the generated code's
#: parameter vector (:data:`fmu_src.symbolic.MODEL_PARAMETERS`).
MODEL: dict[str, Variable] = {v.name: v for v in (
    parameter("body_weight", "Body weight W carried by the MTU in stance", "N",
              source="model.body_weight"),
    parameter("gravity", "Gravitational acceleration g", "m/s2", source="model.gravity"),
    parameter("max_isometric_force", "Maximum isometric force F0", "N",
              source="model.muscle.max_isometric_force"),
    parameter("optimal_fiber_length", "Optimal fibre length l_opt", "m",
              source="model.muscle.optimal_fiber_length"),
    parameter("tendon_slack_length", "Tendon slack length l_Ts", "m",
              source="model.muscle.tendon_slack_length"),
    parameter("pennation_angle", "Pennation angle at optimal fibre length", "rad",
              source="model.muscle.pennation_angle"),
    parameter("max_contraction_velocity", "Maximum contraction velocity in optimal fibre lengths "
              "per second", "1/s", source="model.muscle.max_contraction_velocity"),
    parameter("damping", "Parallel fibre damping beta (normalised)", "1",
              source="model.contraction.damping"),
    parameter("activation_time_constant", "Activation time constant tau_a", "s",
              source="model.activation.activation_time_constant"),
    parameter("deactivation_time_constant", "Deactivation time constant tau_d", "s",
              source="model.activation.deactivation_time_constant"),
)}

#: The actuator rows of both FMUs: the plant's actuator, and what the controller is told of it
#: (the master copies the plant's values into the controller's rows of the same names).
ACTUATOR: dict[str, Variable] = {v.name: v for v in (
    parameter("actuator_time_constant", "Actuator lag: time constant of the first-order lag of "
              "the applied actuator force behind the (delayed) command (0: none, an ideal "
              "actuator)", "s", source="model.actuator.time_constant"),
    parameter("actuator_delay", "Actuator transport delay between a command and the start of "
              "its action (0: none)", "s", source="model.actuator.delay"),
    parameter("actuator_force_rate_limit", "Actuator force rate limit: the largest rate of the "
              "applied force, after the delay and the lag (0: none)", "N/s",
              source="model.actuator.force_rate_limit"),
)}

_PULSE_NOTE = "unused when use_external_excitation is true"

#: The plant FMU MtuLegPlant's variables, in value-reference order.
PLANT = Table([
    input_variable("actuator_force", "Exoskeleton actuator force in parallel to the MTU", "N",
                   range=Range(-math.inf, math.inf, unit="N")),
    input_variable("excitation_input", "Muscle excitation used instead of the internal pulse "
                   "train when use_external_excitation is true", "1",
                   range=Range(0.0, 1.0, low_inclusive=True)),
    output_variable("tendon_force", "Achilles tendon force F_T", "N"),
    output_variable("mtu_length", "Muscle-tendon unit length L_MT", "m"),
    output_variable("mtu_velocity", "Muscle-tendon unit lengthening velocity dL_MT/dt", "m/s"),
    output_variable("activation", "Muscle activation a", "1"),
    output_variable("excitation", "Muscle excitation applied over the next step (pulse train at "
                    "the current time, or the last excitation_input)", "1"),
    output_variable("fiber_length", "Muscle fibre length l_M", "m"),
    parameter("contraction_model", "Contraction dynamics: " + ", ".join(CONTRACTION_MODELS),
              fmi_type="String", source="model.contraction_model"),
    MODEL["body_weight"],
    MODEL["gravity"],
    parameter("hop_frequency", "Excitation pulse frequency", "Hz",
              source="pulses.frequency").noted(_PULSE_NOTE),
    parameter("duty_cycle", "Fraction of each period with the excitation on", "1",
              source="pulses.duty_cycle").noted(_PULSE_NOTE),
    parameter("excitation_amplitude", "Excitation while a pulse is on", "1",
              source="pulses.amplitude").noted(_PULSE_NOTE),
    parameter("excitation_onset", "Time of the first excitation pulse", "s",
              source="pulses.onset").noted(_PULSE_NOTE),
    parameter("use_external_excitation", "Use the excitation_input instead of the internal "
              "pulse train", fmi_type="Boolean", start=False),
    MODEL["max_isometric_force"],
    MODEL["optimal_fiber_length"],
    MODEL["tendon_slack_length"],
    MODEL["pennation_angle"],
    MODEL["max_contraction_velocity"],
    MODEL["damping"].noted("used by linearised and ceinms (regression and undamped have no "
                           "damper; degroote uses degroote_damping)"),
    MODEL["activation_time_constant"],
    MODEL["deactivation_time_constant"],
    parameter("degroote_damping", "Parallel fibre damping beta (normalised) of the degroote "
              "reference model (De Groote's 0.01)", "1",
              source="model.contraction.degroote_damping").noted(
        "unused by the other models, which use damping"),
    # added after the first release: at the end, so that the earlier value references stay
    ACTUATOR["actuator_time_constant"],
    ACTUATOR["actuator_delay"].noted("a whole number of communication steps: refused at the "
                                     "first step otherwise, or if the step then changes"),
    output_variable("applied_actuator_force", "Actuator force applied on the MTU at the end of "
                    "the step: the lag's state, or without a lag the (delayed) command that acted "
                    "over the step (0 before the first step)", "N"),
    # added with issue 17: a plant whose tendon is not the controller's (plant only)
    parameter("tendon_strain_at_one_norm_force", "Tendon strain at the maximum isometric force: "
              "the stiffness of the De Groote tendon curve (0.049: OpenSim's and De Groote's; "
              "CEINMS's stiffer tendon is about 0.032)", "1",
              source="model.contraction.tendon_strain_at_one_norm_force").noted(
        "unused by ceinms, whose tendon is its own spline"),
    # added with issue 26: irregular hops and a rate-limited actuator (plant)
    parameter("hop_period_variability", "Coefficient of variation of each hop's period (each "
              "period T (1 + CV z), z a standard normal of variability_seed, kept within 0.5 to "
              "1.5 T; 0: every period 1 / hop_frequency)", "1",
              source="pulses.period_variability").noted(_PULSE_NOTE),
    parameter("excitation_amplitude_variability", "Coefficient of variation of each pulse's "
              "amplitude (excitation_amplitude (1 + CV z'), clipped to [0, 1]; 0: every pulse "
              "excitation_amplitude)", "1", source="pulses.amplitude_variability").noted(_PULSE_NOTE),
    parameter("variability_seed", "Seed of the hop-to-hop draws (the same seed gives the same "
              "hops in every host and in both plant FMUs)", fmi_type="Integer",
              source="pulses.seed").noted(_PULSE_NOTE),
    ACTUATOR["actuator_force_rate_limit"],
], defaults={"model": HoppingParameters(), "pulses": PulseTrain()})

assert set(MODEL) <= set(PLANT.names("parameter")), "the plant declares every inner-model row"

__all__ = ["ACTUATOR", "MODEL", "PLANT"]
