"""Hopping leg with a parallel actuator (paper eq. 6/7) driven by the lumped triceps surae.

The body weight W hangs on the MTU line (effective mass W/g):
    d2L_MT/dt2 = -(g / W) (F_T + F_ac - W).
The tendon is one-sided, so when it is slack and the actuator idle the body falls freely
(d2L_MT/dt2 = +g). State (fibre-length form):
    x = [fiber_length l_M [m], mtu_length L_MT [m], mtu_velocity dL_MT/dt [m/s], activation a [1]],
inputs u = actuator force F_ac [N], e = excitation [1].
The force form x_F = [F_T, L_MT, dL_MT/dt, a] (paper eq. 7 plus activation) is the NMPC's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fmu_src import actuator as actuator_dynamics
from fmu_src import contraction, curves, geometry, reference
from fmu_src.activation import ActivationParameters, activation_derivative
from fmu_src.actuator import ActuatorParameters
from fmu_src.checks import bounded, check_fields, one_of, require_choice, require_in_range
from fmu_src.contraction import ContractionParameters
from fmu_src.integration import END, rk4_step
from fmu_src.muscles import MuscleParameters, triceps_surae

CONTRACTION_MODELS = contraction.CLOSED_FORM_MODELS + reference.REFERENCE_MODELS
STATE_NAMES = ("fiber_length", "mtu_length", "mtu_velocity", "activation")
FORCE_STATE_NAMES = ("tendon_force", "mtu_length", "mtu_velocity", "activation")
GRAVITY = 9.81


@dataclass(frozen=True)
class HoppingParameters:
    """Everything that defines the hopping MTU-leg model.

    Attributes:
        muscle: the lumped MTU (default: gait2392 triceps surae, about 5790 N).
        contraction: contraction-model constants (damping 0.1, f_V slope 2.4511).
        activation: activation time constants (De Groote 15 / 60 ms).
        body_weight: W, the weight carried by the MTU during stance [N] (700 N default).
        gravity: g [m/s^2].
        contraction_model: one of :data:`CONTRACTION_MODELS`.
        actuator: how the applied actuator force follows the command (default ideal: at once).
    """

    muscle: MuscleParameters = field(default_factory=triceps_surae)
    contraction: ContractionParameters = field(default_factory=ContractionParameters)
    activation: ActivationParameters = field(default_factory=ActivationParameters)
    body_weight: float = bounded(700.0, low=0.0, high=1e5, unit="N")
    gravity: float = bounded(GRAVITY, low=0.0, high=100.0, unit="m/s2")
    contraction_model: str = one_of("linearised", choices=CONTRACTION_MODELS)
    actuator: ActuatorParameters = field(default_factory=ActuatorParameters)

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.actuator, ActuatorParameters):
            raise ValueError(f"actuator = {self.actuator!r} (allowed: a "
                             "fmu_src.actuator.ActuatorParameters)")

    @property
    def needs_mx(self) -> bool:
        """True if the model embeds a root finder (implicit reference models need MX graphs)."""
        return self.contraction_model in reference.REFERENCE_MODELS


def mtu_acceleration(tendon_force, actuator_force, params: HoppingParameters):
    """d2L_MT/dt2 [m/s^2], eq. 6."""
    return -(params.gravity / params.body_weight) * (tendon_force + actuator_force
                                                     - params.body_weight)


def fiber_velocity(activation, fiber_length, mtu_length, params: HoppingParameters):
    """dl_M/dt [m/s] of the selected contraction model."""
    if params.contraction_model in reference.REFERENCE_MODELS:
        return reference.fiber_velocity(params.contraction_model, activation, fiber_length,
                                        mtu_length, params.muscle, params.contraction)
    return contraction.fiber_velocity(params.contraction_model, activation, fiber_length,
                                      mtu_length, params.muscle, params.contraction)


def tendon_force_of_state(x, params: HoppingParameters):
    """F_T [N] from the fibre-length state."""
    if params.contraction_model in reference.REFERENCE_MODELS:  # CEINMS has its own tendon curve
        return reference.tendon_force(params.contraction_model, x[0], x[1], params.muscle,
                                      params.contraction)
    l_t = geometry.tendon_length(x[1], x[0], params.muscle)
    return geometry.tendon_force(l_t, params.muscle, params.contraction.tendon_strain_at_one_norm_force,
                                 params.contraction.tendon_sharpness)


def state_derivative(x, actuator_force, excitation, params: HoppingParameters):
    """dx/dt of the fibre-length state (a list of 4 expressions)."""
    l_m, l_mt, v_mt, a = x[0], x[1], x[2], x[3]
    f_t = tendon_force_of_state(x, params)
    return [fiber_velocity(a, l_m, l_mt, params), v_mt,
            mtu_acceleration(f_t, actuator_force, params),
            activation_derivative(excitation, a, params.activation)]


def force_state_derivative(x, actuator_force, excitation, params: HoppingParameters,
                           activation_model: str = "dynamics"):
    """dx_F/dt of the tendon-force state [F_T, L_MT, dL_MT/dt, a] (closed-form models only).

    ``activation_model`` "dynamics" integrates the activation from the excitation; "held" keeps
    it constant (the paper's disturbance treatment).
    """
    require_choice("activation_model", activation_model, ("dynamics", "held"))
    f_t, l_mt, v_mt, a = x[0], x[1], x[2], x[3]
    da = (activation_derivative(excitation, a, params.activation)
          if activation_model == "dynamics" else 0.0 * a)
    return [contraction.tendon_force_rate(params.contraction_model, a, f_t, l_mt, v_mt,
                                          params.muscle, params.contraction),
            v_mt, mtu_acceleration(f_t, actuator_force, params), da]


def _symbols(params: HoppingParameters, n: int):
    sym = ca.MX.sym if params.needs_mx else ca.SX.sym
    return sym("x", n), sym("u"), sym("e")


def rhs_function(params: HoppingParameters) -> ca.Function:
    """CasADi Function (x[4], actuator_force, excitation) -> dx/dt[4]."""
    x, u, e = _symbols(params, 4)
    return ca.Function("hopping_rhs", [x, u, e], [ca.vertcat(*state_derivative(x, u, e, params))],
                       ["x", "actuator_force", "excitation"], ["xdot"])


def outputs_function(params: HoppingParameters) -> ca.Function:
    """CasADi Function x[4] -> (tendon_force [N], fiber_velocity [m/s], tendon_length [m])."""
    x, _, _ = _symbols(params, 4)
    l_t = geometry.tendon_length(x[1], x[0], params.muscle)
    return ca.Function("hopping_outputs", [x],
                       [tendon_force_of_state(x, params), fiber_velocity(x[3], x[0], x[1], params),
                        l_t], ["x"], ["tendon_force", "fiber_velocity", "tendon_length"])


def _check_step(step: float, substeps: int) -> None:
    require_in_range("step", step, 0.0, 10.0, "s")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps = {substeps!r} (allowed: integer >= 1)")


def rk4_step_function(params: HoppingParameters, step: float, substeps: int) -> ca.Function:
    """CasADi Function (x, actuator_force, excitation) -> x after ``step`` seconds of
    ``substeps`` classical RK4 steps, inputs held constant: the applied actuator force is the
    input (an actuator with a lag or a rate limit needs :func:`actuated_rk4_step_function`)."""
    _check_step(step, substeps)
    if params.actuator.has_lag:
        raise ValueError(f"actuator_time_constant = {params.actuator.time_constant!r} s: the "
                         "applied force is a state (use actuated_rk4_step_function)")
    if params.actuator.rate_limited:
        raise ValueError(f"actuator_force_rate_limit = {params.actuator.force_rate_limit!r} N/s: "
                         "the applied force is a state (use actuated_rk4_step_function)")
    rhs = rhs_function(params)
    x, u, e = _symbols(params, 4)
    h = step / substeps
    xk = x
    for _ in range(int(substeps)):
        xk = rk4_step(lambda state, _where: rhs(state, u, e), xk, h)
    return ca.Function("hopping_rk4_step", [x, u, e], [xk], ["x", "actuator_force", "excitation"],
                       ["x_next"])


def actuated_rk4_step_function(params: HoppingParameters, step: float, substeps: int) -> ca.Function:
    """CasADi Function (x5, command, excitation) -> x5 after ``step`` seconds, for an actuator
    with a lag or a rate limit (:mod:`fmu_src.actuator`): x5 = [l_M, L_MT, dL_MT/dt, a, applied
    force F_ac [N]].

    ``command`` is the (delayed) actuator command held over the step. Each of the ``substeps``
    classical RK4 steps evaluates the leg at its stages (sub-step start, middle, end) with the
    applied force of the actuator's closed-form solution there
    (:func:`fmu_src.actuator.limited_response`: the lag, rate-limited if
    ``force_rate_limit`` > 0), and F_ac advances exactly: neither needs a step-size limit, and
    tau = 0 without a rate limit gives F_ac = command after the step (the first stage still sees
    the old F_ac: use :func:`rk4_step_function` for an ideal actuator)."""
    _check_step(step, substeps)
    rhs = rhs_function(params)
    sym = ca.MX.sym if params.needs_mx else ca.SX.sym
    x, c, e = sym("x", 5), sym("command"), sym("e")
    h = step / substeps
    tau = params.actuator.time_constant
    rate = params.actuator.force_rate_limit
    half = actuator_dynamics.lag_decay(tau, 0.5 * h)
    full = actuator_dynamics.lag_decay(tau, h)
    xk, force = x[0:4], x[4]
    for _ in range(int(substeps)):
        stages = (force, actuator_dynamics.limited_response(force, c, tau, rate, 0.5 * h, half),
                  actuator_dynamics.limited_response(force, c, tau, rate, h, full))
        xk = rk4_step(lambda state, where, stages=stages: rhs(state, stages[where], e), xk, h)
        force = stages[END]
    return ca.Function("hopping_actuated_rk4_step", [x, c, e], [ca.vertcat(xk, force)],
                       ["x", "command", "excitation"], ["x_next"])


def standing_state(params: HoppingParameters) -> np.ndarray:
    """Passive standing equilibrium of the selected contraction model: a = 0, F_T = W, fibre at
    rest (zero fibre velocity), body at rest.

    The tendon length carries W on the model's own tendon curve, the fibre length is the root of
    the model's own fibre velocity at a = 0 (:func:`standing_fiber_velocity`). The linearised
    model's root is the passive balance f_PE(l_M / l_opt) = W / (F0 cos(alpha)); the undamped
    model's velocity is 0/0 at a = 0, its zero-velocity limit is that same balance, so it starts
    there too. The other models (regression, ceinms, degroote, full_range) have their own roots:
    the regression model's fitted velocity is not zero at zero contractile force, the CEINMS model
    has its own tendon and passive curves.
    """
    if params.contraction_model not in ("linearised", "undamped"):
        return _own_standing_state(params)
    from scipy.optimize import brentq

    muscle = params.muscle
    c = params.contraction
    l_t = float(geometry.tendon_length_from_force(params.body_weight, muscle,
                                                  c.tendon_strain_at_one_norm_force,
                                                  c.tendon_sharpness))

    def velocity(l_m: float) -> float:
        cos_a = float(geometry.cos_pennation(l_m, muscle))
        norm_force = params.body_weight / (muscle.max_isometric_force * cos_a)
        return float(contraction.linearised_norm_fiber_velocity(0.0, l_m / muscle.optimal_fiber_length,
                                                                norm_force, c))

    low = max(muscle.fiber_width * 1.0001, 0.3 * muscle.optimal_fiber_length)
    l_m = brentq(velocity, low, 2.0 * muscle.optimal_fiber_length, xtol=1e-15, rtol=1e-15)
    l_mt = l_t + float(geometry.fiber_length_along_tendon(l_m, muscle))
    return np.array([l_m, l_mt, 0.0, 0.0])


def standing_tendon_length(params: HoppingParameters) -> float:
    """Tendon length [m] that carries the body weight W on the model's own tendon curve."""
    muscle, c = params.muscle, params.contraction
    if params.contraction_model != "ceinms":
        return float(geometry.tendon_length_from_force(params.body_weight, muscle,
                                                       c.tendon_strain_at_one_norm_force,
                                                       c.tendon_sharpness))
    from scipy.optimize import brentq

    # the one-sided CEINMS strain curve has no closed-form inverse; it is increasing above slack
    target = params.body_weight / muscle.max_isometric_force
    strain = brentq(lambda s: float(curves.ceinms_one_sided_tendon_force_strain(s)) - target,
                    1e-12, 0.5, xtol=1e-16, rtol=4 * np.finfo(float).eps, maxiter=500)
    return muscle.tendon_slack_length * (1.0 + strain)


def standing_fiber_velocity(params: HoppingParameters, fiber_length: float) -> float:
    """Normalised fibre velocity [1] of the selected model at a = 0, fibre length [m] and
    F_T = W: zero at the passive standing equilibrium."""
    muscle = params.muscle
    cos_a = float(geometry.cos_pennation(fiber_length, muscle))
    norm_force = params.body_weight / (muscle.max_isometric_force * cos_a)
    norm_length = fiber_length / muscle.optimal_fiber_length
    c = params.contraction
    model = params.contraction_model
    if model == "ceinms":
        v = reference.ceinms_norm_fiber_velocity(0.0, norm_length, norm_force, c.damping,
                                                 c.ceinms_optimal_length_shift)
    elif model == "degroote":
        v = reference.degroote_norm_fiber_velocity(0.0, norm_length, norm_force, c.degroote_damping)
    else:
        v = contraction.norm_fiber_velocity(model, 0.0, norm_length, norm_force, c)
    return float(v)


def _own_standing_state(params: HoppingParameters) -> np.ndarray:
    """:func:`standing_state` of a model with its own root (brentq on
    :func:`standing_fiber_velocity`, which decreases with the fibre length: a longer fibre carries
    more passive force, leaving less for the velocity term)."""
    from scipy.optimize import brentq

    muscle = params.muscle
    low = max(muscle.fiber_width * 1.0001, 0.3 * muscle.optimal_fiber_length)
    high = 2.0 * muscle.optimal_fiber_length
    v_low, v_high = standing_fiber_velocity(params, low), standing_fiber_velocity(params, high)
    if not (np.isfinite(v_low) and np.isfinite(v_high) and v_low * v_high <= 0.0):
        raise ValueError(
            f"body_weight = {params.body_weight!r} N has no passive standing equilibrium in the "
            f"{params.contraction_model} model (allowed: a weight whose fibre-velocity root lies "
            f"in ({low:.4g}, {high:.4g}) m of fibre length)")
    l_m = brentq(lambda x: standing_fiber_velocity(params, x), low, high, xtol=1e-15,
                 rtol=4 * np.finfo(float).eps, maxiter=500)
    l_mt = standing_tendon_length(params) + float(geometry.fiber_length_along_tendon(l_m, muscle))
    return np.array([l_m, l_mt, 0.0, 0.0])


def fiber_state_to_force_state(x: np.ndarray, params: HoppingParameters) -> np.ndarray:
    """[l_M, L_MT, V, a] -> [F_T, L_MT, V, a]."""
    return np.array([float(tendon_force_of_state(x, params)), x[1], x[2], x[3]])
