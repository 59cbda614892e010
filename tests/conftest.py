"""Shared test fixtures."""

from __future__ import annotations

import pytest

from cosim.master import exit_guard


@pytest.fixture(scope="session", autouse=True)
def pythonfmu_exit_guard() -> None:
    """Tests load PythonFMU FMUs in-process: guard the interpreter exit (PythonFMU #229)."""
    exit_guard.install()
