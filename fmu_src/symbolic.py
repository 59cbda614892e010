"""Stand-ins for :class:`fmu_src.leg.HoppingParameters` whose model constants are CasADi symbols.

The library's model functions (:mod:`fmu_src.leg`, :mod:`fmu_src.geometry`,
:mod:`fmu_src.contraction`, :mod:`fmu_src.activation`) only read attributes of their parameter
objects, so they accept stand-ins whose attributes are CasADi symbols. The validating dataclasses
cannot hold symbols (their checks call ``float()``), hence :func:`symbolic_parameters`. Generated
code then takes the constants of :data:`MODEL_PARAMETERS` as inputs: one compiled function serves
every value (the native plant FMU, ``cosim.export.native.plant``, and the NMPC's NLP,
``controller.formulation``).

The other constants stay numbers, the library defaults' (or those of ``defaults``): the tendon
curve (strain at F0, softplus sharpness: ``curves.tendon_stiffness_constant`` needs a float), the
force-velocity slope, the activation smoothing and the regression coefficients.
"""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca

from fmu_src.leg import HoppingParameters

#: Model constants that the stand-in takes from the symbol vector ``p``, in this order (they are
#: also the pythonfmu FMUs' parameter names).
MODEL_PARAMETERS = (
    "body_weight", "gravity", "max_isometric_force", "optimal_fiber_length", "tendon_slack_length",
    "pennation_angle", "max_contraction_velocity", "damping", "activation_time_constant",
    "deactivation_time_constant",
)


def _regression_coefficients() -> tuple[float, ...]:
    from fmu_src.regression import default_regression_coefficients

    return tuple(float(c) for c in default_regression_coefficients())


def symbolic_parameters(p, model: str, defaults: HoppingParameters | None = None) -> SimpleNamespace:
    """A stand-in for :class:`HoppingParameters` whose :data:`MODEL_PARAMETERS` are ``p[0..9]``
    (an SX/MX vector) and whose contraction model is ``model``.

    Every other attribute is the one of ``defaults`` (the library default). ``fiber_width`` (a
    property using ``math.sin`` on the dataclass) is written with ``ca.sin``.
    """
    d = defaults or HoppingParameters()
    v = {name: p[i] for i, name in enumerate(MODEL_PARAMETERS)}
    muscle = SimpleNamespace(
        name=d.muscle.name, max_isometric_force=v["max_isometric_force"],
        optimal_fiber_length=v["optimal_fiber_length"],
        tendon_slack_length=v["tendon_slack_length"], pennation_angle=v["pennation_angle"],
        max_contraction_velocity=v["max_contraction_velocity"],
        fiber_width=v["optimal_fiber_length"] * ca.sin(v["pennation_angle"]))
    coefficients = (_regression_coefficients() if model == "regression"
                    and not d.contraction.regression_coefficients
                    else d.contraction.regression_coefficients)
    contraction_ = SimpleNamespace(
        damping=v["damping"], force_velocity_slope=d.contraction.force_velocity_slope,
        tendon_strain_at_one_norm_force=d.contraction.tendon_strain_at_one_norm_force,
        tendon_sharpness=d.contraction.tendon_sharpness, regression_coefficients=coefficients)
    activation = SimpleNamespace(
        activation_time_constant=v["activation_time_constant"],
        deactivation_time_constant=v["deactivation_time_constant"],
        smoothing=d.activation.smoothing)
    return SimpleNamespace(muscle=muscle, contraction=contraction_, activation=activation,
                           body_weight=v["body_weight"], gravity=v["gravity"],
                           contraction_model=model, needs_mx=False)


def model_values(params: HoppingParameters) -> dict[str, float]:
    """The :data:`MODEL_PARAMETERS` of a library parameter set by name."""
    m, c, a = params.muscle, params.contraction, params.activation
    return {"body_weight": float(params.body_weight), "gravity": float(params.gravity),
            "max_isometric_force": float(m.max_isometric_force),
            "optimal_fiber_length": float(m.optimal_fiber_length),
            "tendon_slack_length": float(m.tendon_slack_length),
            "pennation_angle": float(m.pennation_angle),
            "max_contraction_velocity": float(m.max_contraction_velocity),
            "damping": float(c.damping),
            "activation_time_constant": float(a.activation_time_constant),
            "deactivation_time_constant": float(a.deactivation_time_constant)}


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
