"""Least-squares fit of the regression contraction model (paper eq. 4) with cost eq. 5.

Eq. 4 gives the fibre velocity as p1 + p2 a f_L + p3 exp(p4 F_CE + p5) + p6 exp(p7 F_CE + p8)
(times v_max l_opt). The fit integrates the model over a task with prescribed L_MT(t) and a(t)
(fixed-step RK4 inside one CasADi graph, so the Jacobian of every simulated force with respect to
p comes from algorithmic differentiation) and minimises

    J(p) = sum_i (F_T(t_i; p) - F_T,desired(t_i))^2                        (eq. 5)

with scipy ``least_squares`` (trust-region reflective). Two details keep it robust:

- only the products p3 exp(p5) and p6 exp(p8) are identifiable, so p5 = p8 = 0 are held fixed by
  default (``free`` selects what is fitted);
- the start is a velocity-level fit: eq. 4 fitted directly to the reference model's normalised
  fibre velocities along the reference trajectory, which is cheap and lands near the basin of the
  trajectory fit. Trial points whose simulation diverges get a large finite residual, so the
  trust region shrinks instead of failing.

:func:`default_regression_coefficients` is what the plant's ``regression`` option uses: the fit on
the synthetic dynamometer task (:func:`dynamometer_task`, the paper's 0.15 rad at 0.6 Hz
plantar/dorsiflexion) of the gait2392 soleus against the De Groote 2016 reference, which shares
the regression model's curves and tendon, so the fit captures the contraction dynamics only. It is
recomputed (deterministically) on first use and cached in memory; no fitted numbers are stored.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_src import contraction, geometry, muscles, prescribed, reference
from fmu_src.checks import require_choice, require_positive
from fmu_src.contraction import ContractionParameters
from fmu_src.muscles import MuscleParameters

#: Which of p1..p8 are fitted by default (p5, p8 are redundant with p3, p6).
DEFAULT_FREE = (True, True, True, True, False, True, True, False)
#: Velocity-level start of the velocity fit.
_VELOCITY_FIT_START = (0.0, -1.0, 0.2, 2.0, 0.0, -0.2, -2.0, 0.0)
#: Evaluation budget of the velocity-level start.
_VELOCITY_FIT_EVALUATIONS = 200
#: Residual [F0] given to a trial point whose simulation is not finite.
_DIVERGED_RESIDUAL = 10.0


@dataclass(frozen=True)
class Task:
    """Prescribed kinematics and activation: time [s], L_MT [m], a [1] samples."""

    name: str
    muscle: MuscleParameters
    time: np.ndarray
    mtu_length: np.ndarray
    activation: np.ndarray


@dataclass(frozen=True)
class RegressionFit:
    """Result of :func:`fit_regression_coefficients`.

    Attributes:
        coefficients: fitted p1..p8.
        start: the velocity-level fit the trajectory fit started from.
        cost: eq. 5, sum of squared tendon-force errors [N^2].
        nrmse: RMS force error divided by the reference's peak force [1].
        start_nrmse: the same for ``start``.
        evaluations: residual evaluations of the trajectory fit.
        message: the optimiser's status message.
    """

    coefficients: tuple[float, ...]
    start: tuple[float, ...]
    cost: float
    nrmse: float
    start_nrmse: float
    evaluations: int
    message: str


def dynamometer_task(muscle: MuscleParameters | None = None, duration: float = 5.0,
                     sample_step: float = 5e-3, amplitude: float = 0.15, frequency: float = 0.6,
                     moment_arm: float = 0.05) -> Task:
    """Synthetic isokinetic-dynamometer task (paper: 0.15 rad at 0.6 Hz on a dynamometer),
    sampled at 200 Hz by default (the fit runs 4 RK4 substeps per sample).

    L_MT(t) = L0 - r theta(t), theta = amplitude sin(2 pi f t) [rad], moment arm r [m] (about the
    Achilles tendon's), L0 = 1.02 l_Ts + l_opt cos(alpha_0) (tendon lightly loaded with the fibre at
    optimum). The activation a(t) = 0.02 + 0.48 sin^2(pi 0.3 t) rises and falls at half the
    rotation rate, so the task covers shortening and lengthening at low and high activation.
    """
    muscle = muscle or muscles.muscle("SOL")
    require_positive("duration", duration, "s")
    require_positive("sample_step", sample_step, "s")
    time = np.arange(int(round(duration / sample_step)) + 1) * sample_step
    base = 1.02 * muscle.tendon_slack_length + muscle.optimal_fiber_length * np.cos(
        muscle.pennation_angle)
    mtu_length = base - moment_arm * amplitude * np.sin(2.0 * np.pi * frequency * time)
    activation = 0.02 + 0.48 * np.sin(np.pi * 0.3 * time) ** 2
    return Task("dynamometer", muscle, time, mtu_length, activation)


def regression_fiber_velocity(activation, fiber_length, mtu_length, muscle: MuscleParameters,
                              params: ContractionParameters, coefficients):
    """dl_M/dt [m/s] of eq. 4 with coefficients that may be CasADi symbols (for fitting)."""
    l_t = geometry.tendon_length(mtu_length, fiber_length, muscle)
    force = geometry.tendon_force(l_t, muscle, params.tendon_strain_at_one_norm_force,
                                  params.tendon_sharpness)
    cos_a = geometry.cos_pennation(fiber_length, muscle)
    v = contraction.regression_norm_fiber_velocity(
        activation, fiber_length / muscle.optimal_fiber_length,
        force / (muscle.max_isometric_force * cos_a), coefficients)
    return v * muscle.max_contraction_velocity * muscle.optimal_fiber_length


def _simulation(task: Task, params: ContractionParameters, substeps: int, fiber_length0: float):
    """CasADi Function p[8] -> tendon force [N] at every sample (regression model, RK4)."""
    muscle = task.muscle
    x, l_mt, v_mt, a = (ca.SX.sym(n) for n in ("x", "l_mt", "v_mt", "a"))
    p_sym = ca.SX.sym("p", 8)
    rhs = ca.Function("regression_rhs", [x, l_mt, v_mt, a, p_sym],
                      [regression_fiber_velocity(a, x, l_mt, muscle, params, p_sym)])
    step = prescribed.rk4_interval_function(rhs, substeps)
    inputs = prescribed.prescribed_inputs(task.time, task.mtu_length, task.activation)
    p = ca.MX.sym("p", 8)
    states = prescribed.rk4_trajectory(step, fiber_length0,
                                       *prescribed.stage_inputs(inputs, task.time, substeps), p)
    force = prescribed.tendon_force_function("regression", muscle, params).map(task.time.size)
    return ca.Function("regression_simulation", [p], [force(states, task.mtu_length[None, :]).T])


def _velocity_level_start(task: Task, reference_model: str, params: ContractionParameters,
                          free: np.ndarray) -> np.ndarray:
    """Eq. 4 fitted to the reference model's own normalised velocities along its trajectory."""
    from scipy.optimize import least_squares

    muscle = task.muscle
    ref = prescribed.simulate_prescribed(reference_model, muscle, task.time, task.mtu_length,
                                         task.activation, params, substeps=4)
    l_m, l_mt, a = (ca.SX.sym(n) for n in ("l_m", "l_mt", "a"))
    p = ca.SX.sym("p", 8)
    model = ca.Function("v", [a, l_m, l_mt, p],
                        [regression_fiber_velocity(a, l_m, l_mt, muscle, params, p)])
    scale = muscle.max_contraction_velocity * muscle.optimal_fiber_length
    q = ca.MX.sym("p", 8)
    error = model.map(task.time.size)(task.activation[None, :], ref.fiber_length[None, :],
                                      task.mtu_length[None, :], q).T / scale - ref.fiber_velocity / scale
    error_fn = ca.Function("velocity_error", [q], [error, ca.jacobian(error, q)])
    p0 = np.array(_VELOCITY_FIT_START)

    memo: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(x: np.ndarray):
        key = x.tobytes()
        if key not in memo:  # least_squares asks for residual and Jacobian at the same point
            memo.clear()
            full = p0.copy()
            full[free] = x
            r, jac = (np.asarray(v) for v in error_fn(full))
            memo[key] = (np.where(np.isfinite(r.ravel()), r.ravel(), _DIVERGED_RESIDUAL),
                         np.where(np.isfinite(jac), jac, 0.0)[:, free])
        return memo[key]

    # only a start for the trajectory fit: a few dozen iterations are enough
    fit = least_squares(lambda x: evaluate(x)[0], p0[free], jac=lambda x: evaluate(x)[1],
                        method="trf", x_scale="jac", max_nfev=_VELOCITY_FIT_EVALUATIONS,
                        ftol=1e-8)
    full = p0.copy()
    full[free] = fit.x
    return full


def fit_regression_coefficients(task: Task, reference_force: np.ndarray,
                                params: ContractionParameters | None = None,
                                start: tuple[float, ...] | None = None,
                                reference_model: str = "degroote", substeps: int = 4,
                                free: tuple[bool, ...] = DEFAULT_FREE,
                                max_evaluations: int = 200) -> RegressionFit:
    """Fit p1..p8 minimising eq. 5 on ``task`` against ``reference_force`` [N] (one per sample).

    Args:
        task: prescribed L_MT and activation (and the muscle).
        reference_force: the desired tendon force F_T,desired [N] at ``task.time``.
        params: tendon and curve constants of the regression model.
        start: initial p1..p8; by default the velocity-level fit to ``reference_model``.
        reference_model: the model whose fibre velocities give the default start.
        substeps: RK4 steps per sample interval inside the fit.
        free: which coefficients are fitted (the others keep their start value).
        max_evaluations: limit on the trajectory fit's residual evaluations.
    """
    from scipy.optimize import least_squares

    params = params or ContractionParameters()
    require_choice("reference_model", reference_model, reference.REFERENCE_MODELS)
    reference_force = np.asarray(reference_force, dtype=float)
    if reference_force.shape != task.time.shape or not np.all(np.isfinite(reference_force)):
        raise ValueError(f"reference_force: {reference_force.shape} values for "
                         f"{task.time.shape} samples (allowed: finite, one per sample)")
    free_mask = np.asarray(free, dtype=bool)
    if free_mask.shape != (8,) or not free_mask.any():
        raise ValueError(f"free = {free!r} (allowed: 8 booleans, at least one True)")
    muscle = task.muscle
    p_start = (np.asarray(start, dtype=float) if start is not None else
               _velocity_level_start(task, reference_model, params, free_mask))
    l_m0 = reference.isometric_fiber_length("degroote", float(task.activation[0]),
                                            float(task.mtu_length[0]), muscle, params)
    sim = _simulation(task, params, substeps, l_m0)
    p = ca.MX.sym("p", 8)
    residual_expr = (sim(p) - reference_force) / muscle.max_isometric_force
    residual_fn = ca.Function("residual", [p], [residual_expr])
    jacobian_fn = ca.Function("jacobian", [p], [ca.jacobian(residual_expr, p)])

    def full(q: np.ndarray) -> np.ndarray:
        out = p_start.copy()
        out[free_mask] = q
        return out

    def residual(q: np.ndarray) -> np.ndarray:
        r = np.asarray(residual_fn(full(q))).ravel()
        return np.where(np.isfinite(r), r, _DIVERGED_RESIDUAL)

    def jacobian(q: np.ndarray) -> np.ndarray:
        jac = np.asarray(jacobian_fn(full(q)))[:, free_mask]
        return np.where(np.isfinite(jac), jac, 0.0)

    fit = least_squares(residual, p_start[free_mask], jac=jacobian, method="trf", x_scale="jac",
                        max_nfev=max_evaluations, xtol=1e-12, ftol=1e-12, gtol=1e-10)
    best = full(fit.x)
    peak = float(np.max(np.abs(reference_force)))
    f0 = muscle.max_isometric_force

    def nrmse(q: np.ndarray) -> float:
        r = np.asarray(residual_fn(q)).ravel() * f0
        return float(np.sqrt(np.mean(r ** 2)) / peak) if np.all(np.isfinite(r)) else float("inf")

    cost = float(np.sum((np.asarray(residual_fn(best)).ravel() * f0) ** 2))
    return RegressionFit(tuple(float(v) for v in best), tuple(float(v) for v in p_start), cost,
                         nrmse(best), nrmse(p_start), int(fit.nfev), str(fit.message))


def reference_tendon_force(task: Task, reference_model: str = "degroote",
                           params: ContractionParameters | None = None) -> np.ndarray:
    """The reference model's tendon force [N] on a task (RK4, 8 substeps per sample)."""
    return prescribed.simulate_prescribed(reference_model, task.muscle, task.time, task.mtu_length,
                                          task.activation, params, substeps=8).tendon_force


@functools.lru_cache(maxsize=1)
def default_regression_fit() -> RegressionFit:
    """The fit behind :func:`default_regression_coefficients` (deterministic, cached)."""
    task = dynamometer_task()
    return fit_regression_coefficients(task, reference_tendon_force(task, "degroote"))


def default_regression_coefficients() -> tuple[float, ...]:
    """p1..p8 for the plant's ``regression`` option (see the module docstring)."""
    return default_regression_fit().coefficients
