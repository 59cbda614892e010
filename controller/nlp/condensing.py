"""Condensed real-time iteration: the states eliminated, a small dense QP solved in C.

The multiple-shooting NLP of :class:`controller.nlp.formulation.Formulation` splits its decision
vector w into the states x (``layout.state``) and the free variables y (every other entry: the
actuator forces and the slacks). Its equality constraints (the initial-state constraint and the
shooting gaps) determine the states: linearised at the iterate w̄,

    J_x dx + J_y dy + g_eq(w̄) = 0,    J_x unit lower triangular in stage order,

so dx = T dy + t by forward substitution (for explicit RK4 shooting this is the classical
condensing, T's blocks are products of the stage Jacobians). Substituted into the Gauss-Newton QP
that ``sqpmethod`` solves (the Gauss-Newton Hessian of f, its gradient, linearised inequalities
g_in), it leaves

    min  1/2 dy' H dy + f' dy   s.t.  lbx_y - ȳ <= dy <= ubx_y - ȳ,  lbg_in - c <= A dy <= ubg_in - c

with H = S' H_f S, f = S' (H_f s + grad f), A = J_in S, c = g_in(w̄) + J_in s, where w = w̄ + S dy + s.
The same QP as the multiple-shooting one (the elimination is exact), in N inputs + N slacks
instead of ~200 variables. H is positive definite when rho_2 > 0 (the slack block is
2 rho_2 fs^2 I) and w_u > 0 or w_du > 0 (the u block is w_u I + w_du D'D plus positive
semi-definite terms, with D the unit lower bidiagonal increment matrix: the previous force is
fixed), and the QP solver needs it (:func:`convexity_problem` refuses other weights; the C
solver also checks its Cholesky pivots and reports ``NMPC_RTI_NOT_CONVEX``).

Everything is derived from the Formulation's NLP expressions and its ``layout`` (sizes, which rows
are equalities): nothing here knows the model's state dimension. :func:`condensed_qp_function`
returns the CasADi Function (w̄, p) -> (H, f, A', c, T, t); ``csrc/nmpc_rti_condensed.c`` is the
C driver around it and the dense QP solver ``csrc/dense_qp.c`` (dual active set, written here,
:mod:`controller.nlp.dense_qp`) that exposes the ABI of a CasADi-generated ``nlpsol``
(x0 p lbx ubx lbg ubg lam_x0 lam_g0 -> x f g lam_x lam_g lam_p), so the ``rti`` back-end's ctypes
machinery and the native NMPC FMU call it exactly as they call the generated ``sqpmethod``.
:func:`constants_header` writes the index maps the driver needs.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from controller.nlp.formulation import Formulation

#: The C sources: the driver (``nmpc_rti_condensed.c``/``.h``) and the QP solver (``dense_qp``).
CSRC_DIR = Path(__file__).resolve().parent / "csrc"
DRIVER_C = "nmpc_rti_condensed.c"
DRIVER_H = "nmpc_rti_condensed.h"
QP_C = "dense_qp.c"
QP_H = "dense_qp.h"
CONSTANTS_H = "nmpc_rti_condensed_constants.h"
#: Name of the generated condensing Function (the driver calls it by this name).
CONDENSE_NAME = "nmpc_condense"


@dataclass(frozen=True)
class CondensedLayout:
    """Index maps between the NLP and the condensed QP.

    Attributes:
        free: w indices of the QP variables y, in w order (the controls and slacks).
        dependent: w indices of the states, in the order of the rows of T (stage order).
        equality: g rows that determine the states (initial state, then the gaps).
        inequality: g rows kept as the QP's general constraints (the soft force bounds).
        t_colind, t_row: compressed-column sparsity of T (n_dependent x n_free).
    """

    free: np.ndarray
    dependent: np.ndarray
    equality: np.ndarray
    inequality: np.ndarray
    t_colind: np.ndarray
    t_row: np.ndarray

    @property
    def n_free(self) -> int:
        return int(self.free.size)

    @property
    def n_inequality(self) -> int:
        return int(self.inequality.size)


def _split(formulation: Formulation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    lay = formulation.layout
    dependent = lay.state.ravel()
    free = np.setdiff1d(np.arange(lay.n_w), dependent)
    lbx, ubx, lbg, ubg = formulation.bounds(1.0)
    if np.any(np.isfinite(lbx[dependent])) or np.any(np.isfinite(ubx[dependent])):
        raise ValueError("condensing needs free states (a state bound would be a general "
                         "constraint of the condensed QP, which this builder does not form)")
    equality = np.concatenate([np.ravel(lay.initial), np.ravel(lay.gap)])
    is_equality = lbg == ubg
    if equality.size != dependent.size or set(equality) != set(np.flatnonzero(is_equality)):
        raise ValueError("condensing needs one equality constraint per state (the initial state "
                         "and the shooting gaps), and no other equality")
    inequality = np.flatnonzero(~is_equality)
    return free, dependent, equality, inequality


def condensed_qp_function(formulation: Formulation) -> tuple[ca.Function, CondensedLayout]:
    """(w̄, p) -> (H [n_y x n_y], f [n_y], A' [n_y x n_in], c [n_in], T [sparse], t [n_x]) of the
    condensed Gauss-Newton QP at the iterate w̄ (see the module docstring), and its layout."""
    free, dependent, equality, inequality = _split(formulation)
    nlp = formulation.nlp
    w, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
    n_w, n_y, n_x = w.numel(), free.size, dependent.size
    jac = ca.jacobian(g, w)
    jx = jac[equality.tolist(), dependent.tolist()]
    jy = jac[equality.tolist(), free.tolist()]
    g_eq = g[equality.tolist()]
    rows, cols = (np.asarray(v) for v in jx.sparsity().get_triplet())
    if np.any(cols > rows):
        raise ValueError("the shooting gaps are not in stage order (their state Jacobian is not "
                         "lower triangular): condensing needs explicit shooting")
    for i in range(n_x):
        if not jx[i, i].is_one():
            raise ValueError(f"equality row {int(equality[i])} does not have a unit coefficient "
                             f"on state w[{int(dependent[i])}]: condensing needs explicit shooting")
    # forward substitution dx_i = -(g_i + J_y[i] dy + sum_{j<i} J_x[i, j] dx_j), row by row
    below = [[] for _ in range(n_x)]
    for r, c in zip(rows, cols, strict=True):
        if c < r:
            below[r].append(int(c))
    t_rows, t_off = [], []
    for i in range(n_x):
        row = -jy[i, :]
        off = -g_eq[i]
        for j in below[i]:
            coefficient = jx[i, j]
            row = row - coefficient * t_rows[j]
            off = off - coefficient * t_off[j]
        t_rows.append(row)
        t_off.append(off)
    big_t = ca.vertcat(*t_rows)
    small_t = ca.vertcat(*t_off)
    # w = w̄ + S dy + s
    s_mat = ca.SX(n_w, n_y)
    s_mat[dependent.tolist(), :] = big_t
    s_mat[free.tolist(), :] = ca.SX.eye(n_y)
    s_vec = ca.SX(n_w, 1)
    s_vec[dependent.tolist()] = small_t
    # the Gauss-Newton Hessian of the cost, as sqpmethod gets it (exact for the quadratic terms,
    # 2 w J'J for the positive-power residuals)
    hess_f = formulation.gauss_newton_hessian(triangle=False)(w, p, 1.0, ca.DM.zeros(g.numel()))
    grad_f = ca.gradient(f, w)
    hess = ca.mtimes([s_mat.T, hess_f, s_mat])
    grad = ca.mtimes(s_mat.T, ca.mtimes(hess_f, s_vec) + grad_f)
    j_in = jac[inequality.tolist(), :]
    a_mat = ca.mtimes(j_in, s_mat)
    c_in = g[inequality.tolist()] + ca.mtimes(j_in, s_vec)
    function = ca.Function(CONDENSE_NAME, [w, p],
                           [ca.densify(hess), ca.densify(grad), ca.densify(a_mat.T),
                            ca.densify(c_in), big_t, ca.densify(small_t)],
                           ["w", "p"], ["H", "f", "At", "c", "T", "t"], {"cse": True})
    sp = function.sparsity_out(4)
    layout = CondensedLayout(free, dependent, equality, inequality,
                             np.asarray(sp.colind(), int), np.asarray(sp.row(), int))
    return function, layout


def _c_array(name: str, values) -> str:
    values = [int(v) for v in values]
    return (f"static const int {name}[{max(len(values), 1)}] = "
            f"{{{', '.join(map(str, values)) or '0'}}};")


def constants_header(formulation: Formulation, function: ca.Function, layout: CondensedLayout,
                     max_iterations: int, tolerance: float, qp_max_iterations: int) -> str:
    """``nmpc_rti_condensed_constants.h``: sizes, index maps and settings of the driver."""
    lay = formulation.layout
    lines = [
        f"/* {CONSTANTS_H}: generated by controller/nlp/condensing.py from",
        " * controller.nlp.formulation.Formulation. Do not edit. */",
        "#ifndef NMPC_RTI_CONDENSED_CONSTANTS_H", "#define NMPC_RTI_CONDENSED_CONSTANTS_H", "",
        f"#define RTI_N_W {lay.n_w}",
        f"#define RTI_N_G {lay.n_g}",
        f"#define RTI_N_P {formulation.nlp['p'].numel()}",
        f"#define RTI_N_Y {layout.n_free}",
        f"#define RTI_N_X {layout.dependent.size}",
        f"#define RTI_N_IN {max(layout.n_inequality, 0)}",
        f"#define RTI_T_NNZ {int(layout.t_row.size)}",
        f"#define RTI_CONDENSE_SZ_ARG {function.sz_arg()}",
        f"#define RTI_CONDENSE_SZ_RES {function.sz_res()}",
        f"#define RTI_CONDENSE_SZ_IW {function.sz_iw()}",
        f"#define RTI_CONDENSE_SZ_W {function.sz_w()}",
        f"#define RTI_MAX_ITERATIONS {int(max_iterations)}",
        f"#define RTI_TOLERANCE {float(tolerance)!r}",
        f"#define RTI_QP_MAX_ITERATIONS {int(qp_max_iterations)}",
        f"#define RTI_SZ_W_EXPECTED {driver_work_size(function, layout)}",
        "",
        "/* w indices of the QP variables y, of the states (rows of T), g rows of the inequalities */",
        _c_array("RTI_FREE", layout.free),
        _c_array("RTI_DEPENDENT", layout.dependent),
        _c_array("RTI_EQUALITY", layout.equality),
        _c_array("RTI_INEQUALITY", layout.inequality),
        "/* compressed-column sparsity of T */",
        _c_array("RTI_T_COLIND", layout.t_colind),
        _c_array("RTI_T_ROW", layout.t_row),
        "", "#endif", "",
    ]
    return "\n".join(lines)




def c_sources() -> list[Path]:
    """The hand-written C the condensed solver is compiled from (besides the generated files)."""
    return [CSRC_DIR / name for name in (DRIVER_C, DRIVER_H, QP_C, QP_H)]


def source_digest() -> str:
    """SHA-256 over the driver and the QP solver (part of the compiled solver's cache key)."""
    digest = hashlib.sha256()
    for path in c_sources():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def convexity_problem(weight_u: float, weight_du: float, slack_weight_quadratic: float) -> str | None:
    """Why the condensed QP's Hessian would not be positive definite for these cost weights
    (None: it is). The dense QP solver needs a strictly convex QP: rho_2 > 0 makes the slack
    block positive definite (its range in RuntimeParameters excludes 0), w_u > 0 or w_du > 0 the
    input block (see the module docstring); qrqp also solves the QP without the latter."""
    if not slack_weight_quadratic > 0.0:   # (RuntimeParameters refuses it too)
        return (f"slack_weight_quadratic = {slack_weight_quadratic!r} leaves the condensed QP's "
                "Hessian singular in the slacks (allowed: > 0)")
    if not (weight_u > 0.0 or weight_du > 0.0):
        return (f"weight_u = {weight_u!r} and weight_du = {weight_du!r} leave the condensed QP's "
                "Hessian without a positive-definite input block (allowed with the condensed QP "
                "solver: weight_u > 0 or weight_du > 0; qrqp accepts both 0)")
    return None


def generate_sources(formulation: Formulation, directory: Path, max_iterations: int,
                     tolerance: float, qp_max_iterations: int,
                     prefix: str = "nmpc_condense_casadi") -> tuple[str, str]:
    """Write the generated condensing C (``prefix.c``, ``prefix.h``) and the driver's constants
    header into ``directory``; returns the generated file names. The driver and the QP solver
    are compiled from :data:`CSRC_DIR` (``-I`` it)."""
    function, layout = condensed_qp_function(formulation)
    generator = ca.CodeGenerator(f"{prefix}.c", {"with_header": True, "casadi_real": "double",
                                                  "casadi_int": "long long int"})
    generator.add(function)
    generator.generate(str(directory) + os.sep)
    (Path(directory) / CONSTANTS_H).write_text(
        constants_header(formulation, function, layout, max_iterations, tolerance,
                         qp_max_iterations), encoding="utf-8")
    return f"{prefix}.c", f"{prefix}.h"


__all__ = ["CONDENSE_NAME", "CONSTANTS_H", "CSRC_DIR", "DRIVER_C", "DRIVER_H", "QP_C", "QP_H",
           "CondensedLayout", "c_sources", "condensed_qp_function", "constants_header",
           "convexity_problem", "dense_qp_work_reals", "driver_files", "driver_work_size",
           "generate_sources", "source_digest"]


def driver_work_size(function: ca.Function, layout: CondensedLayout) -> int:
    """Doubles of scratch the driver needs (its ``SZ_W``; the C checks this number): the condensed
    QP's data, bounds and solution, the QP solver's workspace and the condensing's own."""
    n_y, n_in, n_x = layout.n_free, layout.n_inequality, layout.dependent.size
    n_qp = n_y + n_in
    return (n_y * n_y + n_y + n_y * n_in + n_in + int(layout.t_row.size) + n_x + 2 * n_qp + n_y
            + n_qp + dense_qp_work_reals(n_y, n_in) + function.sz_w())


def dense_qp_work_reals(n: int, m: int) -> int:
    """Doubles of workspace of ``csrc/dense_qp.c`` for n variables and m rows: its
    ``DENSE_QP_WORK_REALS`` (the driver's static check and tests/test_dense_qp.py compare)."""
    k = min(n, m)   # DENSE_QP_MAX_ROWS
    return 2 * n * n + (n + k) * k + 8 * n + 4 * (n + m) + m + 3 * k


def driver_files() -> dict[str, Path]:
    """Every C file the driver is compiled from besides the generated ones (name -> path), flat."""
    return {path.name: path for path in c_sources()}
