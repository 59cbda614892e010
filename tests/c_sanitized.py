"""Run a mechanism's C source under the compiler's sanitizers, for the tests of its port.

An out-of-bounds write that lands in memory the code rewrites before it is read (a loop one
past an array whose neighbour is reset next, a stack slot overwritten later) changes no result
the Python binding sees; AddressSanitizer and UndefinedBehaviorSanitizer see it. A driver
(``tests/c_drivers/<name>.c``: a ``main`` that runs the mechanism on hand-made inputs, with a
hand-written C stand-in for any generated CasADi Function) is compiled with the mechanism's
sources and ``-fsanitize=address,undefined -fno-sanitize-recover=all`` into a scratch folder
and run; any report of the sanitizers fails it (gcc, which the library needs anyway).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from controller import clib

DRIVERS = Path(__file__).resolve().parent / "c_drivers"
SANITIZE = ("-std=c99", "-O1", "-g", "-fno-omit-frame-pointer", "-ffp-contract=off",
            "-fsanitize=address,undefined", "-fsanitize=bounds", "-fno-sanitize-recover=all")


def run_sanitized(driver: str, sources: list[str], work: Path) -> subprocess.CompletedProcess:
    """Compile ``c_drivers/<driver>.c`` with ``sources`` (file names in the library's csrc and
    estimation.c) under the sanitizers into ``work`` and run it (its stdout, stderr, code)."""
    binary = work / driver
    files = [str(DRIVERS / f"{driver}.c"), *(str(clib.CSRC_DIR / s) for s in sources),
             str(clib.CSRC_DIR / "estimation.c")]
    subprocess.run(["gcc", *SANITIZE, f"-I{clib.CSRC_DIR}", *files, "-lm", "-o", str(binary)],
                   check=True, capture_output=True, text=True)
    return subprocess.run([str(binary)], capture_output=True, text=True, timeout=60,
                          env={"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0",
                               "UBSAN_OPTIONS": "print_stacktrace=1"})
