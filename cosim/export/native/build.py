"""Building the native (Python-free) FMUs: generate C with CasADi, compile, pack.

:func:`build_native_fmu` builds one FMU from a :class:`NativeFmuSpec` (the package's
``build_native_fmus`` builds them all: ``dest/MtuLegPlantNative.fmu`` and
``dest/TendonForceNmpcNative.fmu``). Each FMU:

- ``modelDescription.xml`` from the pythonfmu twin's variable table (:mod:`cosim.export.native.variables`);
- ``sources/``: the hand-written adapter and model (``cosim/export/native/c``), the CasADi-generated C,
  the generated ``config.h`` and ``buildDescription.xml``;
- ``binaries/linux64/<id>.so`` compiled from exactly those sources with the system compiler
  (``gcc -O2 -fPIC -shared``, FMI headers from the installed fmpy package), and
  ``binaries/win64/<id>.dll`` from the same sources when the MinGW-w64 cross compiler is
  installed (:mod:`cosim.export.native.platforms`: one compile path for every platform);
  an FMI 3.0 build (``NativeFmuSpec.fmi_version == 3``: the wrapper ``c/fmi3_cs.c`` instead of
  ``c/fmi2_cs.c`` over the same model and ``c/adapter.c``) names them by platform tuple,
  ``binaries/{x86_64-linux,x86_64-windows,aarch64-linux}/``;
- ``resources/build_info.json``: the digest of every input (sources, CasADi and fmpy versions,
  each platform's compiler, linker and flags). An FMU whose digest matches is not rebuilt;
  finished FMUs are cached outside the repository (:func:`native_cache_dir`), the generated C is
  kept in ``<dest>/native-sources/<id>/`` (everything a build writes is under ``dest``; files
  0644 and folders 0755 with the usual umask, :mod:`cosim.export.files`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from cosim.export.files import folder_mode, write_atomically
from cosim.export.native.platforms import LINUX64, Toolchain, selected_toolchains
from fmu_src.cache import cache_root
from fmu_src.fmi.slave import BUILD_INFO_FILE, read_build_info

PACKAGE_DIR = Path(__file__).resolve().parent
C_DIR = PACKAGE_DIR / "c"
ROOT = PACKAGE_DIR.parents[2]
#: The folder inside ``dest`` that keeps each FMU's generated ``sources/`` for inspection.
GENERATED_DIR = "native-sources"
PLANT_ID = "MtuLegPlantNative"
CONTROLLER_ID = "TendonForceNmpcNative"
#: Bump when the build changes in a way the digest cannot see (e.g. a new MinGW runtime: the
#: digest holds compiler and linker versions, not the system libraries linked in).
BUILD_REVISION = "1"
#: The FMI versions a native FMU is built for, and the adapter files of each (the version's
#: wrapper first, then the version-free half and the model interface: one model core).
FMI_VERSIONS = (2, 3)
ADAPTER_FILES: dict[int, tuple[str, ...]] = {
    2: ("fmi2_cs.c", "adapter.c", "adapter.h", "model.h"),
    3: ("fmi3_cs.c", "adapter.c", "adapter.h", "model.h"),
}
#: Where ``python -m cosim build --native --fmi-version 3`` puts the FMI 3.0 FMUs, inside the
#: FMU folder (their names are the FMI 2.0 twins').
FMI3_SUBDIR = "fmi3"
#: The Linux compiler and flags (:data:`cosim.export.native.platforms.LINUX64`).
CC = LINUX64.cc
CFLAGS = LINUX64.flags


class NativeBuildError(RuntimeError):
    """Generating, compiling or packing a native FMU failed (the message says why)."""


def fmi_headers_dir() -> Path:
    """The FMI 2.0 and 3.0 headers shipped with the installed fmpy package."""
    import fmpy

    path = Path(fmpy.__file__).resolve().parent / "c-code"
    for version, header in ((2, "fmi2Functions.h"), (3, "fmi3Functions.h")):
        if not (path / header).is_file():
            raise NativeBuildError(f"fmpy has no FMI {version}.0 headers in {path}")
    return path


def check_fmi_version(fmi_version: int) -> int:
    """``fmi_version`` if a native FMU can be built for it, else a NativeBuildError."""
    if fmi_version not in FMI_VERSIONS:
        raise NativeBuildError(f"fmi_version = {fmi_version!r} is not supported (allowed: "
                               f"{', '.join(map(str, FMI_VERSIONS))})")
    return fmi_version


def native_cache_dir() -> Path:
    """Finished native FMUs by digest: ``native/`` in :func:`fmu_src.cache.cache_root`."""
    return cache_root() / "native"

def toolchain_record(toolchain: Toolchain) -> dict:
    """``toolchain.record()``, or a NativeBuildError saying that its compiler cannot run."""
    try:
        return toolchain.record()
    except (OSError, subprocess.CalledProcessError) as exc:
        raise NativeBuildError(f"no C compiler for {toolchain.platform}: {toolchain.cc} "
                               f"--version failed ({exc})") from None


def input_digest(extra_files: list[Path], extra: dict | None = None,
                 toolchains: list[Toolchain] | None = None) -> str:
    """SHA-256 over the native package, the model sources, versions, and the platforms built
    with their compiler, linker and flags (an FMU built without win64 is stale once MinGW is
    installed)."""
    import fmpy

    files = sorted(C_DIR.glob("*.[ch]")) + sorted(PACKAGE_DIR.glob("*.py"))
    files += [Path(p).resolve() for p in extra_files]
    chosen = selected_toolchains() if toolchains is None else toolchains
    named = {_digest_name(p): p for p in files}
    # the installed fmpy's FMI headers by name: wherever that environment is
    named.update({f"fmi-headers/{p.name}": p
                  for p in sorted(fmi_headers_dir().glob("fmi[23]*.h"))})
    record = {"files": {name: hashlib.sha256(p.read_bytes()).hexdigest()
                        for name, p in named.items()},
              "casadi": ca.__version__, "fmpy": fmpy.__version__,
              "toolchains": [toolchain_record(t) for t in chosen], "revision": BUILD_REVISION,
              "python": sys.version_info[:2], "extra": extra or {}}
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()


def _digest_name(path: Path) -> str:
    """A project file's name in the digest: its path in the repository, so that two checkouts
    of the same sources at other paths share the cached FMUs (a file outside the repository:
    its folder and name)."""
    path = Path(path).resolve()
    try:
        return path.relative_to(ROOT.resolve()).as_posix()
    except ValueError:
        return f"{path.parent.name}/{path.name}"


def python_sources(*packages: str) -> list[Path]:
    """The .py files of project packages (their code generates the C)."""
    files: list[Path] = []
    for name in packages:
        folder = ROOT / name
        files += [p for p in sorted(folder.rglob("*.py")) if "__pycache__" not in p.parts]
    return files


@dataclass
class NativeSources:
    """Everything that goes into ``sources/`` of one FMU (name -> text), and the compile list."""

    files: dict[str, str] = field(default_factory=dict)

    @property
    def c_files(self) -> list[str]:
        return [n for n in self.files if n.endswith(".c")]


def generate_c(name: str, functions: list[ca.Function], directory: Path) -> tuple[str, str]:
    """CasADi C code (with header, double, long long int) of ``functions`` into ``directory``;
    returns the file names ``(name.c, name.h)``."""
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double",
                                               "casadi_int": "long long int"})
    for function in functions:
        generator.add(function)
    generator.generate(str(directory) + os.sep)
    return f"{name}.c", f"{name}.h"


def compile_library(source_dir: Path, c_files: list[str], output: Path,
                    toolchain: Toolchain = LINUX64) -> None:
    """Compile the C files of ``source_dir`` into the shared library ``output`` with
    ``toolchain`` (the one compile path of every platform; no libpython, no CasADi)."""
    cmd = toolchain.command([source_dir / n for n in c_files], [source_dir, fmi_headers_dir()],
                            output)
    try:
        result = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise NativeBuildError(f"compiling {output.name} for {toolchain.platform} failed: "
                               f"{exc}") from None
    if result.returncode != 0:
        raise NativeBuildError(f"compiling {output.name} for {toolchain.platform} failed:\n"
                               f"{' '.join(cmd)}\n{result.stderr[-4000:]}")


def _pack(fmu: Path, model_description: str, sources: dict[str, str],
          libraries: dict[str, Path], info: dict, documentation: str) -> None:
    """The FMU zip; ``libraries``: ``binaries/<platform>/<file>`` name -> compiled file."""
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("modelDescription.xml", model_description)
        for name, library in libraries.items():
            archive.write(library, name)
        for name, text in sources.items():
            archive.writestr(f"sources/{name}", text)
        archive.writestr(f"resources/{BUILD_INFO_FILE}", json.dumps(info, indent=1, sort_keys=True))
        archive.writestr("documentation/index.html", documentation)


@dataclass
class NativeFmuSpec:
    """How to make one native FMU.

    ``generate(stage, guid) -> (model_description, sources, documentation)`` writes nothing
    itself; it returns the texts (the CasADi C included). ``fmi_version`` 3: an FMI 3.0 FMU
    (``guid`` is then its instantiation token), whose binaries go to the FMI 3.0 platform
    folders; the version is part of the digest (``digest_extra``), so the two never share a
    cache entry or a GUID.
    """

    identifier: str
    generate: Callable[[Path, str], tuple[str, dict[str, str], str]]
    digest_files: list[Path]
    digest_extra: dict = field(default_factory=dict)
    fmi_version: int = 2


def build_native_fmu(spec: NativeFmuSpec, dest: Path, force: bool = False) -> Path:
    """Build (or reuse from ``dest`` or the cache) the FMU of ``spec`` into ``dest``."""
    dest = Path(dest)
    target = dest / f"{spec.identifier}.fmu"
    version = check_fmi_version(spec.fmi_version)
    toolchains = selected_toolchains(version)
    digest = input_digest(spec.digest_files, spec.digest_extra, toolchains)
    if not force:
        info = read_build_info(target) if target.is_file() else None
        if info is not None and info.get("digest") == digest:
            return target
        cached = native_cache_dir() / digest / target.name
        if cached.is_file():
            dest.mkdir(parents=True, exist_ok=True)
            _install(target, lambda part: shutil.copy2(cached, part))
            return target
    platforms = ", ".join(t.folder(version) for t in toolchains)
    print(f"note: building {target.name}: generating and compiling its C code for {platforms} "
          f"(first build of these sources: tens of seconds; cached in {native_cache_dir()})",
          file=sys.stderr, flush=True)
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"tendon-force-nmpc/{spec.identifier}/{digest}")) + "}"
    # a private stage (concurrent builds do not collide), renamed to <dest>/native-sources/<id>
    generated = dest / GENERATED_DIR
    generated.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{spec.identifier}-", dir=generated))
    stage.chmod(folder_mode())   # mkdtemp's 0700 would stay on the renamed folder
    try:
        (stage / "sources").mkdir()
        model_description, sources, documentation = spec.generate(stage / "sources", guid)
        for name, text in sources.items():
            (stage / "sources" / name).write_text(text, encoding="utf-8")
        (stage / "modelDescription.xml").write_text(model_description, encoding="utf-8")
        c_files = [n for n in sources if n.endswith(".c")]
        libraries = {}
        for toolchain in toolchains:   # every platform from the same sources/, one code path
            library = stage / toolchain.folder(version) / f"{spec.identifier}{toolchain.suffix}"
            library.parent.mkdir()
            compile_library(stage / "sources", c_files, library, toolchain)
            libraries[f"binaries/{toolchain.folder(version)}/{library.name}"] = library
        records = {t.folder(version): toolchain_record(t) for t in toolchains}
        first = records[toolchains[0].folder(version)]
        info = {"digest": digest, "guid": guid, "casadi": ca.__version__,
                "cc": first["cc"], "flags": first["flags"], "platforms": records,
                "identifier": spec.identifier}
        if version != 2:
            info["fmi_version"] = f"{version}.0"
        cache = native_cache_dir() / digest
        cache.mkdir(parents=True, exist_ok=True)
        _install(cache / target.name, lambda part: _pack(part, model_description, sources,
                                                         libraries, info, documentation))
        final = generated / spec.identifier
        shutil.rmtree(final, ignore_errors=True)
        os.replace(stage, final)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    dest.mkdir(parents=True, exist_ok=True)
    _install(target, lambda part: shutil.copy2(cache / target.name, part))
    return target


def _install(path: Path, write: Callable[[Path], object]) -> None:
    """Write ``path`` whole or not at all, with an ordinary file's mode (not mkstemp's 0600)."""
    write_atomically(path, write)
