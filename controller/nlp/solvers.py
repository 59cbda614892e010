"""Solver back-ends for the NMPC's NLP (:class:`controller.nlp.formulation.Formulation`).

- ``ipopt``: CasADi + IPOPT (interior point, exact Hessian), the paper's solver. The reference:
  about 10 ms per solve here, so not real-time at 1 kHz.
- ``rti``: CasADi ``sqpmethod`` + ``qrqp`` with the Gauss-Newton Hessian (exact for this
  least-squares cost), the whole solver generated as C, compiled once with the system C compiler
  (``-O3``) and called through ctypes on preallocated numpy buffers, so a call costs no Python ->
  CasADi conversion. ``max_iterations = 1`` is the real-time iteration (one full SQP step per
  sample, warm-started by shifting); larger values iterate to convergence. Its QP solver is
  ``qp``: ``"qrqp"`` (the baseline, CasADi's sparse active-set QP on the multiple-shooting QP)
  or ``"condensed"`` (the default: the states condensed out and the dense QP in the inputs and
  slacks solved by the project's dual active-set solver ``controller/nlp/csrc/dense_qp.c``,
  :mod:`controller.nlp.condensing`; the same QP, same iterate, several times faster; it needs a
  strictly convex QP, :func:`controller.nlp.condensing.convexity_problem`). Both libraries have the
  ABI of the generated nlpsol, so the ctypes machinery below serves both.

Compiled solvers are cached in ``$TENDON_FORCE_NMPC_CACHE``, else ``$XDG_CACHE_HOME/tendon-force-nmpc``,
else ``~/.cache/tendon-force-nmpc``, as ``<sha256>.so`` keyed by the NLP's expression graph, the
solver options, the CasADi version and the compiler flags. A build writes into a private temporary
directory and renames the finished library into place, so concurrent builds are safe.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from controller.nlp.formulation import Formulation
from controller.nlp.nmpc_core import CoreProblem
from fmu_src.cache import CompileError, announce, cache_root, shared_library
from fmu_src.compiled import CompiledFunction

BACKENDS = ("rti", "ipopt")
#: QP solvers of the ``rti`` back-end (the first is the default).
QP_SOLVERS = ("condensed", "qrqp")
#: Bump when the code generation below changes in a way the fingerprint does not see.
CODEGEN_REVISION = "1"
COMPILER_FLAGS = ("-O3", "-fPIC", "-shared", "-DCASADI_MAX_NUM_THREADS=64")
_SOLVER_NAME = "nmpc_solver"
_N_IN, _N_OUT = 8, 6   # nlpsol: x0 p lbx ubx lbg ubg lam_x0 lam_g0 -> x f g lam_x lam_g lam_p


class SolverError(RuntimeError):
    """A solver could not be built or loaded."""


class Backend(ABC):
    """One solver for a :class:`Formulation`: ``solve`` fills :attr:`x`, :attr:`lam_x`, :attr:`lam_g`.

    The caller writes the parameter vector into :attr:`p` and chooses the initial iterate with
    :meth:`warm_start` (shift the last solution by one interval) or :meth:`cold_start`.

    Attributes:
        name: back-end name (one of :data:`BACKENDS`).
        real_time: True if the back-end is meant to run inside the 1 ms loop.
    """

    name = ""
    real_time = False

    def __init__(self, formulation: Formulation) -> None:
        self.formulation = formulation
        lay = formulation.layout
        self.p = np.zeros(formulation.nlp["p"].numel())
        self.x0 = np.zeros(lay.n_w)
        self.lam_x0 = np.zeros(lay.n_w)
        self.lam_g0 = np.zeros(lay.n_g)
        self.x = np.zeros(lay.n_w)
        self.g = np.zeros(lay.n_g)
        self.lam_x = np.zeros(lay.n_w)
        self.lam_g = np.zeros(lay.n_g)
        self.f = np.zeros(1)
        self.lbx, self.ubx, self.lbg, self.ubg = formulation.bounds(1000.0)
        self.has_solution = False
        self._core_problem: CoreProblem | None = None
        #: a wrapper around every raw solve (None: none): it gets the raw solve, calls it and
        #: returns its success; tests and benchmarks record or check the problems so
        self.solve_hook: Callable[[Callable[[], bool]], bool] | None = None

    def set_actuator_force_max(self, actuator_force_max: float) -> None:
        """Upper bound of the actuator force [N] for the following solves."""
        _, ubx, _, _ = self.formulation.bounds(actuator_force_max)
        self.ubx[:] = ubx   # in place: the compiled solver holds pointers to these buffers

    def set_actuator_force_rate_limit(self, actuator_force_rate_limit: float) -> None:
        """The bound R [N/s] on each command change for the following solves (0: none;
        structures with ``actuator_rate_limit``, :meth:`Formulation.bounds`)."""
        _, _, lbg, ubg = self.formulation.bounds(1.0, actuator_force_rate_limit)
        self.lbg[:] = lbg   # in place, as ubx
        self.ubg[:] = ubg

    @property
    def core_problem(self) -> CoreProblem:
        """This back-end's NLP as the NMPC core takes it (:class:`controller.nlp.nmpc_core.
        CoreProblem`: its buffers, the layout, the compiled rollout and one-interval step, its
        solve), built on first use; the core's warm and cold start and the NMPC's sample run
        on it."""
        if self._core_problem is None:
            f = self.formulation
            self._core_problem = CoreProblem(f, self, CompiledFunction(f.rollout_function),
                                             CompiledFunction(f.step_function))
        return self._core_problem

    def cold_start(self) -> None:
        """Initial iterate from a model rollout of :attr:`p` with the previous force held (the
        NMPC core's cold start), zero multipliers."""
        self.core_problem.cold_start()

    def warm_start(self) -> bool:
        """Initial iterate = last solution shifted by one interval (primal and dual: the NMPC
        core's warm start); falls back to :meth:`cold_start` if there is none. Returns True if
        it was shifted."""
        if not self.has_solution:
            self.cold_start()
            return False
        self.core_problem.warm_start()
        return True

    def forget(self) -> None:
        """Drop the last solution (the next :meth:`warm_start` is a cold start)."""
        self.has_solution = False

    def solve(self) -> bool:
        """Solve from the current initial iterate; True if the solver reports success and the
        result is finite."""
        hook = self.solve_hook
        ok = (self._solve() if hook is None else hook(self._solve)) and bool(
            np.all(np.isfinite(self.x)))
        self.has_solution = ok
        return ok

    @abstractmethod
    def _solve(self) -> bool: ...

    def c_solver(self) -> tuple[int, int, int, int, int, int] | None:
        """The compiled solver for C callers (the NMPC core): (entry point, argument pointer
        table, result pointer table, integer work, real work, memory index) as addresses; None
        if the back-end has none (the core then calls :meth:`solve` back)."""
        return None

    def direct_solve(self) -> bool:
        """True if a C caller may call :meth:`c_solver`'s entry point itself now: there is one,
        and :meth:`solve` wraps nothing around it (no :attr:`solve_hook`, no replaced
        ``_solve``: tests and benchmarks that watch or fake the solves are called back)."""
        return False

    def close(self) -> None:  # noqa: B027 - only the compiled back-end holds native resources
        """Release native resources (idempotent)."""

    def check_runtime(self, weight_u: float, weight_du: float,  # noqa: B027 - most accept all
                      slack_weight_quadratic: float) -> None:
        """Raise ValueError if this back-end cannot solve the NLP with these cost weights."""


# -------------------------------------------------------------------------------------------------
# IPOPT reference
# -------------------------------------------------------------------------------------------------

class IpoptBackend(Backend):
    """CasADi + IPOPT, exact Hessian, IPOPT's default algorithm settings (the paper's solver).

    Args:
        formulation: the NLP.
        tolerance: IPOPT ``tol`` (1e-8 is IPOPT's default; parity tests use 1e-10).
        max_iterations: IPOPT ``max_iter``.
    """

    name = "ipopt"
    real_time = False

    def __init__(self, formulation: Formulation, tolerance: float = 1e-8,
                 max_iterations: int = 200) -> None:
        super().__init__(formulation)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.tol": float(tolerance), "ipopt.max_iter": int(max_iterations)}
        self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", formulation.nlp, opts)
        self.return_status = ""
        self.iterations = 0

    def _solve(self) -> bool:
        r = self.solver(x0=self.x0, p=self.p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg,
                        ubg=self.ubg, lam_x0=self.lam_x0, lam_g0=self.lam_g0)
        self.x[:] = np.asarray(r["x"]).ravel()
        self.g[:] = np.asarray(r["g"]).ravel()
        self.lam_x[:] = np.asarray(r["lam_x"]).ravel()
        self.lam_g[:] = np.asarray(r["lam_g"]).ravel()
        self.f[0] = float(r["f"])
        stats = self.solver.stats()
        self.return_status = stats.get("return_status", "")
        self.iterations = int(stats.get("iter_count", 0))
        return bool(stats.get("success", False))


# -------------------------------------------------------------------------------------------------
# Code-generated SQP / RTI
# -------------------------------------------------------------------------------------------------

def sqp_options(formulation: Formulation, max_iterations: int, tolerance: float,
                qp_max_iterations: int) -> dict:
    """The ``sqpmethod`` + ``qrqp`` options of the qrqp back-end (also what the native NMPC
    generates its qrqp solver with)."""
    return {
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False,
                          "max_iter": int(qp_max_iterations)},
        "hess_lag": formulation.gauss_newton_hessian(triangle=False),
        "max_iter": int(max_iterations),
        # full Newton steps (no merit line search): the real-time iteration as in acados' SQP_RTI;
        # the line-searched step was slower and no better in the closed loop
        "max_iter_ls": 0,
        "tol_pr": float(tolerance), "tol_du": float(tolerance),
        "calc_lam_p": False,
        "print_header": False, "print_iteration": False, "print_time": False,
        "print_status": False, "error_on_fail": False,
    }


def compiled_solver_path(formulation: Formulation, max_iterations: int, tolerance: float,
                         qp_max_iterations: int, compiler: str = "gcc",
                         qp: str = QP_SOLVERS[0]) -> tuple[Path, str]:
    """(path of the cached library, its cache key) for these settings; nothing is built."""
    digest = hashlib.sha256()
    parts = [CODEGEN_REVISION, ca.__version__, formulation.fingerprint(), repr(max_iterations),
             repr(float(tolerance)), repr(qp_max_iterations), compiler, " ".join(COMPILER_FLAGS)]
    if qp != "qrqp":   # (the qrqp key is the one it always was)
        parts += [qp, _condensed_source_digest()]
    for part in parts:
        digest.update(part.encode())
        digest.update(b"\0")
    key = digest.hexdigest()[:24]
    return cache_root() / f"{_SOLVER_NAME}-{key}.so", key


def build_compiled_solver(formulation: Formulation, max_iterations: int = 1, tolerance: float = 1e-6,
                          qp_max_iterations: int = 200, compiler: str = "gcc",
                          qp: str = QP_SOLVERS[0]) -> Path:
    """Return the cached solver library, generating and compiling it first if needed."""
    if qp not in QP_SOLVERS:
        raise ValueError(f"qp = {qp!r} is unknown (allowed: {', '.join(QP_SOLVERS)})")
    path, _ = compiled_solver_path(formulation, max_iterations, tolerance, qp_max_iterations,
                                   compiler, qp)

    def announce_build() -> None:
        announce(f"compiling the NMPC's real-time solver with {compiler} (first use of these "
                 f"settings: about 10-20 s; cached in {path.parent})")

    if qp == "condensed":
        from controller.nlp import condensing

        def write(folder: Path) -> list[Path]:
            generated, _ = condensing.generate_sources(formulation, folder, max_iterations,
                                                       tolerance, qp_max_iterations)
            return [folder / generated, condensing.CSRC_DIR / condensing.DRIVER_C,
                    condensing.CSRC_DIR / condensing.QP_C]

        include_dirs: tuple[Path, ...] = (condensing.CSRC_DIR,)
    else:
        def write(folder: Path) -> list[Path]:
            solver = ca.nlpsol(_SOLVER_NAME, "sqpmethod", formulation.nlp,
                               sqp_options(formulation, max_iterations, tolerance,
                                            qp_max_iterations))
            generator = ca.CodeGenerator(f"{_SOLVER_NAME}.c", {"with_header": False})
            generator.add(solver)
            generator.generate(str(folder) + os.sep)
            return [folder / f"{_SOLVER_NAME}.c"]

        include_dirs = ()
    try:
        return shared_library(path, write, what="the 'rti' solver", compiler=compiler,
                              flags=COMPILER_FLAGS, include_dirs=include_dirs,
                              hint="install gcc, or use solver 'ipopt'",
                              before_compiling=announce_build)
    except CompileError as exc:
        raise SolverError(str(exc)) from None


def _condensed_source_digest() -> str:
    from controller.nlp import condensing

    return condensing.source_digest()


class CompiledSqpBackend(Backend):
    """Code-generated ``sqpmethod`` + ``qrqp`` (Gauss-Newton), or the condensed iteration with
    the dense QP solver (``qp="condensed"``), called through ctypes.

    Args:
        formulation: the NLP.
        max_iterations: SQP iterations per solve; 1 = real-time iteration (default).
        tolerance: primal and dual tolerance when iterating to convergence (``condensed``: the
            step size at which the iteration stops).
        qp_max_iterations: active-set iteration cap of the QP solver (bounds the worst-case time).
        compiler: the C compiler on PATH.
        qp: QP solver, one of :data:`QP_SOLVERS`.
    """

    name = "rti"
    real_time = True

    def __init__(self, formulation: Formulation, max_iterations: int = 1, tolerance: float = 1e-6,
                 qp_max_iterations: int = 200, compiler: str = "gcc", qp: str = QP_SOLVERS[0]) -> None:
        super().__init__(formulation)
        self.max_iterations = int(max_iterations)
        self.qp = qp
        self.path = build_compiled_solver(formulation, max_iterations, tolerance, qp_max_iterations,
                                          compiler, qp)
        lib = ctypes.CDLL(str(self.path))
        self._lib = lib
        c_int_p = ctypes.POINTER(ctypes.c_longlong)
        if lib[f"{_SOLVER_NAME}_casadi_int_size"]() != 8 or lib[f"{_SOLVER_NAME}_casadi_real_size"]() != 8:
            raise SolverError(f"{self.path}: unexpected casadi_int/casadi_real size")
        sizes = [ctypes.c_longlong() for _ in range(4)]
        lib[f"{_SOLVER_NAME}_work"].argtypes = [c_int_p] * 4
        lib[f"{_SOLVER_NAME}_work"](*[ctypes.byref(s) for s in sizes])
        n_arg, n_res, n_iw, n_w = (s.value for s in sizes)
        self._iw = np.zeros(n_iw, dtype=np.int64)
        self._w = np.zeros(n_w)
        lib[f"{_SOLVER_NAME}_incref"]()
        self._mem = int(lib[f"{_SOLVER_NAME}_checkout"]())
        if self._mem < 0:
            lib[f"{_SOLVER_NAME}_decref"]()
            raise SolverError(f"{self.path}: no free solver memory (too many instances)")
        inputs = [self.x0, self.p, self.lbx, self.ubx, self.lbg, self.ubg, self.lam_x0, self.lam_g0]
        outputs = [self.x, self.f, self.g, self.lam_x, self.lam_g, None]   # lam_p not computed
        for a in inputs + outputs:
            if a is not None and not (a.flags.c_contiguous and a.dtype == np.float64):
                raise SolverError("solver buffers must be contiguous float64 arrays")
        voidp = ctypes.c_void_p
        # pointer tables to the numpy buffers, built once: a call passes four addresses
        self._arg = (voidp * max(n_arg, _N_IN))(*[a.ctypes.data for a in inputs])
        self._res = (voidp * max(n_res, _N_OUT))(*[0 if a is None else a.ctypes.data for a in outputs])
        fn = lib[_SOLVER_NAME]
        fn.argtypes = [voidp, voidp, voidp, voidp, ctypes.c_int]
        fn.restype = ctypes.c_int
        self._fn = fn
        self._call_args = (ctypes.addressof(self._arg), ctypes.addressof(self._res),
                           self._iw.ctypes.data, self._w.ctypes.data, self._mem)
        self.return_code = 0

    def check_runtime(self, weight_u: float, weight_du: float,
                      slack_weight_quadratic: float) -> None:
        if self.qp == "condensed":
            from controller.nlp import condensing

            problem = condensing.convexity_problem(weight_u, weight_du, slack_weight_quadratic)
            if problem:
                raise ValueError(problem)

    def c_solver(self) -> tuple[int, int, int, int, int, int] | None:
        if self._fn is None:
            raise SolverError("solver is closed")
        entry = ctypes.cast(self._fn, ctypes.c_void_p).value
        return (entry, *self._call_args)

    def direct_solve(self) -> bool:
        return self._fn is not None and self.solve_hook is None and "_solve" not in vars(self)

    def _solve(self) -> bool:
        if self._fn is None:
            raise SolverError("solver is closed")
        self.return_code = self._fn(*self._call_args)
        return self.return_code == 0

    def close(self) -> None:
        if getattr(self, "_fn", None) is not None:
            self._lib[f"{_SOLVER_NAME}_release"](self._mem)
            self._lib[f"{_SOLVER_NAME}_decref"]()
            self._fn = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def make_backend(name: str, formulation: Formulation, **options) -> Backend:
    """Back-end by name: ``"rti"`` (:class:`CompiledSqpBackend`) or ``"ipopt"`` (:class:`IpoptBackend`)."""
    if name == "rti":
        return CompiledSqpBackend(formulation, **options)
    if name == "ipopt":
        return IpoptBackend(formulation, **options)
    raise ValueError(f"solver = {name!r} is unknown (allowed: {', '.join(BACKENDS)})")
