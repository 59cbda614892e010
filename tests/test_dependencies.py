"""The README's first command installs what every command it documents imports (issue 15, item 8).

``pip install -e .`` installs the base dependencies of ``pyproject.toml``; ``python -m cosim sweep``
then failed with "No module named 'distributed'" and ``validate`` without ``opensim``. Every
third-party module that the project's code imports (lazy imports included) must come from a base
dependency or from one of theirs; only the other masters of ``python -m cosim other-master``
(the ``masters`` extra, which that command names when they are missing) are optional.
"""

from __future__ import annotations

import ast
import importlib.metadata
import sys
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

try:
    import tomllib
except ModuleNotFoundError:   # Python 3.10: pytest brings tomli there
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_src", "controller", "cosim", "benchmarks")
#: Optional on purpose: the other co-simulation masters (``pip install -e ".[masters]"``).
OPTIONAL = {"libcosimpy", "ecospy"}
#: Scripts another interpreter runs, with what it has: the acados anchor's worker runs in the venv
#: that benchmarks.acados_anchor creates (its wheel replaces casadi, so it cannot be an extra here).
SEPARATE_INTERPRETER = {"benchmarks/acados_worker.py"}


def imported_modules() -> dict[str, set[str]]:
    """Top-level module -> the project files that import it (every import statement)."""
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            if str(path.relative_to(ROOT)) in SEPARATE_INTERPRETER:
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                for name in names:
                    found.setdefault(name.split(".")[0], set()).add(
                        str(path.relative_to(ROOT)))
    return found


def base_requirements() -> list[Requirement]:
    with open(ROOT / "pyproject.toml", "rb") as handle:
        project = tomllib.load(handle)["project"]
    return [Requirement(text) for text in project["dependencies"]]


def installed_closure(requirements: list[Requirement]) -> set[str]:
    """Canonical names of the distributions these requirements install (markers evaluated
    here, extras followed)."""
    seen: set[str] = set()
    todo = [(r, frozenset()) for r in requirements if r.marker is None or r.marker.evaluate()]
    while todo:
        requirement, _ = todo.pop()
        name = canonicalize_name(requirement.name)
        key = f"{name}[{','.join(sorted(requirement.extras))}]"
        if key in seen:
            continue
        seen.add(key)
        try:
            declared = importlib.metadata.requires(requirement.name) or []
        except importlib.metadata.PackageNotFoundError:
            continue
        for text in declared:
            child = Requirement(text)
            environments = [{"extra": e} for e in requirement.extras] or [{"extra": ""}]
            if child.marker is None or any(child.marker.evaluate(env) for env in environments):
                todo.append((child, frozenset()))
    return {key.split("[")[0] for key in seen}


def test_the_base_dependencies_cover_every_import_of_the_commands():
    distributions = importlib.metadata.packages_distributions()
    project = set(PACKAGES)
    closure = installed_closure(base_requirements())
    missing = {}
    for module, files in sorted(imported_modules().items()):
        if module in sys.stdlib_module_names or module in project or module == "__future__":
            continue
        names = {canonicalize_name(d) for d in distributions.get(module, [module])}
        if names & OPTIONAL or names & closure:
            continue
        missing[module] = sorted(files)
    assert not missing, f"imported but not installed by `pip install -e .`: {missing}"


def test_the_closure_follows_extras():
    """The check above is not vacuous: dask alone does not bring distributed, dask[distributed] does."""
    assert "distributed" not in installed_closure([Requirement("dask")])
    assert "distributed" in installed_closure([Requirement("dask[distributed]")])
