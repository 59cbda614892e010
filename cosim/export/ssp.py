"""The plant + NMPC system as a description other co-simulation tools load.

:func:`export_ssp` writes

- an **SSP 1.0** package (``.ssp``, a zip): ``SystemStructure.ssd`` in the SSP 1.0 namespaces and
  both FMUs under ``resources/``. libcosim (``CosimExecution.from_ssp_file``), ``fmpy.ssp`` and
  ecos load it; it validates against the SSP 1.0 XSD that fmpy ships (:func:`validate_ssd`);
- an **OspSystemStructure.xml** beside it for libcosim's ``from_osp_config_file``; its FMU
  ``source`` attributes point (relatively) at the FMUs in the FMU folder.

Both describe the system exactly as :class:`cosim.master.CoSimulation` builds it
(:func:`describe_system`):

- instances ``plant`` and ``controller``; every controller input is connected to the plant output
  of the same name, and every plant input that has a controller output of the same name to it;
- start values: each given parameter goes to every FMU that has a parameter (or input) of that
  name; each controller parameter that the plant also has gets the plant's value (the NMPC's
  inner model gets the plant's muscle and body); the controller's ``sample_time`` is the step;
- the communication step (1 ms by default) in ``DefaultExperiment`` (the libcosim fixed-step
  annotation), in OMSimulator's annotation of the root ``ssd:System`` (``org.openmodelica``:
  ``oms:FixedStepMaster stepSize``; without it OMSimulator cannot tell the system's type and
  aborts while loading) and in ``BaseStepSize`` of the OSP file. Both annotations are vendor
  annotations (``ssc:Annotation`` content is open in the XSD): every other tool ignores them.

Every such master steps the FMUs in Jacobi order, so the plant sees the controller output one
step late; ``CoSimulation(..., order="jacobi")`` is the like-for-like run of our own master.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

from cosim.arguments import DefaultsHelpFormatter, number, parse_assignment
from cosim.defaults import CONTROLLER_FMU, FMU_DIR, PLANT_FMU, STEP
from cosim.errors import UserError
from cosim.export.files import write_atomically
from cosim.export.native import CONTROLLER_ID, PLANT_ID, build_native_fmus
from cosim.export.pythonfmu import build_all
from cosim.files import output_file_folder
from cosim.master.system import (
    SYSTEM_NAME,
    Component,
    System,
    describe_system,
)

#: SSP 1.0 namespaces (prefixes matter: libcosim and ecos match element names with these prefixes).
NAMESPACES = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    # OMSimulator's own annotations (the namespace URI its SSD export declares)
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
OSP_NAMESPACE = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
OSP_ANNOTATION_TYPE = "com.opensimulationplatform"
OMS_ANNOTATION_TYPE = "org.openmodelica"
#: OMSimulator's name of its fixed-step (weakly coupled, Jacobi) master, as its own export writes it.
OMS_FIXED_STEP_MASTER = "oms-ma"
SSD_FILE = "SystemStructure.ssd"
OSP_FILE = "OspSystemStructure.xml"
FMU_MIME_TYPE = "application/x-fmu-sharedlibrary"
#: Name of the one parameter set of every component (ecos selects parameter sets by name).
PARAMETER_SET = "initialValues"
DEFAULT_OUT = Path("build/ssp") / f"{SYSTEM_NAME}.ssp"
#: DefaultExperiment stop time [s]: the FMUs' default experiment (OMSimPy needs one to load).
DEFAULT_STOP_TIME = 4.0
#: OMSimulator's default relative tolerance, as its own export writes it beside the step.
OMS_RELATIVE_TOLERANCE = 1e-4
#: Controller parameter that must equal the communication step (the NMPC's sample period).
VALUE_TYPES = ("Real", "Integer", "Boolean", "String")

for _prefix, _uri in NAMESPACES.items():
    ET.register_namespace(_prefix, _uri)


class SspError(UserError):
    """A problem with the FMUs, the parameters or the output path: reported as one line."""


# ------------------------------------------------------------------------------------ XML writing
def _q(prefix: str, tag: str) -> str:
    return f"{{{NAMESPACES[prefix]}}}{tag}"


def format_value(value: float | int | bool | str) -> str:
    """XML text of a start value: shortest round-trip for reals, true/false for Booleans."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _value_type(component: Component, name: str) -> str:
    kind = component.variables[name].type
    return "Integer" if kind == "Enumeration" else kind


def ssd_tree(system: System, sources: Mapping[str, str],
             stop_time: float | None = None) -> ET.ElementTree:
    """``SystemStructure.ssd``: ``sources`` maps each component name to its FMU's archive path."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": system.name,
                       "generationTool": "tendon-force-nmpc (cosim.export.ssp)"})
    ssd_system = ET.SubElement(root, _q("ssd", "System"),
                               {"name": system.name,
                                "description": "Hopping ankle plant and tendon-force NMPC, wired by "
                                               "variable name, fixed communication step"})
    elements = ET.SubElement(ssd_system, _q("ssd", "Elements"))
    for component in system.components:
        node = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": component.name, "type": FMU_MIME_TYPE,
                              "source": sources[component.name]})
        connectors = ET.SubElement(node, _q("ssd", "Connectors"))
        for name, kind in component.connectors:
            connector = ET.SubElement(connectors, _q("ssd", "Connector"), {"name": name, "kind": kind})
            unit = component.variables[name].unit
            attributes = {"unit": unit} if unit in system.units else {}
            ET.SubElement(connector, _q("ssc", _value_type(component, name)), attributes)
        if component.start_values:
            bindings = ET.SubElement(node, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            parameter_set = ET.SubElement(values, _q("ssv", "ParameterSet"),
                                          {"version": "1.0", "name": PARAMETER_SET})
            parameters = ET.SubElement(parameter_set, _q("ssv", "Parameters"))
            for name, value in component.start_values.items():
                parameter = ET.SubElement(parameters, _q("ssv", "Parameter"), {"name": name})
                ET.SubElement(parameter, _q("ssv", _value_type(component, name)),
                              {"value": format_value(value)})
    connections = ET.SubElement(ssd_system, _q("ssd", "Connections"))
    for c in system.connections:
        ET.SubElement(connections, _q("ssd", "Connection"),
                      {"startElement": c.start_element, "startConnector": c.start_connector,
                       "endElement": c.end_element, "endConnector": c.end_connector})
    # OMSimulator: the system type (a fixed-step co-simulation system) and its step
    system_annotations = ET.SubElement(ssd_system, _q("ssd", "Annotations"))
    oms = ET.SubElement(system_annotations, _q("ssc", "Annotation"), {"type": OMS_ANNOTATION_TYPE})
    information = ET.SubElement(ET.SubElement(oms, _q("oms", "Annotations")),
                                _q("oms", "SimulationInformation"))
    ET.SubElement(information, _q("oms", "FixedStepMaster"),
                  {"description": OMS_FIXED_STEP_MASTER, "stepSize": repr(system.step),
                   "relativeTolerance": repr(OMS_RELATIVE_TOLERANCE)})
    if system.units:
        units = ET.SubElement(root, _q("ssd", "Units"))
        for name, base in system.units.items():
            unit = ET.SubElement(units, _q("ssc", "Unit"), {"name": name})
            ET.SubElement(unit, _q("ssc", "BaseUnit"), base)
    experiment = {"startTime": "0.0"}
    if stop_time is not None:
        experiment["stopTime"] = repr(float(stop_time))
    default = ET.SubElement(root, _q("ssd", "DefaultExperiment"), experiment)
    annotations = ET.SubElement(default, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": OSP_ANNOTATION_TYPE})
    algorithm = ET.SubElement(annotation, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(system.step)})
    ET.indent(root)
    return ET.ElementTree(root)


def osp_tree(system: System, sources: Mapping[str, str]) -> ET.ElementTree:
    """``OspSystemStructure.xml`` (libcosim): ``sources`` maps component names to FMU paths
    relative to the file's folder. Its elements are in the OSP namespace by the default ``xmlns``
    declaration on the root (element names are unqualified in the tree)."""

    def q(tag: str) -> str:
        return tag

    root = ET.Element(q("OspSystemStructure"), {"xmlns": OSP_NAMESPACE, "version": "0.1"})
    ET.SubElement(root, q("StartTime")).text = "0.0"
    ET.SubElement(root, q("BaseStepSize")).text = repr(system.step)
    ET.SubElement(root, q("Algorithm")).text = "fixedStep"
    simulators = ET.SubElement(root, q("Simulators"))
    for component in system.components:
        simulator = ET.SubElement(simulators, q("Simulator"),
                                  {"name": component.name, "source": sources[component.name],
                                   "stepSize": repr(system.step)})
        if component.start_values:
            initial = ET.SubElement(simulator, q("InitialValues"))
            for name, value in component.start_values.items():
                item = ET.SubElement(initial, q("InitialValue"), {"variable": name})
                ET.SubElement(item, q(_value_type(component, name)), {"value": format_value(value)})
    connections = ET.SubElement(root, q("Connections"))
    for c in system.connections:
        connection = ET.SubElement(connections, q("VariableConnection"))
        ET.SubElement(connection, q("Variable"), {"simulator": c.start_element, "name": c.start_connector})
        ET.SubElement(connection, q("Variable"), {"simulator": c.end_element, "name": c.end_connector})
    ET.indent(root)
    return ET.ElementTree(root)


def _xml_bytes(tree: ET.ElementTree) -> bytes:
    return ET.tostring(tree.getroot(), encoding="UTF-8", xml_declaration=True) + b"\n"


def _write_atomically(path: Path, write) -> None:
    """Write ``path`` through a temporary file in the same folder (no half-written package),
    with an ordinary file's mode (:func:`cosim.export.files.write_atomically`)."""
    write_atomically(path, write)


@dataclass(frozen=True)
class ExportedSystem:
    """What :func:`export_ssp` wrote."""

    ssp: Path
    osp: Path
    system: System


def export_ssp(out_file: Path | str, fmu_dir: Path | str, parameters: Mapping[str, object] | None = None,
               step: float = STEP, *, stop_time: float | None = DEFAULT_STOP_TIME,
               plant_fmu: Path | str | None = None,
               controller_fmu: Path | str | None = None) -> ExportedSystem:
    """Write the SSP 1.0 package ``out_file`` and ``OspSystemStructure.xml`` beside it.

    Args:
        out_file: the package, ending in ``.ssp`` (libcosim unpacks only files named so).
        fmu_dir: folder with ``MtuLegPlant.fmu`` and ``TendonForceNmpc.fmu``.
        parameters: start values by variable name, as for :class:`cosim.master.CoSimulation`.
        step: communication step [s].
        stop_time: ``DefaultExperiment`` stop time [s] (None: none written; OMSimPy then
            cannot load the package).
        plant_fmu, controller_fmu: other FMUs than those in ``fmu_dir``.

    Returns:
        The paths written and the system they describe.
    """
    out_file = Path(out_file)
    if out_file.suffix.lower() != ".ssp":
        raise SspError(f"{out_file}: the package name must end in .ssp")
    if out_file.exists() and out_file.is_dir():
        raise SspError(f"{out_file} is a folder")
    if stop_time is not None and not (math.isfinite(stop_time) and stop_time > 0):
        raise SspError(f"stop time = {stop_time!r} is out of range (allowed: > 0 s)")
    fmu_dir = Path(fmu_dir)
    plant = Path(plant_fmu) if plant_fmu else fmu_dir / PLANT_FMU
    controller = Path(controller_fmu) if controller_fmu else fmu_dir / CONTROLLER_FMU
    system = describe_system(plant, controller, parameters, step=step)
    archive_names = {c.name: f"resources/{c.fmu.name}" for c in system.components}
    if len(set(archive_names.values())) != len(archive_names):
        raise SspError("the plant and controller FMUs have the same file name")
    ssd = _xml_bytes(ssd_tree(system, archive_names, stop_time))

    def write_package(path: Path) -> None:
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr(SSD_FILE, ssd, compress_type=zipfile.ZIP_DEFLATED)
            for component in system.components:
                # an FMU is a zip already: store it
                archive.write(component.fmu, archive_names[component.name],
                              compress_type=zipfile.ZIP_STORED)

    osp_file = out_file.parent / OSP_FILE
    relative = {c.name: Path(os.path.relpath(c.fmu.resolve(), out_file.parent.resolve())).as_posix()
                for c in system.components}
    osp = _xml_bytes(osp_tree(system, relative))
    try:
        _write_atomically(out_file, write_package)
        _write_atomically(osp_file, lambda path: path.write_bytes(osp))
    except OSError as exc:
        raise SspError(f"cannot write {out_file}: {exc.strerror or exc}") from None
    return ExportedSystem(out_file, osp_file, system)


# ------------------------------------------------------------------------------------ checking
def ssd_schema_dir() -> Path:
    """The SSP 1.0 XSD files that fmpy ships (``fmpy/ssp/schema``)."""
    import fmpy.ssp

    return Path(fmpy.ssp.__file__).parent / "schema"


def validate_ssd(ssd: bytes) -> list[str]:
    """Problems of ``SystemStructure.ssd`` against the SSP 1.0 XSD (empty list: valid)."""
    from lxml import etree

    schema = etree.XMLSchema(file=str(ssd_schema_dir() / "SystemStructureDescription.xsd"))
    document = etree.fromstring(ssd)
    if schema.validate(document):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]


def read_ssd(ssp_file: Path | str) -> bytes:
    """The ``SystemStructure.ssd`` of a package."""
    with zipfile.ZipFile(ssp_file) as archive:
        return archive.read(SSD_FILE)


def parse_value(kind: str, text: str) -> float | int | bool | str:
    """A start value written by :func:`format_value`, read back as ``kind``."""
    if kind == "Real":
        return float(text)
    if kind == "Integer":
        return int(text)
    if kind == "Boolean":
        return text.strip().lower() in ("true", "1")
    return text


def ssd_start_values(ssd: bytes) -> dict[str, dict[str, float | int | bool | str]]:
    """Component name -> parameter name -> value of the inline parameter bindings of an SSD."""
    root = ET.fromstring(ssd)
    values: dict[str, dict[str, float | int | bool | str]] = {}
    for component in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NAMESPACES):
        own = values.setdefault(component.get("name", ""), {})
        path = "ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/" \
               "ssv:Parameters/ssv:Parameter"
        for parameter in component.iterfind(path, NAMESPACES):
            for kind in VALUE_TYPES:
                node = parameter.find(f"ssv:{kind}", NAMESPACES)
                if node is not None:
                    own[parameter.get("name", "")] = parse_value(kind, node.get("value", ""))
    return values


def osp_start_values(osp: bytes) -> dict[str, dict[str, float | int | bool | str]]:
    """Simulator name -> variable name -> value of the InitialValues of an OspSystemStructure.xml."""
    ns = {"osp": OSP_NAMESPACE}
    root = ET.fromstring(osp)
    values: dict[str, dict[str, float | int | bool | str]] = {}
    for simulator in root.iterfind("osp:Simulators/osp:Simulator", ns):
        own = values.setdefault(simulator.get("name", ""), {})
        for item in simulator.iterfind("osp:InitialValues/osp:InitialValue", ns):
            for kind in VALUE_TYPES:
                node = item.find(f"osp:{kind}", ns)
                if node is not None:
                    own[item.get("variable", "")] = parse_value(kind, node.get("value", ""))
    return values


# ------------------------------------------------------------------------------------ command line


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "export-ssp", help="write the SSP 1.0 package and OspSystemStructure.xml",
        formatter_class=DefaultsHelpFormatter, description=(
            "Write the plant + NMPC system as an SSP 1.0 package (SystemStructure.ssd and both "
            f"FMUs) and an {OSP_FILE} beside it, with the connections, parameter values and the "
            "step of our master. Other masters (libcosim, fmpy.ssp, ecos, OMSimulator) step in "
            "Jacobi order: one step of extra loop delay (set input_delay_steps=1)."))
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"the package, ending in .ssp (default {DEFAULT_OUT}); {OSP_FILE} is "
                             "written to the same folder")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR,
                        help=f"where the project's FMUs are built if missing or stale "
                             f"(default {FMU_DIR})")
    parser.add_argument("--set", dest="assignments", metavar="NAME=VALUE", type=parse_assignment,
                        action="append", default=[],
                        help="a start value, set on every FMU that has a parameter of that name "
                             "(repeatable; default: none), e.g. --set force_threshold=1400")
    parser.add_argument("--step", type=number(0, 1, unit="s"), default=STEP,
                        help="communication step [s] (default 0.001)")
    parser.add_argument("--stop-time", type=number(0, 1e9, unit="s"), default=DEFAULT_STOP_TIME,
                        help=f"DefaultExperiment stop time [s] (default {DEFAULT_STOP_TIME:g})")
    parser.add_argument("--native", action="store_true",
                        help="the native (C, Python-free) pair MtuLegPlantNative.fmu and "
                             "TendonForceNmpcNative.fmu, built in --fmu-dir if missing or stale")
    parser.add_argument("--plant", type=Path, help="another plant FMU (default: the one in --fmu-dir)")
    parser.add_argument("--controller", type=Path,
                        help="another controller FMU (default: the one in --fmu-dir)")
    parser.set_defaults(execute=execute)


def _build_defaults(fmu_dir: Path, native: bool) -> tuple[Path, Path]:
    """Build the project's FMUs in ``fmu_dir`` if missing or stale; the default plant and
    controller paths (the native pair with ``native``)."""
    try:
        built = build_native_fmus(fmu_dir, force=False) if native else build_all(fmu_dir,
                                                                                 force=False)
    except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
        raise SspError(f"building the FMUs in {fmu_dir} failed: {exc}") from None
    if native:
        by_stem = {path.stem: path for path in built}
        if CONTROLLER_ID not in by_stem:
            raise SspError("the native NMPC cannot be built here (the controller package does "
                           "not provide its sources)")
        return by_stem[PLANT_ID], by_stem[CONTROLLER_ID]
    return fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU


def execute(args) -> int:
    """``python -m cosim export-ssp``: writes the package and prints the two paths."""
    output_file_folder(args.out, "package")      # before the build
    plant, controller = args.plant, args.controller
    if plant is None or controller is None:
        default_plant, default_controller = _build_defaults(args.fmu_dir, args.native)
        plant, controller = plant or default_plant, controller or default_controller
    exported = export_ssp(args.out, args.fmu_dir, dict(args.assignments), args.step,
                          stop_time=args.stop_time, plant_fmu=plant, controller_fmu=controller)
    print(exported.ssp)
    print(exported.osp)
    return 0
