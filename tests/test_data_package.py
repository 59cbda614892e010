"""The repository stands alone (issue 15, item 7): the data the project reads ships inside the
package, is found by default from any install, and nothing points outside the checkout.

The fresh-clone check (a clone with nothing beside it, ``pip install -e .`` and ``pip install .``
in fresh virtual environments, ``python -m cosim validate --quick``) is the manual one of the
issue; these tests pin what makes it pass.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:   # Python 3.10: pytest brings tomli there
    import tomli as tomllib

import cosim.studies.validation as validation_package
from cosim.studies.validation import tasks as vtasks

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = Path(validation_package.__file__).resolve().parent
DATA_README = vtasks.PACKAGED_DATA_DIR / "README.md"


def _readme_digests() -> dict[str, str]:
    """relative path -> SHA-256, from the provenance README's list."""
    text = DATA_README.read_text(encoding="utf-8")
    return {name: digest for digest, name in re.findall(r"^([0-9a-f]{64})  (\S+)$", text, re.M)}


def test_default_data_dir_is_inside_the_package(monkeypatch):
    monkeypatch.delenv(vtasks.DATA_ENV, raising=False)
    data = vtasks.default_data_dir().resolve()
    assert data.is_relative_to(PACKAGE_DIR), data          # found via the package, not the checkout
    assert not data.is_relative_to(ROOT.parent / "shared")
    assert vtasks.check_data_dir(data) == vtasks.default_data_dir()   # every task's files are there


def test_every_data_file_is_the_upstream_file_named_in_the_readme():
    digests = _readme_digests()
    expected = {"gait2392.osim"} | {f"{trial}/{name}" for trial, *_ in vtasks.GAIT_TRIALS.values()
                                    for name in ("ik.sto", "emgFilt.sto")}
    assert set(digests) == expected
    for name, digest in digests.items():
        assert hashlib.sha256((vtasks.PACKAGED_DATA_DIR / name).read_bytes()).hexdigest() == digest, name
    shipped = {p.relative_to(vtasks.PACKAGED_DATA_DIR).as_posix()
               for p in vtasks.PACKAGED_DATA_DIR.rglob("*") if p.is_file()}
    assert shipped == expected | {"LICENSE", "README.md"}


def test_the_licence_and_the_provenance_are_kept():
    licence = (vtasks.PACKAGED_DATA_DIR / "LICENSE").read_text(encoding="utf-8")
    assert "Apache License" in licence and "Version 2.0, January 2004" in licence
    readme = DATA_README.read_text(encoding="utf-8")
    for fact in ("github.com/CEINMS-RT/LowerLimbModel", "4056e1c6de2276f174c1b1ef3f1de5ea017a0f07",
                 "subject 06", "10.5281/zenodo.6457662", "Apache License 2.0"):
        assert fact in readme, fact


def _package_data() -> dict[str, list[str]]:
    with open(ROOT / "pyproject.toml", "rb") as handle:
        return tomllib.load(handle)["tool"]["setuptools"]["package-data"]


def _covered(package: str, patterns: list[str]) -> set[Path]:
    base = ROOT.joinpath(*package.split("."))
    return {p.resolve() for pattern in patterns for p in base.glob(pattern) if p.is_file()}


@pytest.mark.parametrize("files", [
    pytest.param(lambda: [p for p in (ROOT / "cosim" / "studies" / "validation" / "data").rglob("*")
                          if p.is_file()], id="validation-data"),
    pytest.param(lambda: [ROOT / "benchmarks" / "results.json"], id="benchmark-results"),
])
def test_package_data_puts_the_files_into_a_non_editable_install(files):
    """What setuptools copies into the wheel: each file matches a package-data glob of its
    package (a non-editable install has nothing else)."""
    covered = set().union(*(_covered(pkg, pats) for pkg, pats in _package_data().items()))
    missing = [str(p.relative_to(ROOT)) for p in files() if p.resolve() not in covered]
    assert not missing, missing


def test_nothing_points_to_the_shared_folder_beside_the_checkout():
    """``git grep`` of the shared folder beside the checkout finds only the fmuCheck, OMSimulator
    and fmusim tool paths (tests, .ci/run)."""
    pointer = "../" + "shared"      # spelt so that this file does not match itself
    done = subprocess.run(["git", "grep", "-n", pointer], cwd=ROOT, capture_output=True,
                          text=True, check=False)
    if done.returncode not in (0, 1):
        pytest.skip(f"not a git checkout ({done.stderr.strip()})")
    offending = [line for line in done.stdout.splitlines()
                 if not (line.startswith(("tests/", ".ci/run:"))
                         and any(f"tools/{tool}" in line
                                 for tool in ("fmucheck", "omsimulator", "fmusim")))]
    assert not offending, "\n".join(offending)


def test_validate_quick_runs_on_the_packaged_data(tmp_path):
    """``python -m cosim validate --quick`` from a folder with nothing in it, the data found by
    default: the synthetic dynamometer task too needs the packaged gait2392.osim (its geometry);
    the recordings' default is the other tests' ``DATA``. One muscle: the full quick study takes
    minutes."""
    env = {k: v for k, v in os.environ.items() if k != vtasks.DATA_ENV}
    done = subprocess.run([sys.executable, "-m", "cosim", "validate", "--quick", "--quiet",
                           "--tasks", "dynamometer", "--muscles", "TA",
                           "--out", str(tmp_path / "out")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "out" / "validation.json").is_file()
