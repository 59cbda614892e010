"""What a PythonFMU slave needs of the project's packages: the closure of its project imports.

An FMU carries the modules its slave script runs, not whole folders: a study or a baseline that
sits in a bundled package (``controller/baselines/oracle.py``) stays out, and editing it rebuilds no FMU.
:func:`import_closure` reads the sources (``ast``, nothing is imported) and follows every
``import`` and ``from ... import`` of a project package, at module level or inside a function
(a lazy import runs too), relative ones included; importing ``a.b.c`` also runs ``a/__init__.py``
and ``a/b/__init__.py``, so those and their imports come along. Imports of other packages
(numpy, casadi, the standard library) are the host Python's and are not followed.

Non-Python files of a package (the controller's C sources in ``controller/nlp/csrc``) are data the
modules open by path, not import: :func:`bundled_files` keeps every one of them.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

#: What a bundled package may contain; everything else (caches, editor files) stays out. The C
#: sources are the controller's condensed solver (controller/nlp/csrc: the driver and the dense QP
#: solver, compiled at run time like the generated solver).
BUNDLED_SUFFIXES = (".py", ".json", ".csv", ".txt", ".npz", ".c", ".h")


def package_files(package_dir: Path) -> list[str]:
    """Relative paths (posix) of every file of a package that may be bundled, sorted."""
    files = []
    for path in sorted(Path(package_dir).rglob("*")):
        rel = path.relative_to(package_dir)
        if (path.is_file() and path.suffix in BUNDLED_SUFFIXES
                and not any(part == "__pycache__" or part.startswith(".") for part in rel.parts)):
            files.append(rel.as_posix())
    return files


def module_file(name: str, roots: Mapping[str, Path]) -> Path | None:
    """The source file of the project module ``name`` ("controller.nmpc": the module file or the
    package's ``__init__.py``), or None if it is not a module of the packages in ``roots``
    (top-level package name -> its folder)."""
    top, *rest = name.split(".")
    if top not in roots:
        return None
    base = Path(roots[top]).joinpath(*rest)
    for candidate in (base / "__init__.py", base.with_suffix(".py") if rest else None):
        if candidate is not None and candidate.is_file():
            return candidate
    return None


def module_name(path: Path, roots: Mapping[str, Path]) -> str | None:
    """The dotted name of a project source file (None: a script outside the packages)."""
    path = Path(path).resolve()
    for top, root in roots.items():
        root = Path(root).resolve()
        if path.is_relative_to(root):
            parts = [top, *path.relative_to(root).with_suffix("").parts]
            return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
    return None


def top_package(path: Path) -> Path | None:
    """The folder of the top-level package that holds the source file ``path`` (the highest
    folder above it with an ``__init__.py`` all the way down), None outside a package."""
    folder, top = Path(path).resolve().parent, None
    while (folder / "__init__.py").is_file():
        folder, top = folder.parent, folder
    return top


def imported_names(path: Path, name: str | None) -> set[str]:
    """Every module name ``path`` may import (``from a import b`` gives "a" and "a.b": b may be
    a module); relative imports resolved against ``name`` (the module's dotted name)."""
    tree = ast.parse(Path(path).read_text(encoding="utf-8"), filename=str(path))
    is_package = Path(path).name == "__init__.py"
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if name is None:
                    continue        # a script's relative import has no package to resolve in
                package = name.split(".") if is_package else name.split(".")[:-1]
                package = package[:len(package) - (node.level - 1)]
                base = ".".join(package + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return names


def import_closure(scripts: Iterable[Path], roots: Mapping[str, Path]) -> set[Path]:
    """The project source files that running ``scripts`` may import, transitively.

    Args:
        scripts: slave scripts (inside a package or not; a script itself is not in the result
            unless another module imports it).
        roots: top-level package name -> its folder ("controller" -> ROOT / "controller").

    Returns:
        Resolved paths of the modules and of the ``__init__.py`` of every package on the way.
    """
    found: set[Path] = set()
    pending = [(Path(s).resolve(), module_name(Path(s), roots)) for s in scripts]
    seen_scripts = {path for path, _ in pending}
    while pending:
        path, name = pending.pop()
        for imported in sorted(imported_names(path, name)):
            parts = imported.split(".")
            # a.b.c runs a/__init__.py and a/b/__init__.py before a/b/c.py
            for depth in range(1, len(parts) + 1):
                prefix = ".".join(parts[:depth])
                source = module_file(prefix, roots)
                if source is None:
                    continue
                source = source.resolve()
                if source not in found:
                    found.add(source)
                    if source not in seen_scripts:
                        pending.append((source, prefix))
    return found


def bundled_files(package_dir: Path, modules: set[Path]) -> list[str]:
    """The files of one package that an FMU carries (relative posix paths, sorted): its Python
    modules in ``modules`` (:func:`import_closure`) and all of its data files."""
    package_dir = Path(package_dir).resolve()
    return [rel for rel in package_files(package_dir)
            if not rel.endswith(".py") or (package_dir / rel).resolve() in modules]


__all__ = ["BUNDLED_SUFFIXES", "bundled_files", "import_closure", "imported_names",
           "module_file", "module_name", "package_files", "top_package"]
