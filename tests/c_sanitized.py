"""Run a mechanism's C source under the compiler's sanitizers, for the tests of its port.

An out-of-bounds write that lands in memory the code rewrites before it is read (a loop one
past an array whose neighbour is reset next, a stack slot overwritten later) changes no result
the Python binding sees; AddressSanitizer and UndefinedBehaviorSanitizer see it. A driver
(``tests/c_drivers/<name>.c``: a ``main`` that runs the mechanism on hand-made inputs, with a
hand-written C stand-in for any generated CasADi Function) is compiled with the mechanism's
sources and ``-fsanitize=address,undefined -fno-sanitize-recover=all`` into a scratch folder
and run; any report of the sanitizers fails it (gcc, which the library needs anyway).

A binding's own buffers (a scratch array numpy allocates and the C fills) are outside any driver:
:func:`run_binding_sanitized` compiles the library's sources under the sanitizers as a shared
library and runs Python code in a fresh interpreter that loads it instead of the cached one, with
AddressSanitizer's runtime preloaded (the interpreter is not instrumented, but every ``malloc`` of
the process, numpy's arrays included, then comes from ASan, so the library's writes past a
numpy buffer are reported). Only for bindings that need no generated CasADi Function: CasADi
opens its plugins with ``RTLD_DEEPBIND``, which ASan's runtime refuses (google/sanitizers#611),
so the mechanisms that call one are run under the sanitizers by their C drivers.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from controller import clib

DRIVERS = Path(__file__).resolve().parent / "c_drivers"
SANITIZE = ("-std=c99", "-O1", "-g", "-fno-omit-frame-pointer", "-ffp-contract=off",
            "-fsanitize=address,undefined", "-fsanitize=bounds", "-fno-sanitize-recover=all")
#: The sanitizers' run-time options: a report ends the run with its stack; no leak check (a
#: driver's, or the interpreter's, allocations at exit are not ours to judge).
REPORTING = {"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0",
             "UBSAN_OPTIONS": "print_stacktrace=1"}


def run_sanitized(driver: str, sources: list[str], work: Path) -> subprocess.CompletedProcess:
    """Compile ``c_drivers/<driver>.c`` with ``sources`` (file names in the library's csrc and
    estimation.c) under the sanitizers into ``work`` and run it (its stdout, stderr, code)."""
    binary = work / driver
    files = [str(DRIVERS / f"{driver}.c"), *(str(clib.CSRC_DIR / s) for s in sources),
             str(clib.CSRC_DIR / "estimation.c")]
    subprocess.run(["gcc", *SANITIZE, f"-I{clib.CSRC_DIR}", *files, "-lm", "-o", str(binary)],
                   check=True, capture_output=True, text=True)
    return subprocess.run([str(binary)], capture_output=True, text=True, timeout=60,
                          env=REPORTING)


#: Loads the sanitized library in place of the cached one (before any binding declares a function).
_PRELUDE = """import ctypes, sys
from controller import clib
_sanitized = ctypes.CDLL(sys.argv[1])
clib.library = lambda: _sanitized
"""


def run_binding_sanitized(code: str, work: Path) -> subprocess.CompletedProcess:
    """Run the Python ``code`` with the mechanisms' library compiled from every source of the
    library's csrc under the sanitizers (into ``work``), in a fresh interpreter with ASan's
    runtime preloaded; its stdout, stderr and exit code (a report exits 1)."""
    library = work / "libestimation_sanitized.so"
    sources = [str(path) for path in sorted(clib.CSRC_DIR.glob("*.c"))]
    subprocess.run(["gcc", *SANITIZE, "-fPIC", "-shared", f"-I{clib.CSRC_DIR}", *sources, "-lm",
                    "-o", str(library)], check=True, capture_output=True, text=True)
    runtime = subprocess.run(["gcc", "-print-file-name=libasan.so"], check=True,
                             capture_output=True, text=True).stdout.strip()
    root = Path(__file__).resolve().parents[1]
    return subprocess.run([sys.executable, "-c", _PRELUDE + code, str(library)],
                          capture_output=True, text=True, timeout=120, cwd=work,
                          env={**os.environ, "LD_PRELOAD": runtime, "PYTHONPATH": str(root),
                               **REPORTING})
