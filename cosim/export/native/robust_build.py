"""The robust NMPC's mechanisms for the native controller FMU: their settings as C constants.

The mechanisms and their composition are C written once (``controller/clib/csrc``); the
PythonFMU controller fills their settings structs from the Python dataclasses at run time
(:func:`controller.configurations.variants.with_estimation`). A native FMU has no Python, so
this module builds the same objects at build time, for the FMU's start values, and writes each
settings struct's numbers into ``native_robust.c`` as a C initialiser (the ctypes mirrors'
fields, by name: a field the C struct does not have fails the compile). Pointers are not
written: the model file (``c/tendon_force_nmpc_model.c``) points them at the instance's states
and NMPCs.

The few values that follow the FMU's run-time parameters, the model file sets from those
variables at initialisation, as the Python factories do: the identifier's gravity and told body
weight, the adaptation's told delay and its commands kept, the composition's unbound cost
weights (weight_u, weight_du, weight_force; a cost switch only while they are eq. 8's, as the
PythonFMU controller has one only while the user did not choose them), the contact gate's
force (a fraction of the body weight) and the forecast's expected period (from
``hop_frequency``). Everything else in
these settings is a constant of the library's tuning; :func:`generate` refuses compositions
whose settings it would not reproduce (told a lag, robust must start with the NLP it hands
over to otherwise).

A told rate limit is a structure of the build (:mod:`cosim.export.native.nmpc_fmu`): both
compositions are then the PythonFMU controller's for that start value (robust starts with
``variants.ROBUST_RATE_LIMITED_SETTINGS``, whose periodic forecast has settings of its own here,
``native_start_forecast_settings``, and hands over to its actuator-aware twin with the rate
rows); every mechanism's settings are written from those objects, and the limit itself is a
run-time value of the NMPCs (``c/native_nmpc.c``), not of the mechanisms.
"""

from __future__ import annotations

import ctypes
import math

from controller.clib import declare
from controller.configurations import variants
from controller.configurations.robust import EstimatingNmpc
from controller.excitation import PeriodicExcitationForecast
from controller.nlp.formulation import RuntimeParameters
from controller.nmpc import NmpcController

SOURCE = "native_robust.c"
HEADER = "native_robust.h"


def c_double(value: float) -> str:
    """A C double literal that reads back as ``value`` exactly."""
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return repr(float(value))


def _is_pointer(ctype: type) -> bool:
    """The mirrors declare every pointer of a settings struct as c_void_p (the host's)."""
    return ctype is ctypes.c_void_p


def c_initializer(value: object, ctype: type | None = None) -> str:
    """A C initialiser of a ctypes value: a Structure field by field (designated, pointers
    NULL), an array element by element, a number as a literal that reads back exactly."""
    ctype = ctype or type(value)
    if isinstance(ctype, type) and issubclass(ctype, ctypes.Structure):
        parts = [f".{name} = {c_initializer(getattr(value, name), field_type)}"
                 for name, field_type, *_ in ctype._fields_]   # ctypes' documented protocol
        return "{" + ", ".join(parts) + "}"
    if isinstance(ctype, type) and issubclass(ctype, ctypes.Array):
        return "{" + ", ".join(c_initializer(v, ctype._type_) for v in value) + "}"
    if _is_pointer(ctype):
        return "NULL"
    if ctype in (ctypes.c_double, ctypes.c_float):
        return c_double(float(value))
    if ctype in (ctypes.c_longlong, ctypes.c_int64):
        return f"{int(value)}LL"
    if ctype in (ctypes.c_int, ctypes.c_long, ctypes.c_short, ctypes.c_uint8):
        return str(int(value))
    raise ValueError(f"a field of type {ctype!r} (allowed in a settings struct: numbers, arrays, "
                     "structs, c_void_p)")


def _largest_identifier_state(identifier) -> int:
    """The identifier state's size [bytes] for the largest bank its grids make (a told lag that
    is no candidate joins the lags): what the FMU's data reserves for any told lag."""
    from controller.estimation.actuator_identification import ActuatorIdentifier

    s = identifier.settings
    outside = max(s.time_constants) / 2.0 + 0.5   # a lag in (0, 1] s that is no candidate
    largest = ActuatorIdentifier(identifier.sample_time, identifier.c_settings.told_body_weight,
                                 identifier.gravity, outside, s)
    size = declare("actuator_identification_state_size", ctypes.c_long, ctypes.c_void_p)
    return int(size(ctypes.addressof(largest.c_settings)))


def _check_composition(controller: EstimatingNmpc) -> None:
    if controller.adaptation is None or controller.calibration is None \
            or controller.slope is None or controller.offset is None \
            or controller.peak_feedback is None:
        raise ValueError("the native robust build needs the robust composition with every "
                         "mechanism (configuration robust)")


def generate(ideal: EstimatingNmpc, told_lag: EstimatingNmpc) -> tuple[str, str, dict]:
    """(native_robust.c, native_robust.h, {name: CasADi Function}) of the robust composition
    as the PythonFMU controller builds it for the FMU's start values, told an ideal actuator
    (``ideal``: it starts with robust's NLP and may hand over to the actuator-aware one) and
    told a lag (``told_lag``: it starts with the actuator-aware NLP, which has to be the same
    as ``ideal``'s hand-over NLP). ValueError naming what this build cannot reproduce."""
    from controller.estimation.actuator_identification import lag_sample_function
    from controller.estimation.calibration import standing_residual_function
    from controller.estimation.slope import slope_regressor_function

    for controller in (ideal, told_lag):
        _check_composition(controller)
    adaptation = ideal.adaptation
    start: NmpcController = ideal.controller
    lag: NmpcController = adaptation.lag_controller
    told_start: NmpcController = told_lag.controller
    if lag is start or told_lag.adaptation.lag_controller is not told_start:
        raise ValueError("the compositions are not told an ideal actuator and a lag")
    if told_start.settings != lag.settings:
        raise ValueError(f"told a lag, robust starts with {told_start.settings.key()}, which is "
                         f"not the NLP it hands over to ({lag.settings.key()})")
    if ideal.controller.runtime.actuator_force_rate_limit \
            != told_lag.controller.runtime.actuator_force_rate_limit:
        raise ValueError("the compositions are told different rate limits (this build has one "
                         "structure for both)")
    # the start NMPC's forecast (used where its NLP forecasts: a told rate limit's structure)
    start_forecast = PeriodicExcitationForecast(start.settings.sample_time,
                                                settings=start.excitation_forecast_settings)
    forecast = PeriodicExcitationForecast(lag.settings.sample_time,
                                          settings=lag.excitation_forecast_settings)
    told_forecast = PeriodicExcitationForecast(told_start.settings.sample_time,
                                               settings=told_start.excitation_forecast_settings)
    contraction = start.model.contraction
    identifier = adaptation.identifier.settings
    settings = [
        ("ActuatorIdentificationSettings", "native_identifier_settings",
         adaptation.identifier.c_settings),
        ("ActuatorProbeSettings", "native_probe_settings", adaptation.probe.c_settings),
        ("StandingCalibrationSettings", "native_calibration_settings",
         ideal.calibration.c_settings),
        ("ForceVelocitySlopeSettings", "native_slope_settings", ideal.slope.c_settings),
        ("ForceRateOffsetSettings", "native_start_offset_settings", ideal.offset.c_settings),
        ("ForceRateOffsetSettings", "native_lag_offset_settings", adaptation.lag_offset.c_settings),
        ("ExcitationForecastSettings", "native_lag_forecast_settings", forecast.c_settings),
        ("ExcitationForecastSettings", "native_start_forecast_settings",
         start_forecast.c_settings),
        ("RobustAdaptationSettings", "native_adaptation_template", adaptation.c_settings),
        ("HopPeakFeedbackSettings", "native_peak_feedback_settings",
         ideal.peak_feedback.c_settings),
        ("RobustCompositionSettings", "native_composition_template", ideal.c_settings),
        # told a lag: the actuator-aware NMPC from the start, its own offset estimator
        ("ForceRateOffsetSettings", "native_told_lag_offset_settings", told_lag.offset.c_settings),
        ("RobustAdaptationSettings", "native_told_lag_adaptation_template",
         told_lag.adaptation.c_settings),
        ("RobustCompositionSettings", "native_told_lag_composition_template",
         told_lag.c_settings),
    ]
    # the mechanisms told a lag that this build writes once: they must not differ
    for name, a, b in (("probe", adaptation.probe, told_lag.adaptation.probe),
                       ("calibration", ideal.calibration, told_lag.calibration),
                       ("slope", ideal.slope, told_lag.slope), ("forecast", forecast, told_forecast),
                       ("peak feedback", ideal.peak_feedback, told_lag.peak_feedback)):
        if bytes(a.c_settings) != bytes(b.c_settings):
            raise ValueError(f"the {name} settings differ with a told lag (this build writes "
                             "them once: cosim/export/native/robust_build.py)")
    eq8 = RuntimeParameters()
    cost_names = ("weight_u", "weight_du", "weight_force", "weight_impulse")
    defines = {
        "NATIVE_IDENTIFIER_STATE_DOUBLES": str(-(-_largest_identifier_state(adaptation.identifier)
                                                // 8)),
        "NATIVE_MAX_CANDIDATE_DELAY": str(int(max(identifier.delays))),
        "NATIVE_CONTACT_FRACTION": c_double(variants.AWARE_CONTACT_FRACTION),
        # the run-time values the FMU has no variable for (its configuration's)
        "NATIVE_START_POSITIVE_WORK_WEIGHT": c_double(start.runtime.positive_work_weight),
        "NATIVE_START_WEIGHT_IMPULSE": c_double(start.runtime.weight_impulse),
        "NATIVE_LAG_POSITIVE_WORK_WEIGHT": c_double(lag.runtime.positive_work_weight),
        "NATIVE_TOLD_LAG_POSITIVE_WORK_WEIGHT": c_double(told_start.runtime.positive_work_weight),
        "NATIVE_IDENTIFIER_LAGS": str(len(identifier.time_constants)),
        "NATIVE_IDENTIFIER_DELAYS": str(len(identifier.delays)),
    }
    arrays = {
        # the actuator-aware NMPC's own cost (eq. 8's), and eq. 8's (the cost switch's condition)
        "NATIVE_LAG_COST_WEIGHTS": [getattr(lag.runtime, n) for n in cost_names],
        "NATIVE_EQ8_COST_WEIGHTS": [getattr(eq8, n) for n in cost_names],
        # the identifier's grids (actuator_identification_grid adds the told lag at run time)
        "NATIVE_IDENTIFIER_LAG_GRID": list(identifier.time_constants),
    }
    int_arrays = {"NATIVE_IDENTIFIER_DELAY_GRID": [int(d) for d in identifier.delays]}
    header = ["/* native_robust.h: generated by cosim/export/native/robust_build.py from the",
              " * robust compositions the PythonFMU controller builds. Do not edit. */",
              "#ifndef NATIVE_ROBUST_H", "#define NATIVE_ROBUST_H", "",
              '#include "excitation_forecast.h"', '#include "robust_composition.h"', ""]
    header += [f"#define {k} {v}" for k, v in defines.items()]
    header += [f"extern const double {k}[{len(v)}];" for k, v in arrays.items()]
    header += [f"extern const int {k}[{len(v)}];" for k, v in int_arrays.items()]
    header += [f"extern const {ctype} {name};" for ctype, name, _ in settings]
    header += ["", "#endif", ""]
    source = ['/* native_robust.c: generated by cosim/export/native/robust_build.py. Do not edit. */',
              "#include <math.h>", "#include <stddef.h>", f'#include "{HEADER}"', ""]
    source += [f"const double {k}[{len(v)}] = {{{', '.join(c_double(x) for x in v)}}};"
               for k, v in arrays.items()]
    source += [f"const int {k}[{len(v)}] = {{{', '.join(map(str, v))}}};"
               for k, v in int_arrays.items()]
    source += [f"const {ctype} {name} = {c_initializer(value)};" for ctype, name, value in settings]
    source.append("")
    functions = {
        "native_standing_residual": standing_residual_function(
            float(contraction.tendon_strain_at_one_norm_force), float(contraction.tendon_sharpness),
            float(contraction.force_velocity_slope)),
        "native_slope_regressor": slope_regressor_function(),
        "native_lag_sample": lag_sample_function(),
    }
    return "\n".join(source), "\n".join(header), functions


SINGLE_SOURCE = "native_single.c"
SINGLE_HEADER = "native_single.h"


def generate_single(controller: NmpcController) -> tuple[str, str]:
    """(native_single.c, native_single.h) of a build with one NMPC and no estimator (paper,
    default, actuator_aware): the run-time values of its configuration the FMU has no variable
    for (the contact gate's fraction of the body weight, w_P) and its excitation forecast's
    settings, as the PythonFMU controller builds them for the FMU's start values."""
    runtime = controller.runtime
    forecast = PeriodicExcitationForecast(controller.settings.sample_time,
                                          settings=controller.excitation_forecast_settings)
    body_weight = runtime.model.body_weight
    defines = {
        # named_configurations.runtime_for: the contact force is this fraction of the weight
        "NATIVE_SINGLE_CONTACT_FRACTION": c_double(runtime.contact_force / body_weight),
        "NATIVE_SINGLE_POSITIVE_WORK_WEIGHT": c_double(runtime.positive_work_weight),
        "NATIVE_SINGLE_WEIGHT_IMPULSE": c_double(runtime.weight_impulse),
        # 1: the NLP models the told lag (it needs actuator_time_constant > 0), 0: an ideal one
        "NATIVE_SINGLE_LAG": "1" if controller.settings.actuator_model == "lag" else "0",
    }
    header = ["/* native_single.h: generated by cosim/export/native/robust_build.py from the",
              " * NMPC the PythonFMU controller builds. Do not edit. */",
              "#ifndef NATIVE_SINGLE_H", "#define NATIVE_SINGLE_H", "",
              '#include "excitation_forecast.h"', ""]
    header += [f"#define {k} {v}" for k, v in defines.items()]
    header += ["extern const ExcitationForecastSettings native_single_forecast_settings;",
               "", "#endif", ""]
    source = ['/* native_single.c: generated by cosim/export/native/robust_build.py. Do not edit. */',
              "#include <math.h>", f'#include "{SINGLE_HEADER}"', "",
              "const ExcitationForecastSettings native_single_forecast_settings = "
              f"{c_initializer(forecast.c_settings)};", ""]
    return "\n".join(source), "\n".join(header)


__all__ = ["HEADER", "SINGLE_HEADER", "SINGLE_SOURCE", "SOURCE", "c_double", "c_initializer",
           "generate", "generate_single"]
