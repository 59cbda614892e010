"""New processes import the project from where this process did, not from an FMU's bundle.

PythonFMU puts the ``resources/`` folder of every FMU it instantiates at the front of
``sys.path`` (and never takes it away). This process is unaffected: its ``fmu_src``,
``controller`` and ``cosim`` are imported before any FMU runs, so later imports of their modules
follow the packages' own ``__path__``. A spawned child (a Dask worker, a multiprocessing job)
starts from this process's ``sys.path`` and imports everything afresh: it would take the project
from the first FMU's bundled copy, which holds only what that FMU runs (``cosim.export.bundle``),
and fail on a study module (``ModuleNotFoundError: controller.baselines.oracle``). A program run
with ``subprocess`` builds its own ``sys.path`` and needs none of this.
:func:`project_imports_for_new_processes` hides the FMUs' folders from the processes started
inside it.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fmu_src.fmi.slave import BUILD_INFO_FILE


def is_fmu_resources(entry: str) -> bool:
    """A ``sys.path`` entry that is the ``resources/`` folder of one of the project's PythonFMU
    FMUs (it holds the build record, beside the FMU's ``modelDescription.xml``)."""
    path = Path(entry)
    return (path.name == "resources" and (path / BUILD_INFO_FILE).is_file()
            and (path.parent / "modelDescription.xml").is_file())


@contextmanager
def project_imports_for_new_processes() -> Iterator[None]:
    """Processes started inside the block get ``sys.path`` without the FMUs' ``resources/``
    folders; this process gets its own back afterwards (with whatever was added meanwhile)."""
    hidden = [entry for entry in sys.path if is_fmu_resources(entry)]
    sys.path[:] = [entry for entry in sys.path if entry not in hidden]
    try:
        yield
    finally:
        sys.path[:0] = [entry for entry in hidden if entry not in sys.path]


__all__ = ["is_fmu_resources", "project_imports_for_new_processes"]
