"""cosim.master.child_imports: processes started while PythonFMU FMUs are loaded import the
project from where this process did, not from an FMU's bundled copy (a Dask worker of
``compare --dask`` or ``sweep`` after an in-process run failed to start:
``No module named 'controller.baselines'``)."""

from __future__ import annotations

import subprocess
import sys

from cosim.master.child_imports import is_fmu_resources, project_imports_for_new_processes
from tests.fmu_stepping import SteppedFmu


def _child_imports(module: str, cwd) -> subprocess.CompletedProcess:
    """A new interpreter started, as multiprocessing's spawn starts one, with this process's
    ``sys.path``; it imports ``module``."""
    code = f"import sys; sys.path[:0] = {list(sys.path)!r}; import {module}"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def test_a_new_process_imports_the_project_not_an_fmus_bundle(controller_fmu, tmp_path):
    with SteppedFmu(controller_fmu, "loaded"):   # PythonFMU puts resources/ first on sys.path
        resources = [entry for entry in sys.path if is_fmu_resources(entry)]
        assert resources, sys.path[:3]
        bundled = _child_imports("controller.baselines.oracle", tmp_path)
        assert bundled.returncode != 0 and "No module named" in bundled.stderr   # the bundle's
        with project_imports_for_new_processes():
            assert not any(is_fmu_resources(entry) for entry in sys.path)
            done = _child_imports("controller.baselines.oracle", tmp_path)
            assert done.returncode == 0, done.stderr
        assert set(resources) <= set(sys.path)   # this process's own path is back


def test_only_an_fmus_resources_folder_is_hidden(tmp_path):
    fmu = tmp_path / "fmu"
    (fmu / "resources").mkdir(parents=True)
    (fmu / "resources" / "build_info.json").write_text("{}")
    assert not is_fmu_resources(str(fmu / "resources"))   # no modelDescription.xml beside it
    (fmu / "modelDescription.xml").write_text("<fmiModelDescription/>")
    assert is_fmu_resources(str(fmu / "resources"))
    assert not is_fmu_resources(str(tmp_path)) and not is_fmu_resources("")
