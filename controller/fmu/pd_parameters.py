"""The variable table of the controller FMU ``TendonForcePd`` (value-reference order): the
predictive PD of :mod:`controller.baselines.predictive_pd` with the NMPC's contract.

Inputs: the plant's outputs of :data:`controller.nlp.formulation.MEASUREMENTS`, as the NMPC's (so
the two FMUs are interchangeable in every system; the PD uses only the tendon force). Output
``actuator_force``, always finite and within [0, actuator_force_max]. Parameters sourced in
``settings`` (:class:`controller.baselines.predictive_pd.PdSettings`: threshold, actuator limit, sample
time) and ``gains`` (:class:`controller.baselines.predictive_pd.PdGains`, start values
:data:`controller.baselines.predictive_pd.DEFAULT_GAINS`, the result of the documented tuning
:func:`controller.baselines.predictive_pd.tune_gains` on the default scenario).
"""

from __future__ import annotations

import math

from controller.baselines.predictive_pd import DEFAULT_GAINS, PdSettings
from controller.fmu.parameters import STANDING_MEASUREMENT
from controller.nlp.formulation import MEASUREMENTS
from fmu_src.checks import Range
from fmu_src.fmi.table import Table, Variable, input_variable, output_variable, parameter

_UNUSED = "unused by the PD (an input of the NMPC's contract: the two FMUs are interchangeable)"
_TUNED = "start value: controller.baselines.predictive_pd.DEFAULT_GAINS (tune_gains on the default scenario)"


def _measured(name: str, unit: str, description: str) -> Variable:
    row = input_variable(name, description, unit, start=STANDING_MEASUREMENT[name],
                         range=Range(-math.inf, math.inf, unit=unit))
    return row if name == "tendon_force" else row.noted(_UNUSED)


#: The controller FMU TendonForcePd's variables, in value-reference order.
PD = Table([
    *(_measured(name, unit, description) for name, unit, description in MEASUREMENTS),
    output_variable("actuator_force", "Commanded actuator force, held over the next sample, "
                    "always finite and within [0, actuator_force_max]", "N"),
    output_variable("solve_time", "Wall time of this sample's control law", "s"),
    output_variable("solver_status", "0 ok; 3 non-finite tendon force (0 N commanded, the rate "
                    "estimate restarts) (integer-valued)", "1"),
    output_variable("predicted_tendon_force", "Tendon force extrapolated prediction_time ahead "
                    "from the measured force and its rate", "N"),
    output_variable("invalid_inputs", "Samples with a non-finite tendon force so far "
                    "(integer-valued)", "1"),
    parameter("force_threshold", "Tendon force threshold: the PD acts on the predicted excess "
              "over it", "N", source="settings.force_threshold"),
    parameter("actuator_force_max", "Actuator force limit u_max (0 <= u <= u_max)", "N",
              source="settings.actuator_force_max"),
    parameter("sample_time", "Controller sample time T_s (must equal the communication step)",
              "s", source="settings.sample_time"),
    parameter("proportional_gain", "K_p: actuator force per newton of predicted excess", "1",
              source="gains.proportional_gain").noted(_TUNED),
    parameter("derivative_gain", "K_d: actuator force per newton per second of the predicted "
              "excess's rate", "s", source="gains.derivative_gain").noted(_TUNED),
    parameter("prediction_time", "T_p: how far ahead the tendon force is extrapolated", "s",
              source="gains.prediction_time").noted(_TUNED),
    parameter("rate_filter_time", "Time constant of the first-order filter on the measured force "
              "rate (0: the raw finite difference)", "s",
              source="gains.rate_filter_time").noted(_TUNED),
    parameter("actuator_force_rate_limit", "What the controller is told of the actuator's force "
              "rate limit R (0: none): each command differs from the one before by at most R "
              "sample_time", "N/s", source="settings.actuator_force_rate_limit"),
], defaults={"settings": PdSettings(), "gains": DEFAULT_GAINS})

__all__ = ["PD"]
