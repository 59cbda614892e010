"""Guard against PythonFMU's use-after-free at process exit (PythonFMU issue #229).

Every PythonFMU native library (0.6.4 .. 0.7.0 at least) holds a global
``std::shared_ptr<PyState>``. At ``exit()`` the C++ static destructors free it, and afterwards
the library's ``__attribute__((destructor))`` calls ``finalizePythonInterpreter()``, which
assigns to the freed object; depending on the heap layout this aborts with
``free(): corrupted unsorted chunks`` (seen with stdout redirected to a file).

:func:`install` registers an ``atexit`` hook that calls ``finalizePythonInterpreter()`` of
every PythonFMU library still loaded while the object is alive, so the late destructor call is
a no-op. That is safe in a Python host (fmpy, libcosimpy, ecospy): there PythonFMU did not
initialise the interpreter, so the reset releases nothing that Python still needs. Install it
in every process that loads PythonFMU FMUs (masters, dask/multiprocessing workers, tests).
See ``docs/background.md`` section 3.
"""

from __future__ import annotations

import atexit
import ctypes
import os

from fmu_src.fmi.lifetime import fmu_binaries

_installed = False


def loaded_pythonfmu_libraries() -> list[str]:
    """Paths of the FMU binaries (``.../binaries/linux64/*.so``) mapped into this process (fmpy
    extracts FMUs to temporary folders that are often removed already: those count too)."""
    return fmu_binaries()


def reset_pythonfmu_states() -> int:
    """Call ``finalizePythonInterpreter()`` of each loaded PythonFMU library; returns how many."""
    count = 0
    for path in loaded_pythonfmu_libraries():
        try:
            # RTLD_NOLOAD: only a library that is still loaded (never load a removed one again)
            library = ctypes.CDLL(path, mode=os.RTLD_NOLOAD)
        except OSError:
            continue
        finalize = getattr(library, "finalizePythonInterpreter", None)
        if finalize is not None:
            finalize()
            count += 1
    return count


def installed() -> bool:
    """Whether :func:`install` has registered the exit hook in this process."""
    return _installed


def install() -> None:
    """Register the exit hook once per process (idempotent)."""
    global _installed
    if not _installed:
        atexit.register(reset_pythonfmu_states)
        _installed = True
