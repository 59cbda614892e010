"""The native FMUs' win64 DLLs: cross-compiled with MinGW-w64 from the same ``sources/`` as the
linux64 binaries (``cosim.export.native.platforms``), checked with MinGW's objdump, and run under Wine
by the project's C host (``tests/pythonfmu_c_host.c`` compiled for win64) in a closed loop.

Skips with the reason where ``x86_64-w64-mingw32-gcc`` or Wine is missing (``.ci/run`` installs
Debian's ``gcc-mingw-w64-x86-64`` and ``wine64``). Wine runs in a private prefix,
``<cache>/wine64-prefix`` beside the native FMU cache (``$TENDON_FORCE_NMPC_CACHE``, else
``~/.cache/tendon-force-nmpc``), with ``WINEDEBUG=-all`` and no display. Its first start creates
the prefix (about 10 s and 700 MB here, once per machine); after that the Wine run of the 4 s
closed loop takes 3.4 s of wall time (7 s with the machine's 2 cores loaded 5x; the same host on
Linux: 0.8 s). The whole module takes about 25 s with the prefix and the FMU cache in place.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import struct
import subprocess
import time
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.util import fmu_info  # what `fmpy info` prints
from fmpy.validation import validate_fmu

from cosim.export.native import (
    CONTROLLER_ID,
    PLANT_ID,
    build_native_plant_fmu,
    plant_fmu,
    platforms,
)
from cosim.export.native.build import (
    compile_library,
    fmi_headers_dir,
    input_digest,
    native_cache_dir,
)
from cosim.master import CoSimulation
from fmu_src.fmi.slave import read_build_info

WIN64 = platforms.WIN64
OBJDUMP = "x86_64-w64-mingw32-objdump"     # Debian: binutils-mingw-w64-x86-64 (with the compiler)
FMUCHECK = Path(os.environ.get("FMUCHECK", Path(__file__).resolve().parents[2] / "shared" / "tools"
                                / "fmucheck" / "fmuCheck.linux64"))
C_HOST_SOURCE = Path(__file__).with_name("pythonfmu_c_host.c")
SIGNALS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")
STEP = 1e-3
DURATION = 4.0
NO_DEADLINE = {"solve_deadline": 0.0}   # deterministic on a loaded machine (and under Wine)
#: The FMI 2.0 co-simulation API: what each DLL must export, and nothing else.
FMI2_CS_FUNCTIONS = {
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate",
    "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2GetReal", "fmi2GetInteger",
    "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
    "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives",
    "fmi2GetRealOutputDerivatives", "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus",
    "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus", "fmi2GetStringStatus",
}

needs_mingw = pytest.mark.skipif(not WIN64.available(),
                                 reason=f"no {WIN64.cc} (Debian: gcc-mingw-w64-x86-64): the "
                                        "native FMUs are built for linux64 only")


def _wine_loader() -> str | None:
    for candidate in ("/usr/lib/wine/wine64", shutil.which("wine64"), shutil.which("wine")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


@pytest.fixture(scope="module")
def dual(native_fmus) -> dict[str, Path]:
    """Both native FMUs of the run (tests/conftest.py: built for every toolchain found), with
    binaries/win64 (MinGW present)."""
    if not WIN64.available():
        pytest.skip(f"no {WIN64.cc} (Debian: gcc-mingw-w64-x86-64)")
    if CONTROLLER_ID not in native_fmus:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    return native_fmus


def _extract(fmu: Path, folder: Path) -> Path:
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    return folder


def _dll(fmu: Path, folder: Path) -> Path:
    identifier = read_model_description(str(fmu)).coSimulation.modelIdentifier
    return _extract(fmu, folder) / "binaries" / "win64" / f"{identifier}.dll"


# ---------------------------------------------------------------------------------------------
# The build: both platforms, one code path, reproducible DLLs
# ---------------------------------------------------------------------------------------------

@needs_mingw
def test_fmpy_lists_linux64_and_win64_and_validates(dual):
    for fmu in dual.values():
        platforms_line = next(line for line in fmu_info(str(fmu)).splitlines()
                              if line.strip().startswith("Platforms"))
        assert {"linux64", "win64"} <= set(re.split(r"[\s,]+", platforms_line.strip())), platforms_line
        assert validate_fmu(str(fmu)) == []
        info = read_build_info(fmu)
        assert set(info["platforms"]) == {"linux64", "win64"}
        assert info["platforms"]["win64"] == json.loads(json.dumps(WIN64.record()))


@needs_mingw
@pytest.mark.skipif(shutil.which(OBJDUMP) is None, reason=f"no {OBJDUMP}")
def test_dlls_export_the_fmi2_api_only_and_import_only_system_dlls(dual, tmp_path):
    for name, fmu in dual.items():
        out = subprocess.run([OBJDUMP, "-p", str(_dll(fmu, tmp_path / name))], capture_output=True,
                             text=True, check=True).stdout
        imports = set(re.findall(r"DLL Name: (\S+)", out))
        table = out.split("[Ordinal/Name Pointer] Table", 1)[1].split("\n\n", 1)[0]
        exports = set(re.findall(r"\[\s*\d+\]\s+(\S+)", table))
        assert {i.lower() for i in imports} == {"kernel32.dll", "msvcrt.dll"}, imports
        assert exports == FMI2_CS_FUNCTIONS, exports ^ FMI2_CS_FUNCTIONS


def _pe_timestamps(dll: Path) -> tuple[int, int]:
    """TimeDateStamp of the PE (COFF) header and of the export directory."""
    data = dll.read_bytes()
    pe = struct.unpack_from("<I", data, 0x3C)[0]
    assert data[pe:pe + 4] == b"PE\0\0"
    header_stamp = struct.unpack_from("<I", data, pe + 8)[0]
    sections = struct.unpack_from("<H", data, pe + 6)[0]
    optional = pe + 24
    optional_size = struct.unpack_from("<H", data, pe + 20)[0]
    export_rva = struct.unpack_from("<I", data, optional + 112)[0]   # PE32+ data directory 0
    table = optional + optional_size
    for k in range(sections):
        entry = table + 40 * k
        size, rva, _raw_size, raw = struct.unpack_from("<IIII", data, entry + 8)
        if rva <= export_rva < rva + size:
            return header_stamp, struct.unpack_from("<I", data, raw + export_rva - rva + 4)[0]
    raise AssertionError("no export directory")


@needs_mingw
@pytest.mark.parametrize("which", [PLANT_ID, pytest.param(CONTROLLER_ID, marks=pytest.mark.slow)])
def test_dlls_are_reproducible(which, dual, tmp_path):
    """No link timestamp, no path-dependent image base: compiling the FMU's sources/ again, in
    another folder and at another time, through the build's compile path gives the same bytes.
    (The NMPC's DLL takes 20-60 s to compile on 2 loaded cores: a slow test; same code path.)"""
    shipped = _dll(dual[which], tmp_path / "fmu")
    assert _pe_timestamps(shipped) == (0, 0)
    sources = tmp_path / "fmu" / "sources"
    description = ET.parse(sources / "buildDescription.xml")     # the files in link order
    c_files = [e.get("name") for e in description.iter("SourceFile")]
    again = tmp_path / "again" / shipped.name
    again.parent.mkdir()
    compile_library(sources, c_files, again, WIN64)
    assert again.read_bytes() == shipped.read_bytes()


def test_without_mingw_the_build_says_linux64_only(monkeypatch, tmp_path):
    """No cross compiler: a one-line note, an FMU with binaries/linux64 only, and a digest that
    differs from the dual build's (installing MinGW later makes the FMU stale)."""
    missing = replace(WIN64, cc="no-such-x86_64-w64-mingw32-gcc")
    monkeypatch.setattr(platforms, "TOOLCHAINS", (platforms.LINUX64, missing))
    note = platforms.missing_platforms_note()
    assert note is not None and "\n" not in note
    assert "linux64 only" in note and "win64" in note and missing.cc in note
    fmu = build_native_plant_fmu(tmp_path / "fmus")
    with zipfile.ZipFile(fmu) as archive:
        binaries = [n for n in archive.namelist() if n.startswith("binaries/")]
    assert binaries == [f"binaries/linux64/{PLANT_ID}.so"]
    spec = plant_fmu.spec()
    digest = read_build_info(fmu)["digest"]
    assert digest == input_digest(spec.digest_files, spec.digest_extra, [platforms.LINUX64])
    # any second platform changes the digest (a stand-in compiler: MinGW may be absent here)
    stand_in = replace(WIN64, cc=platforms.LINUX64.cc)
    assert digest != input_digest(spec.digest_files, spec.digest_extra,
                                  [platforms.LINUX64, stand_in])


@needs_mingw
@pytest.mark.skipif(not FMUCHECK.is_file(), reason=f"no FMU Compliance Checker at {FMUCHECK}")
def test_fmu_compliance_checker_on_the_dual_platform_fmus(dual, tmp_path):
    """The checker (linux64 side) on the FMUs that also carry win64: exit 0, no error."""
    for name, fmu in dual.items():
        done = subprocess.run([str(FMUCHECK), "-h", "1e-3", "-s", "4", "-l", "3", "-o",
                               str(tmp_path / f"{name}.csv"), str(fmu)], capture_output=True,
                              text=True, timeout=300, stdin=subprocess.DEVNULL)
        report = done.stdout + done.stderr
        assert done.returncode == 0, report[-2000:]
        assert re.search(r"Checker reported:\s+\d+ Warning\(s\)\s+0 Error\(s\)", report), report
        assert re.search(r"FMU reported:\s+0 warning\(s\) and error\(s\)", report), report
        assert (tmp_path / f"{name}.csv").stat().st_size > 0


# ---------------------------------------------------------------------------------------------
# Wine: the C host for win64 on both DLLs, closed loop against the Linux loop
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def wine() -> tuple[str, dict[str, str]]:
    """The Wine loader and the environment of a private Wine prefix, created on first use
    (under a file lock: other test sessions may start it at the same time)."""
    loader = _wine_loader()
    if loader is None:
        pytest.skip("no Wine (Debian: wine64): the win64 DLLs are not run")
    prefix = native_cache_dir().parent / "wine64-prefix"
    prefix.parent.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(WINEPREFIX=str(prefix), WINEDEBUG="-all", WINEARCH="win64",
               WINEDLLOVERRIDES="mscoree,mshtml=")   # no Mono/Gecko installer at first start
    with open(prefix.parent / "wine64-prefix.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (prefix / "system.reg").is_file():
            done = subprocess.run([loader, "wineboot", "--init"], env=env, capture_output=True,
                                  text=True, timeout=600, stdin=subprocess.DEVNULL)
            if done.returncode != 0 or not (prefix / "system.reg").is_file():
                pytest.fail(f"creating the Wine prefix {prefix} failed: {done.stderr[-2000:]}")
    return loader, env


@pytest.fixture(scope="module")
def win64_host(tmp_path_factory) -> Path:
    if not WIN64.available():
        pytest.skip(f"no {WIN64.cc} (Debian: gcc-mingw-w64-x86-64)")
    exe = tmp_path_factory.mktemp("win64_host") / "pythonfmu_c_host.exe"
    done = subprocess.run([WIN64.cc, "-O2", "-Wall", "-Werror", "-std=c11",
                           "-D__USE_MINGW_ANSI_STDIO=1", "-static-libgcc",
                           f"-I{fmi_headers_dir()}", "-o", str(exe), str(C_HOST_SOURCE)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return exe


def _host_arguments(fmus: dict[str, Path], folder: Path, to_host_path=str) -> list[str]:
    """The C hosts' arguments (``pythonfmu_c_host``, and ``fmi3_c_host`` of the FMI 3.0 tests):
    the native pair, 4 s, no solve deadline, the trajectory."""
    args = ["--trajectory", str(round(DURATION / STEP)), repr(STEP)]
    vrs = {}
    for name in (PLANT_ID, CONTROLLER_ID):
        md = read_model_description(str(fmus[name]))
        args += [to_host_path(_extract(fmus[name], folder / name)), name, md.guid]
        vrs[name] = {v.name: v.valueReference for v in md.modelVariables}
    p, c = vrs[PLANT_ID], vrs[CONTROLLER_ID]
    args.append(str(len(SIGNALS)))
    for signal in SIGNALS:
        args += [str(p[signal]), str(c[signal])]
    args += [str(c["actuator_force"]), str(p["actuator_force"]), str(p["tendon_force"]), "1",
             str(c["solve_deadline"]), "0.0"]
    return args


def _parse(stdout: str) -> tuple[np.ndarray, dict[str, str]]:
    lines = stdout.strip().splitlines()
    summary = dict(item.split("=") for item in lines[-1].split())
    return np.loadtxt(lines[:-1], ndmin=2), summary


@needs_mingw
def test_closed_loop_under_wine_matches_the_linux_loop(dual, wine, win64_host, tmp_path):
    """The win64 host and both win64 DLLs under Wine, 4 s of assisted hopping (Gauss-Seidel,
    1 ms, no deadline): tendon and actuator force within 1e-6 N of the Linux loop (the fmpy
    master on the linux64 binaries of the same FMUs) at every step, the same peaks."""
    loader, env = wine
    args = _host_arguments(dual, tmp_path, lambda path: "Z:" + path.resolve().as_posix())
    start = time.perf_counter()
    done = subprocess.run([loader, str(win64_host), *args], env=env,
                          capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    assert done.returncode == 0, done.stderr[-2000:]
    wine, summary = _parse(done.stdout)
    with CoSimulation.from_fmus(dual[PLANT_ID], dual[CONTROLLER_ID], parameters=NO_DEADLINE) as sim:
        linux = sim.run(DURATION).columns
    assert wine.shape == (round(DURATION / STEP) + 1, 3)
    assert np.array_equal(wine[:, 0], linux["time"])
    tendon_error = np.max(np.abs(wine[:, 1] - linux["tendon_force"]))
    # row k: the force the controller computed at t_k (the host's last row has no step after it)
    actuator_error = np.max(np.abs(wine[:-1, 2] - linux["actuator_force"][:-1]))
    print(f"Wine: peak tendon force {float(summary['peak_tendon_force']):.6f} N, peak actuator "
          f"force {float(summary['peak_actuator_force']):.6f} N; Linux: "
          f"{linux['tendon_force'].max():.6f} N, {linux['actuator_force'][:-1].max():.6f} N; max "
          f"differences {tendon_error:.2e} N, {actuator_error:.2e} N; Wine wall time {wall:.1f} s")
    assert tendon_error < 1e-6 and actuator_error < 1e-6
    assert linux["actuator_force"].max() > 100.0     # the actuator works: not a trivial loop
    assert abs(float(summary["peak_tendon_force"]) - linux["tendon_force"].max()) < 1e-6
    assert abs(float(summary["peak_actuator_force"]) - linux["actuator_force"][:-1].max()) < 1e-6
