"""The robustness study: every case in Python, a few again through the FMUs."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.configurations import variants
from controller.nlp.formulation import MEASUREMENT_NAMES
from cosim.defaults import CONTROLLER_FMU, PLANT_FMU
from cosim.master import Interrupted, interrupts
from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE
from cosim.studies.robustness.cases import Case, calibrate, study_cases
from cosim.studies.robustness.evaluation import evaluate
from cosim.studies.robustness.fmu import run_fmu_case
from cosim.studies.robustness.loop import run_case, unassisted_peaks


def run_study(quick: bool = False, fmu_dir: Path | None = None, progress=None,
              configuration: str = variants.DEFAULT_CONFIGURATION) -> dict[str, Any]:
    """Run every case with the NMPC of ``configuration``; with ``fmu_dir`` (built FMUs) also
    cross-check some through the FMUs."""
    calibration = calibrate()
    cases = study_cases(calibration, quick)
    results = []
    start = time.perf_counter()
    interrupted = None
    for case in cases:
        t0 = time.perf_counter()
        try:
            interrupts.check()         # also a Ctrl-C that CasADi's wrappers swallowed
            record = run_case(case, configuration=configuration)
            entry = evaluate(case, record, unassisted_peaks(case))
        except (KeyboardInterrupt, Interrupted):   # Ctrl-C: the report keeps the cases done
            interrupted = f"interrupted after {len(results)} of {len(cases)} cases"
            break
        entry["wall_time_s"] = time.perf_counter() - t0
        results.append(entry)
        if progress:
            progress(entry)
    report: dict[str, Any] = {
        "goal_tolerance": GOAL_TOLERANCE,
        "quick": quick,
        "configuration": configuration,
        "deadline": "disabled (reproducible; a late solve would apply the previous plan)",
        "calibration": {"channel_ranges": dict(zip(MEASUREMENT_NAMES, calibration.ranges,
                                                   strict=True)),
                        "window_offset_s": calibration.window_offset},
        "cases": results,
        "wall_time_s": time.perf_counter() - start,
    }
    if interrupted:
        report["interrupted"] = interrupted
    elif fmu_dir is not None:
        try:
            interrupts.check()
            report["fmu_cross_check"] = fmu_cross_check(cases, fmu_dir, quick, configuration)
        except (KeyboardInterrupt, Interrupted):
            report["interrupted"] = "interrupted in the cross-check through the FMUs"
    return report


def fmu_cross_check(cases: list[Case], fmu_dir: Path, quick: bool,
                    configuration: str = variants.DEFAULT_CONFIGURATION) -> list[dict[str, Any]]:
    """A few cases again through the FMUs and the master: worst peak and max deviation."""
    wanted = ("plant degroote", "noise 1 %") if quick else (
        "nominal", "plant ceinms", "plant degroote", "F0 -10 %", "noise 1 %", "stale 10 ms",
        "NaN burst 5 ms", "saturation 300 N", "lag 20 ms")
    checks = []
    for case in cases:
        if case.name not in wanted:
            continue
        python = run_case(case, configuration=configuration)
        fmu = run_fmu_case(case, fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU, configuration)
        py_peak = figures.peak_after_first_hop(python)
        fmu_peak = figures.peak_after_first_hop(fmu)
        checks.append({"name": case.name, "python_worst_peak_N": float(py_peak),
                       "fmu_worst_peak_N": float(fmu_peak),
                       "max_tendon_force_difference_N": float(
                           np.max(np.abs(python.tendon_force - fmu.tendon_force))),
                       "fmu_commanded_force_range_N": [float(fmu.commanded_force[:-1].min()),
                                                       float(fmu.commanded_force[:-1].max())]})
    return checks


__all__ = ["fmu_cross_check", "run_study"]
