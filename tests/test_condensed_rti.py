"""The condensed real-time iteration (``rti`` with ``qp="condensed"``, controller/nlp/condensing.py,
controller/nlp/csrc/nmpc_rti_condensed.c and the dense QP solver controller/nlp/csrc/dense_qp.c) against
the multiple-shooting one (``qp="qrqp"``, the baseline).

The condensing is an exact elimination, so the two must give the same iterate: the same QP
solution from the same linearisation point (its KKT conditions checked on a separately assembled
multiple-shooting QP), and the same closed loop within 0.1 N at every
step over the 4 s default run; on mismatched plants the same hop peaks (there qrqp's QP solutions
are slightly infeasible, so the loops drift by a few newtons).
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import casadi as ca
import numpy as np
import pytest

from controller.nlp import condensing
from controller.nlp.formulation import (
    PARAMETER_NAMES,
    Formulation,
    FormulationSettings,
    RuntimeParameters,
)
from controller.nlp.solvers import QP_SOLVERS, make_backend
from controller.nmpc import NmpcController, StepStatus, simulate_closed_loop
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

PULSES = PulseTrain()


def _peaks(trajectory: hopping.Trajectory) -> np.ndarray:
    return hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)


@cache
def _closed_loop(qp: str, duration: float, plant: HoppingParameters | None = None,
                 iterations: int = 1) -> hopping.Trajectory:
    controller = NmpcController(configuration="default", solver="rti", deadline=None,
                                solver_options={"qp": qp, "max_iterations": iterations})
    try:
        trajectory = simulate_closed_loop(controller, duration, params=plant)
        assert controller.stats.failures == 0
    finally:
        controller.close()
    return trajectory


def _random_iterate(formulation: Formulation, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A loaded state (mid-stance, activated, actuator working) and a perturbed rollout."""
    rng = np.random.default_rng(seed)
    runtime = RuntimeParameters()
    standing = leg.fiber_state_to_force_state(leg.standing_state(runtime.model), runtime.model)
    measurement = np.append(standing, 0.0)
    measurement[0] = rng.uniform(800.0, 1800.0)
    measurement[2] = rng.uniform(-0.3, 0.3)
    measurement[3] = measurement[4] = rng.uniform(0.0, 1.0)
    p = formulation.parameter_vector(measurement, rng.uniform(0.0, 500.0), runtime)
    w = formulation.initial_guess(p, rng.uniform(0.0, 600.0, formulation.settings.horizon_steps))
    w += 0.02 * rng.standard_normal(w.size)
    w[formulation.layout.state[0]] = formulation.scale_state(p[0:5])
    return w, p


_PARTS: dict[int, tuple[ca.Function, condensing.CondensedLayout]] = {}


def _qp_parts(formulation: Formulation) -> tuple[ca.Function, condensing.CondensedLayout]:
    """(w, p) -> (dg/dw, g, the Gauss-Newton Hessian of f (sqpmethod's), df/dw) of the NLP, and
    the condensed layout (cached)."""
    if id(formulation) not in _PARTS:
        x, par = formulation.nlp["x"], formulation.nlp["p"]
        g, f = formulation.nlp["g"], formulation.nlp["f"]
        hess = formulation.gauss_newton_hessian(triangle=False)(x, par, 1.0, ca.DM.zeros(g.numel()))
        parts = ca.Function("parts", [x, par], [ca.jacobian(g, x), g, hess, ca.gradient(f, x)])
        _PARTS[id(formulation)] = (parts, condensing.condensed_qp_function(formulation)[1])
    return _PARTS[id(formulation)]


def _multiple_shooting_kkt_residual(formulation: Formulation, w: np.ndarray, p: np.ndarray,
                                    step: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray,
                                    u_max: float, bounds: tuple | None = None) -> float:
    """Largest violation of the KKT conditions of the full multiple-shooting Gauss-Newton QP
    (assembled here from the NLP) at the step w -> ``step`` with the solver's bound and
    inequality multipliers; the equality multipliers (costates), which the condensed solver does
    not form, are recovered from the stationarity rows of the states (a triangular system).
    An independent optimality certificate: no QP solver is involved (qrqp and HiGHS both
    mis-solve some of these cold-started QPs)."""
    parts, layout = _qp_parts(formulation)
    jac, gv, hess, grad = (np.array(ca.DM(v)) for v in parts(w, p))
    gv, grad = gv.ravel(), grad.ravel()
    lbx, ubx, lbg, ubg = formulation.bounds(u_max) if bounds is None else bounds
    d = step - w
    eq, ineq, states = layout.equality, layout.inequality, layout.dependent
    lam = np.zeros(gv.size)
    lam[ineq] = lam_g[ineq]
    partial = hess @ d + grad + jac.T @ lam + lam_x
    lam[eq] = np.linalg.solve(jac[np.ix_(eq, states)].T, -partial[states])
    stationarity = hess @ d + grad + jac.T @ lam + lam_x
    linear = gv + jac @ d
    primal = max(np.max(np.maximum(lbg - linear, 0.0)), np.max(np.maximum(linear - ubg, 0.0)),
                 np.max(np.maximum(lbx - step, 0.0)), np.max(np.maximum(step - ubx, 0.0)))
    # sign and complementarity: lam > 0 only at an active upper bound, < 0 at an active lower
    gap = 0.0
    for value, mult, low, high in ((step, lam_x, lbx, ubx), (linear, lam, lbg, ubg)):
        upper = np.where(mult > 0, mult * np.minimum(high - value, 1.0), 0.0)
        lower = np.where(mult < 0, -mult * np.minimum(value - low, 1.0), 0.0)
        gap = max(gap, float(np.max(np.abs(upper))), float(np.max(np.abs(lower))))
    return max(float(np.max(np.abs(stationarity)) / max(1.0, np.max(np.abs(grad)))), primal, gap)


def test_condensed_step_solves_the_multiple_shooting_qp():
    """From 20 iterates, the condensed step (generated condensing + dense QP solver, compiled)
    satisfies the KKT conditions of the multiple-shooting QP assembled independently from the
    NLP, to 1e-9."""
    formulation = Formulation()
    backend = make_backend("rti", formulation, qp="condensed")
    backend.set_actuator_force_max(1000.0)
    worst, active = 0.0, 0
    for seed in range(20):
        w, p = _random_iterate(formulation, seed)
        backend.p[:] = p
        backend.x0[:] = w
        backend.lam_x0[:] = 0.0
        backend.lam_g0[:] = 0.0
        assert backend.solve()
        worst = max(worst, _multiple_shooting_kkt_residual(formulation, w, p, backend.x,
                                                           backend.lam_x, backend.lam_g, 1000.0))
        u = formulation.controls(backend.x)
        active += bool(np.any(u < 1e-9) or np.any(u > 1000.0 - 1e-6)
                       or np.any(backend.lam_g[formulation.layout.soft] != 0.0))
    backend.close()
    print(f"\nKKT residual of the multiple-shooting QP: {worst:.1e} ({active} of 20 with active "
          "constraints)")
    assert active >= 5          # bounds or soft constraints active in a good part of the sample
    assert worst < 1e-9


def test_a_wrong_warm_start_gives_the_same_step():
    """The warm start only seeds the QP solver's working set: random multiplier signs (a guess
    that is not dual feasible, or dependent) give the same step as a cold start."""
    formulation = Formulation()
    backend = make_backend("rti", formulation, qp="condensed")
    backend.set_actuator_force_max(1000.0)
    rng = np.random.default_rng(7)
    for seed in range(10):
        w, p = _random_iterate(formulation, 100 + seed)
        backend.p[:] = p
        steps = []
        for lam_x, lam_g in ((np.zeros(backend.lam_x0.size), np.zeros(backend.lam_g0.size)),
                             (rng.standard_normal(backend.lam_x0.size),
                              rng.standard_normal(backend.lam_g0.size))):
            backend.x0[:] = w
            backend.lam_x0[:] = lam_x
            backend.lam_g0[:] = lam_g
            assert backend.solve()
            steps.append(backend.x.copy())
        np.testing.assert_allclose(steps[1], steps[0], atol=1e-9)
    backend.close()


def test_condensing_follows_the_layout_not_a_fixed_state_size():
    """Sizes come from Formulation.layout: another horizon gives another, consistent QP."""
    for n in (5, 15):
        formulation = Formulation(FormulationSettings(horizon_steps=n))
        function, layout = condensing.condensed_qp_function(formulation)
        n_state = formulation.layout.state.shape[1]
        assert layout.dependent.size == (n + 1) * n_state
        assert layout.n_free == formulation.layout.n_w - (n + 1) * n_state
        assert layout.n_inequality == formulation.layout.soft.size
        assert function.size1_out(0) == layout.n_free


def test_condensing_refuses_implicit_equalities():
    """An equality whose state coefficient is not 1 (not explicit shooting) is refused."""
    formulation = Formulation(FormulationSettings(horizon_steps=3))
    g = formulation.nlp["g"]
    formulation.nlp = {**formulation.nlp, "g": ca.vertcat(2 * g[0], g[1:])}
    with pytest.raises(ValueError, match="unit coefficient"):
        condensing.condensed_qp_function(formulation)


def test_closed_loop_matches_qrqp_at_every_step_over_4_s():
    """The acceptance test of the faster QP: tendon force within 0.1 N of the qrqp back-end's at
    every step of the 4 s default run, and the same hop peaks."""
    fast, base = _closed_loop("condensed", 4.0), _closed_loop("qrqp", 4.0)
    difference = np.max(np.abs(fast.tendon_force - base.tendon_force))
    print(f"\nmax |F_T(condensed) - F_T(qrqp)| = {difference:.2e} N; hop peaks "
          f"{np.round(_peaks(fast), 2).tolist()} N")
    assert difference < 0.1
    np.testing.assert_allclose(_peaks(fast), _peaks(base), atol=0.1)
    assert np.max(np.abs(fast.actuator_force - base.actuator_force)) < 0.1


MISMATCHED_PLANTS = {"body-weight-800": replace(HoppingParameters(), body_weight=800.0),
                     "degroote-plant": replace(HoppingParameters(), contraction_model="degroote")}


@pytest.mark.parametrize("name", list(MISMATCHED_PLANTS))
def test_mismatched_plants_same_peaks_and_no_harm_over_4_s(name):
    """On plants that are not the controller's model the two QP solvers' loops drift apart by a
    few newtons (qrqp returns slightly infeasible QP solutions there, see the next test), but
    the hop peaks agree within 1 % and the assisted peaks after the first hop stay below the
    unassisted ones (no harm)."""
    plant = MISMATCHED_PLANTS[name]
    fast, base = _closed_loop("condensed", 4.0, plant), _closed_loop("qrqp", 4.0, plant)
    free = simulate_closed_loop(None, 4.0, params=plant)
    p_fast, p_base, p_free = _peaks(fast), _peaks(base), _peaks(free)
    print(f"\n{name}: max |F_T(condensed) - F_T(qrqp)| = "
          f"{np.max(np.abs(fast.tendon_force - base.tendon_force)):.2f} N; peaks after the first hop "
          f"condensed {np.round(p_fast[1:], 1).tolist()}, qrqp {np.round(p_base[1:], 1).tolist()}, "
          f"unassisted {np.round(p_free[1:], 1).tolist()} N")
    np.testing.assert_allclose(p_fast, p_base, rtol=0.01)
    assert np.all(p_fast[1:] < p_free[1:])


def test_condensed_steps_solve_their_qp_where_qrqp_is_inexact():
    """Along a mismatched closed loop (body weight 800 N, 1.2 s), every 5th condensed step
    satisfies the KKT conditions of its multiple-shooting QP to 1e-9; qrqp's steps, checked the
    same way,
    are sometimes off (reported, not asserted: it is the baseline's inexactness that makes the
    mismatched loops drift apart)."""
    plant = MISMATCHED_PLANTS["body-weight-800"]
    worst = {}
    for qp in QP_SOLVERS:
        controller = NmpcController(configuration="default",
                                    solver="rti", deadline=None, solver_options={"qp": qp})
        backend, residuals, count = controller.backend, [], [0]

        def checked(inner, backend=backend, residuals=residuals, count=count,
                    controller=controller):
            x0, p = backend.x0.copy(), backend.p.copy()
            ok = inner()
            count[0] += 1
            if ok and count[0] % 5 == 0:
                residuals.append(_multiple_shooting_kkt_residual(
                    controller.formulation, x0, p, backend.x, backend.lam_x, backend.lam_g,
                    controller.runtime.actuator_force_max))
            return ok

        backend.solve_hook = checked
        simulate_closed_loop(controller, 1.2, params=plant)
        controller.close()
        worst[qp] = (max(residuals), int(np.sum(np.asarray(residuals) > 1e-6)), len(residuals))
    print(f"\nKKT residual (max, steps > 1e-6, steps checked): {worst}")
    assert worst["condensed"][0] < 1e-9


def test_random_cold_starts_condensed_exact_where_qrqp_reports_wrong_answers():
    """300 random cold-started states (benchmarks.solvers.random_problems, the benchmark's):
    every condensed step satisfies the KKT conditions of its multiple-shooting QP to 1e-9 and
    keeps 0 <= u <= u_max. qrqp, checked the same way, reports success on all of them while
    some of its answers are wrong (a KKT residual far above 1e-6, an input bound violated by
    newtons): the evidence behind docs/rti-solvers.md's finding, printed, not asserted."""
    from benchmarks.solvers import random_problems

    formulation = Formulation()
    lay = formulation.layout
    sizes = (lay.n_w, formulation.nlp["p"].numel(), lay.n_w, lay.n_w, lay.n_g, lay.n_g, lay.n_w,
             lay.n_g)
    records = random_problems(formulation, 300)
    summary = {}
    for qp in QP_SOLVERS:
        backend = make_backend("rti", formulation, qp=qp)
        backend.set_actuator_force_max(1000.0)
        successes, residuals, violations = 0, [], []
        for record in records:
            parts = np.split(record, np.cumsum(sizes)[:-1])
            for buffer, value in zip((backend.x0, backend.p, backend.lbx, backend.ubx, backend.lbg,
                                      backend.ubg, backend.lam_x0, backend.lam_g0), parts,
                                     strict=True):
                buffer[:] = value
            w, p = backend.x0.copy(), backend.p.copy()
            if not backend.solve():
                continue
            successes += 1
            u = formulation.controls(backend.x)
            violations.append(max(float(np.max(-u)), float(np.max(u - 1000.0)), 0.0))
            residuals.append(_multiple_shooting_kkt_residual(formulation, w, p, backend.x,
                                                             backend.lam_x, backend.lam_g, 1000.0))
        backend.close()
        residuals = np.asarray(residuals)
        summary[qp] = {"successes": successes, "kkt_max": float(residuals.max()),
                       "kkt_over_1e-6": int(np.sum(residuals > 1e-6)),
                       "u_bound_violation_max_N": max(violations)}
    print(f"\nrandom cold starts (300): {summary}")
    assert summary["condensed"]["successes"] == 300
    assert summary["condensed"]["kkt_max"] < 1e-9
    assert summary["condensed"]["u_bound_violation_max_N"] <= 1e-6


def test_actuator_aware_nmpc_condensed_exact_and_as_qrqp():
    """The actuator-aware NMPC (controller.configurations.variants: lag state, 8 x 1 + 6 x 5 ms, eliminated
    states, positive-work residuals in the Gauss-Newton Hessian) on a plant with a 20 ms lag
    that it is told: every 5th condensed step satisfies the KKT conditions of its
    multiple-shooting QP to 1e-9, no solve fails, and the hop peaks are qrqp's within 0.5 N."""
    from controller.configurations.variants import make_nmpc
    from cosim.studies.compare.library import ComparisonCase, evaluate, run_case

    case = ComparisonCase(actuator_time_constant=0.02)
    figures, residuals = {}, []
    for qp in QP_SOLVERS:
        controller = make_nmpc("actuator_aware", case.controller_model("actuator_aware"),
                               case.force_threshold, case.actuator_force_max, case.hop_frequency,
                               deadline=None, solver_options={"qp": qp})
        backend, count = controller.backend, [0]

        def checked(inner, backend=backend, count=count, controller=controller, qp=qp):
            x0, p = backend.x0.copy(), backend.p.copy()
            # the bounds as solved (the contact gate lowers the command's upper bound)
            bounds = (backend.lbx.copy(), backend.ubx.copy(), backend.lbg.copy(),
                      backend.ubg.copy())
            ok = inner()
            count[0] += 1
            if qp == "condensed" and ok and count[0] % 5 == 0:
                residuals.append(_multiple_shooting_kkt_residual(
                    controller.formulation, x0, p, backend.x, backend.lam_x, backend.lam_g,
                    controller.runtime.actuator_force_max, bounds))
            return ok

        backend.solve_hook = checked
        try:
            record = run_case(case, controller)
            assert controller.stats.failures == 0
        finally:
            controller.close()
        figures[qp] = evaluate(case, record)
    print(f"\nactuator-aware, 20 ms lag: KKT residual {max(residuals):.1e} over "
          f"{len(residuals)} steps; worst peak condensed {figures['condensed']['worst_peak_N']:.2f}"
          f" N, qrqp {figures['qrqp']['worst_peak_N']:.2f} N")
    assert len(residuals) > 100 and max(residuals) < 1e-9
    np.testing.assert_allclose(figures["condensed"]["hop_peaks_N"], figures["qrqp"]["hop_peaks_N"],
                               atol=0.5)


def test_converged_sqp_matches_qrqp():
    """max_iterations > 1 (iterated to convergence) agrees with qrqp's converged SQP (1.2 s)."""
    fast, base = _closed_loop("condensed", 1.2, None, 20), _closed_loop("qrqp", 1.2, None, 20)
    assert np.max(np.abs(fast.tendon_force - base.tendon_force)) < 0.1


@pytest.mark.parametrize("changes", [{"weight_u": 0.0}, {"actuator_force_max": 0.0}],
                         ids=["w_u=0", "u_max=0"])
def test_fixed_inputs_or_increment_cost_only_stay_safe(changes):
    """w_u = 0 (the input block of H is then w_du D'D plus semi-definite terms: still positive
    definite) and fixed inputs (u_max = 0: every input bound an equality): every step gives a
    finite force within [0, u_max], no solve fails, and the peaks are qrqp's."""
    runtime = replace(RuntimeParameters(), **changes)
    results = {}
    for qp in QP_SOLVERS:
        controller = NmpcController(configuration="default", runtime=runtime, solver="rti", deadline=None,
                                    solver_options={"qp": qp})
        trajectory = simulate_closed_loop(controller, 1.2)
        forces = trajectory.actuator_force
        assert np.all(np.isfinite(forces))
        assert np.all((forces >= 0.0) & (forces <= runtime.actuator_force_max))
        results[qp] = (trajectory, controller.stats.failures)
        controller.close()
    (fast, failures), (base, _) = results["condensed"], results["qrqp"]
    print(f"\n{changes}: condensed failures {failures}, peaks {np.round(_peaks(fast), 1).tolist()} "
          f"vs qrqp {np.round(_peaks(base), 1).tolist()} N")
    assert failures == 0
    np.testing.assert_allclose(_peaks(fast), _peaks(base), atol=1.0)


#: Weights whose QP is not strictly convex (rho_2 = 0 is outside RuntimeParameters' range).
SINGULAR_INPUT_BLOCK = [{"weight_u": 0.0, "weight_du": 0.0},
                        {"weight_u": 0.0, "weight_du": 0.0, "weight_force": 0.0}]


@pytest.mark.parametrize("changes", SINGULAR_INPUT_BLOCK, ids=["w_u=w_du=0", "no-input-cost"])
def test_condensed_refuses_weights_without_a_strictly_convex_qp(changes):
    """The dense QP solver needs a positive-definite H: the controller refuses such weights with
    a clear error, at construction and in set_runtime (keeping its weights); qrqp takes them.
    rho_2 = 0 is refused for every solver by its range."""
    with pytest.raises(ValueError, match=r"slack_weight_quadratic = 0.0 is out of range"):
        replace(RuntimeParameters(), slack_weight_quadratic=0.0)
    runtime = replace(RuntimeParameters(), **changes)
    with pytest.raises(ValueError, match="condensed QP's Hessian"):
        NmpcController(configuration="default", runtime=runtime, solver="rti", deadline=None, warm_up=False,
                       solver_options={"qp": "condensed"})
    controller = NmpcController(configuration="default", solver="rti", deadline=None, warm_up=False,
                                solver_options={"qp": "condensed"})
    with pytest.raises(ValueError, match="allowed with the condensed QP solver"):
        controller.set_runtime(runtime)
    assert controller.runtime == RuntimeParameters()
    controller.close()
    baseline = NmpcController(configuration="default",
                              runtime=runtime, solver="rti", deadline=None, warm_up=False,
                              solver_options={"qp": "qrqp"})
    baseline.close()


@pytest.mark.parametrize("changes", [{"slack_weight_quadratic": 0.0}, *SINGULAR_INPUT_BLOCK],
                         ids=["rho2=0", "w_u=w_du=0", "no-input-cost"])
def test_the_c_driver_refuses_a_singular_hessian(changes):
    """Past the Python checks (such weights written straight into p), the compiled solver's own
    Cholesky check refuses the QP: NMPC_RTI_NOT_CONVEX (4), a failed solve, nothing written to
    the outputs that could be applied."""
    formulation = Formulation()
    backend = make_backend("rti", formulation, qp="condensed")
    backend.set_actuator_force_max(1000.0)
    w, p = _random_iterate(formulation, 3)
    for name, value in changes.items():
        p[PARAMETER_NAMES.index(name)] = value
    backend.p[:] = p
    backend.x0[:] = w
    backend.x[:] = 0.0
    assert not backend.solve()
    assert backend.return_code == 4
    assert np.all(backend.x == 0.0)
    backend.close()


def test_non_finite_model_output_is_a_failure_not_a_nan():
    """A measurement that makes the linearisation non-finite is a solver failure (fallback), the
    command stays finite."""
    controller = NmpcController(configuration="default",
                                solver="rti", deadline=None, solver_options={"qp": "condensed"})
    result = controller.step([1e300, 0.3, 1e300, 0.5, 0.5])
    assert result.status in (StepStatus.SOLVER_FAILURE, StepStatus.OK)
    assert np.isfinite(result.actuator_force)
    assert 0.0 <= result.actuator_force <= controller.runtime.actuator_force_max
    controller.close()
