"""The platforms a native FMU's binaries are compiled for, from the same ``sources/``.

- ``linux64``: the system compiler ``$CC`` (default ``gcc``), ``binaries/linux64/<id>.so``.
- ``win64``: Debian's MinGW-w64 cross compiler ``$MINGW_CC`` (default ``x86_64-w64-mingw32-gcc``,
  package ``gcc-mingw-w64-x86-64``), ``binaries/win64/<id>.dll``, built whenever it is installed.
  ``-static-libgcc`` leaves only ``KERNEL32.dll`` and ``msvcrt.dll`` as imports (both ship with
  every Windows); ``-Wl,--no-insert-timestamp`` and a fixed image base
  (``--disable-auto-image-base``: 0x180000000, MSVC's default; the automatic one hashes the
  output path) make the DLL a function of its sources alone.

Both compile the same file list with the same :data:`PREPROCESSOR_DEFINITIONS`, which are also
written into ``sources/buildDescription.xml`` so that a tool rebuilding from ``sources/`` (fmpy's
CMake project, an MSVC build) gets them too.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

#: Defined on every platform. ``CASADI_SYMBOL_EXPORT`` empty: CasADi's generated functions are
#: internal (on Windows it would otherwise ``dllexport`` each one; on Linux it is already empty).
#: ``__USE_MINGW_ANSI_STDIO``: MinGW's C99 printf family (``%zu``, C99 ``snprintf``) instead of
#: msvcrt's; ignored elsewhere.
PREPROCESSOR_DEFINITIONS: dict[str, str] = {"CASADI_SYMBOL_EXPORT": "", "__USE_MINGW_ANSI_STDIO": "1"}
COMMON_FLAGS = ("-std=c99", "-O2", "-shared", "-fvisibility=hidden", "-Wall",
                "-Wno-unused-variable", "-Wno-unused-function", "-Wno-unused-parameter")


@dataclass(frozen=True)
class Toolchain:
    """One target platform: its FMI folder name, compiler, flags and library suffix."""

    platform: str                  # the FMI 2.0 binaries/ folder: linux64, win64
    cc: str                        # compiler command (a name on PATH or a path)
    flags: tuple[str, ...]         # compile and link flags, before the sources
    libraries: tuple[str, ...]     # linked after the sources
    suffix: str                    # .so, .dll
    package: str = ""              # the Debian package that provides the compiler

    def available(self) -> bool:
        return shutil.which(self.cc) is not None

    def command(self, sources: list[Path], include_dirs: list[Path], output: Path) -> list[str]:
        defines = [f"-D{name}={value}" for name, value in PREPROCESSOR_DEFINITIONS.items()]
        return [self.cc, *self.flags, *defines, *[f"-I{d}" for d in include_dirs],
                *[str(s) for s in sources], "-o", str(output), *self.libraries]

    def versions(self) -> dict[str, str]:
        """First lines of ``cc --version`` and of its linker's ``--version`` (for the digest).
        Raises OSError or CalledProcessError if the compiler cannot run."""
        return dict(_versions(self.cc))

    def record(self) -> dict:
        """What the staleness digest and ``build_info.json`` keep of this toolchain."""
        return {"platform": self.platform, **self.versions(), "flags": list(self.flags),
                "libraries": list(self.libraries), "definitions": PREPROCESSOR_DEFINITIONS}


@functools.cache
def _versions(cc: str) -> tuple[tuple[str, str], ...]:
    version = _first_line([cc, "--version"])
    ld = subprocess.run([cc, "-print-prog-name=ld"], capture_output=True, text=True,
                        check=True).stdout.strip()
    return (("cc", version), ("ld", _first_line([ld, "--version"]) if ld else ""))


def _first_line(command: list[str]) -> str:
    out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    return out.splitlines()[0].strip() if out else ""


LINUX64 = Toolchain("linux64", os.environ.get("CC", "gcc"), (*COMMON_FLAGS, "-fPIC"), ("-lm",),
                    ".so")
WIN64 = Toolchain("win64", os.environ.get("MINGW_CC", "x86_64-w64-mingw32-gcc"),
                  (*COMMON_FLAGS, "-static-libgcc", "-Wl,--no-insert-timestamp",
                   "-Wl,--disable-auto-image-base"), (), ".dll", "gcc-mingw-w64-x86-64")
#: The primary platform first: it must build; the others are built when their compiler exists.
TOOLCHAINS: tuple[Toolchain, ...] = (LINUX64, WIN64)


def selected_toolchains() -> list[Toolchain]:
    """The primary toolchain (always; a missing one fails the build with a clear message) and
    every other one whose compiler is installed."""
    primary, *others = TOOLCHAINS
    return [primary, *[t for t in others if t.available()]]


def missing_platforms_note() -> str | None:
    """One line naming the platforms left out for want of a compiler (None if none is)."""
    chosen = {t.platform for t in selected_toolchains()}
    missing = [t for t in TOOLCHAINS if t.platform not in chosen]
    if not missing:
        return None
    built = ", ".join(sorted(chosen, key=[t.platform for t in TOOLCHAINS].index))
    how = "; ".join(f"{t.platform} needs {t.cc}"
                    + (f" (Debian: apt-get install {t.package})" if t.package else "")
                    for t in missing)
    return f"note: native FMUs built for {built} only; {how}"
