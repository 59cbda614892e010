"""The layer rules of docs/architecture.md, checked by tools: import-linter's contracts in
pyproject.toml, no import cycle between the project's modules (lazy imports included), and a
controller package whose sub-packages show its layers."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_src", "controller", "cosim", "benchmarks")


def test_import_linter_contracts_are_kept():
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run([str(lint), "--config", str(ROOT / "pyproject.toml")], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "BROKEN" not in done.stdout and "8 kept, 0 broken" in done.stdout, done.stdout[-3000:]


def import_cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = 0
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        cycles.append(sorted(component))
    return cycles


def test_the_cycle_finder_finds_a_cycle():
    graph = grimp.ImportGraph()
    for module in ("a", "b", "c"):
        graph.add_module(module)
    graph.add_import(importer="a", imported="b")
    graph.add_import(importer="b", imported="a")
    graph.add_import(importer="b", imported="c")
    assert import_cycles(graph) == [["a", "b"]]


def test_no_import_cycles():
    graph = grimp.build_graph(*PACKAGES)
    assert import_cycles(graph) == []


#: The most modules directly in controller/ (its core); the rest lives in the sub-packages.
MAX_CONTROLLER_MODULES = 6
CONTROLLER_PACKAGES = ("clib", "nlp", "estimation", "configurations", "baselines", "fmu")


def test_the_controller_package_shows_its_layers():
    """A few core modules directly in controller/, each sub-package of the import-linter
    contract with an __init__ whose docstring names its public face (its modules)."""
    root = ROOT / "controller"
    modules = sorted(p.name for p in root.glob("*.py") if p.name != "__init__.py")
    assert len(modules) <= MAX_CONTROLLER_MODULES, modules
    packages = sorted(p.parent.name for p in root.glob("*/__init__.py"))
    assert packages == sorted(CONTROLLER_PACKAGES)
    for name in CONTROLLER_PACKAGES:
        init = root / name / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))) or ""
        for module in sorted((root / name).glob("*.py")):
            if module.name != "__init__.py":
                assert f"controller.{name}.{module.stem}" in doc, (init, module.name)


#: Private names of other libraries that a test has to use, there being no public way: the
#: methods by which PythonFMU's C wrapper (the host's side) gets and sets an FMU state, and
#: argparse's parser internals (the help texts of every option).
THIRD_PARTY_PRIVATE = frozenset({
    "_get_fmu_state", "_set_fmu_state", "_fmu_state_to_bytes", "_fmu_state_from_bytes",
    "_actions", "_SubParsersAction", "_HelpAction", "_get_formatter", "_expand_help",
    # ctypes' documented class attributes of a Structure and an Array type
    "_fields_", "_type_"})


def private_reach_ins(path: Path) -> list[str]:
    """``obj._name`` in ``path`` on an object other than ``self``, ``cls`` or ``super()``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            continue
        owner = node.value
        if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
            continue
        if (isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name)
                and owner.func.id == "super"):
            continue
        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_the_finder_finds_a_private_reach_in(tmp_path, monkeypatch):
    source = tmp_path / "module.py"
    source.write_text("class A:\n    def f(self, other):\n        self._x = super()._y\n"
                      "        return other._z\n", encoding="utf-8")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert private_reach_ins(source) == ["module.py:4: other._z"]


def test_no_module_reads_or_writes_another_objects_private_attributes():
    """Hand-overs, resets and snapshots go through public methods and properties (issue 25)."""
    found = [hit for package in (*PACKAGES, "tests") for path in sorted((ROOT / package).rglob("*.py"))
             for hit in private_reach_ins(path) if hit.rsplit(".", 1)[-1] not in THIRD_PARTY_PRIVATE]
    assert found == []
