"""The mutation passes' configuration names files that exist: ``[tool.mutmut]`` in
pyproject.toml (what mutmut mutates, its test selection, the formulation pass's selection and
deselected tests) and the C pass's map of mechanisms to tests (``tests/c_mutation.py``). A
renamed test file would otherwise leave a selection that silently runs fewer tests, and every
mutant of the module it covered would "survive" or go unchecked (docs/testing.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.c_mutation import TESTS

tomllib = pytest.importorskip("tomllib", reason="tomllib is Python 3.11's (the mutation passes' too)")

ROOT = Path(__file__).resolve().parents[1]
MUTMUT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["mutmut"]


def test_what_mutmut_mutates_exists():
    for pattern in MUTMUT["only_mutate"]:
        assert sorted(ROOT.glob(pattern)), pattern
    for package in MUTMUT["source_paths"]:
        assert (ROOT / package / "__init__.py").is_file(), package


def test_every_selected_test_file_exists():
    for key in ("pytest_add_cli_args_test_selection", "formulation_test_selection"):
        for path in MUTMUT[key]:
            assert (ROOT / path).is_file(), (key, path)
    for node in MUTMUT["formulation_deselect"]:
        path, _, name = node.partition("::")
        assert path in MUTMUT["formulation_test_selection"], node
        assert f"def {name}(" in (ROOT / path).read_text(encoding="utf-8"), node


def test_every_c_mechanism_and_its_tests_exist():
    sources = {p.name for p in (ROOT / "controller" / "clib" / "csrc").glob("*.c")}
    assert set(TESTS) <= sources
    for name, tests in TESTS.items():
        for path in tests:
            assert (ROOT / path).is_file(), (name, path)
