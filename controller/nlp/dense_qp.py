"""Python binding of the dense QP solver ``controller/nlp/csrc/dense_qp.c`` (ctypes).

The condensed real-time iteration calls the solver from C (``csrc/nmpc_rti_condensed.c``); this
binding serves its tests and benchmarks: :class:`DenseQpSolver` compiles ``dense_qp.c`` once into
the solver cache (:func:`fmu_src.cache.cache_root`, keyed by the source digest and the
compiler) and solves

    min 1/2 x'Hx + g'x   s.t.   lb <= x <= ub,   lbA <= A x <= ubA

on numpy arrays, optionally warm-started from a multiplier guess (CasADi's sign convention:
> 0 the upper side active, < 0 the lower side).
"""

from __future__ import annotations

import ctypes
import hashlib
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np

from controller.nlp.solvers import SolverError
from fmu_src.cache import CompileError, cache_root, shared_library

CSRC_DIR = Path(__file__).resolve().parent / "csrc"
SOURCE_C = CSRC_DIR / "dense_qp.c"
SOURCE_H = CSRC_DIR / "dense_qp.h"
FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-DDENSE_QP_EXPORT")


class Status(IntEnum):
    """Return codes of ``dense_qp_solve`` (dense_qp.h)."""

    OPTIMAL = 0
    INFEASIBLE = 1
    ITERATION_LIMIT = 2
    NOT_CONVEX = 3
    BAD_DATA = 4
    NUMERICAL = 5


@dataclass(frozen=True)
class Result:
    """status, x [n], lam [n + m] (bounds then rows, CasADi's sign), working-set changes."""

    status: Status
    x: np.ndarray
    lam: np.ndarray
    iterations: int

    @property
    def optimal(self) -> bool:
        return self.status == Status.OPTIMAL


def source_digest() -> str:
    digest = hashlib.sha256()
    for path in (SOURCE_C, SOURCE_H):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def build_library(compiler: str = "gcc") -> Path:
    """The compiled solver (built into the cache on first use)."""
    key = hashlib.sha256(f"{source_digest()}\0{compiler}\0{' '.join(FLAGS)}".encode()).hexdigest()
    try:
        return shared_library(cache_root() / f"dense_qp-{key[:24]}.so", lambda _: [SOURCE_C],
                              what="the dense QP solver", compiler=compiler, flags=FLAGS)
    except CompileError as exc:
        raise SolverError(str(exc)) from None


class DenseQpSolver:
    """The C solver on numpy arrays (one workspace per instance, sized for the largest QP seen)."""

    def __init__(self, compiler: str = "gcc") -> None:
        self._lib = ctypes.CDLL(str(build_library(compiler)))
        pointer = np.ctypeslib.ndpointer
        real = pointer(np.float64, flags="C_CONTIGUOUS")
        self._solve = self._lib.dense_qp_solve_arrays
        self._solve.restype = ctypes.c_int
        self._solve.argtypes = [ctypes.c_int, ctypes.c_int, real, real, ctypes.c_void_p, real,
                                real, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                ctypes.c_int, real, real, real,
                                pointer(np.int32, flags="C_CONTIGUOUS"),
                                ctypes.POINTER(ctypes.c_int)]
        for name in ("dense_qp_work_reals", "dense_qp_work_ints"):
            getattr(self._lib, name).restype = ctypes.c_int
            getattr(self._lib, name).argtypes = [ctypes.c_int, ctypes.c_int]

    def work_sizes(self, n: int, m: int) -> tuple[int, int]:
        """(doubles, ints) of workspace for n variables and m rows."""
        return self._lib.dense_qp_work_reals(n, m), self._lib.dense_qp_work_ints(n, m)

    def solve(self, H, g, A=None, lb=None, ub=None, lbA=None, ubA=None, guess=None,
              max_iterations: int = 0) -> Result:
        """Solve the QP (None bounds: absent; ``guess``: n + m multipliers or None)."""
        H = np.ascontiguousarray(H, np.float64)
        n = H.shape[0]
        g = np.ascontiguousarray(g, np.float64).reshape(n)
        A = np.zeros((0, n)) if A is None else np.ascontiguousarray(A, np.float64).reshape(-1, n)
        m = A.shape[0]

        def vector(value, size, fill):
            if value is None:
                return np.full(size, fill)
            return np.ascontiguousarray(np.broadcast_to(np.asarray(value, np.float64), size))

        lb, ub = vector(lb, n, -np.inf), vector(ub, n, np.inf)
        lbA, ubA = vector(lbA, m, -np.inf), vector(ubA, m, np.inf)
        # column-major H: the transpose of the C-ordered array (H is symmetric, the C reads the
        # lower triangle, so pass H itself transposed to be exact for any input)
        h_col = np.ascontiguousarray(H.T)
        n_real, n_int = self.work_sizes(n, m)
        reals, ints = np.zeros(max(n_real, 1)), np.zeros(max(n_int, 1), np.int32)
        x, lam = np.zeros(n), np.zeros(n + m)
        guess_array = None if guess is None else np.ascontiguousarray(guess, np.float64).reshape(n + m)
        iterations = ctypes.c_int(0)

        def address(a):
            return None if a is None or a.size == 0 else a.ctypes.data

        status = self._solve(n, m, h_col, g, address(A), lb, ub, address(lbA), address(ubA),
                             address(guess_array), int(max_iterations), x, lam, reals, ints,
                             ctypes.byref(iterations))
        return Result(Status(status), x, lam, int(iterations.value))


__all__ = ["DenseQpSolver", "Result", "Status", "build_library", "source_digest"]
