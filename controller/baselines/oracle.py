"""The oracle: the NMPC task solved with the plant's own model, parameters and excitation.

A yardstick for the mismatch study (issue 17), not a product: "can any controller with this
actuator hold this threshold on this plant?". It solves the NMPC's task (paper eq. 8: the same
cost, the same soft tendon-force bound with its exact L1 + L2 penalty, the same hard actuator
bounds 0 <= u <= u_max, 1 ms decisions) with everything the NMPC has to guess known:

- the model is the plant's own: :func:`fmu_src.leg.rk4_step_function` of the plant's
  :class:`~fmu_src.leg.HoppingParameters` (its contraction model, the implicit references ceinms
  and degroote included: their exact fibre velocity is the unrolled safeguarded Newton solve of
  :mod:`fmu_src.reference`, exact to rounding, in the fibre-length state form of the plant), with
  ``integrator_steps`` RK4 sub-steps per interval;
- the state is the plant's state [l_M, L_MT, dL_MT/dt, a] (the fibre length is not measurable,
  and for the CEINMS tendon, which is exactly zero below slack, not recoverable from the force);
- the excitation over the horizon is the true future excitation (``excitation_preview="exact"``;
  "held" holds the present value, as the NMPC does);
- the horizon is longer than the NMPC's (default 60 x 1 ms: from the pulse onset to past the
  force peak), solved to convergence by IPOPT (warm-started by shifting, Gauss-Newton Hessian,
  exact for the cost: the tendon force is lifted into a decision variable with an equality, so
  the cost is quadratic in the variables).

The controller object has the NMPC's step interface (:class:`controller.nmpc.StepResult`,
:class:`controller.nmpc.ControllerStats`) with the plant state as its input,
:meth:`OracleController.step_state`; it runs on the one Python closed loop,
:func:`controller.nmpc.simulate_closed_loop` with ``state_feedback=True`` (the plant library's
hopping leg; the loop passes the plant state to it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import ControllerStats, StepResult, StepStatus
from fmu_src import leg, reference
from fmu_src.activation import PulseTrain, activation_derivative
from fmu_src.checks import require_choice, require_in_range
from fmu_src.leg import HoppingParameters

EXCITATION_PREVIEWS = ("exact", "held")
_N_X = 4
#: A previous force at most this large [N] counts as none for ``OracleSettings.skip_idle``
#: (IPOPT's interior point leaves a force at its lower bound at about 1e-8 N, not 0).
IDLE_FORCE = 1e-3


@dataclass(frozen=True)
class OracleSettings:
    """Structure of the oracle's NLP.

    Attributes:
        horizon_steps: intervals of ``sample_time`` [1].
        sample_time: interval length [s] (the NMPC's and the master's 1 ms).
        integrator_steps: RK4 sub-steps per interval [1] (the plant takes 10 per 1 ms).
        excitation_preview: "exact" (the true future excitation) or "held".
        tolerance: IPOPT ``tol``.
        max_iterations: IPOPT ``max_iter``.
        skip_idle: answer 0 N without IPOPT when the previous force was (within
            :data:`IDLE_FORCE`) 0 and the model, rolled out with 0 N over the horizon, stays at or
            under the threshold: every cost term is non-negative and all vanish there, so 0 N is
            the optimum (unique while ``weight_u`` > 0); IPOPT's interior point answers a few tenths
            of a newton off the bound there (its barrier; tests/test_oracle.py). Most samples of a
            hop are such (3-10 times fewer solves). Only with ``weight_force`` = 0 (the studies'
            oracle): otherwise the tendon-force term does not vanish at 0 N.
        costs: the NMPC's cost scales (``actuator_force_scale``, ``actuator_increment_scale``,
            ``tendon_force_scale``) and variable force scale.
    """

    horizon_steps: int = 60
    sample_time: float = 1e-3
    integrator_steps: int = 2
    excitation_preview: str = "exact"
    tolerance: float = 1e-6
    max_iterations: int = 200
    skip_idle: bool = True
    costs: FormulationSettings = FormulationSettings()

    def __post_init__(self) -> None:
        for name in ("horizon_steps", "integrator_steps", "max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or not 1 <= value <= 1000:
                raise ValueError(f"{name} = {value!r} (allowed: integer in [1, 1000])")
        require_in_range("sample_time", self.sample_time, 0.0, 1.0, "s")
        require_choice("excitation_preview", self.excitation_preview, EXCITATION_PREVIEWS)
        require_in_range("tolerance", self.tolerance, 0.0, 1.0)


def _stage_functions(plant: HoppingParameters):
    """(derivative, residual, velocity) SX Functions of the plant's fibre-length form with the
    normalised fibre velocity v as an input:

    - derivative (x[4], v, u, e) -> dx/dt: [v v_max l_opt, dL_MT/dt, eq. 6, activation dynamics];
    - residual (x[4], v) -> the reference model's fibre equilibrium residual (None for the
      closed-form models, whose velocity is explicit);
    - velocity x[4] -> v of the plant's model (explicit, or the exact implicit solve).
    """
    x, v, u, e = ca.SX.sym("x", _N_X), ca.SX.sym("v"), ca.SX.sym("u"), ca.SX.sym("e")
    muscle = plant.muscle
    scale = muscle.max_contraction_velocity * muscle.optimal_fiber_length
    force = leg.tendon_force_of_state(x, plant)
    derivative = ca.Function("oracle_stage", [x, v, u, e], [ca.vertcat(
        v * scale, x[2], leg.mtu_acceleration(force, u, plant),
        activation_derivative(e, x[3], plant.activation))])
    velocity = ca.Function("oracle_velocity", [x],
                           [leg.fiber_velocity(x[3], x[0], x[1], plant) / scale])
    residual = None
    if plant.contraction_model in reference.REFERENCE_MODELS:
        residual = ca.Function("oracle_residual", [x, v], [reference.fiber_residual(
            plant.contraction_model, v, x[3], x[0], x[1], muscle, plant.contraction)])
    return derivative, residual, velocity


def _rk4_stages(derivative, x, vs, u, e, h, substeps: int):
    """RK4 with the stage velocities ``vs`` (4 per sub-step) as given: x_next and the stage
    states (the residual must vanish at each)."""
    states = []
    xk = x
    for i in range(substeps):
        stage, k_sum, k_prev = xk, 0, None
        for j, (c, b) in enumerate(((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0))):
            if j > 0:
                stage = xk + c * h * k_prev
            states.append(stage)
            k_prev = derivative(stage, vs[4 * i + j], u, e)
            k_sum = k_sum + b * k_prev
        xk = xk + (h / 6.0) * k_sum
    return xk, states


class OracleFormulation:
    """The oracle's NLP for one plant: min f(w, p) s.t. g(w, p) = 0 / <= 0, bounds on w.

    w is stage-ordered: [x_0 v_0 u_0 | x_1 F_1 s_1 v_1 u_1 | ... | x_N F_N s_N], x scaled
    (fibre and MTU length offsets from the plant's standing state in cm, velocity in dm/s,
    activation), F the tendon force, s the slack and u the actuator force in kN, and v_k the
    normalised fibre velocities at the 4 m RK4 stages of interval k, unknowns with the reference
    models' equilibrium residuals as equalities (the exact implicit model; none for the
    closed-form models, whose explicit velocity goes straight into the RK4 step). p = [x_measured
    (4, physical), previous actuator force [N], excitation e_0..e_N-1, threshold [N], w_u, w_du,
    w_F, rho_1, rho_2]. g = [x_0 - x_measured | gap_k (4), residuals_k, F_k+1 - F_T(x_k+1),
    F_k+1 - s_k+1 - threshold].
    """

    def __init__(self, plant: HoppingParameters, settings: OracleSettings | None = None) -> None:
        self.plant = plant
        self.settings = s = settings or OracleSettings()
        n, m = s.horizon_steps, s.integrator_steps
        h = s.sample_time / m
        c = s.costs
        self.force_scale = c.variable_force_scale
        self.offset = np.asarray(leg.standing_state(plant), dtype=float)
        self.scale = np.array([0.01, 0.01, 0.1, 1.0])
        derivative, residual, velocity = _stage_functions(plant)
        self.implicit = residual is not None
        n_v = 4 * m if self.implicit else 0
        force_of_state = leg.outputs_function(plant)
        sym = ca.SX.sym
        self.n_p = _N_X + 1 + n + 6
        p = sym("p", self.n_p)
        x_meas, u_prev, e = p[0:_N_X], p[_N_X], p[_N_X + 1:_N_X + 1 + n]
        threshold, w_u, w_du, w_f, rho1, rho2 = ca.vertsplit(p[_N_X + 1 + n:])
        blocks = []
        index: dict[str, list] = {"x": [], "u": [], "F": [], "s": [], "v": []}
        count = 0

        def add(name: str, size: int):
            nonlocal count
            var = sym(f"{name}{len(index[name])}", size)
            index[name].append(list(range(count, count + size)))
            count += size
            blocks.append(var)
            return var

        xs, us, fs, ss, vs = [], [], [], [], []
        for k in range(n + 1):
            xs.append(add("x", _N_X))
            if k > 0:
                fs.append(add("F", 1))
                ss.append(add("s", 1))
            if k < n:
                if n_v:
                    vs.append(add("v", n_v))
                us.append(add("u", 1))
        w = ca.vertcat(*blocks)
        off, sc = ca.DM(self.offset), ca.DM(self.scale)

        def physical(xk):
            return xk * sc + off

        g = [xs[0] - (x_meas - off) / sc]
        kind = ["eq"] * _N_X
        cost = 0
        fu = c.actuator_force_scale / self.force_scale
        for k in range(n):
            force = us[k] * self.force_scale
            if n_v:
                x_next, stages = _rk4_stages(derivative, physical(xs[k]), ca.vertsplit(vs[k]),
                                             force, e[k], h, m)
                residuals = [residual(st, vs[k][j]) for j, st in enumerate(stages)]
            else:
                def explicit(xx, _v, uu, ee):
                    return derivative(xx, velocity(xx), uu, ee)
                x_next, _ = _rk4_stages(explicit, physical(xs[k]), [0] * (4 * m), force, e[k],
                                        h, m)
                residuals = []
            g.append(xs[k + 1] - (x_next - off) / sc)
            g.extend(residuals)
            g.append(fs[k] - force_of_state(physical(xs[k + 1]))[0] / self.force_scale)
            g.append(fs[k] - ss[k] - threshold / self.force_scale)
            kind += ["eq"] * (_N_X + len(residuals) + 1) + ["le"]
            previous = u_prev / self.force_scale if k == 0 else us[k - 1]
            cost += (w_u * (us[k] / fu) ** 2
                     + w_du * ((us[k] - previous) * self.force_scale / c.actuator_increment_scale) ** 2
                     + w_f * (fs[k] * self.force_scale / c.tendon_force_scale) ** 2
                     + rho1 * ss[k] * self.force_scale + rho2 * (ss[k] * self.force_scale) ** 2)
        self.nlp = {"x": w, "p": p, "f": cost, "g": ca.vertcat(*g)}
        self.kind = kind
        self.index = {k: np.array(v) for k, v in index.items() if v}
        self.n_w = count
        self.n_g = int(self.nlp["g"].numel())
        sigma = sym("sigma")
        lam_g = sym("lam_g", self.n_g)
        # the cost is quadratic in w: its Hessian is exact and the constraints' curvature dropped
        self.hessian = ca.Function("nlp_hess_l", [w, p, sigma, lam_g],
                                   [ca.triu(sigma * ca.hessian(cost, w)[0])],
                                   ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        # the rollout of the cold start: the exact plant model, with the stage velocities
        xr, ur, er = sym("x", _N_X), sym("u"), sym("e")

        def exact(xx, _v, uu, ee):
            return derivative(xx, velocity(xx), uu, ee)
        x_next, stages = _rk4_stages(exact, xr, [0] * (4 * m), ur, er, h, m)
        self.step = ca.Function("oracle_step", [xr, ur, er],
                                [x_next, ca.vertcat(*[velocity(st) for st in stages])])
        self.tendon_force = force_of_state
        # the tendon forces of the constraints F_1..F_N with 0 N over the horizon, in one call
        # (the idle test of OracleSettings.skip_idle)
        idle_step = ca.Function("oracle_idle_step", [xr, er], [self.step(xr, 0.0, er)[0]])
        es = sym("e", n)
        states = idle_step.mapaccum("oracle_idle_rollout", n)(xr, es.T)
        self.idle_forces = ca.Function("oracle_idle_forces", [xr, es],
                                       [force_of_state.map(n)(states)[0].T])

    def scale_state(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, float) - self.offset) / self.scale

    def bounds(self, actuator_force_max: float):
        lbx = np.full(self.n_w, -np.inf)
        ubx = np.full(self.n_w, np.inf)
        lbx[self.index["u"].ravel()] = 0.0
        ubx[self.index["u"].ravel()] = actuator_force_max / self.force_scale
        lbx[self.index["s"].ravel()] = 0.0
        kind = np.array(self.kind)
        lbg = np.where(kind == "eq", 0.0, -np.inf)
        ubg = np.zeros(self.n_g)
        return lbx, ubx, lbg, ubg

    def shift(self, w: np.ndarray) -> np.ndarray:
        """Primal iterate shifted by one interval (the last stage repeated)."""
        out = w.copy()
        for idx in self.index.values():
            out[idx[:-1].ravel()] = w[idx[1:].ravel()]
        return out

    def rollout(self, x0: np.ndarray, controls: np.ndarray, excitation: np.ndarray,
                threshold: float) -> np.ndarray:
        """A primal iterate from simulating the plant model with the given forces [N]."""
        w = np.zeros(self.n_w)
        x = np.asarray(x0, float)
        w[self.index["x"][0]] = self.scale_state(x)
        for k in range(self.settings.horizon_steps):
            w[self.index["u"][k]] = controls[k] / self.force_scale
            x_next, v = (np.asarray(o).ravel() for o in self.step(x, controls[k], excitation[k]))
            if self.implicit:
                w[self.index["v"][k]] = v
            x = x_next
            w[self.index["x"][k + 1]] = self.scale_state(x)
            force = float(self.tendon_force(x)[0])
            w[self.index["F"][k]] = force / self.force_scale
            w[self.index["s"][k]] = max(force - threshold, 0.0) / self.force_scale
        return w


class OracleController:
    """IPOPT on :class:`OracleFormulation`, with the NMPC's safety rules on its output.

    Args:
        plant: the plant's model (contraction model, muscle, body weight, activation).
        runtime: threshold, actuator limit, weights, penalties (its ``model`` is not used).
        settings: horizon, integrator, preview, IPOPT tolerance.
        excitation: the excitation as a function of time [s] (needed for the "exact" preview).
    """

    def __init__(self, plant: HoppingParameters, runtime: RuntimeParameters | None = None,
                 settings: OracleSettings | None = None,
                 excitation: Callable[[float], float] | None = None) -> None:
        self.formulation = f = OracleFormulation(plant, settings)
        self.settings = f.settings
        self.runtime = runtime or RuntimeParameters()
        self.excitation = excitation or PulseTrain()
        s = self.settings
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.tol": s.tolerance, "ipopt.acceptable_tol": 1e3 * s.tolerance,
                "ipopt.max_iter": s.max_iterations, "ipopt.hessian_constant": "yes",
                "hess_lag": f.hessian,
                "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-4, "ipopt.nlp_scaling_method": "none",
                # trial points of the line search may leave the models' domain (NaN): IPOPT
                # then shortens the step; no warning per rejected point
                "show_eval_warnings": False}
        self.solver = ca.nlpsol("oracle", "ipopt", f.nlp, opts)
        self.lbx, self.ubx, self.lbg, self.ubg = f.bounds(self.runtime.actuator_force_max)
        self.p = np.zeros(f.n_p)
        self.stats = ControllerStats()
        self.iterations: list[int] = []
        #: samples answered by the idle test (``OracleSettings.skip_idle``), no IPOPT call
        self.idle_steps = 0
        self.reset()

    def reset(self) -> None:
        self._w: np.ndarray | None = None
        self._lam_x = np.zeros(self.formulation.n_w)
        self._lam_g = np.zeros(self.formulation.n_g)
        self._previous_force = 0.0
        self._time = 0.0
        self._plan = np.zeros(self.settings.horizon_steps)
        self._plan_force = np.zeros(self.settings.horizon_steps)
        self._plan_age = self.settings.horizon_steps

    def _excitation_preview(self, t: float) -> np.ndarray:
        s = self.settings
        n = s.horizon_steps
        if s.excitation_preview == "held":
            return np.full(n, float(self.excitation(t)))
        return np.array([float(self.excitation(t + k * s.sample_time)) for k in range(n)])

    def step_state(self, state: np.ndarray, t: float) -> StepResult:
        """One sample: the plant state [l_M m, L_MT m, dL_MT/dt m/s, a 1] at time t [s] -> the
        actuator force [N] over the next sample (finite, within [0, u_max])."""
        f, s, r = self.formulation, self.settings, self.runtime
        n = s.horizon_steps
        self.stats.steps += 1
        x = np.asarray(state, dtype=float)
        if x.shape != (_N_X,) or not np.all(np.isfinite(x)):
            self.stats.invalid_inputs += 1
            return self._fallback(StepStatus.INVALID_INPUT, 0.0)
        e = self._excitation_preview(t)
        p = self.p
        p[0:_N_X] = x
        p[_N_X] = self._previous_force
        p[_N_X + 1:_N_X + 1 + n] = e
        p[_N_X + 1 + n:] = (r.force_threshold, r.weight_u, r.weight_du, r.weight_force,
                            r.slack_weight_linear, r.slack_weight_quadratic)
        if (s.skip_idle and r.weight_u > 0.0 and r.weight_force == 0.0
                and self._previous_force <= IDLE_FORCE):
            idle = np.asarray(f.idle_forces(x, e)).ravel()
            if np.all(np.isfinite(idle)) and idle.max() <= r.force_threshold:
                self.idle_steps += 1
                self._w = None            # the next solve starts from a rollout, as the first
                self._plan = np.zeros(n)
                self._plan_force = idle
                self._plan_age = 0
                return self._finish(0.0, 0.0, StepStatus.OK, float(idle.max()))
        if self._w is None:
            w0 = f.rollout(x, np.full(n, self._previous_force), e, r.force_threshold)
            lam_x0, lam_g0 = np.zeros(f.n_w), np.zeros(f.n_g)
        else:
            w0 = f.shift(self._w)
            w0[f.index["x"][0]] = f.scale_state(x)
            lam_x0, lam_g0 = self._lam_x, self._lam_g
        start = time.perf_counter()
        sol = self.solver(x0=w0, p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg,
                          lam_x0=lam_x0, lam_g0=lam_g0)
        solve_time = time.perf_counter() - start
        stats = self.solver.stats()
        self.iterations.append(int(stats.get("iter_count", 0)))
        self.stats.solves += 1
        self.stats.solve_times.append(solve_time)
        w = np.asarray(sol["x"]).ravel()
        ok = bool(stats.get("success", False)) or stats.get("return_status") in (
            "Solved_To_Acceptable_Level",)
        if not (ok and np.all(np.isfinite(w))):
            self.stats.failures += 1
            self._w = None
            return self._fallback(StepStatus.SOLVER_FAILURE, solve_time)
        self._w = w
        self._lam_x = np.asarray(sol["lam_x"]).ravel()
        self._lam_g = np.asarray(sol["lam_g"]).ravel()
        self._plan = w[f.index["u"].ravel()] * f.force_scale
        self._plan_force = w[f.index["F"].ravel()] * f.force_scale
        self._plan_age = 0
        return self._finish(float(self._plan[0]), solve_time, StepStatus.OK,
                            float(np.max(self._plan_force)))

    def _fallback(self, status: StepStatus, solve_time: float) -> StepResult:
        self.stats.fallbacks += 1
        self._plan_age += 1
        force = float(self._plan[self._plan_age]) if self._plan_age < self.settings.horizon_steps else 0.0
        return self._finish(force, solve_time, status, 0.0)

    def _finish(self, force: float, solve_time: float, status: StepStatus, peak: float) -> StepResult:
        force = min(max(force if math.isfinite(force) else 0.0, 0.0), self.runtime.actuator_force_max)
        self._previous_force = force
        return StepResult(force, solve_time, status, peak if math.isfinite(peak) else 0.0)


__all__ = ["EXCITATION_PREVIEWS", "OracleController", "OracleFormulation", "OracleSettings"]
