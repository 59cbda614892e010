"""What the PythonFMU FMUs carry of the project (cosim/export/bundle.py, cosim/export/pythonfmu.py):
the modules their slave scripts import, no study and no oracle; one copy of a shared package in
every FMU; a rebuild when a bundled source changes and none when only a study does."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from cosim.export import pythonfmu
from cosim.export.bundle import bundled_files, import_closure, package_files
from cosim.export.pythonfmu import (
    CONTROLLER_OPTIONS,
    PYTHONFMU_SLAVES,
    ROOT,
    build_fmu,
    bundle_plan,
)

CONTROLLER_FMUS = ("TendonForceNmpc.fmu", "TendonForcePd.fmu")


@pytest.fixture(scope="module")
def fmus(fmu_dir) -> dict[str, Path]:
    """The run's three PythonFMU FMUs (tests/conftest.py)."""
    return {path.name: path for path in fmu_dir.glob("*.fmu")}


def resources(fmu: Path) -> dict[str, set[str]]:
    """Package name -> the relative paths of its files in the FMU's resources/."""
    packages: dict[str, set[str]] = {}
    with zipfile.ZipFile(fmu) as archive:
        for name in archive.namelist():
            parts = name.split("/")
            if parts[0] == "resources" and len(parts) > 2:
                packages.setdefault(parts[1], set()).add("/".join(parts[2:]))
    return packages


def write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(textwrap.dedent(text), encoding="utf-8")


# ------------------------------------------------------------------------------ the import closure
def test_the_closure_follows_every_kind_of_import_and_leaves_the_rest_out(tmp_path):
    write(tmp_path, {
        "slave.py": """
            import numpy
            from pkg.used import run
            import pkg.sub.deep as deep
        """,
        "pkg/__init__.py": "from pkg import base\n",
        "pkg/base.py": "",
        "pkg/used.py": """
            from .relative import x

            def run():
                from pkg import lazy      # a lazy import runs too
                return lazy
        """,
        "pkg/relative.py": "x = 1\n",
        "pkg/lazy.py": "",
        "pkg/sub/__init__.py": "",
        "pkg/sub/deep.py": "from .. import helper\n",
        "pkg/helper.py": "",
        "pkg/study.py": "import argparse\nfrom pkg.used import run\n",
        "pkg/oracle.py": "from pkg import base\n",
        "pkg/csrc/solver.c": "int f(void) { return 0; }\n",
    })
    roots = {"pkg": tmp_path / "pkg"}
    closure = import_closure([tmp_path / "slave.py"], roots)
    assert {p.relative_to(tmp_path / "pkg").as_posix() for p in closure} == {
        "__init__.py", "base.py", "used.py", "relative.py", "lazy.py", "sub/__init__.py",
        "sub/deep.py", "helper.py"}
    bundled = bundled_files(tmp_path / "pkg", closure)
    assert "csrc/solver.c" in bundled           # data travels with its package
    assert "study.py" not in bundled and "oracle.py" not in bundled
    assert set(package_files(tmp_path / "pkg")) - set(bundled) == {"study.py", "oracle.py"}


# --------------------------------------------------------------------------------- the real FMUs
def test_the_controller_fmus_carry_no_study_and_no_oracle(fmus):
    assert (ROOT / "controller" / "baselines" / "oracle.py").is_file()   # there to be left out
    for name in CONTROLLER_FMUS:
        packages = resources(fmus[name])
        assert set(packages) == {"controller", "fmu_src", "pythonfmu"}, name   # no cosim/
        controller = packages["controller"]
        assert "nmpc.py" in controller and "nlp/csrc/nmpc_rti_condensed.c" in controller, name
        assert "baselines/oracle.py" not in controller, name
        assert not {"comparison.py", "mismatch.py", "library.py"} & controller, name
        # a study has a command line; nothing the FMU runs does
        with zipfile.ZipFile(fmus[name]) as archive:
            for rel in controller | packages["fmu_src"]:
                if rel.endswith(".py"):
                    package = "controller" if rel in controller else "fmu_src"
                    text = archive.read(f"resources/{package}/{rel}").decode("utf-8")
                    assert "import argparse" not in text, (name, package, rel)
        assert set(package_files(ROOT / "controller")) - controller >= {"baselines/oracle.py"}


def test_every_fmu_carries_the_same_copy_of_a_package(fmus):
    """All PythonFMU FMUs of a process share one interpreter: the copy of a package that the
    first FMU imports serves the others, so it must hold what they import from it."""
    packages = {name: resources(path) for name, path in fmus.items()}
    assert packages["MtuLegPlant.fmu"]["fmu_src"] == packages["TendonForceNmpc.fmu"]["fmu_src"] \
        == packages["TendonForcePd.fmu"]["fmu_src"]
    assert packages["TendonForceNmpc.fmu"]["controller"] == packages["TendonForcePd.fmu"]["controller"]
    assert "hopping.py" in packages["MtuLegPlant.fmu"]["fmu_src"]    # the NMPC's, not the plant's


def test_the_plant_first_then_the_controllers_in_one_interpreter(fmus, tmp_path):
    """As a master without the project installed loads them: the plant's resources/ first on
    sys.path, then each controller's; every module a controller FMU carries imports, and each
    from the copy of the FMU that brought its package first."""
    folders = {}
    for name, path in fmus.items():
        folders[name] = tmp_path / name
        with zipfile.ZipFile(path) as archive:
            archive.extractall(folders[name])
    modules = sorted(f"{package}.{rel[:-3].replace('/', '.')}".removesuffix(".__init__")
                     for package, files in resources(fmus["TendonForceNmpc.fmu"]).items()
                     if package != "pythonfmu" for rel in files if rel.endswith(".py"))
    script = textwrap.dedent(f"""
        import importlib, json, sys
        folders = {json.dumps({k: str(v / "resources") for k, v in folders.items()})}
        order = ["MtuLegPlant.fmu", "TendonForceNmpc.fmu", "TendonForcePd.fmu"]
        for name, slave in zip(order, ["mtu_leg_plant", "tendon_force_nmpc", "tendon_force_pd"]):
            sys.path.insert(0, folders[name])
            importlib.import_module(slave)
        for module in {modules!r}:
            importlib.import_module(module)
        import controller, fmu_src
        assert fmu_src.__file__.startswith(folders["MtuLegPlant.fmu"]), fmu_src.__file__
        assert controller.__file__.startswith(folders["TendonForceNmpc.fmu"]), controller.__file__
        print(len({modules!r}))
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert int(done.stdout.split()[-1]) == len(modules) > 30


# -------------------------------------------------------------------------- the build cache
@pytest.fixture()
def project_copy(tmp_path) -> Path:
    """controller/ and fmu_src/ copied, to edit a file and see what the build does."""
    for package in ("controller", "fmu_src"):
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_a_study_edit_rebuilds_no_fmu_and_a_bundled_edit_does(project_copy, tmp_path_factory):
    root = project_copy
    slaves = [root / Path(s).relative_to(ROOT) for s in PYTHONFMU_SLAVES]
    dest = tmp_path_factory.mktemp("built")

    def build() -> Path:
        return build_fmu(root / "controller" / "fmu" / "tendon_force_nmpc.py", dest,
                         [root / "controller", root / "fmu_src"], shared_with=slaves,
                         model_identifier="TendonForceNmpc", **CONTROLLER_OPTIONS)

    def digest() -> str:
        info = json.loads(zipfile.ZipFile(build()).read("resources/build_info.json"))
        return info["digest"]

    first = digest()
    stamp = (dest / "TendonForceNmpc.fmu").stat().st_mtime_ns
    with (root / "controller" / "baselines" / "oracle.py").open("a", encoding="utf-8") as oracle:
        oracle.write("\n# a study's edit\n")
    (root / "controller" / "a_new_study.py").write_text("import argparse\n", encoding="utf-8")
    assert digest() == first
    assert (dest / "TendonForceNmpc.fmu").stat().st_mtime_ns == stamp     # reused, not rebuilt
    with (root / "controller" / "nmpc.py").open("a", encoding="utf-8") as nmpc:
        nmpc.write("\n# an edit of a module the FMU runs\n")
    second = digest()
    assert second != first
    # a new import brings its module in (and changes the digest with it)
    with (root / "controller" / "nmpc.py").open("a", encoding="utf-8") as nmpc:
        nmpc.write("\nfrom controller.baselines import oracle  # noqa\n")
    assert digest() != second
    assert "baselines/oracle.py" in resources(dest / "TendonForceNmpc.fmu")["controller"]


def test_the_plan_of_the_project_fmus_is_their_slaves_imports():
    plan = bundle_plan(PYTHONFMU_SLAVES, [pythonfmu.CONTROLLER_SRC, pythonfmu.FMU_SRC])
    controller = set(plan["controller"][1])
    assert {"nmpc.py", "baselines/predictive_pd.py", "estimation/offset.py",
            "fmu/configuration.py"} <= controller
    assert "baselines/oracle.py" not in controller
