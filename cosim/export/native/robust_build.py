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
these settings is a constant of the library's tuning; :func:`generate` refuses a configuration
whose settings it would not reproduce (a told lag, a told rate limit: the start NMPC is then
another structure).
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


_POINTER_TYPES = (ctypes.c_void_p, ctypes.c_char_p)


def _is_pointer(ctype: type) -> bool:
    return (ctype in _POINTER_TYPES or issubclass(ctype, ctypes._Pointer)   # noqa: SLF001
            or issubclass(ctype, ctypes._CFuncPtr))   # noqa: SLF001 (ctypes' own base classes)


def c_initializer(value: object, ctype: type | None = None) -> str:
    """A C initialiser of a ctypes value: a Structure field by field (designated, pointers
    NULL), an array element by element, a number as a literal that reads back exactly."""
    ctype = ctype or type(value)
    if isinstance(ctype, type) and issubclass(ctype, ctypes.Structure):
        parts = [f".{name} = {c_initializer(getattr(value, name), field_type)}"
                 for name, field_type, *_ in ctype._fields_]   # noqa: SLF001
        return "{" + ", ".join(parts) + "}"
    if isinstance(ctype, type) and issubclass(ctype, ctypes.Array):
        return "{" + ", ".join(c_initializer(v, ctype._type_) for v in value) + "}"   # noqa: SLF001
    if isinstance(ctype, type) and _is_pointer(ctype):
        return "NULL"
    if ctype in (ctypes.c_double, ctypes.c_float):
        return c_double(float(value))
    if ctype in (ctypes.c_longlong, ctypes.c_int64):
        return f"{int(value)}LL"
    return str(int(value))


def _identifier_state_size(identifier) -> int:
    size = declare("actuator_identification_state_size", ctypes.c_long, ctypes.c_void_p)
    return int(size(ctypes.addressof(identifier.c_settings)))


def generate(controller: EstimatingNmpc) -> tuple[str, str, dict]:
    """(native_robust.c, native_robust.h, {name: CasADi Function}) of ``controller``, the robust
    composition built as the PythonFMU controller builds it for the FMU's start values.
    ValueError naming what this build cannot reproduce."""
    from controller.estimation.calibration import standing_residual_function
    from controller.estimation.slope import slope_regressor_function

    adaptation = controller.adaptation
    if adaptation is None or controller.calibration is None or controller.slope is None \
            or controller.offset is None:
        raise ValueError("the native robust build needs the robust composition with every "
                         "mechanism (configuration robust)")
    start: NmpcController = controller.controller
    lag: NmpcController = adaptation.lag_controller
    if lag is start:
        raise ValueError("actuator_time_constant > 0 (a told lag): the native robust build "
                         "serves a told ideal actuator (allowed: 0; the lag is identified)")
    if start.runtime.actuator_force_rate_limit > 0.0:
        raise ValueError("actuator_force_rate_limit > 0: the native robust build has no "
                         "command-change bounds (allowed: 0)")
    forecast = PeriodicExcitationForecast(lag.settings.sample_time,
                                          settings=lag.excitation_forecast_settings)
    model = start.model
    contraction = model.contraction
    settings = [
        ("ActuatorIdentificationSettings", "native_identifier_settings",
         adaptation.identifier.c_settings),
        ("ActuatorProbeSettings", "native_probe_settings", adaptation.probe.c_settings),
        ("StandingCalibrationSettings", "native_calibration_settings",
         controller.calibration.c_settings),
        ("ForceVelocitySlopeSettings", "native_slope_settings", controller.slope.c_settings),
        ("ForceRateOffsetSettings", "native_start_offset_settings", controller.offset.c_settings),
        ("ForceRateOffsetSettings", "native_lag_offset_settings", adaptation.lag_offset.c_settings),
        ("ExcitationForecastSettings", "native_lag_forecast_settings", forecast.c_settings),
        ("RobustAdaptationSettings", "native_adaptation_template", adaptation.c_settings),
        ("RobustCompositionSettings", "native_composition_template", controller.c_settings),
    ]
    eq8 = RuntimeParameters()
    cost_names = ("weight_u", "weight_du", "weight_force", "weight_impulse")
    max_delay = max(adaptation.identifier.settings.delays)
    defines = {
        "NATIVE_IDENTIFIER_STATE_DOUBLES": str(-(-_identifier_state_size(adaptation.identifier)
                                                // 8)),
        "NATIVE_MAX_CANDIDATE_DELAY": str(int(max_delay)),
        "NATIVE_CONTACT_FRACTION": c_double(variants.AWARE_CONTACT_FRACTION),
        # the run-time values the FMU has no variable for (its configuration's)
        "NATIVE_START_POSITIVE_WORK_WEIGHT": c_double(start.runtime.positive_work_weight),
        "NATIVE_START_WEIGHT_IMPULSE": c_double(start.runtime.weight_impulse),
        "NATIVE_LAG_POSITIVE_WORK_WEIGHT": c_double(lag.runtime.positive_work_weight),
    }
    arrays = {
        # the actuator-aware NMPC's own cost (eq. 8's), and eq. 8's (the cost switch's condition)
        "NATIVE_LAG_COST_WEIGHTS": [getattr(lag.runtime, n) for n in cost_names],
        "NATIVE_EQ8_COST_WEIGHTS": [getattr(eq8, n) for n in cost_names],
    }
    header = ["/* native_robust.h: generated by cosim/export/native/robust_build.py from the",
              " * robust composition the PythonFMU controller builds. Do not edit. */",
              "#ifndef NATIVE_ROBUST_H", "#define NATIVE_ROBUST_H", "",
              '#include "excitation_forecast.h"', '#include "robust_composition.h"', ""]
    header += [f"#define {k} {v}" for k, v in defines.items()]
    header += [f"extern const double {k}[{len(v)}];" for k, v in arrays.items()]
    header += [f"extern const {ctype} {name};" for ctype, name, _ in settings]
    header += ["", "#endif", ""]
    source = ['/* native_robust.c: generated by cosim/export/native/robust_build.py. Do not edit. */',
              "#include <math.h>", "#include <stddef.h>", f'#include "{HEADER}"', ""]
    source += [f"const double {k}[{len(v)}] = {{{', '.join(c_double(x) for x in v)}}};"
               for k, v in arrays.items()]
    source += [f"const {ctype} {name} = {c_initializer(value)};" for ctype, name, value in settings]
    source.append("")
    functions = {
        "native_standing_residual": standing_residual_function(
            float(contraction.tendon_strain_at_one_norm_force), float(contraction.tendon_sharpness),
            float(contraction.force_velocity_slope)),
        "native_slope_regressor": slope_regressor_function(),
    }
    return "\n".join(source), "\n".join(header), functions


__all__ = ["HEADER", "SOURCE", "c_double", "c_initializer", "generate"]
