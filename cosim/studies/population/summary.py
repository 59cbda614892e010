"""``summary.json``: the population's figures per controller, from the rows of ``subjects.csv``.

Per controller (:func:`controller_summary`): the subjects it ran on, how many runs failed or were
skipped, ``held`` (worst peak after hop 1 <= :data:`cosim.studies.figures.GOAL_TOLERANCE` x
threshold; a failed run does not hold), ``harm`` (the assisted worst peak above the unassisted
one), ``held_share`` = held / subjects run, the worst peak / threshold (median, 95th percentile,
max over the runs that finished) and the median impulse per hop. Across controllers
(:func:`summarise`): the robust NMPC where the yardstick holds, the impulse per hop of the robust
NMPC and the PD where both hold, the held share per fibre type, and with the native column
"native vs PythonFMU" (:func:`twin_cases`, :func:`cosim.studies.cases.twins.summary`). A row
"not_served" (the native FMU refused the subject at initialisation) is counted apart, as a
skipped one is: it is not a failed run.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from cosim.studies.cases import twins
from cosim.studies.figures import GOAL_TOLERANCE

_FLOATS = ("threshold_N", "unassisted_worst_peak_N", "worst_peak_N", "worst_ratio",
           "impulse_per_hop_Ns", "commanded_max_N", "max_isometric_force_N", "body_mass_kg",
           "actuator_lag_s", "wall_time_s", "yardstick_tau_s", "max_tendon_force_difference_N",
           "max_command_difference_N")
_FLAGS = ("held", "harm", "saturated", "commanded_within_bounds", "same_verdicts", "twin_held",
          "twin_harm")


def typed(row: Mapping[str, Any]) -> dict[str, Any]:
    """A ``subjects.csv`` row (text cells) with its numbers and flags as Python values (NaN and
    None where empty)."""
    result = dict(row)
    for name in _FLOATS:
        value = row.get(name, "")
        result[name] = float(value) if value not in ("", None) else math.nan
    for name in _FLAGS:
        value = row.get(name, "")
        result[name] = (value if isinstance(value, bool)
                        else {"true": True, "false": False}.get(str(value).lower()))
    result["subject"] = int(row["subject"])
    return result


def _stats(values: Iterable[float]) -> dict[str, float]:
    finite = np.array([v for v in values if math.isfinite(v)], dtype=float)
    if finite.size == 0:
        return {"median": math.nan, "p95": math.nan, "max": math.nan}
    return {"median": float(np.median(finite)), "p95": float(np.percentile(finite, 95)),
            "max": float(finite.max())}


def controller_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of one controller's rows (typed, :func:`typed`)."""
    ran = [r for r in rows if r["status"] not in ("skipped", "not_served")]
    ok = [r for r in ran if r["status"] == "ok"]
    held = sum(1 for r in ok if r["held"])
    impulses = [r["impulse_per_hop_Ns"] for r in ok]
    not_served = sum(1 for r in rows if r["status"] == "not_served")
    return {"subjects": len(ran), "failed": len(ran) - len(ok),
            "skipped": len(rows) - len(ran) - not_served, "held": held,
            **({"not_served": not_served} if not_served else {}),
            "harm": sum(1 for r in ok if r["harm"]),
            "held_share": held / len(ran) if ran else math.nan,
            "worst_ratio": _stats(r["worst_ratio"] for r in ok),
            "impulse_per_hop_Ns": {"median": float(np.median(impulses)) if impulses else math.nan},
            "commanded_within_bounds": all(r["commanded_within_bounds"] for r in ok)}


def by_subject(rows: Iterable[dict[str, Any]]) -> dict[int, dict[str, dict[str, Any]]]:
    """subject -> controller -> row."""
    result: dict[int, dict[str, dict[str, Any]]] = {}
    for r in rows:
        result.setdefault(r["subject"], {})[r["controller"]] = r
    return result


def _held(row: dict[str, Any] | None) -> bool:
    return bool(row and row["status"] == "ok" and row["held"])


def twin_cases(rows: Iterable[dict[str, Any]], native: str,
               pythonfmu: str) -> list[tuple[str, dict[str, dict[str, Any]]]]:
    """(subject, {``native``: its comparison with ``pythonfmu``}) of every row of the native
    column (typed), as :func:`cosim.studies.cases.twins.summary` takes them: compared,
    "not_served" with the FMU's line, or "not_compared" (the run failed)."""
    cases = []
    for r in sorted((r for r in rows if r["controller"] == native), key=lambda r: r["subject"]):
        twin: dict[str, Any] = {"pythonfmu": pythonfmu}
        if r["status"] == "not_served":
            twin["not_served"] = r["error"]
        elif r["status"] != "ok":
            twin["not_compared"] = r["error"]
        else:
            twin.update({k: r[k] for k in ("max_tendon_force_difference_N",
                                           "max_command_difference_N", "same_verdicts")})
            twin["verdicts"] = {"native": {"goal_holds": r["held"], "harm": r["harm"]},
                                "pythonfmu": {"goal_holds": r["twin_held"],
                                              "harm": r["twin_harm"]}}
        cases.append((f"subject {r['subject']}", {native: twin}))
    return cases


def summarise(rows: list[dict[str, Any]], controllers: Iterable[str],
              options: Mapping[str, Any], twin: tuple[str, str] | None = None) -> dict[str, Any]:
    """``summary.json`` of the typed rows; ``twin``: (the native column, the controller it is
    the twin of), whose comparison it adds."""
    subjects = by_subject(rows)
    result: dict[str, Any] = {
        "subjects": len(subjects), "threshold_fraction": options["threshold_fraction"],
        "goal_tolerance": GOAL_TOLERANCE, "options": dict(options), "controllers": {}}
    for name in controllers:
        mine = [r for r in rows if r["controller"] == name]
        if mine:
            result["controllers"][name] = controller_summary(mine)
    yard = [s for s in subjects.values() if _held(s.get("yardstick"))]
    result["robust_where_yardstick_holds"] = {
        "subjects": len(yard), "robust_held": sum(1 for s in yard if _held(s.get("robust"))),
        "share": (sum(1 for s in yard if _held(s.get("robust"))) / len(yard)
                  if yard else math.nan)}
    both = [s for s in subjects.values()
            if _held(s.get("robust")) and _held(s.get("predictive_pd"))]
    result["impulse_per_hop_where_robust_and_pd_hold_Ns"] = {
        "subjects": len(both),
        "robust_median": (float(np.median([s["robust"]["impulse_per_hop_Ns"] for s in both]))
                          if both else math.nan),
        "predictive_pd_median": (float(np.median([s["predictive_pd"]["impulse_per_hop_Ns"]
                                                  for s in both])) if both else math.nan)}
    shares: dict[str, dict[str, float]] = {}
    for name in result["controllers"]:
        for fiber in sorted({r["fiber_type"] for r in rows}):
            mine = [r for r in rows if r["controller"] == name and r["fiber_type"] == fiber
                    and r["status"] != "skipped"]
            if mine:
                shares.setdefault(name, {})[fiber] = sum(1 for r in mine if _held(r)) / len(mine)
    result["held_share_by_fiber_type"] = shares
    native = twin_cases(rows, *twin) if twin else []
    if native:
        result["native_vs_pythonfmu"] = twins.summary(native)
        result["native_vs_pythonfmu_subjects"] = [[case, twin] for case, twin in native]
    return result


__all__ = ["by_subject", "controller_summary", "summarise", "twin_cases", "typed"]
