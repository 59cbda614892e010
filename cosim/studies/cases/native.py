"""The native controller FMU as a column of a study (``--native``): its twins and its build.

:func:`with_native_columns` adds, after each controller of a study that runs the PythonFMU
controller FMU (``TendonForceNmpc.fmu``) with a ``configuration`` named in
:data:`NATIVE_CONFIGURATIONS`, its native twin "<name>_native": the same
:class:`cosim.studies.cases.runner.ControllerSpec` (start values, told the actuator or not) with
the native FMU's file (``TendonForceNmpcNative.fmu``, :func:`cosim.export.native.
build_native_fmus`). The case runner compares each twin with its controller case by case
(:mod:`cosim.studies.cases.twins`) and records a case the native FMU refuses at initialisation
as "not served".
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path

from cosim.defaults import CONTROLLER_FMU
from cosim.export.native import CONTROLLER_ID, build_native_fmus
from cosim.studies.cases.runner import ControllerSpec

#: The native controller FMU's file in the FMU folder.
NATIVE_FMU = f"{CONTROLLER_ID}.fmu"
#: The configurations whose controllers get a native twin with ``--native``: the robust NMPC,
#: the controller FMU's default (the native build refuses it by name until it serves it: every
#: case is then "not served").
NATIVE_CONFIGURATIONS: tuple[str, ...] = ("robust",)
#: The twin's name: its controller's name and this.
NATIVE_SUFFIX = "_native"


def native_twin(spec: ControllerSpec) -> ControllerSpec:
    """``spec`` on the native controller FMU, named "<name>_native"."""
    return replace(spec, name=spec.name + NATIVE_SUFFIX, fmu=NATIVE_FMU, twin_of=spec.name)


def with_native_columns(controllers: Sequence[ControllerSpec],
                        configurations: Iterable[str] = NATIVE_CONFIGURATIONS
                        ) -> list[ControllerSpec]:
    """``controllers`` with the native twin of each PythonFMU NMPC whose ``configuration`` is
    one of ``configurations`` right after it."""
    wanted = set(configurations)
    result = []
    for spec in controllers:
        result.append(spec)
        if spec.fmu == CONTROLLER_FMU and dict(spec.parameters).get("configuration") in wanted:
            result.append(native_twin(spec))
    return result


def build_native(fmu_dir: Path) -> list[Path]:
    """The native FMUs in ``fmu_dir`` beside the PythonFMU ones (stale ones only)."""
    return build_native_fmus(Path(fmu_dir), force=False)


__all__ = ["NATIVE_CONFIGURATIONS", "NATIVE_FMU", "NATIVE_SUFFIX", "build_native", "native_twin",
           "with_native_columns"]
