"""The dense QP solver ``controller/nlp/csrc/dense_qp.c`` (dual active set) on its own.

Reference: CasADi's ``qpoases`` conic plugin (qpOASES, an independent active-set solver, used as a
library at test time only) and the KKT conditions checked here in numpy; infeasibility is
certified independently by scipy's HiGHS LP (``linprog``) on the constraints alone.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import linprog

from controller.nlp import dense_qp
from controller.nlp.dense_qp import DenseQpSolver, Status

CSRC = Path(dense_qp.__file__).resolve().parent / "csrc"


@pytest.fixture(scope="module")
def solver() -> DenseQpSolver:
    return DenseQpSolver()


@cache
def _qpoases(n: int, m: int) -> ca.Function:
    return ca.conic("reference", "qpoases", {"h": ca.DM.ones(n, n).sparsity(),
                                             "a": ca.DM.ones(m, n).sparsity()},
                    {"printLevel": "none", "error_on_fail": False})


def _reference(H, g, A, lb, ub, lbA, ubA) -> np.ndarray | None:
    """qpOASES' solution, or None where it reports a failure."""
    conic = _qpoases(H.shape[0], A.shape[0])
    result = conic(h=H, g=g, a=A, lbx=lb, ubx=ub, lba=lbA, uba=ubA)
    return np.array(result["x"]).ravel() if conic.stats()["success"] else None


def _violation(x, A, lb, ub, lbA, ubA) -> float:
    ax = A @ x
    return float(max(np.max(lb - x, initial=0.0), np.max(x - ub, initial=0.0),
                     np.max(lbA - ax, initial=0.0), np.max(ax - ubA, initial=0.0)))


def _kkt_residual(H, g, A, lb, ub, lbA, ubA, x, lam) -> float:
    """Largest violation of the KKT conditions at (x, lam) in CasADi's sign convention:
    stationarity (relative to 1 + max |g|), primal feasibility, multiplier sign and
    complementarity (lam > 0 only at an active upper side, < 0 at an active lower side)."""
    n = g.size
    lam_x, lam_a = lam[:n], lam[n:]
    stationarity = np.max(np.abs(H @ x + g + lam_x + A.T @ lam_a)) / (1.0 + np.max(np.abs(g)))
    gap = 0.0
    for value, mult, low, high in ((x, lam_x, lb, ub), (A @ x, lam_a, lbA, ubA)):
        upper = np.where(mult > 0, mult * np.minimum(high - value, 1.0), 0.0)
        lower = np.where(mult < 0, -mult * np.minimum(value - low, 1.0), 0.0)
        gap = max(gap, float(np.max(np.abs(upper), initial=0.0)),
                  float(np.max(np.abs(lower), initial=0.0)))
    return max(float(stationarity), _violation(x, A, lb, ub, lbA, ubA), gap)


def _feasible(A, lb, ub, lbA, ubA) -> bool:
    """Independent feasibility certificate: HiGHS' LP with a zero objective."""
    n = lb.size
    rows_up, rows_low = np.isfinite(ubA), np.isfinite(lbA)
    a_ub = np.vstack([A[rows_up], -A[rows_low]]) if A.shape[0] else None
    b_ub = np.concatenate([ubA[rows_up], -lbA[rows_low]]) if A.shape[0] else None
    bounds = [(lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
              for lo, hi in zip(lb, ub, strict=True)]
    result = linprog(np.zeros(n), A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    assert result.status in (0, 2), result.message   # 0 feasible, 2 infeasible
    return result.status == 0


def _random_qp(rng: np.random.Generator, n: int, m: int):
    """A strictly convex QP (condition number up to 1e6, sometimes a separable block like the
    slacks of soft constraints) with one- and two-sided bounds and rows, a few equalities and
    fixed variables, sparse rows; feasible by construction (x0 satisfies everything)."""
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    H = q @ np.diag(np.logspace(0.0, -rng.uniform(0.0, 6.0), n)) @ q.T
    H = 0.5 * (H + H.T)
    if rng.random() < 0.3:
        k = n // 2
        H[k:, :] = 0.0
        H[:, k:] = 0.0
        H[np.arange(k, n), np.arange(k, n)] = rng.uniform(0.1, 1.0, n - k)
    g = rng.standard_normal(n) * 10.0 ** rng.uniform(-1.0, 2.0)
    A = rng.standard_normal((m, n)) * (rng.random((m, n)) < rng.uniform(0.2, 1.0))
    x0 = 2.0 * rng.standard_normal(n)
    lb, ub = x0 - rng.exponential(1.0, n), x0 + rng.exponential(1.0, n)
    lb[rng.random(n) < 0.2] = -np.inf
    ub[rng.random(n) < 0.2] = np.inf
    fixed = rng.random(n) < 0.05
    lb[fixed] = ub[fixed] = x0[fixed]
    ax = A @ x0
    lbA, ubA = ax - rng.exponential(0.5, m), ax + rng.exponential(0.5, m)
    lbA[rng.random(m) < 0.4] = -np.inf
    ubA[rng.random(m) < 0.4] = np.inf
    equal = rng.random(m) < 0.05
    lbA[equal] = ubA[equal] = ax[equal]
    return H, g, A, lb, ub, lbA, ubA


def _check_finite(result) -> None:
    assert np.all(np.isfinite(result.x)) and np.all(np.isfinite(result.lam))


def test_work_size_formula_of_the_driver_is_the_c_macro(solver):
    """controller.nlp.condensing sizes the driver's scratch with it (the driver also checks it)."""
    from controller.nlp import condensing

    for n, m in ((1, 0), (1, 5), (30, 15), (15, 30), (7, 7), (40, 0)):
        assert solver.work_sizes(n, m)[0] == condensing.dense_qp_work_reals(n, m)


def test_random_strictly_convex_qps_match_qpoases(solver):
    """300 random QPs (n <= 30, m <= 45): optimal, the KKT conditions hold to 1e-9, and the
    solution is qpOASES' (the optimum of a strictly convex QP is unique)."""
    rng = np.random.default_rng(18)
    worst_kkt, worst_x, compared, active = 0.0, 0.0, 0, 0
    for _ in range(300):
        n, m = int(rng.integers(1, 31)), int(rng.integers(1, 46))
        qp = _random_qp(rng, n, m)
        result = solver.solve(*qp)
        _check_finite(result)
        assert result.status == Status.OPTIMAL
        worst_kkt = max(worst_kkt, _kkt_residual(*qp, result.x, result.lam))
        active += int(np.count_nonzero(result.lam))
        reference = _reference(*qp)
        if reference is not None and _violation(reference, *qp[2:]) < 1e-7:
            compared += 1
            worst_x = max(worst_x, float(np.max(np.abs(result.x - reference))
                                         / (1.0 + np.max(np.abs(reference)))))
    print(f"\nKKT residual {worst_kkt:.1e}, |x - x_qpOASES| {worst_x:.1e} over {compared} QPs, "
          f"{active} active constraints")
    assert worst_kkt < 1e-9
    assert compared >= 280 and worst_x < 1e-7
    assert active > 1000   # bounds and rows are active in earnest


def test_degenerate_vertices_and_dependent_rows(solver):
    """A known optimum x* where more constraints are active than there are variables (a primal
    degenerate vertex), with duplicated, scaled and summed rows, a row that repeats a bound,
    zero rows and weakly active constraints (multiplier 0): the solver finds x*, cold and from
    random working-set guesses."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(2, 20))
        m = int(rng.integers(n, 2 * n + 5))
        M = rng.standard_normal((n, n))
        H = M @ M.T + 0.05 * np.eye(n)
        x_star = rng.standard_normal(n)
        A = rng.standard_normal((m, n))
        A[-1] = 2.0 * A[0]
        A[-2] = A[1] + A[2]
        A[-3] = np.eye(n)[0]        # the same normal as the bound on x_0
        if m > 4:
            A[-4] = 0.0             # 0 in [lbA, ubA]
        ax = A @ x_star
        lbA, ubA = ax.copy(), np.full(m, np.inf)     # every row active at x*
        lbA[m - 4 if m > 4 else 0] = min(lbA[m - 4 if m > 4 else 0], 0.0)
        lb = np.where(rng.random(n) < 0.5, x_star, x_star - 1.0)
        lb[0] = x_star[0]
        ub = np.full(n, np.inf)
        # g such that x* is optimal with nonnegative multipliers on a random subset (others 0:
        # weakly active)
        mu = np.maximum(rng.standard_normal(m), 0.0) * (rng.random(m) < 0.5)
        if m > 4:
            mu[m - 4] = 0.0
        nu = np.where(lb == x_star, np.maximum(rng.standard_normal(n), 0.0), 0.0)
        g = -H @ x_star + A.T @ mu + nu
        qp = (H, g, A, lb, ub, lbA, ubA)
        for guess in (None, rng.standard_normal(n + m)):
            result = solver.solve(*qp, guess=guess)
            _check_finite(result)
            assert result.status == Status.OPTIMAL
            assert _kkt_residual(*qp, result.x, result.lam) < 1e-9
            np.testing.assert_allclose(result.x, x_star, atol=1e-7)


def test_equalities_and_fixed_variables(solver):
    """lb == ub rows and variables are equalities (free-sign multipliers); a variable fixed by
    its bounds is the case u_max = 0 of the NMPC."""
    rng = np.random.default_rng(3)
    for _ in range(100):
        n, m = int(rng.integers(2, 15)), int(rng.integers(1, 8))
        M = rng.standard_normal((n, n))
        H = M @ M.T + 0.1 * np.eye(n)
        g = 3.0 * rng.standard_normal(n)
        A = rng.standard_normal((m, n))
        x0 = rng.standard_normal(n)
        lb, ub = x0 - 1.0, x0 + 1.0
        lb[: n // 2] = ub[: n // 2] = x0[: n // 2]
        lbA = ubA = A @ x0
        qp = (H, g, A, lb, ub, lbA, ubA)
        result = solver.solve(*qp)
        if not _feasible(A, lb, ub, lbA, ubA):   # more equalities than free variables
            assert result.status == Status.INFEASIBLE
            continue
        assert result.status == Status.OPTIMAL
        assert _kkt_residual(*qp, result.x, result.lam) < 1e-9
        np.testing.assert_allclose(result.x[: n // 2], x0[: n // 2], atol=0)


@pytest.mark.parametrize("case", ["lb>ub", "row-outside-box", "contradicting-rows",
                                  "inconsistent-equalities", "zero-row",
                                  "infinite-lower-bound"])
def test_constructed_infeasible_qps_report_infeasible(solver, case):
    rng = np.random.default_rng(11)
    n, m = 6, 4
    H = np.eye(n) + 0.1 * np.ones((n, n))
    g = rng.standard_normal(n)
    A = rng.standard_normal((m, n))
    lb, ub = -np.ones(n), np.ones(n)
    lbA, ubA = np.full(m, -np.inf), np.full(m, np.inf)
    if case == "lb>ub":
        lb[2], ub[2] = 1.0, 0.5
    elif case == "row-outside-box":
        lbA[0] = np.abs(A[0]).sum() + 0.01
    elif case == "contradicting-rows":
        A[1] = -0.5 * A[0]
        lbA[0], lbA[1] = 1.0, 0.0          # a'x >= 1 and a'x <= 0
        lb[:], ub[:] = -10.0, 10.0
    elif case == "inconsistent-equalities":
        A[2] = A[0] + A[1]
        lbA[:3] = ubA[:3] = [0.1, 0.2, 0.4]
        lb[:], ub[:] = -np.inf, np.inf
    elif case == "zero-row":
        A[3] = 0.0
        lbA[3] = 0.5
    elif case == "infinite-lower-bound":
        lbA[1] = np.inf
    if case != "infinite-lower-bound":   # (a'x >= +inf: no LP needed)
        assert not _feasible(A, lb, ub, lbA, ubA)
    result = solver.solve(H, g, A, lb, ub, lbA, ubA)
    _check_finite(result)
    assert result.status == Status.INFEASIBLE


def test_random_infeasible_qps_never_report_optimal(solver):
    """Random QPs with one row's window moved away (infeasible where HiGHS says so): the
    infeasible ones report INFEASIBLE, the feasible ones are solved."""
    rng = np.random.default_rng(19)
    infeasible = 0
    for _ in range(300):
        n, m = int(rng.integers(1, 25)), int(rng.integers(1, 30))
        H, g, A, lb, ub, lbA, ubA = _random_qp(rng, n, m)
        j = int(rng.integers(0, m))
        lbA[j] = A[j] @ np.clip(np.zeros(n), lb, ub) + rng.exponential(3.0) * np.abs(A[j]).sum()
        ubA[j] = lbA[j] + 0.1
        result = solver.solve(H, g, A, lb, ub, lbA, ubA)
        _check_finite(result)
        if _feasible(A, lb, ub, lbA, ubA):
            assert result.status == Status.OPTIMAL
            assert _kkt_residual(H, g, A, lb, ub, lbA, ubA, result.x, result.lam) < 1e-9
        else:
            infeasible += 1
            assert result.status == Status.INFEASIBLE
    assert infeasible > 100


def test_hot_start_from_the_previous_active_set(solver):
    """The previous solution's multipliers name the working set: the same QP needs no working-
    set change (but where more equalities than variables fill the working set); a perturbed QP
    (gradient and bounds moved, as between RTI samples) gives the cold start's solution in far
    fewer iterations; a random guess still gives it."""
    rng = np.random.default_rng(5)
    cold_iterations, warm_iterations, repeated = [], [], []
    for _ in range(200):
        n, m = int(rng.integers(2, 31)), int(rng.integers(1, 46))
        qp = _random_qp(rng, n, m)
        first = solver.solve(*qp)
        assert first.status == Status.OPTIMAL
        again = solver.solve(*qp, guess=first.lam)
        assert again.status == Status.OPTIMAL and again.iterations <= first.iterations
        repeated.append(again.iterations)
        np.testing.assert_allclose(again.x, first.x, atol=1e-12, rtol=1e-12)
        H, g, A, lb, ub, lbA, ubA = qp
        moved = (H, g + 1e-2 * np.max(np.abs(g)) * rng.standard_normal(n), A,
                 lb + 1e-3 * rng.standard_normal(n) * (lb < ub), ub, lbA, ubA)
        cold = solver.solve(*moved)
        if cold.status != Status.OPTIMAL:     # the moved bounds may cut off the feasible set
            continue
        for guess in (first.lam, rng.standard_normal(n + m)):
            warm = solver.solve(*moved, guess=guess)
            assert warm.status == Status.OPTIMAL
            np.testing.assert_allclose(warm.x, cold.x, atol=1e-8 * (1.0 + np.max(np.abs(cold.x))))
        cold_iterations.append(cold.iterations)
        warm_iterations.append(solver.solve(*moved, guess=first.lam).iterations)
    print(f"\nmean working-set changes: cold {np.mean(cold_iterations):.1f}, "
          f"hot {np.mean(warm_iterations):.1f}")
    assert np.mean(np.asarray(repeated) == 0) > 0.97
    assert np.mean(warm_iterations) < 0.25 * np.mean(cold_iterations)


@pytest.mark.parametrize("case", ["indefinite", "singular", "zero-diagonal", "zero"])
def test_non_convex_qps_are_refused(solver, case):
    n = 4
    H = {"indefinite": np.diag([1.0, 1.0, -1.0, 1.0]),
         "singular": np.ones((n, n)),
         "zero-diagonal": np.diag([1.0, 0.0, 1.0, 1.0]),
         "zero": np.zeros((n, n))}[case]
    result = solver.solve(H, np.ones(n), np.ones((1, n)), -np.ones(n), np.ones(n), [-1.0], [1.0])
    _check_finite(result)
    assert result.status == Status.NOT_CONVEX


@pytest.mark.parametrize(("where", "value"), [("H", np.nan), ("H", np.inf), ("g", np.nan),
                                               ("g", -np.inf), ("A", np.nan), ("A", np.inf),
                                               ("lb", np.nan), ("ubA", np.nan)])
def test_non_finite_data_is_bad_data_and_writes_zeros(solver, where, value):
    """(An infinite bound is no bound; NaN is refused everywhere.)"""
    n = 3
    data = {"H": np.eye(n), "g": np.ones(n), "A": np.ones((2, n)), "lb": -np.ones(n),
            "ub": np.ones(n), "lbA": -np.ones(2), "ubA": np.ones(2)}
    data[where] = data[where].copy()
    data[where].flat[0] = value
    result = solver.solve(data["H"], data["g"], data["A"], data["lb"], data["ub"], data["lbA"],
                          data["ubA"])
    assert result.status == Status.BAD_DATA
    assert np.all(result.x == 0.0) and np.all(result.lam == 0.0)


def test_iteration_cap_is_a_failure_with_a_finite_iterate(solver):
    rng = np.random.default_rng(2)
    qp = _random_qp(rng, 30, 40)
    full = solver.solve(*qp)
    assert full.status == Status.OPTIMAL and full.iterations > 3
    capped = solver.solve(*qp, max_iterations=2)
    _check_finite(capped)
    assert capped.status == Status.ITERATION_LIMIT and capped.iterations == 3


@pytest.mark.parametrize("compiler", ["gcc", "x86_64-w64-mingw32-gcc"])
def test_solver_and_driver_compile_warning_free(compiler, tmp_path):
    """C99, -Wall -Wextra -pedantic -Wconversion clean with the system compiler and MinGW-w64
    (the win64 DLLs of the native FMU); the driver with a stand-in constants header."""
    if shutil.which(compiler) is None:
        pytest.skip(f"{compiler} not found")
    flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Wshadow", "-Werror", "-c"]
    out = subprocess.run([compiler, *flags, "-Wconversion", str(CSRC / "dense_qp.c"), "-o",
                          str(tmp_path / "qp.o")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    from controller.nlp import condensing
    from controller.nlp.formulation import Formulation, FormulationSettings

    formulation = Formulation(FormulationSettings(horizon_steps=3))
    condensing.generate_sources(formulation, tmp_path, 1, 1e-6, 20)
    out = subprocess.run([compiler, *flags, "-Wno-unused-parameter", f"-I{tmp_path}", f"-I{CSRC}",
                          str(CSRC / "nmpc_rti_condensed.c"), "-o", str(tmp_path / "driver.o")],
                         capture_output=True, text=True, env={**os.environ, "LC_ALL": "C"})
    assert out.returncode == 0, out.stderr
