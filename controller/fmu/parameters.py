"""The variable table of the controller FMU ``TendonForceNmpc`` (value-reference order).

Rows are sourced in ``model`` (the inner model, a :class:`fmu_src.leg.HoppingParameters`: the
rows of :data:`fmu_src.fmi.parameters.MODEL`, shared with the plant), ``runtime``
(:class:`controller.nlp.formulation.RuntimeParameters`) and ``settings``
(:class:`controller.nlp.formulation.FormulationSettings`); the solver choice, its iterations, the
deadline and the input delay are the FMU's own (arguments of
:class:`controller.nmpc.NmpcController`). The inputs are
:data:`controller.nlp.formulation.MEASUREMENTS` and the optional ``applied_actuator_force`` (start
NaN: it may stay unconnected, :attr:`fmu_src.fmi.table.Variable.optional`).

``configuration`` names a configuration of :mod:`controller.configurations.variants`; the rows sourced in
``settings`` and ``runtime`` (:data:`CONFIGURED_ROOTS`) that the host leaves unset take that
configuration's values, a value the host sets overrides it, even one equal to the start value
(:mod:`controller.fmu.configuration`). A parameter that a configuration does not use
(:data:`USED_BY`) is refused by name when set with it, or its description says so.
The actuator rows (:data:`fmu_src.fmi.parameters.ACTUATOR`, the plant's names: the master copies
the plant's values) are what the controller is told of the actuator; ``hop_frequency`` (the
plant's name too) is the periodic forecast's expected period.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace

from controller.configurations import variants
from controller.configurations.variants import CONFIGURATIONS
from controller.nlp.formulation import MEASUREMENTS, FormulationSettings, RuntimeParameters
from controller.nlp.solvers import BACKENDS, QP_SOLVERS
from controller.nmpc import INPUT_DELAY_STEPS
from fmu_src.activation import PulseTrain
from fmu_src.checks import RANGE, Range
from fmu_src.fmi.parameters import ACTUATOR, MODEL
from fmu_src.fmi.table import Table, Variable, input_variable, output_variable, parameter

_HELD = "unused when activation_prediction is held (the paper configuration's)"
#: Inner-model rows whose value the NLP does not use with the held activation prediction.
_UNUSED_WHEN_HELD = ("activation_time_constant", "deactivation_time_constant")


def inner_model(row: Variable) -> Variable:
    """A shared model row as the controller declares it: the inner model's constant."""
    described = row.description[0].lower() + row.description[1:]
    row = replace(row, description=f"Inner model: {described}")
    return row.noted(_HELD) if row.name in _UNUSED_WHEN_HELD else row


#: The default plant's standing MTU length [m]: ``fmu_src.leg.standing_state`` of
#: ``HoppingParameters()`` (a literal, so that importing the table needs no root finding;
#: tests/test_controller_inputs.py checks it against the library).
STANDING_MTU_LENGTH = 0.374255997804414

#: Start values of the inputs: the default plant's passive standing state (F_T = W, at rest,
#: no activation, no excitation), so that a host that connects nothing, or steps before its
#: first exchange, gives the NMPC a state it can solve for (0 m of MTU is none).
STANDING_MEASUREMENT = {"tendon_force": RuntimeParameters().model.body_weight,
                        "mtu_length": STANDING_MTU_LENGTH, "mtu_velocity": 0.0,
                        "activation": 0.0, "excitation": 0.0}


def _measured(name: str, unit: str, description: str) -> Variable:
    row = input_variable(name, description, unit,
                         start=STANDING_MEASUREMENT[name],
                         range=Range(-math.inf, math.inf, unit=unit))
    return row.noted(_HELD) if name == "excitation" else row


def _field_range(cls: type, name: str) -> Range:
    """The range of a library dataclass field (what its own check enforces)."""
    return next(f.metadata[RANGE] for f in fields(cls) if f.name == name)


def told(row: Variable) -> Variable:
    """A shared actuator row as the controller declares it: what it is told of the actuator."""
    described = row.description[0].lower() + row.description[1:]
    return replace(row, description=f"What the controller is told of the {described}")


#: The controller FMU's default configuration: the library's, robust (controller.configurations.variants.
#: DEFAULT_CONFIGURATION): it estimates what differs between the person and its inner model and
#: identifies its actuator, so that an actuator slower than it is told does no harm. The
#: native twin cannot estimate: it runs ``default`` (the paper's NLP with predicted activation,
#: cosim.export.native.nmpc_fmu.NATIVE_CONFIGURATION), which a PythonFMU controller runs with
#: configuration = default.
FMU_DEFAULT_CONFIGURATION = variants.DEFAULT_CONFIGURATION

#: The FMU-only parameters, checked in this order before the library objects are built.
FMU_PARAMETERS = ("solver", "activation_prediction", "sqp_iterations", "qp_solver",
                  "input_delay_steps", "solve_deadline", "configuration",
                  "actuator_force_rate_limit")

#: Rows that a host may leave to the configuration (controller.fmu.configuration): the structure
#: of the NLP and its run-time weights; a value the host sets overrides the configuration's.
CONFIGURED_ROOTS = ("settings", "runtime")

#: The configurations that use each parameter that not every configuration uses. Every one says
#: so in its description. Set with one of the others, a parameter of :data:`WARNED_WHEN_UNUSED`
#: is ignored with a warning at initialisation that names it, its value, why the configuration
#: does without it and the configurations that use it. Not refused: a Modelica tool's or
#: Simulink's FMU import sets every parameter, at its start value, when the user set none.
#: ``hop_frequency`` gets no warning: the master copies the plant's value of the same name into
#: it whatever the configuration (cosim.master.system).
#: The configurations whose estimation the two switches turn on: those that do not always
#: estimate.
_SWITCHED_ESTIMATION = tuple(c for c in CONFIGURATIONS if c not in variants.ESTIMATING_CONFIGURATIONS)
USED_BY: dict[str, tuple[str, ...]] = {
    "standing_calibration": _SWITCHED_ESTIMATION,
    "offset_estimation": _SWITCHED_ESTIMATION,
    "hop_frequency": ("actuator_aware", "robust"),
}
WARNED_WHEN_UNUSED = ("standing_calibration", "offset_estimation")
#: Why a configuration that does not use a warned parameter does without it.
UNUSED_BECAUSE: dict[tuple[str, str], str] = {
    ("robust", "standing_calibration"): "it always calibrates the inner model's tendon slack "
                                        "length while standing",
    ("robust", "offset_estimation"): "it always estimates the dF_T/dt offset",
}

#: Cost weights that the robust configuration replaces once a plan binds the threshold
#: (controller.configurations.variants.ROBUST_COST_WEIGHTS) unless one of them is set.
ROBUST_SWITCHED_WEIGHTS = ("weight_u", "weight_du", "weight_force")

_CONFIGURED = ("unset, the configuration's value (the start value is the default "
               "configuration's); set, even to the start value, it overrides the configuration's")
_SWITCHED = ("with robust, unset: eq. 8's until a plan binds the threshold, then the impulse "
             "cost's; set (any of weight_u, weight_du, weight_force): the set weights hold "
             "throughout, without the impulse cost")


def _unused_note(name: str) -> str:
    """What a parameter's description says of the configurations that use it (and, for one of
    :data:`WARNED_WHEN_UNUSED`, why the others do not and that they ignore it with a warning)."""
    users = USED_BY[name]
    others = [c for c in CONFIGURATIONS if c not in users]
    note = f"used by {', '.join(users)}; unused by {', '.join(others)}"
    if name not in WARNED_WHEN_UNUSED:
        return note
    return "; ".join([note, *(f"{c}: {UNUSED_BECAUSE[c, name]}, and ignores it set, with a "
                              "warning (at initialisation)" for c in others)])


def configured(row: Variable) -> Variable:
    """A row of :data:`CONFIGURED_ROOTS` as declared: its description says what unset means."""
    row = row.noted(_CONFIGURED)
    return row.noted(_SWITCHED) if row.name in ROBUST_SWITCHED_WEIGHTS else row

#: The controller FMU TendonForceNmpc's variables, in value-reference order.
CONTROLLER = Table([
    *(_measured(name, unit, description) for name, unit, description in MEASUREMENTS),
    output_variable("actuator_force", "Commanded actuator force, held over the next sample, "
                    "always finite and within [0, actuator_force_max]", "N"),
    output_variable("solve_time", "Wall time of this sample's NMPC solve", "s"),
    # counters and status as integer-valued Reals: masters that wire outputs by name read Reals
    # (the project's master reads every output with fmi2GetReal)
    output_variable("solver_status", "0 ok; fallback to the previous plan: 1 solver failure, "
                    "2 deadline miss, 3 non-finite input (integer-valued)", "1"),
    output_variable("predicted_peak_tendon_force", "Largest tendon force predicted over the "
                    "horizon of the plan in use", "N"),
    output_variable("deadline_misses", "Solves slower than solve_deadline so far "
                    "(integer-valued)", "1"),
    output_variable("solver_failures", "Failed solves so far (integer-valued)", "1"),
    output_variable("invalid_inputs", "Samples with a non-finite input so far (integer-valued)",
                    "1"),
    parameter("force_threshold", "Tendon force bound (soft constraint)", "N",
              source="runtime.force_threshold"),
    parameter("actuator_force_max", "Actuator force limit u_max (0 <= u <= u_max)", "N",
              source="runtime.actuator_force_max"),
    configured(parameter("horizon_steps", "Prediction and control horizon N in samples", fmi_type="Integer",
              source="settings.horizon_steps")),
    configured(parameter("sample_time", "Controller sample time T_s (must equal the communication step)",
              "s", source="settings.sample_time")),
    configured(parameter("weight_u", "Cost weight w1 of (u / 1000 N)^2", "1", source="runtime.weight_u")),
    configured(parameter("weight_du", "Cost weight w2 of (du / 100 N)^2", "1", source="runtime.weight_du")),
    configured(parameter("weight_force", "Cost weight w3 of (F_T / 1500 N)^2", "1",
              source="runtime.weight_force")),
    configured(parameter("slack_weight_linear", "Exact-penalty weight of the force bound's slack, per newton "
              "of violation (unit 1/N)", source="runtime.slack_weight_linear")),
    configured(parameter("slack_weight_quadratic", "Quadratic penalty weight of the force bound's slack, per "
              "squared newton (unit 1/N2)", source="runtime.slack_weight_quadratic")),
    parameter("solver", "NLP solver: rti (code-generated SQP, real-time) or ipopt "
              "(interior point, the paper's reference, not real-time)", fmi_type="String",
              start="rti", choices=BACKENDS),
    parameter("sqp_iterations", "SQP iterations per sample of the rti solver (1: real-time "
              "iteration)", fmi_type="Integer", start=1,
              range=Range(1, 100, low_inclusive=True, integer=True)).noted("unused by ipopt"),
    parameter("qp_solver", "QP solver of the rti solver: condensed (states condensed out, the "
              "project's dense dual active-set QP solver in the inputs and slacks, the fast "
              "default; needs slack_weight_quadratic > 0 and weight_u > 0 or weight_du > 0) or "
              "qrqp (CasADi's sparse QP on the multiple-shooting QP, the baseline)",
              fmi_type="String",
              start=QP_SOLVERS[0], choices=QP_SOLVERS).noted("unused by ipopt"),
    parameter("solve_deadline", "Solve-time budget of the rti solver; a slower solve applies the "
              "previous plan (0: no deadline)", "s", start=1e-3,
              range=Range(0.0, 10.0, low_inclusive=True, unit="s")).noted("unused by ipopt"),
    parameter("input_delay_steps", "Samples before a command acts on the plant: 0 for a "
              "Gauss-Seidel master, 1 for Jacobi masters (libcosim, ecos, fmpy.ssp); the state is "
              "predicted over the delay", fmi_type="Integer", start=0, range=INPUT_DELAY_STEPS),
    configured(parameter("activation_prediction", "Activation over the horizon: excitation (activation "
              "dynamics driven by the measured excitation) or held (measured activation constant, "
              "the paper's)", fmi_type="String", source="settings.activation_prediction")),
    *(inner_model(row) for row in MODEL.values()),
    # added after the first release: at the end, so that the earlier value references stay
    input_variable("applied_actuator_force", "Measured actuator force on the MTU (an actuator "
                   "with a force sensor); optional: NaN, the start value, or unconnected means not "
                   "measured, and the controller predicts it from its commands; used by "
                   "configurations that model the actuator's lag", "N", start=math.nan,
                   range=Range(-math.inf, math.inf, unit="N")),
    output_variable("tendon_force_rate_offset", "Offset-free MPC: the estimated offset on the "
                    "inner model's dF_T/dt held over the horizon (0 without offset_estimation)",
                    "N/s"),
    output_variable("calibrated_tendon_slack_length", "Tendon slack length of the inner model in "
                    "use: the standing calibration's once it is done, else tendon_slack_length",
                    "m"),
    parameter("configuration", "NMPC configuration (controller.configurations.variants): "
              "paper (15 x 1 ms, activation held, ideal actuator), default (15 x 1 ms, activation from the "
              "excitation, ideal actuator), actuator_aware (the actuator's lag as a state, its "
              "delay predicted through, 8 x 1 ms + 6 x 5 ms, periodic excitation forecast, "
              "positive-work penalty, contact gate), robust (the default: for a plant that is "
              "not the inner model and an actuator that may lag; default's horizon with "
              "estimators, actuator_aware's structure when told or once it has identified a lag "
              "or delay; its mechanisms, in the order a sample runs them, are listed in one "
              "place, controller/configurations/robust.py). "
              "horizon_steps, sample_time, activation_prediction, inner_model, the weights and "
              "the slack penalties that the host leaves unset take the configuration's; a value "
              "the host sets before initialisation overrides it, even one equal to the start "
              "value (a host that sets every parameter overrides them all). A parameter that "
              "the configuration does not use says so in its description, or is refused by "
              "name when set", fmi_type="String",
              start=FMU_DEFAULT_CONFIGURATION, choices=CONFIGURATIONS),
    parameter("inner_model", "Contraction equations of the inner model: linearised (the "
              "paper's) or full_range (the damped De Groote equilibrium, valid over the whole "
              "force-velocity range)", fmi_type="String",
              source="settings.inner_model").noted(_CONFIGURED),
    parameter("standing_calibration", "Calibrate the inner model's tendon slack length on the "
              "first relaxed standing samples (0 N until then, at most 200 samples)",
              fmi_type="Boolean", start=False).noted(_unused_note("standing_calibration")),
    parameter("offset_estimation", "Offset-free MPC: estimate an offset on the inner model's "
              "dF_T/dt from the one-step force prediction error (Kalman filter) and predict with "
              "it", fmi_type="Boolean", start=False).noted(_unused_note("offset_estimation")),
    parameter("hop_frequency", "Expected hop frequency: the periodic excitation forecast's "
              "period before it has measured one", "Hz", source="pulses.frequency").noted(
        _unused_note("hop_frequency") + " (their forecast, with activation_prediction = "
        "periodic set, learns the period from the excitation alone; the master copies the "
        "plant's value whatever the configuration)"),
    told(ACTUATOR["actuator_time_constant"]).noted(
        "a lag > 0 needs a configuration that models it (actuator_aware, robust): paper and "
        "default refuse it"),
    told(ACTUATOR["actuator_delay"]).noted("a whole number of sample_time; the state is "
                                           "predicted through the commands not yet acting"),
    parameter("actuator_force_rate_limit", "What the controller is told of the actuator's force "
              "rate limit R (0: none): every command differs from the one before by at most R "
              "sample_time, on every path (a solve: the NLP bounds each command change, the "
              "first against the last command sent; a fallback plan; the robust configuration's "
              "actuator probe and hand-over), so that the force of an actuator with that limit "
              "never reaches it", "N/s", start=0.0,
              range=_field_range(RuntimeParameters, "actuator_force_rate_limit")),
], defaults={"model": RuntimeParameters().model, "runtime": RuntimeParameters(),
             "settings": FormulationSettings(), "pulses": PulseTrain()})

assert set(USED_BY) <= set(CONTROLLER.names("parameter"))
assert all(c in CONFIGURATIONS for users in USED_BY.values() for c in users)
assert all((c, name) in UNUSED_BECAUSE for name in WARNED_WHEN_UNUSED
           for c in CONFIGURATIONS if c not in USED_BY[name])

__all__ = ["CONFIGURED_ROOTS", "CONTROLLER", "FMU_PARAMETERS", "WARNED_WHEN_UNUSED",
           "ROBUST_SWITCHED_WEIGHTS", "STANDING_MEASUREMENT", "STANDING_MTU_LENGTH",
           "UNUSED_BECAUSE", "USED_BY", "configured", "inner_model", "told"]
