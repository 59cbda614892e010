"""A native controller FMU beside its PythonFMU twin: the same case, sample by sample.

A study with ``--native`` runs a native twin of some of its controllers (the same start values,
the native FMU file: :mod:`cosim.studies.cases.native`) as a column of its own. For each case
both ran, :func:`twin_comparison` gives the largest |tendon force difference| and |command
difference| over the run [N] (from the two recorded trajectories) and the two runs' verdicts,
held (:func:`cosim.studies.figures.goal_holds`) and harm (:func:`cosim.studies.figures.harm`),
both read from :func:`cosim.studies.figures.run_figures`: this module states no rule of its own.
A case the native FMU refuses at initialisation is "not served" (its entry holds the FMU's log
line). :func:`summary` gathers a study's comparisons (the JSON's ``native_vs_pythonfmu``) and
:func:`section` writes the report's section "Native vs PythonFMU".
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord

#: The verdicts compared, as :class:`cosim.studies.figures.RunFigures` names them.
VERDICTS = ("goal_holds", "harm")


def _largest_difference(a: np.ndarray, b: np.ndarray, what: str) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"{what}: the twins' runs have {a.size} and {b.size} samples")
    return float(np.max(np.abs(a - b))) if a.size else 0.0


def twin_comparison(native: RunRecord, pythonfmu: RunRecord,
                    unassisted_worst_peak: float) -> dict[str, Any]:
    """The native run against its PythonFMU twin's on one case (JSON-ready).

    Args:
        native, pythonfmu: the two runs (the same case, threshold and actuator limit).
        unassisted_worst_peak: the plant alone's worst peak after hop 1 [N] (for the harm).

    Returns ``max_tendon_force_difference_N`` and ``max_command_difference_N`` (the largest
    absolute difference over every sample [N]; the command is what the plant received),
    ``verdicts`` (native and pythonfmu: held, harm) and ``same_verdicts``.
    """
    verdicts = {}
    for name, record in (("native", native), ("pythonfmu", pythonfmu)):
        f = figures.run_figures(record, unassisted_worst_peak)
        verdicts[name] = {v: bool(getattr(f, v)) for v in VERDICTS}
    return {"max_tendon_force_difference_N": _largest_difference(
                native.tendon_force, pythonfmu.tendon_force, "tendon_force"),
            "max_command_difference_N": _largest_difference(
                native.commanded_force, pythonfmu.commanded_force, "commanded_force"),
            "verdicts": verdicts,
            "same_verdicts": verdicts["native"] == verdicts["pythonfmu"]}


def summary(cases: Iterable[tuple[str, Mapping[str, Mapping[str, Any]]]]) -> dict[str, Any]:
    """Per native twin, over ``cases`` ((case name, twin name -> its comparison entry)): the
    cases compared, those with the same verdicts, the largest differences [N], the cases not
    served (with the FMU's line) and the cases not compared (one of the two did not run)."""
    result: dict[str, dict[str, Any]] = {}
    for case, twins in cases:
        for name, twin in twins.items():
            s = result.setdefault(name, {
                "pythonfmu": twin["pythonfmu"], "compared": 0, "same_verdicts": 0,
                "different_verdicts": [], "max_tendon_force_difference_N": 0.0,
                "max_command_difference_N": 0.0, "not_served": 0, "not_served_cases": [],
                "not_compared": 0})
            if "not_served" in twin:
                s["not_served"] += 1
                s["not_served_cases"].append({"case": case, "log": twin["not_served"]})
            elif "not_compared" in twin:
                s["not_compared"] += 1
            else:
                s["compared"] += 1
                s["same_verdicts"] += bool(twin["same_verdicts"])
                if not twin["same_verdicts"]:
                    s["different_verdicts"].append(case)
                for key in ("max_tendon_force_difference_N", "max_command_difference_N"):
                    s[key] = max(s[key], twin[key])
    return result


def section(native_summary: Mapping[str, Mapping[str, Any]],
            cases: Iterable[tuple[str, Mapping[str, Mapping[str, Any]]]],
            native_fmu: str) -> list[str]:
    """The report's markdown section "Native vs PythonFMU" (empty without a native twin)."""
    if not native_summary:
        return []
    lines = ["## Native vs PythonFMU", "",
             f"Each native column is the native controller FMU (`{native_fmu}`) with the start "
             "values of its PythonFMU controller, on the same cases. Per case both ran: the "
             "largest |tendon force difference| and |command difference| over every sample "
             f"[N], and the verdicts (held: worst peak after hop 1 <= {GOAL_TOLERANCE:g} x "
             "threshold; harm: above the unassisted one) of each. *Not served*: the native FMU "
             "refused the case's start values at initialisation (its log line below).", "",
             "| native | PythonFMU | compared | same verdicts | max abs F_T difference N "
             "| max abs command difference N | not served | not compared |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in native_summary.items():
        compared = s["compared"]
        lines.append(f"| {name} | {s['pythonfmu']} | {compared} | {s['same_verdicts']} "
                     f"| {_n(s['max_tendon_force_difference_N'], compared)} "
                     f"| {_n(s['max_command_difference_N'], compared)} | {s['not_served']} "
                     f"| {s['not_compared']} |")
    lines += ["", "| case | native | max abs F_T difference N | max abs command difference N "
              "| held, harm (native) | held, harm (PythonFMU) | same |", "|---|---|---|---|---|---|---|"]
    for case, twins in cases:
        for name, t in twins.items():
            if "not_served" in t:
                lines.append(f"| {case} | {name} | not served | | | | |")
            elif "not_compared" in t:
                lines.append(f"| {case} | {name} | not compared: {t['not_compared']} | | | | |")
            else:
                v = t["verdicts"]
                lines.append(f"| {case} | {name} | {t['max_tendon_force_difference_N']:.3g} "
                             f"| {t['max_command_difference_N']:.3g} | {_verdicts(v['native'])} "
                             f"| {_verdicts(v['pythonfmu'])} "
                             f"| {'yes' if t['same_verdicts'] else '**no**'} |")
    refused = [(c["case"], name, c["log"]) for name, s in native_summary.items()
               for c in s["not_served_cases"]]
    if refused:
        lines += ["", "Not served:", ""] + [f"- {case}, {name}: {log}"
                                             for case, name, log in refused]
    return lines + [""]


def _n(value: float, compared: int) -> str:
    return f"{value:.3g}" if compared else "n/a"


def _verdicts(v: Mapping[str, bool]) -> str:
    return f"{'held' if v['goal_holds'] else 'missed'}, {'HARM' if v['harm'] else 'no harm'}"


__all__ = ["VERDICTS", "section", "summary", "twin_comparison"]
