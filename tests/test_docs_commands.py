"""Every ``python -m MODULE`` that README.md and docs/*.md tell a reader to run names a module
that exists (a module that moved, e.g. a study out of the controller package, leaves no stale
command behind)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMAND = re.compile(r"python -m ([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)")


def documented_modules() -> dict[str, list[str]]:
    """Module name -> the documents that run it."""
    found: dict[str, list[str]] = {}
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for name in COMMAND.findall(path.read_text(encoding="utf-8")):
            found.setdefault(name, []).append(path.name)
    return found


def test_the_finder_reads_commands():
    assert COMMAND.findall("run `python -m cosim.studies.mismatch.library --quick` or "
                           "python -m cosim.") == ["cosim.studies.mismatch.library", "cosim"]


def test_every_documented_module_command_exists():
    modules = documented_modules()
    assert "cosim" in modules and "cosim.studies.mismatch.library" in modules
    missing = {name: files for name, files in modules.items()
               if importlib.util.find_spec(name) is None}
    assert not missing, missing
