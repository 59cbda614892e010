"""Shared test fixtures: the exit guard, and the project's FMUs built once per test run.

The FMUs (``fmu_dir``: MtuLegPlant, TendonForceNmpc, TendonForcePd as ``python -m cosim build``
makes them; ``native_fmus``: the Python-free twins) are built once per run into one folder of
that run and shared by every test file that uses them unchanged. Under pytest-xdist (``-n
auto``) each worker is its own session: the workers of one run share the folder through the
run's common temporary root, and a file lock makes the first worker build while the others wait
(then find the FMUs up to date: the builders skip FMUs whose source digest matches). Tests that
build an FMU of their own (other options, a broken FMU, a user's FMU) keep doing so.
"""

from __future__ import annotations

import fcntl
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from cosim.defaults import CONTROLLER_FMU, PD_FMU, PLANT_FMU
from cosim.master import exit_guard


@pytest.fixture(autouse=True)
def fresh_project_caches_under_mutmut() -> None:
    """Under mutmut (``MUTANT_UNDER_TEST`` set: docs/testing.md), empty the functools caches of
    the project and of the tests before each test. mutmut forks each mutant's run from the
    process that recorded which test calls which function: without this, the mutant's tests
    read values that the recording run cached from the unmutated code (and the recording itself
    credits a cached function only to the first test that filled the cache)."""
    if "MUTANT_UNDER_TEST" not in os.environ:
        return
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] in ("fmu_src", "controller", "cosim", "tests") or name.startswith("test_"):
            for value in list(vars(module).values()):
                clear = getattr(value, "cache_clear", None)
                if callable(clear):
                    clear()


@pytest.fixture(scope="session", autouse=True)
def pythonfmu_exit_guard() -> None:
    """Tests load PythonFMU FMUs in-process: guard the interpreter exit (PythonFMU #229)."""
    exit_guard.install()


def _run_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary folder of this run that all its xdist workers share (a worker's basetemp
    is ``<run>/popen-gwN``); without xdist, this session's basetemp."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder/.build.lock`` (released when the process dies too)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _build_shared(tmp_path_factory: pytest.TempPathFactory, name: str,
                  build: Callable[[Path], list[Path]]) -> list[Path]:
    """``build(folder)`` into this run's shared ``name`` folder, one worker at a time."""
    folder = _run_root(tmp_path_factory) / name
    with _locked(folder):
        return build(folder)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """The folder of this run's PythonFMU FMUs, built by ``cosim.export.pythonfmu.build_all``
    (what ``python -m cosim build`` does). Tests must not write into it."""
    from cosim.export.pythonfmu import build_all

    built = _build_shared(tmp_path_factory, "session_fmus", build_all)
    return built[0].parent


@pytest.fixture(scope="session")
def plant_fmu(fmu_dir) -> Path:
    """This run's MtuLegPlant.fmu."""
    return fmu_dir / PLANT_FMU


@pytest.fixture(scope="session")
def controller_fmu(fmu_dir) -> Path:
    """This run's TendonForceNmpc.fmu."""
    return fmu_dir / CONTROLLER_FMU


@pytest.fixture(scope="session")
def pd_fmu(fmu_dir) -> Path:
    """This run's TendonForcePd.fmu."""
    return fmu_dir / PD_FMU


@pytest.fixture(scope="session")
def native_fmus(tmp_path_factory) -> dict[str, Path]:
    """This run's native FMUs by identifier (``cosim.export.native.build_native_fmus``; the
    finished FMUs also sit in the project's cache, so a build is a copy unless a source changed).
    Their own folder: the native build writes its generated sources beside the FMUs."""
    from cosim.export.native import build_native_fmus

    return {p.stem: p for p in _build_shared(tmp_path_factory, "session_native_fmus",
                                             build_native_fmus)}


@pytest.fixture(scope="session")
def native_plant_fmu(native_fmus) -> Path:
    """This run's MtuLegPlantNative.fmu."""
    from cosim.export.native import PLANT_ID

    return native_fmus[PLANT_ID]


@pytest.fixture(scope="session")
def native_nmpc_fmu(native_fmus) -> Path:
    """This run's TendonForceNmpcNative.fmu (skipped where the controller package does not
    provide its sources)."""
    from cosim.export.native import CONTROLLER_ID

    if CONTROLLER_ID not in native_fmus:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    return native_fmus[CONTROLLER_ID]


@pytest.fixture(scope="session")
def native_default_nmpc_fmu(tmp_path_factory, native_nmpc_fmu) -> Path:
    """This run's TendonForceNmpcNative.fmu built for ``configuration = default`` (one NLP, no
    estimator: ``nmpc_fmu.spec({"configuration": "default"})``), in a folder of its own (the
    default build, :func:`native_nmpc_fmu`, is robust)."""
    from cosim.export.native import nmpc_fmu
    from cosim.export.native.build import build_native_fmu

    def build(folder: Path) -> list[Path]:
        return [build_native_fmu(nmpc_fmu.spec({"configuration": "default"}), folder)]

    return _build_shared(tmp_path_factory, "session_native_default_nmpc", build)[0]
