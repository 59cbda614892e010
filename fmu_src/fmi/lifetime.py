"""When CasADi objects die in a process that hosts the project's FMUs.

A C host (the FMU Compliance Checker, OMSimulator, Simulink, Dymola) that does not call
PythonFMU's ``finalizePythonInterpreter`` ends like this: ``exit()`` runs the C++ static
destructors in reverse order of construction, so CasADi's (built when ``casadi`` was first
imported) run before PythonFMU's ``PyState``, whose destructor then runs ``Py_FinalizeEx``.
Every CasADi object Python still holds at that point is destroyed by the interpreter's final
garbage collection, after CasADi's statics, and ``casadi::BinarySX::~BinarySX`` calls through a
null pointer (SIGSEGV, exit 139). A Python host finalises the interpreter before ``exit()``, so
it never sees this. The rule that follows: **no CasADi object may be destroyed during interpreter
finalisation.** Three parts keep it:

1. Instances: :func:`track` counts an FMU instance (``fmu_src.fmi.slave.SafeSlave`` does it
   for every instance) until :func:`retire` is called for it (at ``fmi2Terminate`` and at a
   refused initialisation, after which FMI 2.0 allows no further call) or it is
   deallocated (``fmi2FreeInstance`` and ``fmi2Reset`` drop PythonFMU's reference; the base
   class keeps instances free of reference cycles so that this frees them at once).
2. Process-wide caches: a module-level cache that may hold CasADi objects is declared with
   :func:`process_cache` (a ``functools.lru_cache`` that is registered here). When the last
   tracked instance goes, every registered cache is cleared and the garbage collector runs (CasADi
   objects also sit in reference cycles, e.g. closures of scipy's root finders), so a process
   that has freed its instances holds no CasADi object of ours; the next instance builds them
   again.
3. The exit guarantee: when the first instance is tracked, ``exit()`` is made to set a flag
   (one more C exit handler, run before the static destructors of everything loaded earlier)
   and a hook is registered that runs first in ``Py_FinalizeEx`` (``atexit``). If the flag is
   set, the finalisation runs inside ``exit()`` after the static destructors: the hook then
   gives every CasADi object still alive, and every extension module, one extra reference, so
   the finalisation destroys none of them (the operating system reclaims the memory). Only what
   a host leaves behind is kept this way (an instance it never freed, e.g. after ``fmi2Fatal``,
   when FMI 2.0 forbids any further call); parts 1 and 2 leave no CasADi object. The modules
   matter on their own: scipy's ``_uarray`` (loaded by ``scipy.optimize``) releases an exception
   type in its static destructor and again in its module's ``m_free``, a heap corruption that
   crashed OMSimulator at exit now and then, with or without CasADi.
   With ``TENDON_FORCE_NMPC_EXIT_REPORT=1`` the hook writes one line to stderr saying how many
   CasADi objects and live instances it found (the tests check that a C host leaves none).

Standard library only: it must import where casadi is missing.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import gc
import os
import sys
import weakref
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: Environment variable: write what the exit hook found to stderr.
EXIT_REPORT_VARIABLE = "TENDON_FORCE_NMPC_EXIT_REPORT"

# live instances: id -> weak reference (the reference identifies the entry: ids are reused)
_live: dict[int, weakref.ref] = {}
# registered caches (weakly: PythonFMU re-runs a slave module's body at every fmi2Instantiate,
# and the caches that body defines again are garbage at once)
_caches: weakref.WeakSet = weakref.WeakSet()
_releasing = False
_exit_hook_installed = False
_tracked_ever = 0


def process_cache(maxsize: int | None = 128) -> Callable[[F], F]:
    """``functools.lru_cache(maxsize)`` whose entries are dropped when the last FMU instance of
    the process goes (use it for every module-level cache that may hold CasADi objects)."""

    def decorate(function: F) -> F:
        cached = functools.lru_cache(maxsize=maxsize)(function)
        _caches.add(cached)
        return cached  # type: ignore[return-value]

    return decorate


def registered_caches() -> list[Any]:
    """The live caches declared with :func:`process_cache`."""
    return list(_caches)


def clear_process_caches() -> int:
    """Clear every registered cache; returns how many entries were dropped."""
    dropped = 0
    for cache in list(_caches):
        dropped += cache.cache_info().currsize
        cache.cache_clear()
    return dropped


def live_instances() -> int:
    """FMU instances tracked and neither retired nor deallocated."""
    return len(_live)


def track(instance: object) -> None:
    """Count ``instance`` as live until :func:`retire` or its deallocation."""
    global _tracked_ever
    key = id(instance)
    _live[key] = weakref.ref(instance, functools.partial(_deallocated, key))
    _tracked_ever += 1
    _install_exit_hook()


def retire(instance: object) -> None:
    """``instance`` holds no CasADi object any more and will not step again (idempotent)."""
    _finalise_before_static_destructors()
    entry = _live.get(id(instance))
    if entry is not None and entry() is instance:
        del _live[id(instance)]
        _after_departure()


def _deallocated(key: int, reference: weakref.ref) -> None:
    if _live.get(key) is reference:
        del _live[key]
        _after_departure()


def _after_departure() -> None:
    global _releasing
    if _live or _releasing:
        return
    _releasing = True
    try:
        clear_process_caches()
        # and the CasADi objects in reference cycles (scipy's root finders leave closures
        # that hold the Functions they call): collected now, while CasADi works
        gc.collect()
    except Exception:  # noqa: BLE001 - runs inside fmi2FreeInstance: nothing may escape
        pass
    finally:
        _releasing = False


# ---------------------------------------------------------------------------------------------
# The exit guarantee
# ---------------------------------------------------------------------------------------------

def casadi_objects() -> list[Any]:
    """Every CasADi object (SWIG proxy) the garbage collector knows of, in this process."""
    if "casadi" not in sys.modules:
        return []
    return [o for o in gc.get_objects() if type(o).__module__ == "casadi.casadi"]


def _install_exit_hook() -> None:
    global _exit_hook_installed
    if not _exit_hook_installed:
        _watch_process_exit()
        atexit.register(_keep_survivors)
        _exit_hook_installed = True
    _finalise_before_static_destructors()


# ---------------------------------------------------------------------------------------------
# PythonFMU's own exit bug in a C host (its issue #229)
# ---------------------------------------------------------------------------------------------

#: PythonFMU libraries pinned here (path -> address of their finalizePythonInterpreter).
_pinned: dict[str, int] = {}


def embedded_interpreter() -> bool:
    """True if this interpreter was started by an FMU's binary in a C host, not by a ``python``
    program (``Py_Initialize`` without a command line leaves ``sys.orig_argv`` empty)."""
    return not getattr(sys, "orig_argv", [""])


def _mapped_files() -> list[str]:
    """Paths of the files mapped into this process, in order of first appearance."""
    paths: dict[str, None] = {}
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            for line in maps:
                parts = line.rstrip("\n").split(maxsplit=5)
                if len(parts) == 6:   # FMUs are often unpacked to folders removed already
                    paths[parts[5].removesuffix(" (deleted)")] = None
    except OSError:   # no /proc: not Linux, where the bug does not arise this way
        pass
    return list(paths)


def fmu_binaries(mapped: list[str] | None = None) -> list[str]:
    """Paths of the FMU binaries (``.../binaries/linux64/*.so``) among ``mapped`` (default: the
    files mapped into this process now)."""
    return [path for path in (_mapped_files() if mapped is None else mapped)
            if path.endswith(".so") and "/binaries/linux64/" in path]


_mapped_when_registered: frozenset[str] = frozenset()


def _finalise_before_static_destructors() -> None:
    """In a C host, make ``exit()`` call ``finalizePythonInterpreter()`` of every PythonFMU
    library loaded so far *before* the C++ static destructors of anything loaded earlier.

    PythonFMU 0.7.0 keeps its interpreter in a namespace-scope ``shared_ptr<PyState>``: at
    ``exit()`` its static destructor frees the control block, and the library's
    ``__attribute__((destructor))`` then assigns ``nullptr`` to the destroyed pointer, which
    decrements a count inside freed memory (PythonFMU issue #229; an abort such as "corrupted
    double-linked list" wherever the heap layout makes malloc notice). Calling
    ``finalizePythonInterpreter()`` first empties the pointer while it is alive (the interpreter
    is finalised there, as a Python host does it, while CasADi's and scipy's statics still
    work), so both later calls find nothing to release. The call is one more ``__cxa_atexit``
    handler: ``exit()`` runs those last-registered first. Registering again at each instance
    (and at its end) keeps the handler after the libraries loaded in between; a second call
    is a no-op. Each library is pinned (``RTLD_NODELETE``) so that the handler never points into
    an unloaded library. Nothing is done in a Python host, which finalises before ``exit()``
    (there ``cosim.master.exit_guard`` resets the pointers). glibc only."""
    global _mapped_when_registered, _early_exit_flag
    if not embedded_interpreter():
        return
    mapped = _mapped_files()
    if frozenset(mapped) == _mapped_when_registered:
        return   # nothing loaded since the handlers were registered: they still run first
    found = _libc_register()
    if found is None:
        return
    register = found[1]
    mode = os.RTLD_NOW | os.RTLD_NOLOAD | getattr(os, "RTLD_NODELETE", 0)
    for path in fmu_binaries(mapped):
        if path not in _pinned:
            try:
                library = ctypes.CDLL(path, mode=mode)   # still loaded: pin it; never load anew
                finalize = library.finalizePythonInterpreter
            except (OSError, AttributeError):          # gone, or not a PythonFMU binary
                continue
            _pinned[path] = ctypes.cast(finalize, ctypes.c_void_p).value
    for address in _pinned.values():
        register(address, None, None)
    _early_exit_flag = _flag_set_at_exit(_early_exit_flag)   # runs just before them
    _mapped_when_registered = frozenset(mapped)   # pinning maps nothing new


# set by the C runtime's exit(): 8 bytes from malloc, never freed (written after Python is gone)
_exit_flag: int | None = None
# set by exit() just before it calls finalizePythonInterpreter (see below)
_early_exit_flag: int | None = None


def _libc_register() -> tuple[Any, Any] | None:
    """glibc and its ``__cxa_atexit`` (typed), or None elsewhere."""
    try:
        libc = ctypes.CDLL(None)
        libc.malloc.restype = ctypes.c_void_p
        libc.malloc.argtypes = [ctypes.c_size_t]
        register = libc.__cxa_atexit
    except (OSError, AttributeError):  # not glibc
        return None
    register.restype = ctypes.c_int
    register.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    return libc, register


def _flag_set_at_exit(flag: int | None = None) -> int | None:
    """Register ``time(flag)`` as an exit handler (a new 8-byte flag unless one is given): the
    flag is non-zero once ``exit()`` reached that handler. None where that cannot be done."""
    found = _libc_register()
    if found is None:
        return None
    libc, register = found
    if flag is None:
        flag = libc.malloc(8)
        if not flag:
            return None
        ctypes.memset(flag, 0, 8)
    return flag if register(ctypes.cast(libc.time, ctypes.c_void_p), flag, None) == 0 else None


def _watch_process_exit() -> None:
    """Make ``exit()`` write a flag before it runs the C++ static destructors of the extension
    modules loaded so far: ``__cxa_atexit(time, flag)`` is one more exit handler, and ``exit()``
    runs them last-registered first, so it runs before the static destructor of PythonFMU's
    ``PyState`` (registered when the FMU's binary was loaded, before any Python code ran), which
    is where a C host's interpreter is finalised. glibc only; elsewhere the flag stays unset."""
    global _exit_flag
    _exit_flag = _flag_set_at_exit()


def _flag_is_set(flag: int | None) -> bool:
    return flag is not None and ctypes.c_int64.from_address(flag).value != 0


def finalising_inside_exit() -> bool:
    """True while the interpreter is finalised from inside the C runtime's ``exit()``, after the
    static destructors of CasADi, scipy and the other extension modules have run (a C host that
    does not call PythonFMU's ``finalizePythonInterpreter``)."""
    return _flag_is_set(_exit_flag)


def _extension_modules() -> list[Any]:
    return [m for m in list(sys.modules.values())
            if str(getattr(m, "__file__", None) or "").endswith((".so", ".pyd"))]


def _keep_survivors() -> None:
    """At interpreter exit (the first thing ``Py_FinalizeEx`` runs): if that is inside the C
    runtime's ``exit()``, one more reference to every CasADi object still alive (destroying one
    calls into CasADi's destroyed statics) and to every extension module (its ``m_free`` would
    run after its own static destructors: scipy's ``_uarray`` then releases an exception type a
    second time, a heap corruption); the operating system reclaims the memory. A finalisation
    before ``exit()`` (every Python host) is left alone."""
    survivors = casadi_objects()
    inside_exit = finalising_inside_exit()
    modules = _extension_modules() if inside_exit else []
    if inside_exit:
        for kept in (*survivors, *modules):
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(kept))
    if os.environ.get(EXIT_REPORT_VARIABLE):
        kinds: dict[str, int] = {}
        for survivor in survivors:
            kinds[type(survivor).__name__] = kinds.get(type(survivor).__name__, 0) + 1
        detail = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
        if inside_exit:
            where = f"inside exit(): kept them and {len(modules)} extension modules"
        elif _flag_is_set(_early_exit_flag):
            where = "inside exit(), before the static destructors (finalizePythonInterpreter)"
        else:
            where = "before exit()"
        sys.stderr.write(f"fmu_src.fmi.lifetime: at interpreter exit {len(survivors)} CasADi objects "
                         f"alive{f' ({detail})' if detail else ''}, {live_instances()} of "
                         f"{_tracked_ever} FMU instances live; finalised {where}\n")
        sys.stderr.flush()


__all__ = ["EXIT_REPORT_VARIABLE", "casadi_objects", "clear_process_caches", "embedded_interpreter",
           "finalising_inside_exit", "fmu_binaries", "live_instances", "process_cache",
           "registered_caches", "retire", "track"]
