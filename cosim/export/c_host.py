"""What a C or C++ host (OMSimulator, the FMU Compliance Checker, Simulink, a Modelica tool) needs
to run this project's PythonFMU FMUs with the current interpreter.

PythonFMU's binary is not linked to libpython, so the host process needs this interpreter's
shared libpython in ``LD_PRELOAD``, its base prefix as ``PYTHONHOME`` and its site-packages (numpy,
scipy, casadi) on ``PYTHONPATH`` (``docs/other-tools.md``).
"""

from __future__ import annotations

import os
import sys
import sysconfig
from collections.abc import Mapping
from pathlib import Path

from cosim.errors import UserError


class NoSharedLibpython(UserError):
    """This interpreter has no shared libpython, which a C host would need to preload."""


def shared_libpython() -> Path:
    """This interpreter's shared libpython; NoSharedLibpython if there is none."""
    library = Path(str(sysconfig.get_config_var("LIBDIR"))) / str(sysconfig.get_config_var("INSTSONAME"))
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not library.is_file():
        raise NoSharedLibpython(f"this Python has no shared libpython ({library}): a C host "
                                "cannot load it")
    return library


def python_host_environment(base: Mapping[str, str] | None = None, **extra: str) -> dict[str, str]:
    """``base`` (default: this process's environment) set up for PythonFMU FMUs in a C host, plus
    the ``extra`` variables."""
    library = shared_libpython()
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    env = {k: v for k, v in (os.environ if base is None else base).items()
           if k not in ("PYTHONHOME", "PYTHONPATH", "LD_PRELOAD")}
    env.update(LD_PRELOAD=str(library), PYTHONHOME=sys.base_prefix,
               PYTHONPATH=os.pathsep.join(paths), **extra)
    return env


__all__ = ["NoSharedLibpython", "python_host_environment", "shared_libpython"]
