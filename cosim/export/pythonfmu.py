"""Building the project's FMUs with PythonFMU, and rebuilding only when the sources changed.

- :func:`build_fmu` builds any PythonFMU slave script. Project packages (e.g. ``fmu_src``) are
  copied into the FMU's ``resources/``, which PythonFMU puts first on ``sys.path``: their data
  files and only the Python modules the slave scripts import (:func:`bundle_plan`, the import
  closure of :mod:`cosim.export.bundle`; no study, no baseline such as ``controller/baselines/oracle.py``).
  The FMU then needs only numpy/scipy/casadi in the host Python, listed in
  ``resources/requirements.txt``. ``resources/build_info.json`` records a digest of the script,
  the bundled files, the options and the PythonFMU version (:func:`sources_digest`); an FMU is
  rebuilt only if that digest changed (:func:`is_up_to_date`) or ``force`` is given.
- :data:`FMU_BUILDERS` maps each FMU name to its builder; :func:`build_all` runs them all.
  Register a new FMU with ``FMU_BUILDERS["Name"] = build_name_fmu`` (signature
  ``(dest: Path, force: bool) -> Path``).

Bundling and two FMUs in one process: each FMU carries its own copy of ``fmu_src``, but all
PythonFMU FMUs in a process share one interpreter, so the first ``import fmu_src`` (by the host
or by the first FMU instantiated) is used by all of them. FMUs built together by
:func:`build_all` bundle identical copies, so that is harmless; an FMU that finds a different
copy already imported logs a warning listing the differing files
(:func:`fmu_src.fmi.slave.shadowed_package_differences`). For the same reason every FMU bundles
the modules that any of :data:`PYTHONFMU_SLAVES` imports from a package it carries, not only
its own: the copy that one FMU imports first must hold the modules the others import from it
(the plant's slave alone does not import ``fmu_src.hopping``, the NMPC's does).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import pythonfmu
from pythonfmu.builder import FmuBuilder

from cosim.arguments import DefaultsHelpFormatter
from cosim.defaults import CONTROLLER_FMU, FMU_DIR, PLANT_FMU
from cosim.errors import UserError
from cosim.export.bundle import bundled_files, import_closure, top_package
from cosim.export.native import build_native_fmus
from cosim.export.native.platforms import missing_platforms_note
from cosim.files import output_folder
from fmu_src.fmi.slave import BUILD_INFO_FILE, file_digests, read_build_info

ROOT = Path(__file__).resolve().parents[2]
FMU_SRC = ROOT / "fmu_src"
CONTROLLER_SRC = ROOT / "controller"

#: The slave scripts of the project's PythonFMU FMUs (plant, NMPC, PD). Several FMUs run in one
#: process (a master loads the plant and a controller) and share its packages, so every FMU that
#: bundles a project package carries what any of these imports from it (:func:`build_fmu`).
PYTHONFMU_SLAVES = (FMU_SRC / "mtu_leg_plant.py", CONTROLLER_SRC / "fmu" / "tendon_force_nmpc.py",
                    CONTROLLER_SRC / "fmu" / "tendon_force_pd.py")

#: Host-Python packages a plant FMU imports (versions taken from this project's metadata).
PLANT_REQUIREMENTS = ("numpy", "scipy", "casadi")

#: FMU build options of the plant (PythonFMU ``build_FMU`` keywords).
PLANT_OPTIONS: dict[str, bool] = {
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
    "needsExecutionTool": True,           # it needs an installed Python: honest
    "canHandleVariableCommunicationStepSize": True,
}


#: A bundle: package name -> (its folder, the relative paths of the files the FMU carries).
Bundle = Mapping[str, tuple[Path, list[str]]]


def bundle_plan(scripts: Iterable[Path],
                packages: Iterable[Path]) -> dict[str, tuple[Path, list[str]]]:
    """What an FMU carries of each package folder in ``packages``: its data files and the modules
    that running ``scripts`` may import (:func:`cosim.export.bundle.import_closure`). The imports
    are followed through the scripts' own packages too (the NMPC's slave reaches
    ``fmu_src.hopping`` through ``controller``), whether or not this FMU bundles them."""
    scripts = [Path(s).resolve() for s in scripts]
    folders = {Path(p).resolve().name: Path(p).resolve() for p in packages}
    if not folders:
        return {}
    roots = {top.name: top for top in map(top_package, scripts) if top is not None}
    modules = import_closure(scripts, {**roots, **folders})
    return {name: (folder, bundled_files(folder, modules)) for name, folder in folders.items()}


def requirements_for(names: Iterable[str]) -> list[str]:
    """Requirement lines for ``names`` with this project's version specifiers."""
    wanted = set(names)
    try:
        declared = importlib.metadata.requires("tendon-force-nmpc") or []
    except importlib.metadata.PackageNotFoundError:
        declared = []
    lines = {}
    for requirement in declared:
        if ";" in requirement:     # extras such as test dependencies
            continue
        name = requirement.split("[")[0]
        for sep in ("=", ">", "<", "!", "~", " "):
            name = name.split(sep)[0]
        if name in wanted:
            lines[name] = requirement.strip()
    return [lines.get(name, name) for name in sorted(wanted)]


def sources_digest(slave_script: Path, bundle: Bundle, options: dict,
                   requirements: Iterable[str]) -> tuple[str, dict[str, dict[str, str]]]:
    """SHA-256 over everything that goes into an FMU (the files of ``bundle``, not the rest of
    their packages: editing a study rebuilds no FMU), and the per-file digests of each package."""
    slave_script = Path(slave_script)
    bundled = {name: file_digests(folder, files) for name, (folder, files) in bundle.items()}
    record = {
        "script": [slave_script.name, hashlib.sha256(slave_script.read_bytes()).hexdigest()],
        "bundled": bundled,
        "options": {k: options[k] for k in sorted(options)},
        "requirements": sorted(requirements),
        "pythonfmu": pythonfmu.__version__,
    }
    text = json.dumps(record, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest(), bundled


def is_up_to_date(fmu: Path, digest: str) -> bool:
    """True if ``fmu`` exists and was built from sources with this digest."""
    info = read_build_info(fmu) if Path(fmu).is_file() else None
    return info is not None and info.get("digest") == digest


def build_fmu(slave_script: Path, dest_dir: Path, project_files: Iterable[Path] = (),
              *, shared_with: Iterable[Path] = (), model_identifier: str | None = None,
              requirements: Iterable[str] = (), force: bool = False, **options) -> Path:
    """Build (or reuse) the FMU of a PythonFMU slave script.

    Args:
        slave_script: the script with the Fmi2Slave subclass; its file name is the module
            name inside the FMU and must be unique among the FMUs of a process.
        dest_dir: folder of the FMU, created if needed.
        project_files: packages (folders) or single files to bundle into ``resources/``;
            a folder gives its data files (:data:`cosim.export.bundle.BUNDLED_SUFFIXES`, no
            caches) and the Python modules that the slave script, the project's own slaves
            (:data:`PYTHONFMU_SLAVES`) and ``shared_with`` import (:func:`bundle_plan`):
            whichever FMU of a process imports a package first, its copy then holds what
            the others import from it.
        shared_with: other slave scripts whose FMUs may run in the same process as this one
            and bundle the same packages (a user's second FMU).
        model_identifier: expected FMU name (the slave class name); the FMU is
            ``dest_dir/<model_identifier>.fmu``. Needed for the up-to-date check.
        requirements: lines of ``resources/requirements.txt`` (host-Python packages).
        force: build even if the existing FMU is up to date.
        **options: PythonFMU model options (``canGetAndSetFMUstate=True`` ...).

    Returns:
        The path of the FMU.
    """
    slave_script = Path(slave_script).resolve()
    dest_dir = Path(dest_dir)
    project_files = [Path(p).resolve() for p in project_files]
    requirements = list(requirements)
    bundle = bundle_plan([slave_script, *PYTHONFMU_SLAVES, *shared_with],
                         [p for p in project_files if p.is_dir()])
    digest, bundled = sources_digest(slave_script, bundle, options, requirements)
    if model_identifier is not None:
        target = dest_dir / f"{model_identifier}.fmu"
        if not force and is_up_to_date(target, digest):
            return target
    dest_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fmu_stage_") as stage_text:
        stage = Path(stage_text)
        staged: list[Path] = []
        for item in project_files:
            if item.is_dir():
                for rel in bundle[item.name][1]:
                    (stage / item.name / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(item / rel, stage / item.name / rel)
                staged.append(stage / item.name)
            else:
                staged.append(item)
        info = {"digest": digest, "bundled": bundled, "script": slave_script.name,
                "pythonfmu": pythonfmu.__version__, "options": options}
        (stage / BUILD_INFO_FILE).write_text(json.dumps(info, indent=1, sort_keys=True),
                                             encoding="utf-8")
        staged.append(stage / BUILD_INFO_FILE)
        if requirements:
            (stage / "requirements.txt").write_text("\n".join(requirements) + "\n",
                                                    encoding="utf-8")
            staged.append(stage / "requirements.txt")
        # the builder imports the script as a top-level module and leaves the script's folder
        # on sys.path: undo both, so this process can still load FMUs of that module name
        saved_path = list(sys.path)
        module_name = slave_script.stem
        saved_module = sys.modules.get(module_name)
        try:
            fmu = FmuBuilder.build_FMU(slave_script, dest=dest_dir, project_files=staged,
                                       **options)
        finally:
            sys.path[:] = saved_path
            if saved_module is None:
                sys.modules.pop(module_name, None)
            else:
                sys.modules[module_name] = saved_module
    fmu = Path(fmu)
    if model_identifier is not None and fmu.name != f"{model_identifier}.fmu":
        raise RuntimeError(f"{slave_script.name} built {fmu.name}, expected "
                           f"{model_identifier}.fmu (the slave class name is the identifier)")
    return fmu


def build_plant_fmu(dest: Path = FMU_DIR, force: bool = False) -> Path:
    """``dest/MtuLegPlant.fmu`` from ``fmu_src/mtu_leg_plant.py`` with ``fmu_src`` bundled."""
    return build_fmu(FMU_SRC / "mtu_leg_plant.py", dest, [FMU_SRC],
                     model_identifier="MtuLegPlant",
                     requirements=requirements_for(PLANT_REQUIREMENTS), force=force,
                     **PLANT_OPTIONS)


#: FMU build options of the NMPC controller: it plans on a fixed sample grid.
CONTROLLER_OPTIONS: dict[str, bool] = {
    **PLANT_OPTIONS,
    "canHandleVariableCommunicationStepSize": False,
}


def build_controller_fmu(dest: Path = FMU_DIR, force: bool = False) -> Path:
    """``dest/TendonForceNmpc.fmu`` from ``controller/fmu/tendon_force_nmpc.py`` with what it runs of
    ``controller`` and ``fmu_src`` bundled (the NMPC's inner model is the plant library's)."""
    return build_fmu(CONTROLLER_SRC / "fmu" / "tendon_force_nmpc.py", dest, [CONTROLLER_SRC, FMU_SRC],
                     model_identifier="TendonForceNmpc",
                     requirements=requirements_for(PLANT_REQUIREMENTS), force=force,
                     **CONTROLLER_OPTIONS)


def build_pd_fmu(dest: Path = FMU_DIR, force: bool = False) -> Path:
    """``dest/TendonForcePd.fmu`` from ``controller/fmu/tendon_force_pd.py``: the predictive PD with
    the NMPC's contract (what it runs of ``controller`` and ``fmu_src`` bundled)."""
    return build_fmu(CONTROLLER_SRC / "fmu" / "tendon_force_pd.py", dest, [CONTROLLER_SRC, FMU_SRC],
                     model_identifier="TendonForcePd",
                     requirements=requirements_for(PLANT_REQUIREMENTS), force=force,
                     **CONTROLLER_OPTIONS)


#: FMU name -> builder ``(dest, force) -> Path``; other FMUs register themselves here.
FMU_BUILDERS: dict[str, Callable[[Path, bool], Path]] = {
    "MtuLegPlant": build_plant_fmu,
    "TendonForceNmpc": build_controller_fmu,
    "TendonForcePd": build_pd_fmu,
}


def build_all(dest: Path = FMU_DIR, force: bool = False) -> list[Path]:
    """Build every registered FMU into ``dest`` (only stale ones unless ``force``)."""
    return [builder(Path(dest), force) for builder in FMU_BUILDERS.values()]


def resolve_fmus(plant: Path | None, controller: str | None,
                 fmu_dir: Path = FMU_DIR) -> tuple[Path, Path | None]:
    """The plant and controller FMU paths of a command's ``--plant``/``--controller`` options
    (``controller`` "none": no controller); the project's own FMUs are built in ``fmu_dir`` if
    needed and missing or stale."""
    use_controller = not (controller and controller.lower() == "none")
    controller_path = Path(controller) if (use_controller and controller) else None
    if plant is None or (use_controller and controller_path is None):
        try:
            build_all(fmu_dir, force=False)
        except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
            raise UserError(f"building the FMUs in {fmu_dir} failed: {exc}") from None
    plant = Path(plant) if plant is not None else Path(fmu_dir) / PLANT_FMU
    if use_controller and controller_path is None:
        controller_path = Path(fmu_dir) / CONTROLLER_FMU
    for path in (plant, controller_path):
        if path is not None and not path.is_file():
            raise UserError(f"FMU not found: {path}")
    return plant, controller_path


# ------------------------------------------------------------------------------------ the command
def add_parser(subparsers) -> None:
    build = subparsers.add_parser("build", help="build the FMUs into build/fmus",
                                  formatter_class=DefaultsHelpFormatter,
                                  description="Build the PythonFMU FMUs (and with --native the "
                                              "Python-free C twins); only stale ones unless "
                                              "--force.")
    build.add_argument("--out", type=Path, default=FMU_DIR, help="destination folder")
    build.add_argument("--force", action="store_true", help="rebuild even if up to date")
    build.add_argument("--native", action="store_true",
                       help="also build the Python-free C FMUs MtuLegPlantNative and "
                            "TendonForceNmpcNative")
    build.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                       help="FMI version of the native FMUs (3: FMI 3.0 co-simulation, into "
                            "OUT/fmi3/, binaries for x86_64-linux, x86_64-windows and "
                            "aarch64-linux where their compilers are installed)")
    build.set_defaults(execute=execute)


def execute(args) -> int:
    output_folder(args.out)      # before the build: a read-only folder is one line, not a traceback
    if args.fmi_version != 2 and not args.native:
        raise UserError(f"--fmi-version {args.fmi_version} needs --native (the PythonFMU FMUs "
                        "are FMI 2.0)")
    paths = build_all(args.out, force=args.force)
    if args.native:
        paths += build_native_fmus(Path(args.out), args.force, args.fmi_version)
        note = missing_platforms_note(args.fmi_version)   # e.g. no MinGW, said in one line
        if note:
            print(note, file=sys.stderr)
    for path in paths:
        print(path)
    return 0
