"""The platforms a native FMU's binaries are compiled for, from the same ``sources/``.

FMI 2.0 names the folders ``linux64`` and ``win64``; FMI 3.0 names platform tuples
(``x86_64-linux``, ``x86_64-windows``, ``aarch64-linux``), and has one for the ARM boards that
FMI 2.0 lacks: :meth:`Toolchain.folder` gives a toolchain's folder for an FMI version (None: not
built for that version).

- ``linux64`` / ``x86_64-linux``: the system compiler ``$CC`` (default ``gcc``), ``binaries/linux64/<id>.so``.
- ``win64``: Debian's MinGW-w64 cross compiler ``$MINGW_CC`` (default ``x86_64-w64-mingw32-gcc``,
  package ``gcc-mingw-w64-x86-64``), ``binaries/win64/<id>.dll``, built whenever it is installed.
  ``-static-libgcc`` leaves only ``KERNEL32.dll`` and ``msvcrt.dll`` as imports (both ship with
  every Windows); ``-Wl,--no-insert-timestamp`` and a fixed image base
  (``--disable-auto-image-base``: 0x180000000, MSVC's default; the automatic one hashes the
  output path) make the DLL a function of its sources alone.
- ``aarch64-linux`` (FMI 3.0 only): Debian's cross compiler ``$AARCH64_CC`` (default
  ``aarch64-linux-gnu-gcc``, package ``gcc-aarch64-linux-gnu``), built whenever it is installed.
  ``-std=c99`` (as everywhere) keeps GCC from contracting ``a*b+c`` into ``fmadd`` (it does with
  ``gnu99``), so the ARM numbers follow the x86_64 ones to libm's last bits.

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
#: ``-ffp-contract=off``: no fused multiply-adds, as the controller's C libraries are compiled for
#: the PythonFMU controller (controller/clib): both FMUs round alike on every platform.
COMMON_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-shared", "-fvisibility=hidden",
                "-Wall",
                "-Wno-unused-variable", "-Wno-unused-function", "-Wno-unused-parameter")


@dataclass(frozen=True)
class Toolchain:
    """One target platform: its FMI folder name, compiler, flags and library suffix."""

    platform: str                  # the FMI 2.0 binaries/ folder: linux64, win64 ("" if none)
    cc: str                        # compiler command (a name on PATH or a path)
    flags: tuple[str, ...]         # compile and link flags, before the sources
    libraries: tuple[str, ...]     # linked after the sources
    suffix: str                    # .so, .dll
    package: str = ""              # the Debian package that provides the compiler
    fmi3_platform: str = ""        # the FMI 3.0 platform tuple: x86_64-linux, ...

    def available(self) -> bool:
        return shutil.which(self.cc) is not None

    def folder(self, fmi_version: int = 2) -> str | None:
        """The ``binaries/`` folder of this platform in FMI ``fmi_version`` (None: none)."""
        return (self.platform if fmi_version == 2 else self.fmi3_platform) or None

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
        return {"platform": self.platform, "fmi3_platform": self.fmi3_platform, **self.versions(),
                "flags": list(self.flags), "libraries": list(self.libraries),
                "definitions": PREPROCESSOR_DEFINITIONS}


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
                    ".so", fmi3_platform="x86_64-linux")
WIN64 = Toolchain("win64", os.environ.get("MINGW_CC", "x86_64-w64-mingw32-gcc"),
                  (*COMMON_FLAGS, "-static-libgcc", "-Wl,--no-insert-timestamp",
                   "-Wl,--disable-auto-image-base"), (), ".dll", "gcc-mingw-w64-x86-64",
                  fmi3_platform="x86_64-windows")
AARCH64 = Toolchain("", os.environ.get("AARCH64_CC", "aarch64-linux-gnu-gcc"),
                    (*COMMON_FLAGS, "-fPIC"), ("-lm",), ".so", "gcc-aarch64-linux-gnu",
                    fmi3_platform="aarch64-linux")
#: The primary platform first: it must build; the others are built when their compiler exists.
TOOLCHAINS: tuple[Toolchain, ...] = (LINUX64, WIN64, AARCH64)


def version_toolchains(fmi_version: int = 2) -> list[Toolchain]:
    """The toolchains that have a ``binaries/`` folder in FMI ``fmi_version``."""
    return [t for t in TOOLCHAINS if t.folder(fmi_version)]


def selected_toolchains(fmi_version: int = 2) -> list[Toolchain]:
    """The primary toolchain (always; a missing one fails the build with a clear message) and
    every other one of this FMI version whose compiler is installed."""
    primary, *others = version_toolchains(fmi_version)
    return [primary, *[t for t in others if t.available()]]


def missing_platforms_note(fmi_version: int = 2) -> str | None:
    """One line naming the platforms left out for want of a compiler (None if none is)."""
    names = [t.folder(fmi_version) for t in version_toolchains(fmi_version)]
    chosen = {t.folder(fmi_version) for t in selected_toolchains(fmi_version)}
    missing = [t for t in version_toolchains(fmi_version) if t.folder(fmi_version) not in chosen]
    if not missing:
        return None
    built = ", ".join(sorted(chosen, key=names.index))
    how = "; ".join(f"{t.folder(fmi_version)} needs {t.cc}"
                    + (f" (Debian: apt-get install {t.package})" if t.package else "")
                    for t in missing)
    prefix = "native FMUs" if fmi_version == 2 else "native FMI 3.0 FMUs"
    return f"note: {prefix} built for {built} only; {how}"
