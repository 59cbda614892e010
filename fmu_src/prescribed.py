"""Contraction models driven by prescribed MTU length and activation (dynamometer, gait tasks).

The tendon force of any model for given L_MT(t) [m] and a(t) [1]:

    simulate_prescribed(model, muscle, time, mtu_length, activation, params=None, *,
                        method="rk4", substeps=4, form="fiber", mtu_velocity=None,
                        rtol=1e-10, atol=1e-12, initial_fiber_length=None) -> PrescribedResult

- ``model``: any of :data:`PRESCRIBED_MODELS` (closed-form ``linearised``, ``regression``,
  ``undamped``; reference ``ceinms``, ``degroote``).
- ``time`` [s], increasing samples; ``mtu_length`` [m] and ``activation`` [1] either arrays of the
  same length (L_MT is interpolated by a not-a-knot cubic spline, whose derivative gives dL_MT/dt;
  a by linear interpolation, clipped to [0, 1]) or vectorised callables of time.
- ``method``: ``"rk4"`` (fixed step: ``substeps`` classical RK4 steps per sample interval, the whole
  trajectory evaluated by CasADi ``mapaccum`` in a few calls) or ``"ivp"`` (scipy ``solve_ivp``,
  DOP853, ``rtol``/``atol``).
- ``form``: ``"fiber"`` (state l_M, every model) or ``"force"`` (state F_T, paper eq. 2: the
  closed-form models and De Groote's own tendon-force form; needs dL_MT/dt, from ``mtu_velocity``
  or the spline).
- The initial state is the model's static equilibrium at (a(t0), L_MT(t0))
  (:func:`fmu_src.reference.isometric_fiber_length`) unless ``initial_fiber_length`` [m] is given.

The result holds the tendon force [N], fibre length [m] and fibre velocity [m/s] at ``time``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_src import contraction, geometry, reference
from fmu_src.checks import require_choice
from fmu_src.contraction import ContractionParameters
from fmu_src.integration import rk4_step
from fmu_src.muscles import MuscleParameters

PRESCRIBED_MODELS = contraction.CLOSED_FORM_MODELS + reference.REFERENCE_MODELS
FORCE_FORM_MODELS = contraction.CLOSED_FORM_MODELS + ("degroote",)
#: Sample intervals per mapaccum call: bounds the graph size for long recordings.
_CHUNK = 2000

Signal = np.ndarray | Callable[[np.ndarray], np.ndarray]


@dataclass
class PrescribedResult:
    """Model response at the sample times."""

    time: np.ndarray            # [s]
    tendon_force: np.ndarray    # [N]
    fiber_length: np.ndarray    # [m]
    fiber_velocity: np.ndarray  # [m/s]
    mtu_length: np.ndarray      # [m]
    activation: np.ndarray      # [1]


@dataclass(frozen=True)
class PrescribedInputs:
    """L_MT(t) [m], dL_MT/dt(t) [m/s], a(t) [1] as vectorised callables."""

    mtu_length: Callable[[np.ndarray], np.ndarray]
    mtu_velocity: Callable[[np.ndarray], np.ndarray]
    activation: Callable[[np.ndarray], np.ndarray]


def prescribed_inputs(time: np.ndarray, mtu_length: Signal, activation: Signal,
                      mtu_velocity: Signal | None = None) -> PrescribedInputs:
    """Interpolants of sampled (or callable) inputs, see the module docstring."""
    from scipy.interpolate import CubicSpline

    time = np.asarray(time, dtype=float)

    def samples(name: str, values) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if values.shape != time.shape or not np.all(np.isfinite(values)):
            raise ValueError(f"{name}: {values.shape} samples for {time.shape} times "
                             "(allowed: finite values, one per time)")
        return values

    if callable(mtu_length):
        length = mtu_length
        velocity = mtu_velocity if callable(mtu_velocity) else (
            lambda t: (mtu_length(t + 1e-6) - mtu_length(t - 1e-6)) / 2e-6)
    else:
        spline = CubicSpline(time, samples("mtu_length", mtu_length))
        length = spline
        if mtu_velocity is None:
            velocity = spline.derivative()
        elif callable(mtu_velocity):
            velocity = mtu_velocity
        else:
            v = samples("mtu_velocity", mtu_velocity)
            velocity = lambda t: np.interp(t, time, v)  # noqa: E731
    if callable(activation):
        act = lambda t: np.clip(activation(t), 0.0, 1.0)  # noqa: E731
    else:
        a = np.clip(samples("activation", activation), 0.0, 1.0)
        act = lambda t: np.interp(t, time, a)  # noqa: E731
    return PrescribedInputs(length, velocity, act)


# --------------------------------------------------------------------------------------------
# Model right-hand sides: (x, L_MT, V_MT, a, p) -> dx/dt, p = extra parameters (may be empty)
# --------------------------------------------------------------------------------------------

def model_tendon_force(model: str, fiber_length, mtu_length, muscle: MuscleParameters,
                       params: ContractionParameters):
    """Tendon force [N] of a model's fibre-length state (the model's own tendon curve)."""
    if model in reference.REFERENCE_MODELS:
        return reference.tendon_force(model, fiber_length, mtu_length, muscle, params)
    l_t = geometry.tendon_length(mtu_length, fiber_length, muscle)
    return geometry.tendon_force(l_t, muscle, params.tendon_strain_at_one_norm_force,
                                 params.tendon_sharpness)


def model_fiber_velocity(model: str, activation, fiber_length, mtu_length,
                         muscle: MuscleParameters, params: ContractionParameters):
    """dl_M/dt [m/s] of any model in the fibre-length form."""
    require_choice("contraction_model", model, PRESCRIBED_MODELS)
    if model in reference.REFERENCE_MODELS:
        return reference.fiber_velocity(model, activation, fiber_length, mtu_length, muscle, params)
    return contraction.fiber_velocity(model, activation, fiber_length, mtu_length, muscle, params)


def model_tendon_force_rate(model: str, activation, tendon_force, mtu_length, mtu_velocity,
                            muscle: MuscleParameters, params: ContractionParameters):
    """dF_T/dt [N/s] of the force-state form (eq. 2) of a closed-form model or De Groote."""
    require_choice("contraction_model (force form)", model, FORCE_FORM_MODELS)
    if model == "degroote":
        return reference.degroote_tendon_force_rate(activation, tendon_force, mtu_length,
                                                    mtu_velocity, muscle, params)
    return contraction.tendon_force_rate(model, activation, tendon_force, mtu_length, mtu_velocity,
                                         muscle, params)


def rhs_function(model: str, muscle: MuscleParameters, params: ContractionParameters,
                 form: str = "fiber") -> ca.Function:
    """SX Function (x, mtu_length, mtu_velocity, activation, p[0]) -> dx/dt."""
    require_choice("form", form, ("fiber", "force"))
    x, l_mt, v_mt, a = (ca.SX.sym(n) for n in ("x", "mtu_length", "mtu_velocity", "activation"))
    if form == "fiber":
        xdot = model_fiber_velocity(model, a, x, l_mt, muscle, params)
    else:
        xdot = model_tendon_force_rate(model, a, x, l_mt, v_mt, muscle, params)
    return ca.Function(f"{model}_{form}_rhs", [x, l_mt, v_mt, a, ca.SX.sym("p", 0)], [xdot])


def rk4_interval_function(rhs: ca.Function, substeps: int) -> ca.Function:
    """One sample interval of ``substeps`` RK4 steps.

    (x, h, L[2m+1], V[2m+1], a[2m+1], p) -> x_next, where the inputs are given at the stage times
    t0 + j h / (2m), j = 0..2m (the RK4 stages need the start, midpoint and end of each substep).
    """
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps = {substeps!r} (allowed: integer >= 1)")
    m = int(substeps)
    x = ca.SX.sym("x")
    h = ca.SX.sym("h")
    ls, vs, as_ = (ca.SX.sym(n, 2 * m + 1) for n in ("L", "V", "a"))
    p = ca.SX.sym("p", rhs.size1_in(4))
    dt = h / m
    xk = x
    for i in range(m):
        j = 2 * i

        def f(state, k, j=j):   # the prescribed inputs at the stage's sample j + k
            return rhs(state, ls[j + k], vs[j + k], as_[j + k], p)

        xk = rk4_step(f, xk, dt)
    return ca.Function("rk4_interval", [x, h, ls, vs, as_, p], [xk])


def stage_inputs(inputs: PrescribedInputs, time: np.ndarray, substeps: int):
    """Interval lengths (1 x n) and L, V, a at the RK4 stage times ((2m+1) x n)."""
    h = np.diff(time)
    frac = np.arange(2 * substeps + 1) / (2 * substeps)
    t = time[:-1][None, :] + frac[:, None] * h[None, :]
    return (h[None, :], inputs.mtu_length(t), inputs.mtu_velocity(t), inputs.activation(t))


def rk4_trajectory(step: ca.Function, x0, h, ls, vs, as_, p=None):
    """States at every sample (1 x (n+1)); numeric (DM) or symbolic (MX) in x0 and p."""
    p = ca.DM.zeros(step.size1_in(5), 1) if p is None else p
    n = h.shape[1]
    columns = [x0]
    x = x0
    for start in range(0, n, _CHUNK):
        stop = min(start + _CHUNK, n)
        acc = step.mapaccum("rk4_chunk", stop - start)
        xs = acc(x, h[:, start:stop], ls[:, start:stop], vs[:, start:stop], as_[:, start:stop], p)
        columns.append(xs)
        x = xs[:, -1]
    return ca.horzcat(*columns)


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------

def simulate_prescribed(model: str, muscle: MuscleParameters, time, mtu_length: Signal,
                        activation: Signal, params: ContractionParameters | None = None, *,
                        method: str = "rk4", substeps: int = 4, form: str = "fiber",
                        mtu_velocity: Signal | None = None, rtol: float = 1e-10,
                        atol: float = 1e-12,
                        initial_fiber_length: float | None = None) -> PrescribedResult:
    """Tendon force [N] of ``model`` for prescribed L_MT(t) and a(t); see the module docstring."""
    require_choice("contraction_model", model, PRESCRIBED_MODELS)
    require_choice("method", method, ("rk4", "ivp"))
    require_choice("form", form, ("fiber", "force"))
    if form == "force":
        require_choice("contraction_model (force form)", model, FORCE_FORM_MODELS)
    params = params or ContractionParameters()
    time = np.asarray(time, dtype=float)
    if time.ndim != 1 or time.size < 2 or not np.all(np.diff(time) > 0):
        raise ValueError("time must be 1-D, strictly increasing, with >= 2 samples")
    inputs = prescribed_inputs(time, mtu_length, activation, mtu_velocity)
    l_mt = np.asarray(inputs.mtu_length(time), dtype=float)
    a = np.asarray(inputs.activation(time), dtype=float)
    l_m0 = (float(initial_fiber_length) if initial_fiber_length is not None else
            reference.isometric_fiber_length(model, float(a[0]), float(l_mt[0]), muscle, params))
    force_fn = tendon_force_function(model, muscle, params)
    x0 = l_m0 if form == "fiber" else float(force_fn(l_m0, l_mt[0]))
    rhs = rhs_function(model, muscle, params, form)
    if method == "rk4":
        step = rk4_interval_function(rhs, substeps)
        states = np.asarray(rk4_trajectory(step, x0, *stage_inputs(inputs, time, substeps))).ravel()
        _check_fixed_step(model, form, muscle, states, substeps)
    else:
        from scipy.integrate import solve_ivp

        def f(t: float, x: np.ndarray) -> np.ndarray:
            tt = np.array([t])
            return np.asarray(rhs(x[0], inputs.mtu_length(tt)[0], inputs.mtu_velocity(tt)[0],
                                  inputs.activation(tt)[0], ca.DM.zeros(0, 1))).ravel()

        sol = solve_ivp(f, (time[0], time[-1]), [x0], method="DOP853", t_eval=time, rtol=rtol,
                        atol=atol)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed for {model}: {sol.message}")
        states = sol.y[0]
    return _result(model, form, muscle, params, time, states, l_mt, a)


#: Models whose exact dynamics are stable for every activation: a non-physical fixed-step result
#: is the integrator's fault, not the model's (the undamped and regression models may diverge).
_STABLE_MODELS = ("linearised", "ceinms", "degroote")


def _check_fixed_step(model: str, form: str, muscle: MuscleParameters, states: np.ndarray,
                      substeps: int) -> None:
    """Refuse a fixed-step result that left the physical range instead of returning it silently
    (e.g. De Groote's damping 0.01 gives time constants of a fraction of a millisecond near zero
    activation, which RK4 with too few sub-steps does not resolve)."""
    if model not in _STABLE_MODELS:
        return
    if form == "fiber":
        bad = ~np.isfinite(states) | (states <= muscle.fiber_width) | (
            states > 3.0 * muscle.optimal_fiber_length)
    else:
        bad = ~np.isfinite(states) | (states < 0.0) | (states > 10.0 * muscle.max_isometric_force)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise RuntimeError(f"the {model} model's fixed-step RK4 solution left the physical range "
                           f"at sample {k} ({form} state {states[k]:.6g}) with substeps = {substeps}: "
                           "increase substeps or use method='ivp'")


def tendon_force_function(model: str, muscle: MuscleParameters,
                          params: ContractionParameters) -> ca.Function:
    """(fibre length l_M [m], MTU length L_MT [m]) -> tendon force F_T [N] of ``model``."""
    l_m, l_mt = ca.SX.sym("l_m"), ca.SX.sym("l_mt")
    return ca.Function("tendon_force", [l_m, l_mt],
                       [model_tendon_force(model, l_m, l_mt, muscle, params)])


def _result(model, form, muscle, params, time, states, l_mt, a) -> PrescribedResult:
    x, lmt, act = ca.SX.sym("x"), ca.SX.sym("l_mt"), ca.SX.sym("a")
    if form == "fiber":
        l_m = x
        force = model_tendon_force(model, x, lmt, muscle, params)
    else:
        l_t = geometry.tendon_length_from_force(x, muscle, params.tendon_strain_at_one_norm_force,
                                                params.tendon_sharpness)
        l_m = geometry.fiber_length(lmt, l_t, muscle)
        force = x
    velocity = model_fiber_velocity(model, act, l_m, lmt, muscle, params)
    out = ca.Function("outputs", [x, lmt, act], [force, l_m, velocity]).map(time.size)
    f, lm, v = (np.asarray(o).ravel() for o in out(states[None, :], l_mt[None, :], a[None, :]))
    return PrescribedResult(time, f, lm, v, l_mt, a)
