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

Structures added for actuators that lag (issue 16; each off by default, so the default settings
build exactly the NLP above, with the same key and compiled solver):

- ``actuator_model = "lag"``: the applied force F_ac is a state that follows the command
  through :mod:`fmu_src.actuator`'s first-order lag (closed-form at the RK4 stages), its time
  constant an NLP parameter; the measured or predicted F_ac enters as the initial state;
- ``coarse_steps``: intervals of ``coarse_sample_time`` after the fine ones (one decision each,
  the stage cost weighted by the interval's length in samples): a longer look-ahead;
- ``positive_work_penalty``: a Gauss-Newton term w_P (max(0, -F_ac V_MT) / P_s)^2 per interval
  on the power the actuator puts into the body;
- ``activation_prediction = "periodic"``: one excitation per interval, forecast by the controller;
- ``eliminate_states``: the activation (a function of the excitation only) and the previous
  command (the previous decision) are substituted instead of being decision variables.

Structures added for model-class mismatch (issue 17; also off by default):

- ``inner_model``: the contraction equations, "linearised" (the paper's) or "full_range" (the
  damped De Groote equilibrium solved in closed form, :mod:`fmu_src.full_range`, valid over the
  whole force-velocity range);
- ``force_rate_offset``: one more NLP parameter ``tendon_force_rate_offset``, an offset d [N/s]
  on the inner model's dF_T/dt held over the horizon (z_k+1 = F(z_k, u_k) + [d T_k, 0, ...]):
  the hook of offset-free MPC, whose estimate comes from :mod:`controller.estimation`;
- ``force_velocity_slope_parameter``: the force-velocity slope s = df_V/dv of the inner model
  (a fixed constant otherwise) becomes the last model constant in p, ``force_velocity_slope``:
  the hook of its online estimation (:mod:`controller.estimation`), which is how the NMPC learns
  how much its actuator can change the force of a muscle whose force depends less (or more) on
  its velocity than the inner model's.

Structure added for a rate-limited actuator (issue 26; off by default):

- ``actuator_rate_limit``: one more constraint row per interval, the command change
  u_k - u_{k-1} (u_{-1} the last command sent, ``previous_actuator_force`` in p) bounded by
  +-R T, R = :attr:`RuntimeParameters.actuator_force_rate_limit` [N/s] and T the time between
  the two commands (T_s for the first and the fine intervals, the previous interval's length
  after it). The bounds are set at run time (:meth:`Formulation.bounds`; R = 0: none), so one
  solver serves every limit; a plant whose applied force has the same limit never reaches it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from fmu_src import actuator, leg, symbolic
from fmu_src.checks import Range, bounded, check_fields, one_of
from fmu_src.integration import END, rk4_step
from fmu_src.leg import HoppingParameters

#: "excitation": the measured excitation is held over the horizon and the activation follows the
#: activation dynamics (default: meets the threshold, docs/background.md section 1);
#: "held": the measured activation is held constant (the paper's disturbance treatment).
#: "periodic": the excitation over the horizon is forecast by the controller (one value per
#: interval, e.g. the last hop period's excitation repeated: :mod:`controller.excitation`) and the
#: activation follows the activation dynamics.
ACTIVATION_PREDICTIONS = ("excitation", "held", "periodic")
_ACTIVATION_MODEL = {"excitation": "dynamics", "held": "held", "periodic": "dynamics"}

#: "ideal": the applied actuator force is the command (the paper's inner model, the default);
#: "lag": the applied force F_ac is a sixth state that follows the command through the first-order
#: lag of :mod:`fmu_src.actuator`, whose time constant is a run-time model constant.
ACTUATOR_MODELS = ("ideal", "lag")

#: Contraction equations of the inner model: "linearised" (the paper's), "full_range"
#: (:mod:`fmu_src.full_range`).
INNER_MODELS = ("linearised", "full_range")

#: Measured state, the controller's inputs (the README's controller contract), in this order: name,
#: unit and description (the controller FMU's input variables, ``controller.fmu.parameters``).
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


def parameter_names(settings: FormulationSettings) -> tuple[str, ...]:
    """The layout of p: :data:`PARAMETER_NAMES` for the paper's structure; the "lag" actuator
    model adds the applied force (a state) and the lag's time constant (a model constant: the
    model constants stay the last entries), the positive-work penalty its weight."""
    extras = []
    if settings.actuator_model == "lag":
        extras.append("applied_actuator_force")
    if settings.positive_work_penalty:
        extras.append("positive_work_weight")
    if settings.impulse_cost:
        extras.append("weight_impulse")
    if settings.activation_prediction == "periodic":
        extras += [f"excitation_forecast_{k}" for k in range(settings.interval_count)]
    if settings.force_rate_offset:
        extras.append("tendon_force_rate_offset")
    tail = (("actuator_time_constant",) if settings.actuator_model == "lag" else ()) + (
        ("force_velocity_slope",) if settings.force_velocity_slope_parameter else ())
    if not extras and not tail:
        return PARAMETER_NAMES
    return (*PARAMETER_NAMES[:MODEL_SLICE.start], *extras, *MODEL_PARAMETER_NAMES, *tail)
#: The nominal model that fixes the variable scaling (and the default run-time model).
SCALING_MODEL = HoppingParameters()
N_STATE = 5     # z = [F_T, L_MT, V_MT, a, u_prev] ("ideal"; "lag" appends F_ac)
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
        actuator_model: one of :data:`ACTUATOR_MODELS`.
        coarse_steps: intervals of ``coarse_sample_time`` appended after the ``horizon_steps``
            fine ones (0: none, the paper's horizon), one decision each: a longer look-ahead for
            few more variables.
        coarse_sample_time: length of a coarse interval [s].
        coarse_integrator_steps: RK4 steps per coarse interval.
        positive_work_penalty: add the cost of the actuator's positive power into the body,
            ``w_P (max(0, -F_ac V_MT) / P_s)^2`` per interval (weight w_P at run time).
        power_scale: P_s [W].
        eliminate_states: False keeps the paper's lifted state (activation and previous command
            are decision variables with shooting gaps); True substitutes them (the activation
            depends on the excitation only, the previous command is the previous decision), so
            each stage has only F_T, L_MT, V_MT (and F_ac) as variables: the same predictions
            with a smaller QP.
        inner_model: the contraction equations, one of :data:`INNER_MODELS`.
        force_rate_offset: add the NLP parameter d [N/s] on dF_T/dt (offset-free MPC).
        impulse_cost: add the linear cost of the actuator impulse, ``w_I (u_k / u_s)`` per
            interval (times its length in samples; u >= 0, so it is the impulse): the least
            actuator effort in the sense of an exoskeleton's energy and the user's comfort,
            where the quadratic w_u term alone spreads the force over a longer push.
        force_velocity_slope_parameter: the inner model's force-velocity slope s [1] is an NLP
            parameter (the last model constant, :meth:`Formulation.model_vector`) instead of
            the library constant.
        actuator_rate_limit: add the rows that bound each command change by the actuator's
            force rate limit (:attr:`RuntimeParameters.actuator_force_rate_limit`, at run time).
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
    actuator_model: str = one_of("ideal", choices=ACTUATOR_MODELS)
    coarse_steps: int = bounded(0, low=0, high=200, low_inclusive=True, integer=True)
    coarse_sample_time: float = bounded(0.005, low=0.0, high=1.0, unit="s")
    coarse_integrator_steps: int = bounded(1, low=1, high=200, low_inclusive=True, integer=True)
    positive_work_penalty: bool = False
    power_scale: float = bounded(100.0, **_POSITIVE)
    eliminate_states: bool = False
    inner_model: str = one_of("linearised", choices=INNER_MODELS)
    force_rate_offset: bool = False
    force_velocity_slope_parameter: bool = False
    impulse_cost: bool = False
    actuator_rate_limit: bool = False

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("positive_work_penalty", "eliminate_states", "force_rate_offset",
                     "force_velocity_slope_parameter", "impulse_cost", "actuator_rate_limit"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} = {getattr(self, name)!r} (allowed: True or False)")

    def key(self) -> str:
        """A stable text that identifies the NLP (used, with the solver options, for caching).
        Settings added after the first release are left out at their defaults, so the paper's
        NLP keeps its key (and its compiled solver)."""
        defaults = _LATER_SETTINGS
        items = {k: v for k, v in asdict(self).items() if k not in defaults or v != defaults[k]}
        return repr(sorted(items.items()))

    @property
    def interval_count(self) -> int:
        """Shooting intervals in all: fine plus coarse."""
        return self.horizon_steps + self.coarse_steps

    @property
    def interval_lengths(self) -> tuple[float, ...]:
        """Length of every interval [s], fine ones first."""
        return ((self.sample_time,) * self.horizon_steps
                + (self.coarse_sample_time,) * self.coarse_steps)

    @property
    def horizon(self) -> float:
        """Look-ahead of the prediction [s]."""
        return self.horizon_steps * self.sample_time + self.coarse_steps * self.coarse_sample_time


#: Structural settings added after the first release, with their defaults (left out of the key).
_LATER_SETTINGS = {"actuator_model": "ideal", "coarse_steps": 0, "coarse_sample_time": 0.005,
                   "coarse_integrator_steps": 1, "positive_work_penalty": False,
                   "power_scale": 100.0, "eliminate_states": False, "inner_model": "linearised",
                   "force_rate_offset": False, "force_velocity_slope_parameter": False,
                   "impulse_cost": False, "actuator_rate_limit": False}


@dataclass(frozen=True)
class RuntimeParameters:
    """Values that may change between solves without rebuilding the solver.

    Attributes:
        force_threshold: tendon force bound [N] (soft).
        actuator_force_max: actuator force limit u_max [N] (hard: 0 <= u <= u_max).
        weight_u, weight_du, weight_force: w_1, w_2, w_3 of eq. 8 on the normalised terms [1].
        slack_weight_linear: rho_1, exact-penalty weight per newton of violation [1/N].
        slack_weight_quadratic: rho_2 [1/N^2], > 0 (with it and w_u > 0 or w_du > 0 the QP is
            strictly convex: :func:`controller.nlp.condensing.convexity_problem`).
        weight_impulse: w_I of the linear impulse cost [1] (structures with ``impulse_cost``).
        positive_work_weight: w_P of the positive-power cost [1] (structures with
            ``positive_work_penalty``).
        expected_excitation_period: the "periodic" prediction's period before it has measured
            one [s] (for example 1 / hop frequency); 0: unknown.
        contact_force: below this tendon force (at the time the next command acts) the command
            is limited to u_max F_T / contact_force [N]: with a slack tendon the foot is
            unloaded and the inner model, whose tendon is always taut, no longer holds (0: off).
        actuator_force_rate_limit: the actuator's force rate limit R [N/s] (0: none): every
            command differs from the one before by at most R T_s (a hard limit of the device;
            structures with ``actuator_rate_limit``).
        model: the inner model's constants (its :data:`MODEL_PARAMETER_NAMES` are NLP parameters,
            its other constants must be the library defaults'; its contraction model one of
            :data:`INNER_MODELS`: the equations are those of ``FormulationSettings.inner_model``).
    """

    force_threshold: float = bounded(1500.0, low=0.0, high=1e6, unit="N")
    actuator_force_max: float = bounded(1000.0, low=0.0, high=1e5, unit="N", low_inclusive=True)
    weight_u: float = bounded(1.0, **_WEIGHT)
    weight_du: float = bounded(1.0, **_WEIGHT)
    weight_force: float = bounded(0.2, **_WEIGHT)
    slack_weight_linear: float = bounded(10.0, **_WEIGHT)
    # > 0: the L2 part keeps the QP strictly convex (the condensed QP solver needs it)
    slack_weight_quadratic: float = bounded(0.1, low=0.0, high=1e9)
    model: HoppingParameters = field(default_factory=HoppingParameters)
    positive_work_weight: float = bounded(0.0, **_WEIGHT)
    weight_impulse: float = bounded(0.0, **_WEIGHT)
    expected_excitation_period: float = bounded(0.0, low=0.0, high=2.0, unit="s",
                                                low_inclusive=True)
    contact_force: float = bounded(0.0, low=0.0, high=1e5, unit="N", low_inclusive=True)
    actuator_force_rate_limit: float = bounded(0.0, low=0.0, high=1e9, unit="N/s",
                                               low_inclusive=True)

    def __post_init__(self) -> None:
        if not isinstance(self.model, HoppingParameters):
            raise ValueError(f"model = {self.model!r} (allowed: a fmu_src.leg.HoppingParameters)")
        if self.model.contraction_model not in INNER_MODELS:
            raise ValueError(f"contraction_model = {self.model.contraction_model!r} for the NMPC "
                             f"(allowed: {', '.join(map(repr, INNER_MODELS))}, the closed-form "
                             "inner models)")
        differences = symbolic.fixed_constant_differences(self.model, SCALING_MODEL)
        if differences:
            name, value, fixed = differences[0]
            raise ValueError(f"{name} = {value!r} is not an NMPC run-time parameter (allowed: "
                             f"{fixed!r}, the library default the NLP is built with)")
        # the told rate limit has one home, actuator_force_rate_limit: an inner model that
        # carries another would be silently ignored
        told = self.model.actuator.force_rate_limit
        if told not in (0.0, self.actuator_force_rate_limit):
            raise ValueError(f"actuator_force_rate_limit = {told!r} N/s in the inner model's "
                             "actuator: the NMPC bounds its commands by RuntimeParameters."
                             f"actuator_force_rate_limit ({self.actuator_force_rate_limit!r} N/s;"
                             " allowed in the model: 0 or that value)")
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
        rate: (N,) indices of the command-change bounds u_k - u_{k-1} in g (``actuator_rate_limit``;
            empty without).
    """

    state: np.ndarray
    control: np.ndarray
    slack: np.ndarray
    initial: np.ndarray
    gap: np.ndarray
    soft: np.ndarray
    rate: np.ndarray = field(default_factory=lambda: np.zeros(0, int))

    @property
    def n_w(self) -> int:
        return int(self.state.size + self.control.size + self.slack.size)

    @property
    def n_g(self) -> int:
        return int(self.initial.size + self.gap.size + self.soft.size + self.rate.size)


def _stage_layout(n: int, n_state: int = N_STATE, rate_rows: bool = False) -> Layout:
    """Stage-ordered variables [z0 u0 | z1 s1 u1 | ... | zN sN] and constraints
    [init | gap0 soft1 | gap1 soft2 | ...], which keeps the KKT matrix banded; the command-change
    rows (``rate_rows``) after them (a structure added later: the others keep their rows)."""
    state, control, slack = np.zeros((n + 1, n_state), int), np.zeros(n, int), np.zeros(n, int)
    i = 0
    for k in range(n + 1):
        state[k] = np.arange(i, i + n_state)
        i += n_state
        if k > 0:
            slack[k - 1] = i
            i += 1
        if k < n:
            control[k] = i
            i += 1
    initial = np.arange(n_state)
    gap, soft = np.zeros((n, n_state), int), np.zeros(n, int)
    j = n_state
    for k in range(n):
        gap[k] = np.arange(j, j + n_state)
        soft[k] = j + n_state
        j += n_state + 1
    rate = np.arange(j, j + n) if rate_rows else np.zeros(0, int)
    return Layout(state, control, slack, initial, gap, soft, rate)


class Formulation:
    """The NLP  min_w f(w, p)  s.t.  lbg <= g(w, p) <= ubg,  lbx <= w <= ubx  (all scaled).

    Attributes:
        settings: the structural settings.
        layout: index maps of w and g.
        nlp: ``{"x", "p", "f", "g"}`` SX expressions for :func:`casadi.nlpsol`.
        standing_mtu_length: L_MT of the passive standing state of :data:`SCALING_MODEL`, the
            length scaling's origin [m] (fixed: it does not follow the run-time model).
        n_state: entries of z (5, or 6 with the "lag" actuator model's applied force).
        parameter_names: the layout of p (:func:`parameter_names`).
        model_slice: where the model constants sit in p (the last entries).
        step_function: (z, u, excitation, model constants) -> z after one fine interval (scaled).
    """

    def __init__(self, settings: FormulationSettings | None = None) -> None:
        self.settings = settings or FormulationSettings()
        s = self.settings
        n = s.interval_count
        self.lag = s.actuator_model == "lag"
        self.n_state = N_STATE + (1 if self.lag else 0)
        self.periodic = s.activation_prediction == "periodic"
        # the components of z that are decision variables (all, or F_T, L_MT, V_MT (, F_ac))
        self.decided = ((0, 1, 2) + ((N_STATE,) if self.lag else ()) if s.eliminate_states
                        else tuple(range(self.n_state)))
        self.parameter_names = parameter_names(s)
        names = self.parameter_names
        self.model_slice = slice(names.index(MODEL_PARAMETER_NAMES[0]), len(names))
        self._index = {name: i for i, name in enumerate(names)}
        self.layout = _stage_layout(n, len(self.decided), s.actuator_rate_limit)
        self.standing_mtu_length = float(leg.standing_state(SCALING_MODEL)[1])
        scale = [s.variable_force_scale, s.variable_length_scale, s.variable_velocity_scale, 1.0,
                 s.actuator_force_scale]
        offset = [0.0, self.standing_mtu_length, 0.0, 0.0, 0.0]
        if self.lag:
            scale.append(s.actuator_force_scale)
            offset.append(0.0)
        self._state_scale = np.array(scale)
        self._state_offset = np.array(offset)

        self.step_function = self._discrete_dynamics()
        self._interval_steps = [self.step_function] * s.horizon_steps
        if s.coarse_steps:
            coarse = self._discrete_dynamics(s.coarse_sample_time, s.coarse_integrator_steps)
            self._interval_steps += [coarse] * s.coarse_steps
        w = ca.SX.sym("w", self.layout.n_w)
        p = ca.SX.sym("p", len(names))
        par = dict(zip(names, ca.vertsplit(p), strict=True))
        p_model = p[self.model_slice]
        z = [w[self.layout.state[k]] for k in range(n + 1)]
        u = [w[self.layout.control[k]] for k in range(n)]
        slack = [w[self.layout.slack[k]] for k in range(n)]

        x0 = ca.vertcat(par["tendon_force"], par["mtu_length"], par["mtu_velocity"],
                        par["activation"], par["previous_actuator_force"])
        if self.lag:
            x0 = ca.vertcat(x0, par["applied_actuator_force"])
        g = [None] * self.layout.n_g

        def put(indices, expr) -> None:
            for i, e in zip(np.atleast_1d(indices), ca.vertsplit(expr), strict=True):
                g[int(i)] = e

        decided = list(self.decided)
        if s.eliminate_states:
            put(self.layout.initial, z[0] - self._scale_state_sym(x0)[decided])
            # the substituted components: activation (a function of p only) and previous command
            z_full = [self._assemble(z[0], par["activation"],
                                     par["previous_actuator_force"] / s.actuator_force_scale)]
        else:
            put(self.layout.initial, z[0] - self._scale_state_sym(x0))
            z_full = [z[0]]
        fs = s.variable_force_scale
        cost = 0
        lengths = s.interval_lengths
        self._residuals = []   # (weight, residual): least-squares terms with a Gauss-Newton Hessian
        for k in range(n):
            e_k = par[f"excitation_forecast_{k}"] if self.periodic else par["excitation"]
            z_next = self._interval_steps[k](z_full[k], u[k], e_k, p_model)
            if s.force_rate_offset:   # offset-free MPC: d [N/s] on dF_T/dt, scaled force per interval
                z_next = z_next + ca.vertcat(par["tendon_force_rate_offset"] * lengths[k] / fs,
                                             ca.DM.zeros(self.n_state - 1))
            if s.eliminate_states:
                put(self.layout.gap[k], z[k + 1] - z_next[decided])
                z_full.append(self._assemble(z[k + 1], z_next[3], u[k]))
            else:
                put(self.layout.gap[k], z[k + 1] - z_next)
                z_full.append(z[k + 1])
            # F_T,k+1 - s_k+1 <= threshold, all in scaled force units
            put(self.layout.soft[k], z[k + 1][0] - slack[k] - par["force_threshold"] / fs)
            if s.actuator_rate_limit:   # u_k - u_{k-1}, the first against the last sent (scaled)
                before = (par["previous_actuator_force"] / s.actuator_force_scale if k == 0
                          else u[k - 1])
                put(self.layout.rate[k], u[k] - before)
            u_n = u[k] * s.actuator_force_scale
            du_n = (u[k] - z_full[k][4]) * s.actuator_force_scale
            f_n = z[k + 1][0] * fs
            stage = (par["weight_u"] * (u_n / s.actuator_force_scale) ** 2
                     + par["weight_du"] * (du_n / s.actuator_increment_scale) ** 2
                     + par["weight_force"] * (f_n / s.tendon_force_scale) ** 2
                     + par["slack_weight_linear"] * slack[k] * fs
                     + par["slack_weight_quadratic"] * (slack[k] * fs) ** 2)
            factor = lengths[k] / s.sample_time   # a coarse interval stands for several samples
            if s.impulse_cost:
                stage = stage + par["weight_impulse"] * u[k]
            if k >= s.horizon_steps:
                stage = stage * factor
            if s.positive_work_penalty:
                power = self._interval_power(z_full[k], z_full[k + 1], u[k])
                residual = ca.fmax(power, 0.0) / s.power_scale
                weight = par["positive_work_weight"] * factor
                self._residuals.append((weight, residual))
                stage = stage + weight * residual ** 2
            cost += stage
        self.nlp = {"x": w, "p": p, "f": cost, "g": ca.vertcat(*g)}

        self._lbg = np.zeros(self.layout.n_g)
        self._ubg = np.zeros(self.layout.n_g)
        self._lbg[self.layout.soft] = -np.inf
        self._lbg[self.layout.rate] = -np.inf    # no limit until bounds() is given one
        self._ubg[self.layout.rate] = np.inf
        # time between command k-1 and command k [s]: a sample for the first, then the
        # previous interval's length
        self._command_spacing = np.array((s.sample_time, *s.interval_lengths[:-1]))
        self._rollout = self._rollout_function()
        self._packed_model: HoppingParameters | None = None
        self._packed_model_vector = np.zeros(self.model_slice.stop - self.model_slice.start)

    # ---------------------------------------------------------------------------------------------
    def _assemble(self, decided, activation, previous):
        """The full scaled z from its decided components and the substituted ones."""
        parts = [decided[0], decided[1], decided[2], activation, previous]
        if self.lag:
            parts.append(decided[3])
        return ca.vertcat(*parts)

    def _scale_state_sym(self, x):
        return (x - ca.DM(self._state_offset)) / ca.DM(self._state_scale)

    def scale_state(self, x: np.ndarray) -> np.ndarray:
        """Physical z [N, m, m/s, 1, N (, N)] -> scaled z (a huge finite measurement overflows to inf,
        which the solver then reports as a failure: no warning on the real-time path)."""
        with np.errstate(over="ignore", invalid="ignore"):
            return (np.asarray(x, float) - self._state_offset) / self._state_scale

    @property
    def state_scale(self) -> np.ndarray:
        """The scale of each component of z (physical z = scaled z * scale + offset), a copy."""
        return self._state_scale.copy()

    @property
    def state_offset(self) -> np.ndarray:
        """The offset of each component of z (see :attr:`state_scale`), a copy."""
        return self._state_offset.copy()

    def unscale_state(self, z: np.ndarray) -> np.ndarray:
        """Scaled z -> physical z [N, m, m/s, 1, N (, N)] (works on (..., n_state) arrays)."""
        return np.asarray(z, float) * self._state_scale + self._state_offset

    def _discrete_dynamics(self, interval: float | None = None,
                           integrator_steps: int | None = None) -> ca.Function:
        """(z scaled, u scaled, excitation, model constants) -> z after one interval (default the
        fine one), RK4 on the physical state; the constants are :data:`MODEL_PARAMETER_NAMES`
        (:meth:`model_vector`), plus the lag's time constant for the "lag" actuator model, whose
        applied force enters each RK4 stage from the lag's closed-form solution and advances
        exactly (:func:`fmu_src.actuator.lag_response`)."""
        s = self.settings
        interval = s.sample_time if interval is None else interval
        integrator_steps = s.integrator_steps if integrator_steps is None else integrator_steps
        z = ca.SX.sym("z", self.n_state)
        u = ca.SX.sym("u")
        e = ca.SX.sym("e")
        m = ca.SX.sym("model", self.model_slice.stop - self.model_slice.start)
        xs = ca.SX.sym("x", N_MODEL)
        us = ca.SX.sym("F_ac")
        m_leg = m[:len(MODEL_PARAMETER_NAMES)]
        model = symbolic.symbolic_parameters(m_leg, s.inner_model, SCALING_MODEL)
        if s.force_velocity_slope_parameter:   # the last model constant (after the lag's tau)
            model.contraction.force_velocity_slope = m[m.numel() - 1]
            m_leg = m   # rhs needs the slope as well
        # clamp: the inverse tendon curve is singular at F_T = 0 (trial iterates may go there)
        guarded = ca.vertcat(ca.fmax(xs[0], s.min_tendon_force), xs[1], xs[2], xs[3])
        rhs = ca.Function("rhs", [xs, us, e, m_leg], [ca.vertcat(*leg.force_state_derivative(
            guarded, us, e, model, _ACTIVATION_MODEL[s.activation_prediction]))])
        x = z[:N_MODEL] * ca.DM(self._state_scale[:N_MODEL]) + ca.DM(self._state_offset[:N_MODEL])
        force = u * s.actuator_force_scale
        h = interval / integrator_steps
        if self.lag:
            tau = m[len(MODEL_PARAMETER_NAMES)]
            half, full = actuator.lag_decay(tau, 0.5 * h), actuator.lag_decay(tau, h)
            applied = z[N_STATE] * s.actuator_force_scale
            for _ in range(integrator_steps):
                stages = (applied, actuator.lag_response(applied, force, tau, 0.5 * h, half),
                          actuator.lag_response(applied, force, tau, h, full))
                x = rk4_step(lambda state, where, stages=stages: rhs(state, stages[where], e, m_leg),
                             x, h)
                applied = stages[END]
        else:
            for _ in range(integrator_steps):
                x = rk4_step(lambda state, _where: rhs(state, force, e, m), x, h)
        z_next = ca.vertcat((x - ca.DM(self._state_offset[:N_MODEL])) / ca.DM(self._state_scale[:N_MODEL]),
                            u)
        if self.lag:
            z_next = ca.vertcat(z_next, applied / s.actuator_force_scale)
        return ca.Function("nmpc_step", [z, u, e, m], [z_next], ["z", "u", "excitation", "model"],
                           ["z_next"])

    def next_tendon_force_function(self) -> ca.Function:
        """(z scaled, u scaled, excitation, model constants) -> the tendon force after one fine
        interval [N]: :attr:`step_function`'s first component unscaled, the prediction of the
        dF_T/dt offset estimator (:mod:`controller.estimation.offset`), which both controller
        FMUs generate to C from here."""
        step = self.step_function
        z, u, e = ca.SX.sym("z", self.n_state), ca.SX.sym("u"), ca.SX.sym("e")
        m = ca.SX.sym("model", step.size1_in(3))
        return ca.Function("next_tendon_force", [z, u, e, m],
                           [step(z, u, e, m)[0] * self.settings.variable_force_scale])

    @property
    def rollout_function(self) -> ca.Function:
        """The cold start's model rollout (:meth:`initial_guess`): (z0 scaled, u scaled (N),
        excitation, model constants) -> scaled states z_1..z_N, a (n_state, N) matrix; the
        native controller FMU generates its C from it."""
        return self._rollout

    def _rollout_function(self) -> ca.Function:
        """(z0 scaled, u scaled (N), excitation, model constants) -> scaled states z_1..z_N as a
        (n_state, N) matrix (N: all intervals, fine and coarse; the excitation: one value per
        interval for the "periodic" prediction)."""
        n = self.settings.interval_count
        z0 = ca.SX.sym("z0", self.n_state)
        u = ca.SX.sym("u", n)
        e = ca.SX.sym("e", n if self.periodic else 1)
        m = ca.SX.sym("model", self.model_slice.stop - self.model_slice.start)
        zs, zk = [], z0
        for k in range(n):
            zk = self._interval_steps[k](zk, u[k], e[k] if self.periodic else e, m)
            zs.append(zk)
        return ca.Function("nmpc_rollout", [z0, u, e, m], [ca.horzcat(*zs)])

    # ---------------------------------------------------------------------------------------------
    def parameter_vector(self, measurement: np.ndarray, previous_actuator_force: float,
                         runtime: RuntimeParameters, out: np.ndarray | None = None,
                         applied_actuator_force: float = 0.0,
                         excitation_forecast: np.ndarray | None = None,
                         force_rate_offset: float = 0.0) -> np.ndarray:
        """Pack p from a measurement [F_T, L_MT, V_MT, a, e] (see :data:`MEASUREMENT_NAMES`), the
        previous command, the applied force (the "lag" model's sixth state) [N], the excitation
        of each interval ("periodic" prediction; default: the measured one held), the dF_T/dt
        offset [N/s] (``force_rate_offset`` structures) and the run-time parameters (the model
        constants included)."""
        p = np.empty(len(self.parameter_names)) if out is None else out
        if self.periodic:
            start = self._index["excitation_forecast_0"]
            n = self.settings.interval_count
            p[start:start + n] = measurement[4] if excitation_forecast is None else excitation_forecast
        if self.lag:
            p[self._index["applied_actuator_force"]] = applied_actuator_force
        if self.settings.positive_work_penalty:
            p[self._index["positive_work_weight"]] = runtime.positive_work_weight
        if self.settings.impulse_cost:
            p[self._index["weight_impulse"]] = runtime.weight_impulse
        if self.settings.force_rate_offset:
            p[self._index["tendon_force_rate_offset"]] = force_rate_offset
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
        p[self.model_slice] = self._packed_model_vector
        return p

    def check_model(self, model: HoppingParameters) -> None:
        """ValueError if the inner model's actuator needs another actuator model (a lag needs
        "lag": the "ideal" NLP would silently ignore it)."""
        if model.actuator.has_lag and not self.lag:
            raise ValueError(f"actuator_time_constant = {model.actuator.time_constant!r} s needs "
                             "the NMPC's actuator_model 'lag' (allowed with 'ideal': 0)")

    def model_vector(self, model: HoppingParameters) -> np.ndarray:
        """The model constants of p (:data:`MODEL_PARAMETER_NAMES`, the lag's time constant
        [s] for the "lag" actuator model, the force-velocity slope [1] with
        ``force_velocity_slope_parameter``) of a library parameter set, the last input of
        :attr:`step_function`."""
        values = symbolic.parameter_vector(model)
        if self.lag:
            values.append(model.actuator.time_constant)
        if self.settings.force_velocity_slope_parameter:
            values.append(model.contraction.force_velocity_slope)
        return np.array(values)

    def state_vector(self, p: np.ndarray) -> np.ndarray:
        """The physical initial state z_0 of a parameter vector (the measured state, previous
        command and, for "lag", the applied force)."""
        z = p[0:N_STATE]
        if self.lag:
            z = np.append(z, p[self._index["applied_actuator_force"]])
        return z

    def parameter_index(self, name: str) -> int:
        """Position of ``name`` in p (:attr:`parameter_names`)."""
        return self._index[name]

    @property
    def command_spacing(self) -> np.ndarray:
        """(N,) time between command k-1 and command k [s] (a sample for the first, then the
        previous interval's length): the command-change row k's bound is +-R times it, scaled
        (:meth:`bounds`). A copy."""
        return self._command_spacing.copy()

    def bounds(self, actuator_force_max: float, actuator_force_rate_limit: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbx, ubx, lbg, ubg): 0 <= u <= u_max, s >= 0, states free, g as built; with
        ``actuator_rate_limit`` each command change within +-R T (R =
        ``actuator_force_rate_limit`` [N/s], 0: unbounded). ValueError for R > 0 without that
        structure (the NLP would ignore it)."""
        lbx = np.full(self.layout.n_w, -np.inf)
        ubx = np.full(self.layout.n_w, np.inf)
        lbx[self.layout.control] = 0.0
        ubx[self.layout.control] = actuator_force_max / self.settings.actuator_force_scale
        lbx[self.layout.slack] = 0.0
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        if actuator_force_rate_limit > 0.0:
            if not self.settings.actuator_rate_limit:
                raise ValueError(f"actuator_force_rate_limit = {actuator_force_rate_limit!r} N/s "
                                 "needs the NMPC's actuator_rate_limit structure (allowed "
                                 "without it: 0, no limit)")
            change = (actuator_force_rate_limit * self._command_spacing
                      / self.settings.actuator_force_scale)
            lbg[self.layout.rate] = -change
            ubg[self.layout.rate] = change
        return lbx, ubx, lbg, ubg

    def initial_guess(self, p: np.ndarray, controls: np.ndarray | None = None) -> np.ndarray:
        """A primal w: the model rolled out from the measured state with the given actuator
        forces (default: the previous force held) [N], slacks at their least feasible value."""
        s = self.settings
        n = s.interval_count
        lay = self.layout
        z0 = self.scale_state(self.state_vector(p))
        u = np.full(n, p[4]) if controls is None else np.asarray(controls, float)
        u = u / s.actuator_force_scale
        w = np.zeros(lay.n_w)
        zs = np.array(self._rollout(z0, u, self._rollout_excitation(p), p[self.model_slice])).T
        if not np.all(np.isfinite(zs)):
            zs = np.tile(z0, (n, 1))
        w[lay.state[0]] = z0[list(self.decided)]
        w[lay.state[1:]] = zs[:, list(self.decided)]
        w[lay.control] = u
        w[lay.slack] = np.maximum(zs[:, 0] - p[6] / s.variable_force_scale, 0.0)
        return w

    def _rollout_excitation(self, p: np.ndarray):
        if self.periodic:
            start = self._index["excitation_forecast_0"]
            return p[start:start + self.settings.interval_count]
        return p[5]

    def shift_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Index maps (for w, for g) that shift an iterate by one interval: stage k takes stage
        k+1's values, the last stage keeps its own (warm start of the next solve). Coarse
        intervals keep theirs (one sample moves them by a fraction of their length)."""
        lay = self.layout
        n = self.settings.horizon_steps
        last = self.settings.interval_count
        iw = np.arange(lay.n_w)
        ig = np.arange(lay.n_g)
        for k in range(n + 1):
            iw[lay.state[k]] = lay.state[min(k + 1, last)]
        for k in range(n):
            iw[lay.control[k]] = lay.control[min(k + 1, last - 1)]
            iw[lay.slack[k]] = lay.slack[min(k + 1, last - 1)]
            ig[lay.gap[k]] = lay.gap[min(k + 1, last - 1)]
            ig[lay.soft[k]] = lay.soft[min(k + 1, last - 1)]
            if lay.rate.size:
                ig[lay.rate[k]] = lay.rate[min(k + 1, last - 1)]
        # the initial-state multiplier is the node-0 costate, i.e. the old gap-0 multiplier
        ig[lay.initial] = lay.gap[0]
        return iw, ig

    def _interval_power(self, z0, z1, u):
        """Mean power the actuator puts into the body over an interval [W]: -F_ac V_MT with the
        interval means (trapezoid) of the applied force and the MTU velocity."""
        s = self.settings
        if self.lag:
            force = 0.5 * (z0[N_STATE] + z1[N_STATE]) * s.actuator_force_scale
        else:
            force = u * s.actuator_force_scale
        velocity = 0.5 * (z0[2] + z1[2]) * s.variable_velocity_scale
        return -force * velocity

    def gauss_newton_hessian(self, triangle: bool) -> ca.Function:
        """hess_lag (w, p, sigma, lam_g) -> sigma * d2f/dw2: the cost is quadratic in w, so this
        is exact for f; the constraints' curvature is dropped (Gauss-Newton). The positive-power
        terms w r^2 enter as 2 w J_r^T J_r (Gauss-Newton, positive semi-definite). ``triangle``
        gives the upper triangle (IPOPT) instead of the full matrix (sqpmethod)."""
        w, p = self.nlp["x"], self.nlp["p"]
        sigma = ca.SX.sym("sigma")
        lam_g = ca.SX.sym("lam_g", self.layout.n_g)
        if self._residuals:
            quadratic = self.nlp["f"] - sum(weight * r ** 2 for weight, r in self._residuals)
            hess = ca.hessian(quadratic, w)[0]
            for weight, r in self._residuals:
                jac = ca.jacobian(r, w)
                hess = hess + 2 * weight * ca.mtimes(jac.T, jac)
            hess = sigma * hess
        else:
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
    def controls(self, w: np.ndarray) -> np.ndarray:
        """Planned actuator forces u_0..u_{N-1} [N] from a primal w."""
        return w[self.layout.control] * self.settings.actuator_force_scale


#: The fastest MTU lengthening or shortening a measurement may plausibly show [m/s] (hopping
#: reaches about 0.35 m/s, fast running about 1 m/s).
MAX_PLAUSIBLE_MTU_SPEED = 5.0
#: Plausible tendon forces, in units of the inner model's F0 [1] (a little below 0 for sensor
#: noise at zero tension, up to a few F0).
PLAUSIBLE_NORM_TENDON_FORCE = (-0.05, 3.0)
#: Plausible MTU lengths, as factors of the inner model's l_Ts + l_opt [1].
PLAUSIBLE_MTU_LENGTH_FACTORS = (0.5, 2.0)


def plausible_ranges(model: HoppingParameters) -> dict[str, Range]:
    """What a measured input of a plant like the inner model can be, by input name.

    Outside these a measurement is most likely not connected (an unconnected input holds 0: no
    MTU is 0 m long) or not in the units the controller expects (millimetres, kilonewtons). The
    ranges are wide, so that a plant that differs from the inner model (other muscle parameters,
    another contraction model) is not flagged: the tendon force within
    :data:`PLAUSIBLE_NORM_TENDON_FORCE` times F0, the MTU length within
    :data:`PLAUSIBLE_MTU_LENGTH_FACTORS` times l_Ts + l_opt (about the standing length), the MTU
    speed at most :data:`MAX_PLAUSIBLE_MTU_SPEED`, activation and excitation in [0, 1].
    """
    muscle = model.muscle
    f0 = muscle.max_isometric_force
    length = muscle.tendon_slack_length + muscle.optimal_fiber_length
    low_force, high_force = PLAUSIBLE_NORM_TENDON_FORCE
    short, long = PLAUSIBLE_MTU_LENGTH_FACTORS
    return {
        "tendon_force": Range(low_force * f0, high_force * f0, low_inclusive=True, unit="N"),
        "mtu_length": Range(short * length, long * length, low_inclusive=True, unit="m"),
        "mtu_velocity": Range(-MAX_PLAUSIBLE_MTU_SPEED, MAX_PLAUSIBLE_MTU_SPEED,
                              low_inclusive=True, unit="m/s"),
        "activation": Range(0.0, 1.0, low_inclusive=True),
        "excitation": Range(0.0, 1.0, low_inclusive=True),
    }


def implausible_inputs(measurement, ranges: dict[str, Range]) -> list[str]:
    """``"name = value (plausible: range)"`` for each finite input of ``measurement`` (in
    :data:`MEASUREMENT_NAMES` order) outside its :func:`plausible_ranges` range."""
    found = []
    for name, value in zip(MEASUREMENT_NAMES, measurement, strict=True):
        plausible = ranges[name]
        if plausible.low < value < plausible.high and not plausible.integer:
            continue   # inside whatever its ends: the every-sample case, cheaply
        if math.isfinite(value) and not plausible.contains(value):
            unit = f" {plausible.unit}" if plausible.unit else ""
            found.append(f"{name} = {float(value):.6g}{unit} (plausible: {plausible.describe()})")
    return found


__all__ = ["ACTIVATION_PREDICTIONS", "ACTUATOR_MODELS", "INNER_MODELS", "MAX_PLAUSIBLE_MTU_SPEED",
           "MEASUREMENT_NAMES", "MODEL_PARAMETER_NAMES", "MODEL_SLICE", "PARAMETER_NAMES",
           "PLAUSIBLE_MTU_LENGTH_FACTORS", "PLAUSIBLE_NORM_TENDON_FORCE", "SCALING_MODEL",
           "Formulation", "FormulationSettings", "Layout", "RuntimeParameters",
           "implausible_inputs", "parameter_names", "plausible_ranges"]
