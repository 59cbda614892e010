"""What the tests need to run the PythonFMU FMUs in C hosts (fmuCheck, OMSimulator, our C host)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from cosim.export.c_host import NoSharedLibpython, python_host_environment


def c_host_environment(**extra: str) -> dict[str, str]:
    """The C host's environment for this interpreter (the test skips where it cannot have one)."""
    try:
        return python_host_environment(**extra)
    except NoSharedLibpython as exc:
        pytest.skip(str(exc))


def compile_c_host(source: Path, folder: Path, *flags: str) -> Path:
    """``source`` (a host of tests/) compiled with the FMI 2.0 headers fmpy ships, into
    ``folder``; the test skips where there is no C compiler."""
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.skip(f"no C compiler for {source.name}")
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    binary = folder / source.stem
    done = subprocess.run([compiler, "-O2", "-Wall", "-Werror", "-std=c11", *flags, f"-I{headers}",
                           "-o", str(binary), str(source), "-ldl"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return binary
