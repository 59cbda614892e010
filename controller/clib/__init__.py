"""The C library of the robust NMPC's mechanisms (``controller/clib/csrc``), for Python.

The bottom layer of :mod:`controller` (it imports nothing of it).

Every mechanism of the robust configuration that keeps a state from sample to sample is written
once, in C (``csrc/<mechanism>.c``/``.h``; ``csrc/estimation.h`` says how they are built), and
run from that one source by both controller FMUs: the native FMU compiles the files, the
PythonFMU controller calls them through this binding. :func:`library` compiles every ``.c``
file of the folder into one shared library in the solver cache (:func:`fmu_src.cache.cache_root`,
keyed by the sources' digest, the compiler and the flags) on first use.

The Python classes of the mechanisms (:mod:`controller.estimation`,
:mod:`controller.excitation`) check the settings, fill the C settings struct and keep the C
state in a buffer of its size (:class:`CState`: a snapshot is a copy of its bytes). Model
equations stay CasADi expressions: a mechanism that needs one gets the generated function as
an :class:`EstFunction` (:func:`c_function`).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fmu_src.cache import CompileError, cache_root, shared_library
from fmu_src.compiled import CompiledFunction

CSRC_DIR = Path(__file__).resolve().parent / "csrc"
#: -ffp-contract=off: no fused multiply-adds, so every platform rounds as Python does.
FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared")


class CLibraryError(RuntimeError):
    """One of the controller's C libraries cannot be built or loaded (no C compiler, or it
    fails): every controller configuration and solver runs on them."""


class EstimationLibraryError(CLibraryError):
    """The mechanisms' C library cannot be built (no C compiler, or it fails)."""


#: What to do without a compiler (appended to the message).
COMPILER_HINT = ("install gcc; the controller's C code is compiled once, on first use, and "
                 "reused from the cache")


def source_files() -> list[Path]:
    """The library's C sources and headers, sorted."""
    return sorted([*CSRC_DIR.glob("*.c"), *CSRC_DIR.glob("*.h")])


def files_digest(files: list[Path]) -> str:
    """SHA-256 of the names and contents of ``files`` (what a compiled library is keyed by)."""
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def source_digest() -> str:
    return files_digest(source_files())


def compiled_library(name: str, files: list[Path], what: str, compiler: str = "gcc") -> Path:
    """The shared library ``name`` compiled from the ``.c`` files among ``files`` (their folders
    on the include path) with :data:`FLAGS`, built into the cache on first use and keyed by the
    files' digest, the compiler and the flags (:class:`fmu_src.cache.CompileError` without a
    compiler or if it fails). The mechanisms' library and the NMPC core
    (:mod:`controller.nlp.nmpc_core`) are built so."""
    key = hashlib.sha256(f"{files_digest(files)}\0{compiler}\0{' '.join(FLAGS)}".encode()).hexdigest()
    sources = [path for path in files if path.suffix == ".c"]
    folders = sorted({path.parent for path in files})
    return shared_library(cache_root() / f"{name}-{key[:24]}.so", lambda _: sources, what=what,
                          compiler=compiler, flags=FLAGS, include_dirs=folders,
                          hint=COMPILER_HINT)


def build_library(compiler: str = "gcc") -> Path:
    """The compiled library (built into the cache on first use)."""
    try:
        return compiled_library("estimation", source_files(), "the robust NMPC's mechanisms",
                                compiler)
    except CompileError as exc:
        raise EstimationLibraryError(str(exc)) from None


@functools.cache
def library() -> ctypes.CDLL:
    """The loaded library (one per process)."""
    return ctypes.CDLL(str(build_library()))


def declare(name: str, restype, *argtypes) -> Callable[..., object]:
    """The library's function ``name`` with its C signature."""
    function = getattr(library(), name)
    function.restype = restype
    function.argtypes = list(argtypes)
    return function


def check_mirror(size_function: str, mirror: type[ctypes.Structure]) -> None:
    """EstimationLibraryError unless the ctypes ``mirror`` of a C struct has the size the C
    function ``size_function`` (``long f(void)``: the struct's ``sizeof``) reports: a binding's
    copy of a header's layout must be the compiler's."""
    theirs = declare(size_function, ctypes.c_long)()
    if theirs != ctypes.sizeof(mirror):
        raise EstimationLibraryError(f"{size_function}: {theirs} bytes in C, "
                                     f"{ctypes.sizeof(mirror)} in its Python mirror "
                                     f"{mirror.__name__} (allowed: equal; the header changed)")


class EstFunction(ctypes.Structure):
    """``EstFunction`` of ``csrc/estimation.h``: a generated function and its arrays."""

    _fields_ = [("eval", ctypes.c_void_p), ("arg", ctypes.c_void_p), ("res", ctypes.c_void_p),
                ("iw", ctypes.c_void_p), ("w", ctypes.c_void_p)]


class CFunction:
    """An :class:`EstFunction` for a compiled CasADi Function, with the arrays it points to
    (kept alive here). It has its own argument and result pointer arrays (the C code writes
    them; the :class:`~fmu_src.compiled.CompiledFunction`'s own stay as they are) and shares
    its work arrays (scratch, used by one call at a time)."""

    def __init__(self, compiled: CompiledFunction) -> None:
        self.compiled = compiled
        n_arg, n_res = compiled.pointer_counts
        self._arg = (ctypes.c_void_p * n_arg)()
        self._res = (ctypes.c_void_p * n_res)()
        iw, w = compiled.work_arrays
        self.struct = EstFunction(ctypes.cast(compiled.entry_point, ctypes.c_void_p).value,
                                  ctypes.addressof(self._arg), ctypes.addressof(self._res),
                                  iw.ctypes.data, w.ctypes.data)
        self._work = (iw, w)

    @property
    def pointer(self) -> object:
        """``const EstFunction *`` for the C calls (a ctypes pointer)."""
        return ctypes.pointer(self.struct)


def c_function(compiled: CompiledFunction) -> CFunction:
    """``compiled`` as an EstFunction for the mechanisms' C code."""
    return CFunction(compiled)


def snapshot_bytes(state: bytes | bytearray | np.ndarray) -> bytes:
    """A mechanism snapshot's bytes (a snapshot is a 1-d uint8 array: the FMU state format keeps
    arrays; bytes are taken too). ValueError for anything else."""
    if isinstance(state, np.ndarray):
        if state.dtype != np.uint8 or state.ndim != 1:
            raise ValueError(f"state: a {state.dtype} array of shape {state.shape} (allowed: the "
                             "1-d uint8 array of a snapshot)")
        return state.tobytes()
    if isinstance(state, (bytes, bytearray)):
        return bytes(state)
    raise ValueError(f"state: a {type(state).__name__} (allowed: a snapshot, a uint8 array)")


class CState:
    """A mechanism's C state struct in a buffer of its size (``size`` bytes, from the library's
    ``<name>_state_size``): :meth:`snapshot` copies its bytes into a uint8 array (what the FMU
    state format carries), :meth:`restore` writes them back.

    A state handed back by a host is untrusted (``docs/security.md``): ``check``, the
    mechanism's C validation (``int <name>_state_check(const void *state)``, 0 if every count
    and index is within its struct's limits), runs on the restored bytes, and a refused state
    leaves the previous one in place (ValueError).
    """

    def __init__(self, size: int, check: Callable[[ctypes.c_void_p], int] | None = None) -> None:
        self.buffer = ctypes.create_string_buffer(int(size))
        self._check = check

    @property
    def pointer(self) -> ctypes.c_void_p:
        return ctypes.cast(self.buffer, ctypes.c_void_p)

    def snapshot(self) -> np.ndarray:
        return np.frombuffer(self.buffer.raw, dtype=np.uint8).copy()

    def restore(self, state: bytes | np.ndarray) -> None:
        if isinstance(state, np.ndarray) and state.dtype != np.uint8:
            raise ValueError(f"state has dtype {state.dtype} (allowed: uint8, a snapshot of this "
                             "mechanism)")
        data = state.tobytes() if isinstance(state, np.ndarray) else bytes(state)
        if len(data) != len(self.buffer):
            raise ValueError(f"state has {len(data)} bytes (allowed: {len(self.buffer)}, "
                             "a snapshot of this mechanism)")
        previous = self.buffer.raw
        ctypes.memmove(self.buffer, data, len(data))
        if self._check is not None and self._check(self.pointer) != 0:
            ctypes.memmove(self.buffer, previous, len(previous))
            raise ValueError("state: a count or an index is outside its limits (allowed: a "
                             "snapshot of this mechanism)")


__all__ = ["CFunction", "CLibraryError", "COMPILER_HINT", "CSRC_DIR", "CState", "EstFunction",
           "EstimationLibraryError", "FLAGS", "build_library", "c_function", "check_mirror",
           "compiled_library", "declare", "files_digest", "library", "snapshot_bytes",
           "source_digest", "source_files"]
