"""Run the field cases and gather each one's figures (:mod:`cosim.studies.figures`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from cosim.master.noise import SIGNAL_SCALES
from cosim.studies import figures
from cosim.studies.field.cases import THRESHOLD, FieldCase, field_cases
from cosim.studies.field.loop import make_robust, run_controlled, run_unassisted, run_yardstick


def run_case(case: FieldCase, yardstick: bool = True) -> dict[str, Any]:
    """One case's entry: the unassisted and the robust NMPC's worst peak after hop 1 [N],
    held (<= 1.03 x threshold), harm, impulse per hop [N s]; the yardstick's beside it."""
    start = time.perf_counter()
    unassisted = figures.peak_after_first_hop(run_unassisted(case))
    controller = make_robust(case)
    try:
        record = run_controlled(case, controller)
    finally:
        controller.close()
    f = figures.run_figures(record, unassisted)
    bar = run_yardstick(case) if yardstick else (float("nan"),) * 3
    return {"name": case.name, "group": case.group, "seed": case.seed, "hops": case.hops,
            "conditions": asdict(case.conditions), "threshold_N": THRESHOLD,
            "unassisted_worst_peak_N": unassisted, "worst_peak_N": f.worst_peak,
            "worst_peak_ratio": f.worst_peak_ratio, "held": f.goal_holds, "harm": bool(f.harm),
            "hop_peaks_N": [round(p, 1) for p in f.hop_peaks],
            "impulse_per_hop_Ns": sum(f.impulse_per_hop) / len(f.impulse_per_hop),
            "commanded_within_bounds": f.commanded_within_bounds,
            "yardstick_worst_peak_N": bar[0], "yardstick_impulse_per_hop_Ns": bar[1],
            "yardstick_prediction_time_s": bar[2],
            "yardstick_held": bool(figures.goal_holds(bar[0], THRESHOLD)),
            "wall_time_s": time.perf_counter() - start}


def run_study(seed_set: str, seeds: tuple[int, ...], quick: bool = False,
              progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Every case of ``seeds`` (named ``seed_set``); the report's data."""
    entries = []
    for case in field_cases(seeds, quick):
        entry = run_case(case)
        entries.append(entry)
        if progress is not None:
            progress(entry)
    return {"seed_set": seed_set, "seeds": list(seeds[:1] if quick else seeds), "quick": quick,
            "threshold_N": THRESHOLD, "goal_tolerance": figures.GOAL_TOLERANCE,
            "noise_scale": dict(SIGNAL_SCALES),
            "cases": entries, "summary": summary(entries)}


def summary(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """Held and harm counts overall and per case name (over its seeds)."""
    by_name: dict[str, dict[str, Any]] = {}
    for e in entries:
        s = by_name.setdefault(e["name"], {"runs": 0, "held": 0, "harm": 0,
                                           "yardstick_held": 0, "missed_where_yardstick_held": 0,
                                           "worst_ratio_max": 0.0, "worst_ratio_min": 1e9})
        s["runs"] += 1
        s["held"] += e["held"]
        s["yardstick_held"] += e["yardstick_held"]
        s["missed_where_yardstick_held"] += e["yardstick_held"] and not e["held"]
        s["harm"] += e["harm"]
        s["worst_ratio_max"] = max(s["worst_ratio_max"], e["worst_peak_ratio"])
        s["worst_ratio_min"] = min(s["worst_ratio_min"], e["worst_peak_ratio"])
    return {"runs": len(entries), "held": sum(e["held"] for e in entries),
            "harm": sum(e["harm"] for e in entries),
            "yardstick_held": sum(e["yardstick_held"] for e in entries),
            "missed_where_yardstick_held": sum(e["yardstick_held"] and not e["held"]
                                               for e in entries),
            "within_bounds": all(e["commanded_within_bounds"] for e in entries),
            "cases": by_name}


__all__ = ["run_case", "run_study", "summary"]
