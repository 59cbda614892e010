"""The variable table of a native FMU, derived from its pythonfmu twin, and the files made from it.

Nothing is retyped: :func:`table_from_slave` instantiates the pythonfmu slave class (as the
PythonFMU builder does) and reads its ``to_xml()`` - names, value references, causality,
variability, start values, descriptions, units, min/max - and takes each parameter's allowed
range from the twin's variable table (:mod:`fmu_src.fmi.table`: the same
:class:`fmu_src.checks.Range` that the library's checks and the XML's min/max use).
From the table come ``config.h`` (for ``fmi2_cs.c``) and ``modelDescription.xml`` (the pythonfmu
XML with this FMU's identifier, GUID and capabilities).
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
                  defines: dict[str, str] | None = None) -> str:
    """``config.h``: identifier, GUID, ``VR_<NAME>`` macros, the variable table, extra macros."""
    lines = [
        f"/* config.h of {model_identifier}: generated by cosim/export/native/variables.py from the",
        " * pythonfmu twin's variables. Do not edit. */",
        "#ifndef NATIVE_CONFIG_H", "#define NATIVE_CONFIG_H", "", "#include <math.h>",
        '#include "model.h"', "",
        f"#define MODEL_IDENTIFIER_STRING {_c_string(model_identifier)}",
        f"#define MODEL_GUID {_c_string(guid)}", f"#define N_VARIABLES {len(table)}", "",
    ]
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
    root = Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": model_identifier, "guid": guid,
        "description": description,
        "generationTool": "tendon-force-nmpc cosim.export.native (CasADi C code generation)",
        "generationDateAndTime": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "variableNamingConvention": twin_root.get("variableNamingConvention", "flat"),
    })
    for key in ("author", "license", "version", "copyright"):
        if twin_root.get(key):
            root.set(key, twin_root.get(key))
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
    rewritten = {v.name: describe(v) for v in table} if describe else {}
    # a parameter with one allowed value (compiled in): min = max = that value in the XML too
    single = {v.name: v.start for v in table
              if v.range is not None and v.range.low == v.range.high}
    for element in twin_root.find("ModelVariables"):
        name = element.get("name")
        if name in rewritten and rewritten[name] != element.get("description"):
            element.set("description", rewritten[name])
        if name in single:
            kind = next(child for child in element if child.tag in _TYPES)
            kind.set("min", single[name])
            kind.set("max", single[name])
        variables.append(element)
    root.append(twin_root.find("ModelStructure"))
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
