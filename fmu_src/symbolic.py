"""Stand-ins for :class:`fmu_src.leg.HoppingParameters` whose model constants are CasADi symbols.

The library's model functions (:mod:`fmu_src.leg`, :mod:`fmu_src.geometry`,
:mod:`fmu_src.contraction`, :mod:`fmu_src.activation`) only read attributes of their parameter
objects, so they accept stand-ins whose attributes are CasADi symbols. The validating dataclasses
cannot hold symbols (their checks call ``float()``), hence :func:`symbolic_parameters`. Generated
code then takes the constants of :data:`MODEL_PARAMETERS` as inputs: one compiled function serves
every value (the native plant FMU, ``cosim.export.native.plant``, and the NMPC's NLP,
``controller.nlp.formulation``).

The other constants stay numbers, the library defaults' (or those of ``defaults``): the tendon
curve (strain at F0, softplus sharpness: ``curves.tendon_stiffness_constant`` needs a float), the
force-velocity slope, the activation smoothing, the reference models' constants and the
regression coefficients.

Which constants are symbols, and where each lives in :class:`HoppingParameters`, is the FMUs'
shared table :data:`fmu_src.fmi.parameters.MODEL` (one mapping for the FMUs, this module and the
studies).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Any

import casadi as ca

from fmu_src.fmi.parameters import MODEL
from fmu_src.fmi.table import get_path
from fmu_src.leg import HoppingParameters

#: Model constants that the stand-in takes from the symbol vector ``p``, in this order (they are
#: also the pythonfmu FMUs' parameter names).
MODEL_PARAMETERS = tuple(MODEL)


def _regression_coefficients() -> tuple[float, ...]:
    from fmu_src.regression import default_regression_coefficients

    return tuple(float(c) for c in default_regression_coefficients())


def _namespace(obj: Any) -> Any:
    """A mutable copy of a (nested) dataclass as SimpleNamespaces."""
    if not dataclasses.is_dataclass(obj):
        return obj
    return SimpleNamespace(**{f.name: _namespace(getattr(obj, f.name))
                              for f in dataclasses.fields(obj)})


def symbolic_parameters(p, model: str, defaults: HoppingParameters | None = None) -> SimpleNamespace:
    """A stand-in for :class:`HoppingParameters` whose :data:`MODEL_PARAMETERS` are ``p[0..9]``
    (an SX/MX vector) and whose contraction model is ``model``.

    Every other attribute is the one of ``defaults`` (the library default). ``fiber_width`` (a
    property using ``math.sin`` on the dataclass) is written with ``ca.sin``.
    """
    d = defaults or HoppingParameters()
    stand_in = _namespace(d)
    for i, row in enumerate(MODEL.values()):
        *parents, last = row.path.split(".")
        setattr(get_path(stand_in, ".".join(parents)) if parents else stand_in, last, p[i])
    muscle = stand_in.muscle
    muscle.fiber_width = muscle.optimal_fiber_length * ca.sin(muscle.pennation_angle)
    if model == "regression" and not d.contraction.regression_coefficients:
        stand_in.contraction.regression_coefficients = _regression_coefficients()
    stand_in.contraction_model = model
    stand_in.needs_mx = False
    return stand_in


def model_values(params: HoppingParameters) -> dict[str, float]:
    """The :data:`MODEL_PARAMETERS` of a library parameter set by name."""
    return {name: float(get_path(params, row.path)) for name, row in MODEL.items()}


def parameter_vector(params: HoppingParameters) -> list[float]:
    """The numeric ``p`` of a library parameter set (the order of :data:`MODEL_PARAMETERS`)."""
    values = model_values(params)
    return [values[name] for name in MODEL_PARAMETERS]


def fixed_constant_differences(params: HoppingParameters,
                               defaults: HoppingParameters | None = None) -> list[tuple[str, object, object]]:
    """(name, value, the stand-in's value) of each constant outside :data:`MODEL_PARAMETERS` that
    ``params`` sets differently from ``defaults``: a stand-in would not see those."""
    d = defaults or HoppingParameters()
    pairs = [("force_velocity_slope", params.contraction.force_velocity_slope,
              d.contraction.force_velocity_slope),
             ("tendon_strain_at_one_norm_force", params.contraction.tendon_strain_at_one_norm_force,
              d.contraction.tendon_strain_at_one_norm_force),
             ("tendon_sharpness", params.contraction.tendon_sharpness,
              d.contraction.tendon_sharpness),
             ("smoothing", params.activation.smoothing, d.activation.smoothing)]
    return [(name, value, default) for name, value, default in pairs if value != default]


__all__ = ["MODEL_PARAMETERS", "fixed_constant_differences", "model_values", "parameter_vector",
           "symbolic_parameters"]
