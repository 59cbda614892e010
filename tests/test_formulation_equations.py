"""The NLP formulation's equations against hand-written numpy, with nothing compiled.

Every CasADi Function of :mod:`controller.nlp.formulation` here is evaluated by CasADi's virtual
machine (no code generation, no C compiler), so the file runs in seconds and serves as the fast
selection of the formulation's mutation pass (docs/testing.md). The expected values are written
out again from the module docstring and paper eq. 8 (the cost, the shooting gaps, the soft force
bound, the command-change rows, the lag's closed form, the layouts of w, g and p) and from the
hand-written plant of :mod:`tests.hand_written_model` (the force-state form of the hopping leg
with the linearised contraction, derived here from its curves): none of them calls the project's
equations. One small IPOPT solve (CasADi's nlpsol on the SX graph, not compiled) checks the
optimum's KKT conditions and which bounds are active.
"""

from __future__ import annotations

import dataclasses
import hashlib

import casadi as ca
import numpy as np
import pytest

from controller.nlp import formulation as fm
from controller.nlp.formulation import Formulation, FormulationSettings, RuntimeParameters
from fmu_src.leg import HoppingParameters
from tests.hand_written_model import (
    ACTIVATION_SMOOTHING,
    TENDON_C1,
    TENDON_C2,
    TENDON_C3,
    TENDON_KT,
    TENDON_SHARPNESS,
    HandWrittenLeg,
    active_force_length,
    force_velocity_slope_at_zero,
    passive_force_length,
)

#: The inner model's constants in the order the module docstring gives for p's model part.
MODEL_NAMES = ("body_weight", "gravity", "max_isometric_force", "optimal_fiber_length",
               "tendon_slack_length", "pennation_angle", "max_contraction_velocity", "damping",
               "activation_time_constant", "deactivation_time_constant")
#: The default model's constants [N, m/s2, N, m, m, rad, 1/s, 1, s, s].
_MUSCLE = HoppingParameters().muscle
DEFAULT_MODEL = np.array([700.0, 9.81, _MUSCLE.max_isometric_force, _MUSCLE.optimal_fiber_length,
                          _MUSCLE.tendon_slack_length, _MUSCLE.pennation_angle,
                          _MUSCLE.max_contraction_velocity, 0.1, 0.015, 0.060])
#: Variable scaling of the module docstring: F_T in kN, L_MT offset in cm, V_MT in dm/s, a, u_prev
#: in kN (and F_ac in kN).
SCALE = np.array([1000.0, 0.01, 0.1, 1.0, 1000.0, 1000.0])
STANDING_MTU_LENGTH = float(HandWrittenLeg().standing_state()[1])
OFFSET = np.array([0.0, STANDING_MTU_LENGTH, 0.0, 0.0, 0.0, 0.0])
#: The first 12 entries of p (paper structure), by the module docstring.
HEAD = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "previous_actuator_force",
        "excitation", "force_threshold", "weight_u", "weight_du", "weight_force",
        "slack_weight_linear", "slack_weight_quadratic")


# --- the hand-written inner model ------------------------------------------------------------------
def tendon_norm_length(norm_force: float) -> float:
    """Inverse of the one-sided tendon curve f_T (softplus of c1 exp(kT (l - c2)) - c3)."""
    raw = np.log(np.expm1(TENDON_SHARPNESS * norm_force)) / TENDON_SHARPNESS
    return TENDON_C2 + np.log((raw + TENDON_C3) / TENDON_C1) / TENDON_KT


def tendon_curve_slope(norm_length: float) -> float:
    """df_T/dl~T [1]: the softplus's logistic times the exponential's derivative."""
    inner = TENDON_C1 * np.exp(TENDON_KT * (norm_length - TENDON_C2))
    logistic = 1.0 / (1.0 + np.exp(-TENDON_SHARPNESS * (inner - TENDON_C3)))
    return logistic * TENDON_KT * inner


def force_state_derivative(x, actuator_force, excitation, model=DEFAULT_MODEL, slope=None,
                           held=False, min_force=1.0):
    """d[F_T, L_MT, V_MT, a]/dt (SI) of the hopping leg with the linearised contraction, written
    from the paper: F_T = k_T (V_MT - v_M / cos(alpha)), constant fibre thickness, eq. 6, De
    Groote's activation (``held``: da/dt = 0). F_T is clamped from below at ``min_force`` [N]."""
    weight, g, f0, l_opt, l_ts, alpha0, v_max, beta, tau_a, tau_d = model
    slope = force_velocity_slope_at_zero() if slope is None else slope
    f_t, l_mt, v_mt, a = x
    f_t = max(f_t, min_force)
    norm_tendon = tendon_norm_length(f_t / f0)
    along = l_mt - l_ts * norm_tendon                     # l_M cos(alpha)
    height = l_opt * np.sin(alpha0)
    l_m = np.hypot(along, height)
    cos_a = along / l_m
    active = a * active_force_length(l_m / l_opt)
    v_norm = (f_t / (f0 * cos_a) - passive_force_length(l_m / l_opt) - active) / (
        slope * active + beta)
    v_m = v_norm * v_max * l_opt
    df = f0 * tendon_curve_slope(norm_tendon) / l_ts * (v_mt - v_m / cos_a)
    switch = 0.5 * np.tanh(ACTIVATION_SMOOTHING * (excitation - a))
    zeta = 0.5 + 1.5 * a
    rate = (switch + 0.5) / (tau_a * zeta) + (0.5 - switch) * zeta / tau_d
    da = 0.0 if held else rate * (excitation - a)
    return np.array([df, v_mt, -(g / weight) * (f_t + actuator_force - weight), da])


def rk4(derivative, x, h):
    """Classical RK4; ``derivative(x, where)`` with where 0 (start), 0.5, 1 (end)."""
    k1 = derivative(x, 0.0)
    k2 = derivative(x + 0.5 * h * k1, 0.5)
    k3 = derivative(x + 0.5 * h * k2, 0.5)
    k4 = derivative(x + h * k3, 1.0)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def step(z, u, e, model=DEFAULT_MODEL, interval=1e-3, steps=1, lag=False, slope=None,
         held=False, min_force=1.0):
    """Scaled z after one interval: RK4 of the physical state; with ``lag`` the applied force (z[5])
    follows c + (F_ac - c) exp(-t / tau) at the stages (tau the last model constant)."""
    x = z[:4] * SCALE[:4] + OFFSET[:4]
    command = u * 1000.0
    applied = z[5] * 1000.0 if lag else command
    h = interval / steps
    tau = model[10] if lag else 0.0
    for _ in range(steps):
        if lag:
            def force(where, start=applied):
                return command + (start - command) * np.exp(-where * h / tau)
        else:
            def force(_where):
                return command
        x = rk4(lambda state, where, force=force: force_state_derivative(
            state, force(where), e, model[:10], slope, held, min_force), x, h)
        applied = force(1.0)
    out = [*((x - OFFSET[:4]) / SCALE[:4]), u]
    if lag:
        out.append(applied / 1000.0)
    return np.array(out)


def random_state(rng: np.random.Generator, lag: bool = False) -> np.ndarray:
    """A scaled z near hopping: F_T 0.2-3 kN, L_MT within 8 mm of standing, |V_MT| < 0.4 m/s."""
    z = [rng.uniform(0.2, 3.0), rng.uniform(-0.8, 0.8), rng.uniform(-4.0, 4.0),
         rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)]
    if lag:
        z.append(rng.uniform(0.0, 1.0))
    return np.array(z)


def random_model(rng: np.random.Generator) -> np.ndarray:
    """The default constants each scaled by 0.85-1.15 (a virtual subject)."""
    return DEFAULT_MODEL * rng.uniform(0.85, 1.15, DEFAULT_MODEL.size)


def stage_layout(n: int, n_z: int, rate: bool = False):
    """Hand-written layout: w = [z0 u0 | z1 s1 u1 | ... | zN sN], g = [init | gap0 soft0 | ... |
    rate rows]."""
    state, control, slack, i = [], [], [], 0
    for k in range(n + 1):
        state.append(list(range(i, i + n_z)))
        i += n_z
        if k:
            slack.append(i)
            i += 1
        if k < n:
            control.append(i)
            i += 1
    gap = [list(range(n_z + k * (n_z + 1), n_z + k * (n_z + 1) + n_z)) for k in range(n)]
    soft = [n_z + k * (n_z + 1) + n_z for k in range(n)]
    rows = list(range(n_z + n * (n_z + 1), n_z + n * (n_z + 2))) if rate else []
    return state, control, slack, list(range(n_z)), gap, soft, rows, i


def evaluate(form: Formulation, w: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
    """(f, g) of the NLP at (w, p) by CasADi's virtual machine."""
    fun = ca.Function("fg", [form.nlp["x"], form.nlp["p"]], [form.nlp["f"], form.nlp["g"]])
    f, g = fun(w, p)
    return float(f), np.array(g).ravel()


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(30)


# --- dynamics ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("held", [False, True])
def test_step_is_rk4_of_the_hand_written_force_state_leg(held: bool) -> None:
    """One fine interval (1 ms, one RK4 step) at random scaled states, forces and excitations, for
    the default and random virtual subjects, matches RK4 of the hand-written leg (the "held"
    prediction: activation constant)."""
    rng = np.random.default_rng(1)
    form = Formulation(FormulationSettings(activation_prediction="held" if held else "excitation"))
    for i in range(12):
        model = DEFAULT_MODEL if i < 4 else random_model(rng)
        z, u, e = random_state(rng), rng.uniform(0.0, 1.0), rng.choice([0.0, 1.0, rng.uniform()])
        got = np.array(form.step_function(z, u, e, model)).ravel()
        want = step(z, u, e, model, held=held)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_step_takes_the_integrator_steps_and_the_sample_time() -> None:
    """Two RK4 steps over a 2 ms interval, and the low-force clamp at min_tendon_force (the
    inverse tendon curve is singular at 0 N): states at 0.2 N and at a negative force are
    integrated as at the clamp."""
    rng = np.random.default_rng(2)
    form = Formulation(FormulationSettings(sample_time=2e-3, integrator_steps=2,
                                           min_tendon_force=3.0))
    for f_t in (None, 0.2e-3, -0.5e-3):
        z = random_state(rng)
        if f_t is not None:
            z[0] = f_t
        got = np.array(form.step_function(z, 0.3, 1.0, DEFAULT_MODEL)).ravel()
        np.testing.assert_allclose(got, step(z, 0.3, 1.0, interval=2e-3, steps=2, min_force=3.0),
                                   rtol=1e-10, atol=1e-12)


def test_lag_state_follows_the_closed_form_lag_at_the_rk4_stages() -> None:
    """The "lag" actuator model: the applied force enters the RK4 stages as c + (F_ac - c)
    exp(-t / tau) (t = 0, h/2, h) and advances to its closed form after the interval; tau is the
    model constant after the leg's ten."""
    rng = np.random.default_rng(3)
    form = Formulation(FormulationSettings(actuator_model="lag", integrator_steps=2))
    for tau in (0.005, 0.02, 0.1):
        model = np.append(random_model(rng), tau)
        z, u = random_state(rng, lag=True), rng.uniform()
        got = np.array(form.step_function(z, u, 1.0, model)).ravel()
        want = step(z, u, 1.0, model, steps=2, lag=True)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
        closed = u + (z[5] - u) * np.exp(-1e-3 / tau)
        assert got[5] == pytest.approx(closed, rel=1e-13)


def test_force_velocity_slope_is_the_last_model_constant() -> None:
    """``force_velocity_slope_parameter``: the linearised contraction's slope s is p's last entry
    (after the lag's tau), and the model vector packs it from the contraction parameters."""
    rng = np.random.default_rng(4)
    form = Formulation(FormulationSettings(actuator_model="lag",
                                           force_velocity_slope_parameter=True))
    model = np.append(random_model(rng), [0.03, 1.7])
    z, u = random_state(rng, lag=True), rng.uniform()
    got = np.array(form.step_function(z, u, 0.4, model)).ravel()
    np.testing.assert_allclose(got, step(z, u, 0.4, model[:11], lag=True, slope=1.7),
                               rtol=1e-10, atol=1e-12)
    assert form.parameter_names[-2:] == ("actuator_time_constant", "force_velocity_slope")
    vector = form.model_vector(HoppingParameters())
    np.testing.assert_allclose(vector, [*DEFAULT_MODEL, 0.0, force_velocity_slope_at_zero()],
                               rtol=1e-12)


def test_next_tendon_force_and_rollout_are_the_step_in_newtons_and_repeated() -> None:
    """``next_tendon_force_function`` is the step's F_T in N; the rollout applies the step per
    interval (fine then coarse, 5 ms with its own RK4 steps) with interval k's force."""
    rng = np.random.default_rng(5)
    form = Formulation(FormulationSettings(horizon_steps=3, coarse_steps=2,
                                           coarse_integrator_steps=2))
    z, u = random_state(rng), rng.uniform(0.0, 1.0, 5)
    model = random_model(rng)
    assert float(form.next_tendon_force_function()(z, u[0], 1.0, model)) == pytest.approx(
        1000.0 * step(z, u[0], 1.0, model)[0], rel=1e-12)
    zs = np.array(form.rollout_function(z, u, 1.0, model))
    zk = z
    for k in range(5):
        coarse = k >= 3
        zk = step(zk, u[k], 1.0, model, interval=5e-3 if coarse else 1e-3, steps=2 if coarse else 1)
        np.testing.assert_allclose(zs[:, k], zk, rtol=1e-9, atol=1e-11)


# --- parameters ---------------------------------------------------------------------------------------
def test_parameter_layout_of_each_structure() -> None:
    """p is the module docstring's head, the structures' extras in a fixed order, the ten model
    constants, then the lag's tau and the force-velocity slope."""
    assert fm.PARAMETER_NAMES == (*HEAD, *MODEL_NAMES)
    assert fm.MODEL_SLICE == slice(12, 22)
    settings = FormulationSettings(horizon_steps=2, coarse_steps=1, actuator_model="lag",
                                   positive_work_penalty=True, impulse_cost=True,
                                   activation_prediction="periodic", force_rate_offset=True,
                                   force_velocity_slope_parameter=True)
    extras = ("applied_actuator_force", "positive_work_weight", "weight_impulse",
              "excitation_forecast_0", "excitation_forecast_1", "excitation_forecast_2",
              "tendon_force_rate_offset")
    want = (*HEAD, *extras, *MODEL_NAMES, "actuator_time_constant", "force_velocity_slope")
    assert fm.parameter_names(settings) == want
    assert fm.parameter_names(FormulationSettings()) == fm.PARAMETER_NAMES
    assert fm.parameter_names(FormulationSettings(force_velocity_slope_parameter=True)) == (
        *HEAD, *MODEL_NAMES, "force_velocity_slope")
    form = Formulation(settings)
    assert form.model_slice == slice(19, 31)
    assert [form.parameter_index(name) for name in want] == list(range(len(want)))


def test_parameter_vector_packs_measurement_runtime_and_model() -> None:
    """parameter_vector writes every entry where :func:`parameter_names` says, the periodic
    forecast defaulting to the measured excitation held, and the state vector is z_0."""
    settings = FormulationSettings(horizon_steps=2, coarse_steps=1, actuator_model="lag",
                                   positive_work_penalty=True, impulse_cost=True,
                                   activation_prediction="periodic", force_rate_offset=True)
    form = Formulation(settings)
    runtime = RuntimeParameters(force_threshold=1400.0, weight_u=2.0, weight_du=3.0,
                                weight_force=0.4, slack_weight_linear=11.0,
                                slack_weight_quadratic=0.3, positive_work_weight=5.0,
                                weight_impulse=7.0)
    measurement = np.array([900.0, 0.3, -0.2, 0.6, 0.9])
    values = {"tendon_force": 900.0, "mtu_length": 0.3, "mtu_velocity": -0.2, "activation": 0.6,
              "previous_actuator_force": 120.0, "excitation": 0.9, "force_threshold": 1400.0,
              "weight_u": 2.0, "weight_du": 3.0, "weight_force": 0.4,
              "slack_weight_linear": 11.0, "slack_weight_quadratic": 0.3,
              "applied_actuator_force": 80.0, "positive_work_weight": 5.0,
              "weight_impulse": 7.0, "tendon_force_rate_offset": -40.0,
              "excitation_forecast_0": 0.1, "excitation_forecast_1": 0.2,
              "excitation_forecast_2": 0.3, **dict(zip(MODEL_NAMES, DEFAULT_MODEL, strict=True)),
              "actuator_time_constant": 0.0}
    p = form.parameter_vector(measurement, 120.0, runtime, applied_actuator_force=80.0,
                              excitation_forecast=np.array([0.1, 0.2, 0.3]),
                              force_rate_offset=-40.0)
    np.testing.assert_allclose(p, [values[name] for name in form.parameter_names], rtol=1e-15)
    np.testing.assert_array_equal(form.state_vector(p), [900.0, 0.3, -0.2, 0.6, 120.0, 80.0])
    held = form.parameter_vector(measurement, 120.0, runtime)
    np.testing.assert_array_equal(held[[form.parameter_index(f"excitation_forecast_{k}")
                                        for k in range(3)]], [0.9, 0.9, 0.9])
    # without them: no applied force (a lag at rest) and no dF_T/dt offset
    assert held[form.parameter_index("applied_actuator_force")] == 0.0
    assert held[form.parameter_index("tendon_force_rate_offset")] == 0.0
    out = np.full(len(form.parameter_names), np.nan)
    assert form.parameter_vector(measurement, 120.0, runtime, out=out) is out
    # a new model is packed anew (the cache follows the model object)
    other = RuntimeParameters(model=dataclasses.replace(
        HoppingParameters(), body_weight=800.0))
    p2 = form.parameter_vector(measurement, 120.0, other)
    assert p2[form.parameter_index("body_weight")] == 800.0
    assert p2[form.parameter_index("force_threshold")] == 1500.0


def test_state_scaling_is_kilonewtons_centimetres_and_decimetres_per_second() -> None:
    """Scaled z = (z - offset) / scale with the module docstring's units; the length offset is the
    hand-written standing MTU length of the default model."""
    form = Formulation(FormulationSettings(actuator_model="lag"))
    assert form.standing_mtu_length == pytest.approx(STANDING_MTU_LENGTH, rel=1e-12)
    np.testing.assert_allclose(form.state_scale, SCALE, rtol=1e-15)
    np.testing.assert_allclose(form.state_offset, OFFSET, rtol=1e-12)
    x = np.array([1200.0, STANDING_MTU_LENGTH + 0.004, 0.25, 0.5, 300.0, 200.0])
    z = form.scale_state(x)
    np.testing.assert_allclose(z, [1.2, 0.4, 2.5, 0.5, 0.3, 0.2], rtol=1e-9)
    np.testing.assert_allclose(form.unscale_state(z), x, rtol=1e-14)
    with np.errstate(all="raise"):   # a huge measurement overflows to inf without a warning
        assert np.isinf(form.scale_state(np.full(6, 1e308))[2])
    form.state_scale[0] = 0.0          # copies: the formulation keeps its scaling
    form.state_offset[1] = 0.0
    np.testing.assert_allclose(form.scale_state(x), z, rtol=1e-14)
    w = np.arange(form.layout.n_w, dtype=float)
    np.testing.assert_array_equal(form.controls(w), 1000.0 * w[form.layout.control])


# --- cost, constraints, bounds -----------------------------------------------------------------------
def random_point(form: Formulation, rng: np.random.Generator, threshold: float = 1300.0):
    """A random scaled w and a p with random run-time weights (and the structures' extras)."""
    w = rng.uniform(-1.0, 1.0, form.layout.n_w)
    lay = form.layout
    n_z = len(form.decided)
    for k in range(lay.state.shape[0]):
        z = random_state(rng, lag=form.lag)
        w[lay.state[k]] = z[list(form.decided)] if n_z < form.n_state else z
    w[lay.control] = rng.uniform(0.0, 1.0, lay.control.size)
    w[lay.slack] = rng.uniform(0.0, 0.3, lay.slack.size)
    names = form.parameter_names
    p = np.zeros(len(names))
    p[:] = rng.uniform(0.1, 3.0, len(names))
    z0 = random_state(rng, lag=form.lag) * SCALE[:form.n_state] + OFFSET[:form.n_state]
    for name, value in zip(HEAD[:5], z0[:5], strict=True):
        p[names.index(name)] = value
    p[names.index("excitation")] = rng.uniform()
    p[names.index("force_threshold")] = threshold
    p[form.model_slice] = np.append(random_model(rng), [0.02] if form.lag else [])
    for name in names:
        if name.startswith("excitation_forecast_"):
            p[names.index(name)] = rng.uniform()
    if form.lag:
        p[names.index("applied_actuator_force")] = z0[5]
    return w, p


def hand_written_nlp(form: Formulation, w: np.ndarray, p: np.ndarray, eliminate: bool = False):
    """(f, g) by the module docstring: eq. 8 per interval (a coarse one weighted by its length in
    samples), the impulse and positive-power terms, the initial state, the gaps (with the dF_T/dt
    offset), the soft bound F_T,k+1 - s_k+1 <= threshold and the command changes, in the
    hand-written layout."""
    s = form.settings
    par = dict(zip(form.parameter_names, p, strict=True))
    n, fine = s.interval_count, s.horizon_steps
    n_z = len(form.decided)
    state, control, slack, initial, gap, soft, rate, n_w = stage_layout(
        n, n_z, s.actuator_rate_limit)
    assert n_w == w.size
    lag = form.lag
    model = p[form.model_slice]
    x0 = np.array([par[name] for name in HEAD[:5]] + ([par["applied_actuator_force"]] if lag else []))
    z0 = (x0 - OFFSET[:x0.size]) / SCALE[:x0.size]
    decided = list(form.decided)
    g = np.zeros(len(initial) + n * (n_z + 1) + len(rate))
    g[initial] = w[state[0]] - z0[decided]
    z_full = [z0.copy()]
    z_full[0][decided] = w[state[0]]
    f = 0.0
    for k in range(n):
        coarse = k >= fine
        length = s.coarse_sample_time if coarse else s.sample_time
        e = par[f"excitation_forecast_{k}"] if s.activation_prediction == "periodic" else par[
            "excitation"]
        u = w[control[k]]
        z_next = step(z_full[k], u, e, model, interval=length,
                      steps=s.coarse_integrator_steps if coarse else s.integrator_steps, lag=lag,
                      held=s.activation_prediction == "held")
        if s.force_rate_offset:
            z_next[0] += par["tendon_force_rate_offset"] * length / 1000.0
        z_k1 = z_next.copy()
        z_k1[decided] = w[state[k + 1]]
        g[gap[k]] = w[state[k + 1]] - z_next[decided]
        g[soft[k]] = w[state[k + 1]][0] - w[slack[k]] - par["force_threshold"] / 1000.0
        if rate:
            before = par["previous_actuator_force"] / 1000.0 if k == 0 else w[control[k - 1]]
            g[rate[k]] = u - before
        previous = z_full[k][4]
        slack_n = w[slack[k]] * 1000.0
        stage = (par["weight_u"] * u ** 2 + par["weight_du"] * ((u - previous) * 1000.0 / 100.0) ** 2
                 + par["weight_force"] * (z_k1[0] * 1000.0 / 1500.0) ** 2
                 + par["slack_weight_linear"] * slack_n
                 + par["slack_weight_quadratic"] * slack_n ** 2)
        factor = length / s.sample_time
        if s.impulse_cost:
            stage += par["weight_impulse"] * u
        if coarse:
            stage *= factor
        if s.positive_work_penalty:
            force = (0.5 * (z_full[k][5] + z_k1[5]) if lag else u) * 1000.0
            power = -force * 0.5 * (z_full[k][2] + z_k1[2]) * 0.1
            stage += par["positive_work_weight"] * factor * (max(power, 0.0) / 100.0) ** 2
        f += stage
        z_full.append(z_k1)
    return f, g


STRUCTURES = {
    "paper": FormulationSettings(horizon_steps=4),
    "lag, coarse, work, impulse, offset, rate": FormulationSettings(
        horizon_steps=3, coarse_steps=2, coarse_integrator_steps=2, actuator_model="lag",
        positive_work_penalty=True, impulse_cost=True, force_rate_offset=True,
        actuator_rate_limit=True),
    "eliminated, periodic, rate": FormulationSettings(
        horizon_steps=3, coarse_steps=1, eliminate_states=True, activation_prediction="periodic",
        actuator_rate_limit=True),
    "eliminated lag, held, two steps": FormulationSettings(
        horizon_steps=3, integrator_steps=2, eliminate_states=True, actuator_model="lag",
        activation_prediction="held", positive_work_penalty=True),
}


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_cost_and_constraints_match_the_hand_written_nlp(name: str) -> None:
    """f and g at random points equal eq. 8 and the constraints written out in numpy, for the
    paper's structure and for every structure added since, in their hand-written layout."""
    form = Formulation(STRUCTURES[name])
    rng = np.random.default_rng(len(name))
    state, control, slack, initial, gap, soft, rate, n_w = stage_layout(
        form.settings.interval_count, len(form.decided), form.settings.actuator_rate_limit)
    lay = form.layout
    np.testing.assert_array_equal(lay.state, state)
    np.testing.assert_array_equal(lay.control, control)
    np.testing.assert_array_equal(lay.slack, slack)
    np.testing.assert_array_equal(lay.initial, initial)
    np.testing.assert_array_equal(lay.gap, gap)
    np.testing.assert_array_equal(lay.soft, soft)
    np.testing.assert_array_equal(lay.rate, rate)
    assert lay.n_w == n_w and lay.n_g == len(initial) + len(gap) * (len(initial) + 1) + len(rate)
    for _ in range(3):
        w, p = random_point(form, rng)
        f, g = evaluate(form, w, p)
        want_f, want_g = hand_written_nlp(form, w, p)
        assert f == pytest.approx(want_f, rel=1e-10)
        np.testing.assert_allclose(g, want_g, rtol=1e-9, atol=1e-11)


def test_bounds_are_the_actuator_limit_the_slack_sign_and_the_rate_limit() -> None:
    """0 <= u <= u_max (scaled by 1 kN), s >= 0, states free; g's equalities are 0, the soft rows
    at most 0, the rate rows within +-R T (T_s for the first command and the fine ones, the
    previous interval's length after), unbounded for R = 0."""
    form = Formulation(STRUCTURES["lag, coarse, work, impulse, offset, rate"])
    lay = form.layout
    lbx, ubx, lbg, ubg = form.bounds(800.0, 20000.0)
    np.testing.assert_array_equal(lbx[lay.control], 0.0)
    np.testing.assert_allclose(ubx[lay.control], 0.8, rtol=1e-15)
    np.testing.assert_array_equal(lbx[lay.slack], 0.0)
    np.testing.assert_array_equal(ubx[lay.slack], np.inf)
    np.testing.assert_array_equal(lbx[lay.state.ravel()], -np.inf)
    np.testing.assert_array_equal(ubx[lay.state.ravel()], np.inf)
    equal = np.concatenate([lay.initial, lay.gap.ravel()])
    np.testing.assert_array_equal(lbg[equal], 0.0)
    np.testing.assert_array_equal(ubg[equal], 0.0)
    np.testing.assert_array_equal(lbg[lay.soft], -np.inf)
    np.testing.assert_array_equal(ubg[lay.soft], 0.0)
    spacing = np.array([1e-3, 1e-3, 1e-3, 1e-3, 5e-3])
    np.testing.assert_allclose(form.command_spacing, spacing, rtol=1e-15)
    np.testing.assert_allclose(ubg[lay.rate], 20000.0 * spacing / 1000.0, rtol=1e-14)
    np.testing.assert_allclose(lbg[lay.rate], -20000.0 * spacing / 1000.0, rtol=1e-14)
    form.command_spacing[0] = 1.0   # a copy
    _, _, lbg0, ubg0 = form.bounds(800.0)
    np.testing.assert_array_equal(lbg0[lay.rate], -np.inf)
    np.testing.assert_array_equal(ubg0[lay.rate], np.inf)
    np.testing.assert_allclose(form.bounds(800.0, 1.0)[3][lay.rate], spacing / 1000.0, rtol=1e-14)
    with pytest.raises(ValueError, match=r"^actuator_force_rate_limit = 5000.0 N/s needs the "
                       r"NMPC's actuator_rate_limit structure \(allowed without it: 0, no limit\)$"):
        Formulation(FormulationSettings(horizon_steps=2)).bounds(800.0, 5000.0)


def test_initial_guess_rolls_out_the_held_force_with_the_least_slack() -> None:
    """The cold start: z_0 the measured state, z_1.. the hand-written rollout with the previous
    force held (or given forces), u those forces in kN, s_k = max(F_T,k - threshold, 0) in kN."""
    form = Formulation(FormulationSettings(horizon_steps=6))
    runtime = RuntimeParameters(force_threshold=1400.0)
    z0 = np.array([1.1, 0.3, 3.0, 0.8, 0.2])
    x0 = z0 * SCALE[:5] + OFFSET[:5]
    p = form.parameter_vector(np.append(x0[:4], 1.0), x0[4], runtime)
    for controls in (None, np.linspace(0.0, 500.0, 6)):
        w = form.initial_guess(p, controls)
        u = np.full(6, 0.2) if controls is None else controls / 1000.0
        lay = form.layout
        np.testing.assert_allclose(w[lay.state[0]], z0, rtol=1e-13, atol=1e-15)
        zk = z0
        for k in range(6):
            zk = step(zk, u[k], 1.0)
            np.testing.assert_allclose(w[lay.state[k + 1]], zk, rtol=1e-9, atol=1e-12)
            assert w[lay.slack[k]] == pytest.approx(max(zk[0] - 1.4, 0.0), abs=1e-12)
        np.testing.assert_allclose(w[lay.control], u, rtol=1e-15)
        assert np.any(w[lay.slack] > 0.0) and np.any(w[lay.slack] == 0.0)
    # a rollout that blows up falls back to the measured state held
    bad = p.copy()
    bad[form.parameter_index("mtu_velocity")] = 1e300
    w = form.initial_guess(bad)
    np.testing.assert_allclose(w[lay.state[3]], w[lay.state[0]], rtol=1e-15)


def test_periodic_rollout_reads_the_forecast_and_eliminated_states_use_the_decided_part() -> None:
    """With the "periodic" prediction the cold start's rollout takes one excitation per interval
    from p; with eliminated states w holds only F_T, L_MT, V_MT of each node."""
    form = Formulation(FormulationSettings(horizon_steps=3, activation_prediction="periodic",
                                           eliminate_states=True))
    forecast = np.array([0.0, 1.0, 0.3])
    z0 = np.array([1.0, 0.2, 2.0, 0.1, 0.3])
    x0 = z0 * SCALE[:5] + OFFSET[:5]
    p = form.parameter_vector(np.append(x0[:4], 0.5), x0[4], RuntimeParameters(),
                              excitation_forecast=forecast)
    w = form.initial_guess(p)
    zk = z0
    assert form.decided == (0, 1, 2)
    np.testing.assert_allclose(w[form.layout.state[0]], z0[:3], rtol=1e-13)
    for k in range(3):
        zk = step(zk, 0.3, forecast[k])
        np.testing.assert_allclose(w[form.layout.state[k + 1]], zk[:3], rtol=1e-9, atol=1e-12)


def test_shift_moves_every_stage_one_interval_and_keeps_the_last() -> None:
    """Warm-start shift maps, hand-written for 3 fine + 1 coarse intervals: fine stage k takes
    stage k+1's states, control, slack and rows, the last and the coarse keep theirs, the
    initial-state rows take gap 0's multipliers."""
    form = Formulation(FormulationSettings(horizon_steps=3, coarse_steps=1,
                                           actuator_rate_limit=True))
    state, control, slack, initial, gap, soft, rate, n_w = stage_layout(4, 5, True)
    iw, ig = form.shift_indices()
    want_w = np.arange(n_w)
    for k in range(4):
        want_w[state[k]] = state[k + 1]
    for k in range(3):
        want_w[control[k]], want_w[slack[k]] = control[k + 1], slack[k + 1]
    want_g = np.arange(len(ig))
    for k in range(3):
        want_g[gap[k]], want_g[soft[k]], want_g[rate[k]] = gap[k + 1], soft[k + 1], rate[k + 1]
    want_g[initial] = gap[0]
    np.testing.assert_array_equal(iw, want_w)
    np.testing.assert_array_equal(ig, want_g)
    plain = Formulation(FormulationSettings(horizon_steps=2, actuator_rate_limit=True))
    iw, ig = plain.shift_indices()
    state, control, slack, initial, gap, soft, rate, _ = stage_layout(2, 5, True)
    np.testing.assert_array_equal(iw[state[2]], state[2])
    np.testing.assert_array_equal(iw[control], [control[1], control[1]])
    np.testing.assert_array_equal(ig[soft], [soft[1], soft[1]])
    np.testing.assert_array_equal(ig[rate], [rate[1], rate[1]])


def power_residual(form: Formulation, w: np.ndarray, k: int) -> float:
    """r_k = max(0, -F_ac V_MT) / P_s of the "ideal" actuator: the command times the interval's
    mean MTU velocity (trapezoid) [1]."""
    lay = form.layout
    velocity = 0.5 * (w[lay.state[k]][2] + w[lay.state[k + 1]][2]) * 0.1
    return max(-w[lay.control[k]] * 1000.0 * velocity, 0.0) / 100.0


def quadratic_cost_hessian(form: Formulation, w: np.ndarray, p: np.ndarray) -> np.ndarray:
    """d2f/dw2 of the hand-written cost without the power terms, by finite differences of unit
    steps (exact for a quadratic)."""
    p = p.copy()
    if form.settings.positive_work_penalty:
        p[form.parameter_index("positive_work_weight")] = 0.0
    n = w.size
    unit = np.eye(n)
    f0 = hand_written_nlp(form, w, p)[0]
    single = [hand_written_nlp(form, w + unit[i], p)[0] for i in range(n)]
    hess = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            hess[i, j] = hess[j, i] = (hand_written_nlp(form, w + unit[i] + unit[j], p)[0]
                                       - single[i] - single[j] + f0)
    return hess


@pytest.mark.parametrize("settings", [
    FormulationSettings(horizon_steps=3),
    FormulationSettings(horizon_steps=2, coarse_steps=1, positive_work_penalty=True,
                        impulse_cost=True)], ids=["paper", "power and impulse"])
def test_gauss_newton_hessian_is_the_cost_curvature_with_the_power_terms_linearised(
        settings: FormulationSettings) -> None:
    """sigma d2f/dw2 of the quadratic cost (finite differences of the hand-written cost, exact
    for a quadratic), the positive-power residuals r entering as 2 w_P J_r^T J_r (a coarse
    interval's weighted by its 5 samples); upper triangle for IPOPT."""
    rng = np.random.default_rng(7)
    form = Formulation(settings)
    w, p = random_point(form, rng)
    lay = form.layout
    w[lay.state[:, 2]] = np.abs(w[lay.state[:, 2]])   # lengthening at the start ...
    w[lay.state[1:, 2]] *= -1.0                          # ... shortening after: power > 0
    n = lay.n_w
    sigma = 0.7
    hess = quadratic_cost_hessian(form, w, p)
    if settings.positive_work_penalty:
        weight = p[form.parameter_index("positive_work_weight")]
        for k in range(settings.interval_count):
            factor = 5.0 if k >= settings.horizon_steps else 1.0
            steps = np.eye(n) * 1e-6
            jac = np.array([(power_residual(form, w + e, k) - power_residual(form, w - e, k))
                            / 2e-6 for e in steps])
            assert np.any(jac != 0.0)
            hess += 2.0 * weight * factor * np.outer(jac, jac)
    fun = form.gauss_newton_hessian(triangle=False)
    got = np.array(fun(w, p, sigma, np.zeros(lay.n_g)))
    np.testing.assert_allclose(got, sigma * hess, rtol=1e-6, atol=1e-6 * np.abs(hess).max())
    upper = np.array(form.gauss_newton_hessian(triangle=True)(w, p, sigma, np.zeros(lay.n_g)))
    np.testing.assert_allclose(upper, np.triu(got), rtol=1e-14, atol=0)
    assert fun.name_in() == ["x", "p", "lam_f", "lam_g"]
    assert fun.name_out() == ["hess_gamma_x_x"]


# --- a solve -------------------------------------------------------------------------------------------
def test_ipopt_optimum_holds_the_threshold_with_the_force_bound_active_where_it_must() -> None:
    """IPOPT on the SX graph (not compiled), 15 intervals from a stance state whose unassisted
    prediction passes 1800 N: the optimum satisfies the KKT conditions, its predicted peak is the
    1750 N threshold (the exact penalty makes the slack zero), u stays in [0, u_max]; with a
    100 N actuator the upper bound is active throughout and the slack takes what the actuator
    cannot."""
    form = Formulation()
    lay = form.layout
    solver = ca.nlpsol("s", "ipopt", form.nlp, {"print_time": False, "ipopt.print_level": 0,
                                                "ipopt.tol": 1e-10, "ipopt.sb": "yes",
                                                "ipopt.bound_relax_factor": 0.0})
    x0 = np.array([1200.0, STANDING_MTU_LENGTH + 0.002, 0.1, 0.5, 0.0])
    for u_max, held in ((1000.0, True), (100.0, False)):
        runtime = RuntimeParameters(force_threshold=1750.0, actuator_force_max=u_max)
        p = form.parameter_vector(np.append(x0[:4], 1.0), 0.0, runtime)
        unassisted = form.initial_guess(p, np.zeros(15))
        assert unassisted[lay.state[1:, 0]].max() * 1000.0 > 1800.0
        lbx, ubx, lbg, ubg = form.bounds(u_max)
        sol = solver(x0=form.initial_guess(p), p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        assert solver.stats()["success"]
        w = np.array(sol["x"]).ravel()
        g = np.array(sol["g"]).ravel()
        lam_x, lam_g = np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel()
        _, want_g = hand_written_nlp(form, w, p)
        np.testing.assert_allclose(g, want_g, rtol=1e-8, atol=1e-9)
        equal = np.concatenate([lay.initial, lay.gap.ravel()])
        assert np.abs(g[equal]).max() < 1e-9
        grad = ca.Function("grad", [form.nlp["x"], form.nlp["p"]],
                           [ca.gradient(form.nlp["f"], form.nlp["x"]),
                            ca.jacobian(form.nlp["g"], form.nlp["x"])])
        df, jg = (np.array(v) for v in grad(w, p))
        assert np.abs(df.ravel() + jg.T @ lam_g + lam_x).max() < 1e-7   # stationarity
        u = form.controls(w)
        assert u.min() >= 0.0 and u.max() <= u_max
        peak = w[lay.state[1:, 0]].max() * 1000.0
        if held:
            assert peak == pytest.approx(1750.0, abs=1e-3)
            assert w[lay.slack].max() < 1e-9
            assert 100.0 < u.max() < u_max - 100.0
        else:
            np.testing.assert_allclose(u, u_max, rtol=1e-7)          # the force bound active
            assert lam_x[lay.control].min() > 0.0
            assert peak > 1800.0
            np.testing.assert_allclose(w[lay.slack],
                                       np.maximum(w[lay.state[1:, 0]] - 1.75, 0.0), atol=1e-7)


# --- settings and refusals -----------------------------------------------------------------------------
def test_settings_key_leaves_later_settings_out_at_their_defaults() -> None:
    """The key is the sorted items of the first release's settings (so the paper's NLP keeps its
    compiled solver), plus any later setting that is not at its default."""
    first = ("horizon_steps", "sample_time", "integrator_steps", "activation_prediction",
             "actuator_force_scale", "actuator_increment_scale", "tendon_force_scale",
             "min_tendon_force", "variable_force_scale", "variable_length_scale",
             "variable_velocity_scale")
    default = FormulationSettings()
    assert default.key() == repr(sorted((name, getattr(default, name)) for name in first))
    later = FormulationSettings(coarse_steps=2, power_scale=50.0)
    items = [(name, getattr(later, name)) for name in first] + [("coarse_steps", 2),
                                                                ("power_scale", 50.0)]
    assert later.key() == repr(sorted(items))
    assert later.interval_lengths == (1e-3,) * 15 + (5e-3,) * 2
    assert later.horizon == pytest.approx(0.025, rel=1e-15)
    assert later.interval_count == 17


@pytest.mark.parametrize("name", ["positive_work_penalty", "eliminate_states", "force_rate_offset",
                                  "force_velocity_slope_parameter", "impulse_cost",
                                  "actuator_rate_limit"])
def test_structural_switches_must_be_booleans(name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name} = 1 \(allowed: True or False\)$"):
        FormulationSettings(**{name: 1})


def test_runtime_parameters_refuse_what_the_nlp_would_ignore() -> None:
    """A model that is not a HoppingParameters, a contraction model without a closed form, a
    fixed constant changed, a second told rate limit, and a lag for the "ideal" NLP."""
    with pytest.raises(ValueError, match=r"^model = 3 \(allowed: a fmu_src.leg.HoppingParameters\)$"):
        RuntimeParameters(model=3)
    model = dataclasses.replace(HoppingParameters(), contraction_model="ceinms")
    with pytest.raises(ValueError, match=r"^contraction_model = 'ceinms' for the NMPC \(allowed: "
                       r"'linearised', 'full_range', the closed-form inner models\)$"):
        RuntimeParameters(model=model)
    base = HoppingParameters()
    slope = dataclasses.replace(base, contraction=dataclasses.replace(
        base.contraction, force_velocity_slope=2.0))
    with pytest.raises(ValueError, match=r"^force_velocity_slope = 2.0 is not an NMPC run-time "
                       r"parameter \(allowed: .*, the library default the NLP is built with\)$"):
        RuntimeParameters(model=slope)
    limited = dataclasses.replace(base, actuator=dataclasses.replace(
        base.actuator, force_rate_limit=5000.0))
    with pytest.raises(ValueError, match=r"^actuator_force_rate_limit = 5000.0 N/s in the inner "
                       r"model's actuator: the NMPC bounds its commands by RuntimeParameters\."
                       r"actuator_force_rate_limit \(0.0 N/s; allowed in the model: 0 or that "
                       r"value\)$"):
        RuntimeParameters(model=limited)
    assert RuntimeParameters(model=limited, actuator_force_rate_limit=5000.0).model is limited
    with pytest.raises(ValueError, match="weight_u"):
        RuntimeParameters(weight_u=-1.0)
    lagging = dataclasses.replace(base, actuator=dataclasses.replace(base.actuator,
                                                                     time_constant=0.02))
    with pytest.raises(ValueError, match=r"^actuator_time_constant = 0.02 s needs the NMPC's "
                       r"actuator_model 'lag' \(allowed with 'ideal': 0\)$"):
        Formulation(FormulationSettings(horizon_steps=2)).check_model(lagging)
    Formulation(FormulationSettings(horizon_steps=2, actuator_model="lag")).check_model(lagging)
    np.testing.assert_allclose(Formulation(FormulationSettings(
        horizon_steps=2, actuator_model="lag")).model_vector(lagging), [*DEFAULT_MODEL, 0.02],
        rtol=1e-12)


def test_fingerprint_follows_the_settings_and_the_graph() -> None:
    """SHA-256 of the key and the serialised (x, p) -> (f, g) Function: equal for equal NLPs,
    different for another key with the same graph (power_scale without the power term) and
    for another graph."""
    a = Formulation(FormulationSettings(horizon_steps=2))
    f = ca.Function("nlp", [a.nlp["x"], a.nlp["p"]], [a.nlp["f"], a.nlp["g"]])
    digest = hashlib.sha256(a.settings.key().encode() + f.serialize().encode()).hexdigest()
    assert a.fingerprint() == digest
    assert Formulation(FormulationSettings(horizon_steps=2)).fingerprint() == digest
    same_graph = Formulation(FormulationSettings(horizon_steps=2, power_scale=50.0))
    assert same_graph.fingerprint() != digest
    assert Formulation(FormulationSettings(horizon_steps=3)).fingerprint() != digest


def test_plausible_ranges_and_implausible_inputs() -> None:
    """Tendon force -0.05..3 F0, MTU length 0.5..2 (l_Ts + l_opt), |V_MT| <= 5 m/s, a and e in
    [0, 1]; each finite input outside its range is named with its value, unit and range."""
    model = HoppingParameters()
    f0, length = DEFAULT_MODEL[2], DEFAULT_MODEL[3] + DEFAULT_MODEL[4]
    ranges = fm.plausible_ranges(model)
    want = {"tendon_force": (-0.05 * f0, 3.0 * f0, "N"),
            "mtu_length": (0.5 * length, 2.0 * length, "m"), "mtu_velocity": (-5.0, 5.0, "m/s"),
            "activation": (0.0, 1.0, None), "excitation": (0.0, 1.0, None)}
    for name, (low, high, unit) in want.items():
        assert (ranges[name].unit or None) == unit
        assert ranges[name].low == pytest.approx(low, rel=1e-15)
        assert ranges[name].high == pytest.approx(high, rel=1e-15)
        assert ranges[name].contains(low) and ranges[name].contains(high)
    good = [1000.0, length, 0.2, 0.5, 1.0]
    assert fm.implausible_inputs(good, ranges) == []
    assert fm.implausible_inputs([0.0, length, 0.0, 0.0, 0.0], ranges) == []
    bad = [4.0 * f0, 0.0, -6.0, 1.5, np.nan]
    found = fm.implausible_inputs(bad, ranges)
    assert [text.split(" = ")[0] for text in found] == ["tendon_force", "mtu_length",
                                                         "mtu_velocity", "activation"]
    assert found[0].startswith(f"tendon_force = {4.0 * f0:.6g} N (plausible: ")
    assert found[1] == f"mtu_length = 0 m (plausible: {ranges['mtu_length'].describe()})"
    assert found[3] == f"activation = 1.5 (plausible: {ranges['activation'].describe()})"
    with pytest.raises(ValueError):
        fm.implausible_inputs(good[:4], ranges)


def test_generated_functions_keep_the_names_the_native_export_calls() -> None:
    """The native controller FMU generates C from these Functions and calls them by name
    (``cosim.export.native.nmpc`` refuses others): the step, the rollout and their inputs."""
    form = Formulation(FormulationSettings(horizon_steps=2))
    step_function = form.step_function
    assert step_function.name() == "nmpc_step"
    assert step_function.name_in() == ["z", "u", "excitation", "model"]
    assert step_function.name_out() == ["z_next"]
    assert form.rollout_function.name() == "nmpc_rollout"
    assert form.rollout_function.size_in(2) == (1, 1)
    assert form.next_tendon_force_function().name() == "next_tendon_force"
    assert form.gauss_newton_hessian(triangle=True).name() == "nlp_hess_l"
