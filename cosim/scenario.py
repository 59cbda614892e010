"""What a run was: the scenario, the parameters that differ from the FMUs' defaults, the FMU files
and the software versions, as ``summary.json`` records them (so a result can be reproduced).

Values are read from the FMU instances after the run (what the FMUs held, after the master's
start values and the plant values it copied to the controller), and compared with the start
values of their ``modelDescription.xml``; the FMU files are named by path and SHA-256.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path

from cosim.master import CoSimulation, FmuComponent, MasterError, typed_value

#: The scenario's headline values: summary key -> plant variable (None if the plant lacks it).
SCENARIO_VARIABLES = {"hop_frequency_Hz": "hop_frequency", "duty_cycle": "duty_cycle",
                      "body_weight_N": "body_weight", "contraction_model": "contraction_model"}
#: Packages whose versions a result depends on.
PACKAGES = ("tendon-force-nmpc", "fmpy", "pythonfmu", "casadi", "numpy", "scipy")

ROOT = Path(__file__).resolve().parents[1]


def _value(fmu: FmuComponent, name: str):
    try:
        return fmu.get_value(name)
    except MasterError:
        return None


def _same(value, default) -> bool:
    if isinstance(value, float) and isinstance(default, float):
        return value == default or (value != value and default != default)   # NaN == NaN here
    return value == default


def changed_parameters(fmu: FmuComponent) -> dict[str, dict[str, object]]:
    """{name: {"value", "default"}} of every parameter whose value differs from its XML start."""
    changed = {}
    for variable in fmu.variables.values():
        if variable.causality != "parameter" or variable.start is None:
            continue
        try:
            default = typed_value(variable.type, variable.start, variable.name)
        except MasterError:
            continue
        value = _value(fmu, variable.name)
        if value is not None and not _same(value, default):
            changed[variable.name] = {"value": value, "default": default}
    return changed


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def fmu_record(fmu: FmuComponent) -> dict[str, object]:
    """The FMU file (path, SHA-256) and what its XML says of itself."""
    from fmpy import read_model_description

    record: dict[str, object] = {"path": str(fmu.path), "sha256": sha256(Path(fmu.path)),
                                 "instance": fmu.name}
    try:
        description = read_model_description(str(fmu.path))
    except Exception:  # noqa: BLE001 - the run read it already; a record is best effort
        return record
    record.update({"model_name": description.modelName, "fmi_version": description.fmiVersion,
                   "guid": description.guid,   # FMI 3.0: the instantiation token
                   "model_version": description.version,
                   "generation_tool": description.generationTool})
    return record


def versions() -> dict[str, str | None]:
    """Python, the platform, the packages of :data:`PACKAGES` and the source commit (if known)."""
    found: dict[str, str | None] = {"python": sys.version.split()[0],
                                    "platform": platform.platform()}
    for package in PACKAGES:
        try:
            found[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            found[package] = None
    found["source_commit"] = _source_commit()
    return found


def _source_commit() -> str | None:
    """``git describe --always --dirty`` of the checkout this code runs from, if it is one."""
    if not (ROOT / ".git").exists():
        return None
    try:
        done = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty",
                               "--abbrev=12"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if done.returncode != 0:
        return None
    return done.stdout.strip() or None


def record(loop: CoSimulation, duration: float) -> dict[str, object]:
    """The ``scenario``, ``changed_parameters``, ``fmus`` and ``versions`` of a run on ``loop``
    (read after the run, before the instances are freed)."""
    plant = loop.plant
    scenario: dict[str, object] = {"duration_s": duration, "step_s": loop.step,
                                   "order": loop.order}
    for key, name in SCENARIO_VARIABLES.items():
        scenario[key] = _value(plant, name) if name in plant.variables else None
    return {"scenario": scenario,
            "changed_parameters": {fmu.component.name: changed_parameters(fmu)
                                   for fmu in loop.components if fmu.usable},
            "fmus": {fmu.component.name: fmu_record(fmu) for fmu in loop.components},
            "versions": versions()}


__all__ = ["PACKAGES", "SCENARIO_VARIABLES", "changed_parameters", "fmu_record", "record",
           "sha256", "versions"]
