"""What the tests need to run the PythonFMU FMUs in C hosts (fmuCheck, OMSimulator, our C host)."""

from __future__ import annotations

import pytest

from cosim.export.c_host import NoSharedLibpython, python_host_environment


def c_host_environment(**extra: str) -> dict[str, str]:
    """The C host's environment for this interpreter (the test skips where it cannot have one)."""
    try:
        return python_host_environment(**extra)
    except NoSharedLibpython as exc:
        pytest.skip(str(exc))
