"""The variable table of a native FMU, derived from its pythonfmu twin, and the files made from it.

Nothing is retyped: :func:`table_from_slave` instantiates the pythonfmu slave class (as the
PythonFMU builder does) and reads its ``to_xml()`` - names, value references, causality,
variability, start values, descriptions, units, min/max - and takes each parameter's allowed
range from the twin's variable table (:mod:`fmu_src.fmi.table`: the same
:class:`fmu_src.checks.Range` that the library's checks and the XML's min/max use).
From the table come ``config.h`` (for the adapter, ``c/adapter.c`` with ``fmi2_cs.c`` or
``fmi3_cs.c``) and ``modelDescription.xml``: the pythonfmu XML with this FMU's identifier, GUID
and capabilities (FMI 2.0), or that translated to FMI 3.0 (:func:`model_description_fmi3`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from xml.etree.ElementTree import Element, SubElement, indent, tostring

from fmu_src.checks import Range
from fmu_src.fmi.table import Table

_TYPES = ("Real", "Integer", "Boolean", "String")


class TableError(RuntimeError):
    """The pythonfmu twin's variables cannot be turned into a native table."""


@dataclass(frozen=True)
class Variable:
    """One scalar variable of the FMU (value reference = position in the table)."""

    name: str
    value_reference: int
    type: str                  # Real, Integer, Boolean, String
    causality: str             # parameter, input, output, local
    variability: str           # constant, fixed, tunable, discrete, continuous
    description: str
    unit: str = ""
    start: str | None = None   # the XML text of the start value, None if none
    range: Range | None = None
    choices: tuple[str, ...] | None = None
    element: Element | None = None   # the pythonfmu XML element (copied into the native XML)


def slave_xml(slave_class: type, instance_name: str = "dummyInstance") -> Element:
    """The ``modelDescription.xml`` root the PythonFMU builder would write for ``slave_class``."""
    return slave_class(instance_name=instance_name).to_xml()


def table_from_slave(slave_class: type, variable_table: Table,
                     choices: dict[str, Iterable[str]] | None = None) -> list[Variable]:
    """The variables of a pythonfmu slave, ranges included.

    Args:
        slave_class: the ``Fmi2Slave`` subclass of the twin FMU (or a factory of instances).
        variable_table: the twin's variable table; each numeric parameter gets its range, which
            the C adapter checks at ``fmi2Set*`` and at exitInitializationMode. Inputs keep none
            there (the model checks them at the step, or falls back, as the twin does).
        choices: allowed values of String parameters (what the native model supports).
    """
    root = slave_xml(slave_class)
    choices = {k: tuple(v) for k, v in (choices or {}).items()}
    table = []
    for element in root.find("ModelVariables"):
        kind = next((child for child in element if child.tag in _TYPES), None)
        if kind is None:
            raise TableError(f"{element.get('name')}: unsupported variable type")
        name = element.get("name")
        if name not in variable_table:
            raise TableError(f"{name} is not in the twin's variable table")
        row = variable_table[name]
        variable = Variable(
            name=name, value_reference=int(element.get("valueReference")), type=kind.tag,
            causality=element.get("causality", "local"),
            variability=element.get("variability", "continuous"),
            description=element.get("description", ""), unit=kind.get("unit", ""),
            start=kind.get("start"), choices=choices.get(name), element=element)
        if (variable.type, variable.causality) != (row.fmi_type, row.causality):
            raise TableError(f"{name}: the XML says {variable.type} {variable.causality}, the "
                             f"table {row.fmi_type} {row.causality}")
        if variable.causality == "parameter" and variable.type in ("Real", "Integer"):
            variable = replace(variable, range=row.range)
        table.append(variable)
    table.sort(key=lambda v: v.value_reference)
    if [v.value_reference for v in table] != list(range(len(table))):
        raise TableError("value references must be 0 .. n-1 (as PythonFMU numbers them)")
    return table


def by_name(table: list[Variable]) -> dict[str, Variable]:
    return {v.name: v for v in table}


# ----------------------------------------------------------------------------------------------
# config.h
# ----------------------------------------------------------------------------------------------

def _c_string(text: str | None) -> str:
    if text is None:
        return "NULL"
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _c_double(value: float) -> str:
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    if math.isnan(value):
        return "NAN"   # an optional input's start ("not measured")
    return repr(float(value))


def _start_number(variable: Variable) -> float:
    if variable.start is None or variable.type == "String":
        return 0.0
    if variable.type == "Boolean":
        return 1.0 if variable.start.strip().lower() in ("true", "1") else 0.0
    return float(variable.start)


def config_header(model_identifier: str, guid: str, table: list[Variable],
                  defines: dict[str, str] | None = None, fmi_version: int = 2) -> str:
    """``config.h``: FMI version of the wrapper, identifier, GUID (FMI 3.0: the instantiation
    token), ``VR_<NAME>`` macros, the variable table, extra macros."""
    lines = [
        f"/* config.h of {model_identifier}: generated by cosim/export/native/variables.py from the",
        " * pythonfmu twin's variables. Do not edit. */",
        "#ifndef NATIVE_CONFIG_H", "#define NATIVE_CONFIG_H", "", "#include <math.h>",
        '#include "model.h"', "", f"#define FMI_VERSION {int(fmi_version)}",
        f"#define MODEL_IDENTIFIER_STRING {_c_string(model_identifier)}",
        f"#define MODEL_GUID {_c_string(guid)}", f"#define N_VARIABLES {len(table)}", "",
    ]
    if fmi_version == 3:   # the independent variable, after the table (model_description_fmi3)
        lines += [f"#define VR_TIME {time_value_reference(table)}", ""]
    for variable in table:
        lines.append(f"#define VR_{variable.name.upper()} {variable.value_reference}")
    lines.append("")
    for key, value in (defines or {}).items():
        lines.append(f"#define {key} {value}")
    lines += ["", "static const VariableInfo VARIABLES[N_VARIABLES] = {"]
    for v in table:
        r = v.range
        fields = [
            _c_string(v.name), f"TYPE_{v.type.upper()}", f"CAUSALITY_{v.causality.upper()}",
            f"VARIABILITY_{v.variability.upper()}", _c_double(_start_number(v)),
            _c_string(v.start if v.type == "String" else None), _c_string(v.unit),
            "1" if r else "0", _c_double(r.low if r else 0.0), _c_double(r.high if r else 0.0),
            "1" if r and r.low_inclusive else "0", "1" if r and r.high_inclusive else "0",
            _c_string(", ".join(v.choices) if v.choices else None),
        ]
        lines.append("    {" + ", ".join(fields) + "},")
    lines += ["};", "", "#endif", ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# modelDescription.xml
# ----------------------------------------------------------------------------------------------

def model_description(twin_root: Element, model_identifier: str, guid: str, description: str,
                      sources: list[str], table: list[Variable],
                      describe: Callable[[Variable], str] | None = None,
                      can_handle_variable_step: bool = True) -> str:
    """The twin's modelDescription with this FMU's identity and capabilities.

    ``ModelVariables``, ``UnitDefinitions``, ``LogCategories``, ``DefaultExperiment`` and
    ``ModelStructure`` are the twin's; ``describe`` may rewrite a variable's description (e.g.
    to list the values this FMU supports).
    """
    root = _description_root(twin_root, model_identifier, description,
                             {"fmiVersion": "2.0", "guid": guid})
    cosim = SubElement(root, "CoSimulation", {
        "modelIdentifier": model_identifier, "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true" if can_handle_variable_step else "false",
        "canInterpolateInputs": "false", "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false", "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "false", "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true", "providesDirectionalDerivative": "false",
    })
    files = SubElement(cosim, "SourceFiles")
    for name in sources:
        if name.endswith(".c"):
            SubElement(files, "File", name=name)
    for tag in ("UnitDefinitions", "TypeDefinitions", "LogCategories", "DefaultExperiment"):
        element = twin_root.find(tag)
        if element is not None:
            root.append(element)
    variables = SubElement(root, "ModelVariables")
    for element in native_variable_elements(twin_root, table, describe):
        variables.append(element)
    root.append(twin_root.find("ModelStructure"))
    indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="unicode") + "\n"


def native_variable_elements(twin_root: Element, table: list[Variable],
                             describe: Callable[[Variable], str] | None = None) -> list[Element]:
    """The twin's ``ScalarVariable`` elements as the native FMU describes them: ``describe``'s
    descriptions, and min = max = the value for a parameter with one allowed value (compiled in).
    The one source of both versions' variables."""
    rewritten = {v.name: describe(v) for v in table} if describe else {}
    single = {v.name: v.start for v in table
              if v.range is not None and v.range.low == v.range.high}
    elements = []
    for element in twin_root.find("ModelVariables"):
        name = element.get("name")
        if name in rewritten and rewritten[name] != element.get("description"):
            element.set("description", rewritten[name])
        if name in single:
            kind = next(child for child in element if child.tag in _TYPES)
            kind.set("min", single[name])
            kind.set("max", single[name])
        elements.append(element)
    return elements


# ----------------------------------------------------------------------------------------------
# modelDescription.xml of FMI 3.0
# ----------------------------------------------------------------------------------------------

#: FMI 2.0 type element -> FMI 3.0 variable element.
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
#: The independent variable FMI 3.0 requires (FMI 2.0 has none): its name; its value reference is
#: the first after the table's (``VR_TIME`` in config.h), served by ``c/fmi3_cs.c``.
TIME_NAME = "time"


def time_value_reference(table: list[Variable]) -> int:
    return len(table)


def _fmi3_variable(element: Element) -> Element:
    """One FMI 2.0 ``ScalarVariable`` as an FMI 3.0 variable element (same name, value
    reference, description, causality, units, start, min/max)."""
    kind = next(child for child in element if child.tag in _TYPES)
    tag = FMI3_TYPES[kind.tag]
    variability = element.get("variability", "continuous")
    if tag != "Float64" and variability == "continuous":
        variability = "discrete"   # only floats may be continuous in FMI 3.0
    attributes = {"name": element.get("name"), "valueReference": element.get("valueReference")}
    if element.get("description"):
        attributes["description"] = element.get("description")
    attributes["causality"] = element.get("causality", "local")
    attributes["variability"] = variability
    if element.get("initial"):
        attributes["initial"] = element.get("initial")
    for key in ("declaredType", "quantity", "unit", "displayUnit", "min", "max", "nominal"):
        if kind.get(key) is not None:
            attributes[key] = kind.get(key)
    start = kind.get("start")
    if start is not None and tag == "Boolean":
        start = "true" if start.strip().lower() in ("true", "1") else "false"
    if start is not None and tag != "String":
        attributes["start"] = start
    variable = Element(tag, attributes)
    if start is not None and tag == "String":
        SubElement(variable, "Start", value=start)   # a start attribute is a schema error here
    return variable


def _fmi3_type_definitions(types: Element) -> Element:
    """``<SimpleType name><Real unit/></SimpleType>`` -> ``<Float64Type name unit/>``."""
    definitions = Element("TypeDefinitions")
    for simple in types:
        kind = next(iter(simple))
        if kind.tag not in ("Real", "Integer"):
            raise TableError(f"type {simple.get('name')}: {kind.tag} types are not translated")
        SubElement(definitions, FMI3_TYPES[kind.tag] + "Type",
                   {"name": simple.get("name"), **dict(kind.attrib)})
    return definitions


def _fmi3_structure(twin_structure: Element, position_to_vr: list[int]) -> Element:
    """FMI 2.0 ``ModelStructure`` (1-based positions) -> FMI 3.0 (value references), in the
    order the FMI 3.0 schema fixes: Output*, then InitialUnknown*."""
    structure = Element("ModelStructure")

    def vrs(text: str | None) -> str:
        return " ".join(str(position_to_vr[int(i) - 1]) for i in (text or "").split())

    for group, tag in (("Outputs", "Output"), ("InitialUnknowns", "InitialUnknown")):
        section = twin_structure.find(group)
        for unknown in (section if section is not None else []):
            attributes = {"valueReference": str(position_to_vr[int(unknown.get("index")) - 1])}
            if unknown.get("dependencies") is not None:
                attributes["dependencies"] = vrs(unknown.get("dependencies"))
            if unknown.get("dependenciesKind") is not None:
                attributes["dependenciesKind"] = unknown.get("dependenciesKind")
            SubElement(structure, tag, attributes)
    return structure


def _description_root(twin_root: Element, model_identifier: str, description: str,
                      version: dict[str, str]) -> Element:
    """The ``fmiModelDescription`` element of either FMI version: ``version`` holds the
    version's own attributes (fmiVersion and the GUID or the instantiation token); the
    naming convention, author, licence, version and copyright are the twin's."""
    root = Element("fmiModelDescription", {
        "fmiVersion": version["fmiVersion"], "modelName": model_identifier,
        **{k: v for k, v in version.items() if k != "fmiVersion"},
        "description": description,
        "generationTool": "tendon-force-nmpc cosim.export.native (CasADi C code generation)",
        "generationDateAndTime": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "variableNamingConvention": twin_root.get("variableNamingConvention", "flat"),
    })
    for key in ("author", "license", "version", "copyright"):
        if twin_root.get(key):
            root.set(key, twin_root.get(key))
    return root


def model_description_fmi3(twin_root: Element, model_identifier: str, token: str,
                           description: str, table: list[Variable],
                           describe: Callable[[Variable], str] | None = None,
                           can_handle_variable_step: bool = True) -> str:
    """The FMI 3.0 modelDescription of the native FMU: the FMI 2.0 one's variables (names,
    value references, units, min/max, start values, descriptions: :func:`native_variable_elements`)
    in FMI 3.0 elements, plus the independent variable ``time``; ``token`` is the
    instantiation token. The FMI 3.0 capability flags are spelled out (the schema lets an FMI
    2.0 spelling such as ``canGetAndSetFMUstate`` pass silently, and a host then reads false)."""
    root = _description_root(twin_root, model_identifier, description,
                             {"fmiVersion": "3.0", "instantiationToken": token})
    SubElement(root, "CoSimulation", {
        "modelIdentifier": model_identifier, "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false", "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true", "providesDirectionalDerivatives": "false",
        "providesAdjointDerivatives": "false", "providesPerElementDependencies": "false",
        "canHandleVariableCommunicationStepSize": "true" if can_handle_variable_step else "false",
        "maxOutputDerivativeOrder": "0", "providesIntermediateUpdate": "false",
        "mightReturnEarlyFromDoStep": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
        "hasEventMode": "false", "providesEvaluateDiscreteStates": "false",
    })
    units = twin_root.find("UnitDefinitions")
    if units is not None:
        root.append(units)
    types = twin_root.find("TypeDefinitions")
    if types is not None and len(types):
        root.append(_fmi3_type_definitions(types))
    categories = twin_root.find("LogCategories")
    if categories is not None:
        for category in categories:
            if category.get("description"):
                category.set("description", category.get("description").replace("fmi2", "fmi3"))
        root.append(categories)
    experiment = twin_root.find("DefaultExperiment")
    if experiment is not None:
        root.append(experiment)
    variables = SubElement(root, "ModelVariables")
    SubElement(variables, "Float64", name=TIME_NAME,
               valueReference=str(time_value_reference(table)), causality="independent",
               variability="continuous", unit="s", description="Simulation time")
    elements = native_variable_elements(twin_root, table, describe)
    for element in elements:
        variables.append(_fmi3_variable(element))
    position_to_vr = [int(e.get("valueReference")) for e in elements]
    root.append(_fmi3_structure(twin_root.find("ModelStructure"), position_to_vr))
    indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="unicode") + "\n"


def build_description(model_identifier: str, sources: list[str]) -> str:
    """``sources/buildDescription.xml`` (the FMI 3.0 layout, which tools also read for 2.0), with
    the preprocessor definitions every platform's build uses (:mod:`cosim.export.native.platforms`)."""
    from cosim.export.native.platforms import PREPROCESSOR_DEFINITIONS

    root = Element("fmiBuildDescription", fmiVersion="3.0")
    config = SubElement(root, "BuildConfiguration", modelIdentifier=model_identifier,
                        description="C99; compile all files into one shared library and link libm")
    files = SubElement(config, "SourceFileSet", language="C99")
    for name in sources:
        if name.endswith(".c"):
            SubElement(files, "SourceFile", name=name)
    for name, value in PREPROCESSOR_DEFINITIONS.items():
        SubElement(files, "PreprocessorDefinition", name=name, value=value)
    SubElement(config, "Library", name="m")
    indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="unicode") + "\n"
