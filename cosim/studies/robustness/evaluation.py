"""The figures of a robustness case (JSON-ready), from :mod:`cosim.studies.figures`."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from controller.nmpc import StepStatus
from cosim.studies import figures
from cosim.studies.figures import RunRecord
from cosim.studies.robustness.cases import Case


def evaluate(case: Case, record: RunRecord, unassisted: np.ndarray | None = None) -> dict[str, Any]:
    """The figures of one case (JSON-ready, :func:`cosim.studies.figures.run_figures`; the
    saturation is against the actuator's real limit, :attr:`Case.actuator_limit`)."""
    threshold = case.runtime.force_threshold
    u_max = case.runtime.actuator_force_max
    limit = case.actuator_limit
    reference = (float(unassisted[1:].max()) if unassisted is not None and unassisted.size > 1
                 else None)
    f = figures.run_figures(replace(record, threshold=threshold, actuator_force_max=u_max,
                                    actuator_limit=limit), reference)
    later = np.asarray(f.hop_peaks[1:])
    worst_peak, holds, saturated = f.worst_peak, f.goal_holds, f.saturated
    if holds:
        verdict = "holds"
    elif saturated:
        verdict = (f"cannot hold: the actuator is saturated at {limit:.0f} N before the peak "
                   "(too weak for the load)")
    else:
        verdict = "missed (actuator not saturated)"
    statuses = record.status[record.stepped]
    result = {
        "name": case.name, "group": case.group, "description": case.description,
        "plant_model": case.plant.contraction_model,
        "threshold_N": threshold, "actuator_force_max_N": u_max,
        "actuator_real_limit_N": limit,
        "hop_peaks_N": [round(p, 3) for p in f.hop_peaks],
        "worst_peak_after_first_hop_N": worst_peak,
        "worst_peak_over_threshold_N": worst_peak - threshold,
        "worst_peak_ratio": worst_peak / threshold,
        "hop_peak_spread_N": float(later.max() - later.min()),
        "commanded_force_min_N": f.commanded_min,
        "commanded_force_max_N": f.commanded_max,
        "applied_force_min_N": f.applied_min,
        "applied_force_max_N": f.applied_max,
        "commanded_within_bounds": f.commanded_within_bounds,
        "saturated_at_worst_peak": saturated,
        "goal_holds": holds,
        "verdict": verdict,
        "status_counts": {s.name.lower(): int(np.count_nonzero(statuses == int(s)))
                          for s in StepStatus},
        "controller": record.stats,
        "solve_time_us": f.solve_time_us,
    }
    if reference is not None:
        result["unassisted_worst_peak_after_first_hop_N"] = reference
        # assistance that raises the peak above the unassisted one is worse than none
        result["worse_than_unassisted"] = f.harm
    return result


__all__ = ["evaluate"]
