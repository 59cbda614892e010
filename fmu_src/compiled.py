"""A CasADi Function compiled to C once and called through ctypes on preallocated buffers.

Calling a CasADi Function from Python converts every argument to a DM and back (10-30 us per
call, more than the arithmetic of a plant step); the generated C called through ctypes with
numpy buffers costs about a microsecond. The library is built with the system C compiler on
first use and cached by the hash of the generated source (``compiled/`` in
:func:`fmu_src.cache.cache_root`; built by :func:`fmu_src.cache.shared_library`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from fmu_src.cache import cache_root, shared_library


def cache_directory() -> Path:
    """Where compiled Functions are kept (``compiled/`` in :func:`fmu_src.cache.cache_root`)."""
    return cache_root() / "compiled"


def compile_library(function: ca.Function, directory: Path | None = None) -> Path:
    """Generate C for ``function``, compile it (``-O2``) and return the shared library's path
    (:class:`fmu_src.cache.CompileError`, a RuntimeError, without a compiler or if it fails)."""
    compiler = "cc" if shutil.which("gcc") is None and shutil.which("cc") else "gcc"
    name = f"{function.name()}.c"
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator(name, {"with_header": False, "casadi_int": "long long int"})
        generator.add(function)
        generator.generate(tmp + os.sep)
        text = (Path(tmp) / name).read_text()
    digest = hashlib.sha256((text + ca.__version__).encode()).hexdigest()[:20]
    library = (directory or cache_directory()) / digest / f"{function.name()}.so"

    def write(folder: Path) -> list[Path]:
        (folder / name).write_text(text)
        return [folder / name]

    return shared_library(library, write, what=function.name(), compiler=compiler)


class CompiledFunction:
    """Call a compiled CasADi Function with dense inputs and outputs.

    ``__call__(*inputs)`` copies each input (scalar or array) into its buffer, runs the C code
    and returns the output buffers (views reused by the next call: copy what you keep).
    """

    def __init__(self, function: ca.Function, directory: Path | None = None) -> None:
        self.function = function
        self.path = compile_library(function, directory)
        self._lib = ctypes.CDLL(str(self.path))
        name = function.name()
        sizes = [ctypes.c_longlong() for _ in range(4)]
        work = self._lib[f"{name}_work"]
        work.restype = ctypes.c_int
        work(*[ctypes.byref(s) for s in sizes])
        n_arg, n_res, n_iw, n_w = (int(s.value) for s in sizes)
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i in range(function.n_in()):
            if function.nnz_in(i) != function.numel_in(i):
                raise ValueError(f"{name}: input {i} is sparse (only dense inputs are supported)")
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        voidp = ctypes.c_void_p
        self._arg = (voidp * max(n_arg, len(self.inputs)))(*[a.ctypes.data for a in self.inputs])
        self._res = (voidp * max(n_res, len(self.outputs)))(*[a.ctypes.data for a in self.outputs])
        self._call = self._lib[name]
        self._call.argtypes = [voidp, voidp, voidp, voidp, ctypes.c_int]
        self._call.restype = ctypes.c_int
        self._call_args = (ctypes.addressof(self._arg), ctypes.addressof(self._res),
                           self._iw.ctypes.data, self._w.ctypes.data, 0)

    @property
    def pointer_counts(self) -> tuple[int, int]:
        """How many argument and result pointers a call needs (sz_arg, sz_res)."""
        return len(self._arg), len(self._res)

    @property
    def work_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The integer and real work arrays (scratch of one call)."""
        return self._iw, self._w

    @property
    def entry_point(self) -> Callable[..., int]:
        """The generated C function (``int f(const double**, double**, long long*, double*,
        int)``), for C code that calls it directly."""
        return self._call

    def __call__(self, *inputs) -> list[np.ndarray]:
        for buffer, value in zip(self.inputs, inputs, strict=True):
            buffer[:] = value
        if self._call(*self._call_args) != 0:
            raise RuntimeError(f"{self.function.name()} returned an error")
        return self.outputs

    def evaluate(self) -> list[np.ndarray]:
        """Run on what the input buffers hold now (``self.inputs``, written by the caller in
        place: no copy); returns the output buffers."""
        if self._call(*self._call_args) != 0:
            raise RuntimeError(f"{self.function.name()} returned an error")
        return self.outputs
