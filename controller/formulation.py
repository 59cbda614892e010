"""The NMPC's nonlinear program, shared by every solver back-end.

Multiple shooting over N intervals of T_s (default 15 x 1 ms). The inner model is the force-state
form of the hopping leg, :func:`fmu_src.leg.force_state_derivative` with the linearised contraction
model, augmented with the previous actuator force so that the increment cost is stage-wise:

    z = [F_T, L_MT, dL_MT/dt, a, u_prev]      (tendon force [N], MTU length [m], MTU velocity [m/s],
                                               activation [1], previous actuator force [N])

Each interval is integrated with classical RK4 (``integrator_steps`` per interval, default 1: the
15-step prediction then differs from a 50-step-per-ms integration by about 0.2 N). The decision
variables are scaled (forces in kN, length offset in cm, velocity in dm/s) so that the QP is
well-conditioned. The cost is paper eq. 8 with normalised terms,

    sum_k  w_u (u_k / u_s)^2 + w_du ((u_k - u_{k-1}) / du_s)^2 + w_F (F_T,k+1 / F_s)^2
           + rho_1 s_k+1 + rho_2 s_k+1^2,

with hard 0 <= u_k <= u_max and the tendon-force bound F_T,k <= threshold (k = 1..N) softened by a
slack s_k >= 0 with an exact (L1) plus L2 penalty, so the problem is feasible for every state.

Structural choices (horizon, sample time, integrator steps, activation prediction) are fixed when
the NLP is built; everything the master may change at run time (measured state, excitation,
previous force, threshold, actuator limit, weights, penalties, and the inner model's constants
:data:`MODEL_PARAMETER_NAMES`: body weight, gravity, F0, l_opt, l_Ts, pennation, v_max, damping,
activation and deactivation time constants) enters as an NLP parameter or a bound, so one compiled
solver serves all their values. The model enters through the symbolic stand-in parameters of
:mod:`fmu_src.symbolic` (the equations are the library's, :func:`fmu_src.leg.force_state_derivative`).

The variable scaling is fixed at build time from the library's nominal model
(:data:`SCALING_MODEL`, ``HoppingParameters()``): the length offset is its standing MTU length,
whatever model constants are passed at run time. That is only scaling (the optimum does not
depend on it; a few millimetres of offset against a 1 cm scale leave the QP well-conditioned).
The constants outside :data:`MODEL_PARAMETER_NAMES` (tendon curve, force-velocity slope,
activation smoothing) stay the library defaults': :class:`RuntimeParameters` refuses others.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from fmu_src import leg, symbolic
from fmu_src.checks import bounded, check_fields, one_of
from fmu_src.leg import HoppingParameters

#: "excitation": the measured excitation is held over the horizon and the activation follows the
#: activation dynamics (default: meets the threshold, ../shared/notes/scenario-calibration.md);
#: "held": the measured activation is held constant (the paper's disturbance treatment).
ACTIVATION_PREDICTIONS = ("excitation", "held")
_ACTIVATION_MODEL = {"excitation": "dynamics", "held": "held"}

#: Measured state, the controller's inputs (``../shared/DESIGN.md``), in this order: name,
#: unit and description (the controller FMU's input variables, ``controller.parameters``).
MEASUREMENTS = (
    ("tendon_force", "N", "Measured Achilles tendon force F_T"),
    ("mtu_length", "m", "Measured muscle-tendon unit length L_MT"),
    ("mtu_velocity", "m/s", "Measured muscle-tendon unit lengthening velocity dL_MT/dt"),
    ("activation", "1", "Measured (estimated) muscle activation a"),
    ("excitation", "1", "Measured muscle excitation (EMG envelope)"),
)
MEASUREMENT_NAMES = tuple(name for name, _, _ in MEASUREMENTS)

#: The inner model's constants in p (:data:`fmu_src.symbolic.MODEL_PARAMETERS`, pythonfmu names).
MODEL_PARAMETER_NAMES = symbolic.MODEL_PARAMETERS
#: Layout of the NLP parameter vector p: the measured state, the previous actuator force, the
#: measured excitation, the run-time parameters, the model constants.
PARAMETER_NAMES = (*MEASUREMENT_NAMES[:4], "previous_actuator_force", MEASUREMENT_NAMES[4],
                   "force_threshold", "weight_u", "weight_du", "weight_force",
                   "slack_weight_linear", "slack_weight_quadratic", *MODEL_PARAMETER_NAMES)
#: Slice of the model constants in p.
MODEL_SLICE = slice(PARAMETER_NAMES.index(MODEL_PARAMETER_NAMES[0]), len(PARAMETER_NAMES))
#: The nominal model that fixes the variable scaling (and the default run-time model).
SCALING_MODEL = HoppingParameters()
N_STATE = 5     # z = [F_T, L_MT, V_MT, a, u_prev]
N_MODEL = 4     # the leg's force state [F_T, L_MT, V_MT, a]
#: Ranges of the scales (finite, > 0) and of the cost weights (finite, >= 0).
_POSITIVE = {"low": 0.0, "high": float("inf"), "high_inclusive": False}
_WEIGHT = {"low": 0.0, "high": 1e9, "low_inclusive": True}


@dataclass(frozen=True)
class FormulationSettings:
    """Structural settings, fixed when the NLP is built (and part of the compiled solver's key).
    The inner model's constants are not among them: see :attr:`RuntimeParameters.model`.

    Attributes:
        horizon_steps: N, shooting intervals [1].
        sample_time: T_s, interval length [s].
        integrator_steps: RK4 steps per interval [1].
        activation_prediction: one of :data:`ACTIVATION_PREDICTIONS`.
        actuator_force_scale: u_s in the cost and the variable scaling [N].
        actuator_increment_scale: du_s in the cost [N].
        tendon_force_scale: F_s in the cost [N].
        min_tendon_force: the inner model's tendon force is clamped from below to this [N]: the
            inverse tendon curve has a log singularity at 0 N.
        variable_force_scale, variable_length_scale, variable_velocity_scale: scaling of the decision
            variables [N], [m], [m/s]; the MTU length is measured from the standing length.
    """

    horizon_steps: int = bounded(15, low=1, high=200, low_inclusive=True, integer=True)
    sample_time: float = bounded(1e-3, low=0.0, high=1.0, unit="s")
    integrator_steps: int = bounded(1, low=1, high=200, low_inclusive=True, integer=True)
    activation_prediction: str = one_of("excitation", choices=ACTIVATION_PREDICTIONS)
    actuator_force_scale: float = bounded(1000.0, **_POSITIVE)
    actuator_increment_scale: float = bounded(100.0, **_POSITIVE)
    tendon_force_scale: float = bounded(1500.0, **_POSITIVE)
    min_tendon_force: float = bounded(1.0, **_POSITIVE)
    variable_force_scale: float = bounded(1000.0, **_POSITIVE)
    variable_length_scale: float = bounded(0.01, **_POSITIVE)
    variable_velocity_scale: float = bounded(0.1, **_POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)

    def key(self) -> str:
        """A stable text that identifies the NLP (used, with the solver options, for caching)."""
        return repr(sorted(asdict(self).items()))


@dataclass(frozen=True)
class RuntimeParameters:
    """Values that may change between solves without rebuilding the solver.

    Attributes:
        force_threshold: tendon force bound [N] (soft).
        actuator_force_max: actuator force limit u_max [N] (hard: 0 <= u <= u_max).
        weight_u, weight_du, weight_force: w_1, w_2, w_3 of eq. 8 on the normalised terms [1].
        slack_weight_linear: rho_1, exact-penalty weight per newton of violation [1/N].
        slack_weight_quadratic: rho_2 [1/N^2].
        model: the inner model (linearised contraction; its :data:`MODEL_PARAMETER_NAMES` are NLP
            parameters, its other constants must be the library defaults').
    """

    force_threshold: float = bounded(1500.0, low=0.0, high=1e6, unit="N")
    actuator_force_max: float = bounded(1000.0, low=0.0, high=1e5, unit="N", low_inclusive=True)
    weight_u: float = bounded(1.0, **_WEIGHT)
    weight_du: float = bounded(1.0, **_WEIGHT)
    weight_force: float = bounded(0.2, **_WEIGHT)
    slack_weight_linear: float = bounded(10.0, **_WEIGHT)
    slack_weight_quadratic: float = bounded(0.1, **_WEIGHT)
    model: HoppingParameters = field(default_factory=HoppingParameters)

    def __post_init__(self) -> None:
        if not isinstance(self.model, HoppingParameters):
            raise ValueError(f"model = {self.model!r} (allowed: a fmu_src.leg.HoppingParameters)")
        if self.model.contraction_model != "linearised":
            raise ValueError(f"contraction_model = {self.model.contraction_model!r} for the NMPC "
                             "(allowed: 'linearised', the closed-form inner model of the paper)")
        differences = symbolic.fixed_constant_differences(self.model, SCALING_MODEL)
        if differences:
            name, value, fixed = differences[0]
            raise ValueError(f"{name} = {value!r} is not an NMPC run-time parameter (allowed: "
                             f"{fixed!r}, the library default the NLP is built with)")
        check_fields(self)


@dataclass(frozen=True)
class Layout:
    """Where each quantity sits in the decision vector w and the constraint vector g.

    Attributes:
        state: (N+1, 5) indices of the scaled state z_k in w.
        control: (N,) indices of the scaled actuator force u_k in w.
        slack: (N,) indices of the scaled slack s_k (nodes 1..N) in w.
        initial: (5,) indices of the initial-state equality in g.
        gap: (N, 5) indices of the shooting gaps in g.
        soft: (N,) indices of the soft force bounds (nodes 1..N) in g.
    """

    state: np.ndarray
    control: np.ndarray
    slack: np.ndarray
    initial: np.ndarray
    gap: np.ndarray
    soft: np.ndarray

    @property
    def n_w(self) -> int:
        return int(self.state.size + self.control.size + self.slack.size)

    @property
    def n_g(self) -> int:
        return int(self.initial.size + self.gap.size + self.soft.size)


def _stage_layout(n: int) -> Layout:
    """Stage-ordered variables [z0 u0 | z1 s1 u1 | ... | zN sN] and constraints
    [init | gap0 soft1 | gap1 soft2 | ...], which keeps the KKT matrix banded."""
    state, control, slack = np.zeros((n + 1, N_STATE), int), np.zeros(n, int), np.zeros(n, int)
    i = 0
    for k in range(n + 1):
        state[k] = np.arange(i, i + N_STATE)
        i += N_STATE
        if k > 0:
            slack[k - 1] = i
            i += 1
        if k < n:
            control[k] = i
            i += 1
    initial = np.arange(N_STATE)
    gap, soft = np.zeros((n, N_STATE), int), np.zeros(n, int)
    j = N_STATE
    for k in range(n):
        gap[k] = np.arange(j, j + N_STATE)
        soft[k] = j + N_STATE
        j += N_STATE + 1
    return Layout(state, control, slack, initial, gap, soft)


class Formulation:
    """The NLP  min_w f(w, p)  s.t.  lbg <= g(w, p) <= ubg,  lbx <= w <= ubx  (all scaled).

    Attributes:
        settings: the structural settings.
        layout: index maps of w and g.
        nlp: ``{"x", "p", "f", "g"}`` SX expressions for :func:`casadi.nlpsol`.
        standing_mtu_length: L_MT of the passive standing state of :data:`SCALING_MODEL`, the
            length scaling's origin [m] (fixed: it does not follow the run-time model).
    """

    def __init__(self, settings: FormulationSettings | None = None) -> None:
        self.settings = settings or FormulationSettings()
        s = self.settings
        n = s.horizon_steps
        self.layout = _stage_layout(n)
        self.standing_mtu_length = float(leg.standing_state(SCALING_MODEL)[1])
        self._state_scale = np.array([s.variable_force_scale, s.variable_length_scale,
                                      s.variable_velocity_scale, 1.0, s.actuator_force_scale])
        self._state_offset = np.array([0.0, self.standing_mtu_length, 0.0, 0.0, 0.0])

        self.step_function = self._discrete_dynamics()
        w = ca.SX.sym("w", self.layout.n_w)
        p = ca.SX.sym("p", len(PARAMETER_NAMES))
        par = dict(zip(PARAMETER_NAMES, ca.vertsplit(p), strict=True))
        p_model = p[MODEL_SLICE]
        z = [w[self.layout.state[k]] for k in range(n + 1)]
        u = [w[self.layout.control[k]] for k in range(n)]
        slack = [w[self.layout.slack[k]] for k in range(n)]

        x0 = ca.vertcat(par["tendon_force"], par["mtu_length"], par["mtu_velocity"],
                        par["activation"], par["previous_actuator_force"])
        g = [None] * self.layout.n_g

        def put(indices, expr) -> None:
            for i, e in zip(np.atleast_1d(indices), ca.vertsplit(expr), strict=True):
                g[int(i)] = e

        put(self.layout.initial, z[0] - self._scale_state_sym(x0))
        fs = s.variable_force_scale
        cost = 0
        for k in range(n):
            put(self.layout.gap[k], z[k + 1] - self.step_function(z[k], u[k], par["excitation"],
                                                                   p_model))
            # F_T,k+1 - s_k+1 <= threshold, all in scaled force units
            put(self.layout.soft[k], z[k + 1][0] - slack[k] - par["force_threshold"] / fs)
            u_n = u[k] * s.actuator_force_scale
            du_n = (u[k] - z[k][4]) * s.actuator_force_scale
            f_n = z[k + 1][0] * fs
            cost += (par["weight_u"] * (u_n / s.actuator_force_scale) ** 2
                     + par["weight_du"] * (du_n / s.actuator_increment_scale) ** 2
                     + par["weight_force"] * (f_n / s.tendon_force_scale) ** 2
                     + par["slack_weight_linear"] * slack[k] * fs
                     + par["slack_weight_quadratic"] * (slack[k] * fs) ** 2)
        self.nlp = {"x": w, "p": p, "f": cost, "g": ca.vertcat(*g)}

        self._lbg = np.zeros(self.layout.n_g)
        self._ubg = np.zeros(self.layout.n_g)
        self._lbg[self.layout.soft] = -np.inf
        self._rollout = self._rollout_function()
        self._packed_model: HoppingParameters | None = None
        self._packed_model_vector = np.zeros(len(MODEL_PARAMETER_NAMES))

    # ---------------------------------------------------------------------------------------------
    def _scale_state_sym(self, x):
        return (x - ca.DM(self._state_offset)) / ca.DM(self._state_scale)

    def scale_state(self, x: np.ndarray) -> np.ndarray:
        """Physical z [N, m, m/s, 1, N] -> scaled z (a huge finite measurement overflows to inf,
        which the solver then reports as a failure: no warning on the real-time path)."""
        with np.errstate(over="ignore", invalid="ignore"):
            return (np.asarray(x, float) - self._state_offset) / self._state_scale

    def unscale_state(self, z: np.ndarray) -> np.ndarray:
        """Scaled z -> physical z [N, m, m/s, 1, N] (works on (..., 5) arrays)."""
        return np.asarray(z, float) * self._state_scale + self._state_offset

    def _discrete_dynamics(self) -> ca.Function:
        """(z scaled, u scaled, excitation, model constants) -> z after one interval, RK4 on the
        physical state; the constants are :data:`MODEL_PARAMETER_NAMES` (:meth:`model_vector`)."""
        s = self.settings
        z = ca.SX.sym("z", N_STATE)
        u = ca.SX.sym("u")
        e = ca.SX.sym("e")
        m = ca.SX.sym("model", len(MODEL_PARAMETER_NAMES))
        xs = ca.SX.sym("x", N_MODEL)
        us = ca.SX.sym("F_ac")
        model = symbolic.symbolic_parameters(m, "linearised", SCALING_MODEL)
        # clamp: the inverse tendon curve is singular at F_T = 0 (trial iterates may go there)
        guarded = ca.vertcat(ca.fmax(xs[0], s.min_tendon_force), xs[1], xs[2], xs[3])
        rhs = ca.Function("rhs", [xs, us, e, m], [ca.vertcat(*leg.force_state_derivative(
            guarded, us, e, model, _ACTIVATION_MODEL[s.activation_prediction]))])
        x = z[:N_MODEL] * ca.DM(self._state_scale[:N_MODEL]) + ca.DM(self._state_offset[:N_MODEL])
        force = u * s.actuator_force_scale
        h = s.sample_time / s.integrator_steps
        for _ in range(s.integrator_steps):
            k1 = rhs(x, force, e, m)
            k2 = rhs(x + 0.5 * h * k1, force, e, m)
            k3 = rhs(x + 0.5 * h * k2, force, e, m)
            k4 = rhs(x + h * k3, force, e, m)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        z_next = ca.vertcat((x - ca.DM(self._state_offset[:N_MODEL])) / ca.DM(self._state_scale[:N_MODEL]),
                            u)
        return ca.Function("nmpc_step", [z, u, e, m], [z_next], ["z", "u", "excitation", "model"],
                           ["z_next"])

    def _rollout_function(self) -> ca.Function:
        """(z0 scaled, u scaled (N), excitation, model constants) -> scaled states z_1..z_N as a
        (5, N) matrix."""
        n = self.settings.horizon_steps
        z0 = ca.SX.sym("z0", N_STATE)
        u = ca.SX.sym("u", n)
        e = ca.SX.sym("e")
        m = ca.SX.sym("model", len(MODEL_PARAMETER_NAMES))
        zs, zk = [], z0
        for k in range(n):
            zk = self.step_function(zk, u[k], e, m)
            zs.append(zk)
        return ca.Function("nmpc_rollout", [z0, u, e, m], [ca.horzcat(*zs)])

    # ---------------------------------------------------------------------------------------------
    def parameter_vector(self, measurement: np.ndarray, previous_actuator_force: float,
                         runtime: RuntimeParameters, out: np.ndarray | None = None) -> np.ndarray:
        """Pack p from a measurement [F_T, L_MT, V_MT, a, e] (see :data:`MEASUREMENT_NAMES`) and
        the run-time parameters (the model constants included)."""
        p = np.empty(len(PARAMETER_NAMES)) if out is None else out
        p[0:4] = measurement[0:4]
        p[4] = previous_actuator_force
        p[5] = measurement[4]
        p[6] = runtime.force_threshold
        p[7] = runtime.weight_u
        p[8] = runtime.weight_du
        p[9] = runtime.weight_force
        p[10] = runtime.slack_weight_linear
        p[11] = runtime.slack_weight_quadratic
        if runtime.model is not self._packed_model:   # the model rarely changes: pack it once
            self._packed_model_vector = self.model_vector(runtime.model)
            self._packed_model = runtime.model
        p[MODEL_SLICE] = self._packed_model_vector
        return p

    @staticmethod
    def model_vector(model: HoppingParameters) -> np.ndarray:
        """The model constants of p (:data:`MODEL_PARAMETER_NAMES`) of a library parameter set,
        the last input of :attr:`step_function`."""
        return np.array(symbolic.parameter_vector(model))

    def bounds(self, actuator_force_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbx, ubx, lbg, ubg): 0 <= u <= u_max, s >= 0, states free, g as built."""
        lbx = np.full(self.layout.n_w, -np.inf)
        ubx = np.full(self.layout.n_w, np.inf)
        lbx[self.layout.control] = 0.0
        ubx[self.layout.control] = actuator_force_max / self.settings.actuator_force_scale
        lbx[self.layout.slack] = 0.0
        return lbx, ubx, self._lbg.copy(), self._ubg.copy()

    def initial_guess(self, p: np.ndarray, controls: np.ndarray | None = None) -> np.ndarray:
        """A primal w: the model rolled out from the measured state with the given actuator
        forces (default: the previous force held) [N], slacks at their least feasible value."""
        s = self.settings
        n = s.horizon_steps
        lay = self.layout
        z0 = self.scale_state(p[0:5])
        u = np.full(n, p[4]) if controls is None else np.asarray(controls, float)
        u = u / s.actuator_force_scale
        w = np.zeros(lay.n_w)
        w[lay.state[0]] = z0
        zs = np.array(self._rollout(z0, u, p[5], p[MODEL_SLICE])).T
        if not np.all(np.isfinite(zs)):
            zs = np.tile(z0, (n, 1))
        w[lay.state[1:]] = zs
        w[lay.control] = u
        w[lay.slack] = np.maximum(zs[:, 0] - p[6] / s.variable_force_scale, 0.0)
        return w

    def shift_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Index maps (for w, for g) that shift an iterate by one interval: stage k takes stage
        k+1's values, the last stage keeps its own (warm start of the next solve)."""
        lay = self.layout
        n = self.settings.horizon_steps
        iw = np.arange(lay.n_w)
        ig = np.arange(lay.n_g)
        for k in range(n + 1):
            iw[lay.state[k]] = lay.state[min(k + 1, n)]
        for k in range(n):
            iw[lay.control[k]] = lay.control[min(k + 1, n - 1)]
            iw[lay.slack[k]] = lay.slack[min(k + 1, n - 1)]
            ig[lay.gap[k]] = lay.gap[min(k + 1, n - 1)]
            ig[lay.soft[k]] = lay.soft[min(k + 1, n - 1)]
        # the initial-state multiplier is the node-0 costate, i.e. the old gap-0 multiplier
        ig[lay.initial] = lay.gap[0]
        return iw, ig

    def gauss_newton_hessian(self, triangle: bool) -> ca.Function:
        """hess_lag (w, p, sigma, lam_g) -> sigma * d2f/dw2: the cost is quadratic in w, so this
        is exact for f; the constraints' curvature is dropped (Gauss-Newton). ``triangle`` gives
        the upper triangle (IPOPT) instead of the full matrix (sqpmethod)."""
        w, p = self.nlp["x"], self.nlp["p"]
        sigma = ca.SX.sym("sigma")
        lam_g = ca.SX.sym("lam_g", self.layout.n_g)
        hess = sigma * ca.hessian(self.nlp["f"], w)[0]
        if triangle:
            hess = ca.triu(hess)
        return ca.Function("nlp_hess_l", [w, p, sigma, lam_g], [hess],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])

    def fingerprint(self) -> str:
        """SHA-256 of the NLP's expression graph and settings (changes whenever the equations do)."""
        f = ca.Function("nlp", [self.nlp["x"], self.nlp["p"]], [self.nlp["f"], self.nlp["g"]])
        digest = hashlib.sha256()
        digest.update(self.settings.key().encode())
        digest.update(f.serialize().encode())
        return digest.hexdigest()

    # ---------------------------------------------------------------------------------------------
    def predicted_states(self, w: np.ndarray) -> np.ndarray:
        """Physical predicted states z_0..z_N from a primal w, shape (N+1, 5)."""
        return self.unscale_state(w[self.layout.state])

    def controls(self, w: np.ndarray) -> np.ndarray:
        """Planned actuator forces u_0..u_{N-1} [N] from a primal w."""
        return w[self.layout.control] * self.settings.actuator_force_scale


def sanitize_measurement(measurement: np.ndarray, min_tendon_force: float,
                         out: np.ndarray | None = None) -> np.ndarray:
    """Clip a finite measurement to the model's domain: F_T >= min_tendon_force (the inverse
    tendon curve's guard), activation and excitation in [0, 1]."""
    m = np.array(measurement, float) if out is None else out
    if out is not None:
        m[:] = measurement
    m[0] = max(m[0], min_tendon_force)
    m[3] = min(max(m[3], 0.0), 1.0)
    m[4] = min(max(m[4], 0.0), 1.0)
    return m


__all__ = ["ACTIVATION_PREDICTIONS", "MEASUREMENT_NAMES", "MODEL_PARAMETER_NAMES", "MODEL_SLICE",
           "PARAMETER_NAMES", "SCALING_MODEL", "Formulation",
           "FormulationSettings", "Layout", "RuntimeParameters", "sanitize_measurement"]
