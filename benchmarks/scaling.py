"""Section ``scaling``: how the cost grows.

- NMPC: the ``rti`` solve time over the same closed loop as section ``nmpc`` for several horizon
  lengths N (each N is its own compiled solver: built once into the user cache, 10-60 s the first
  time, then reused). Deadline fallback disabled, as in section ``nmpc``.
- Plant: :func:`fmu_src.leg.rk4_step_function` (one 1 ms step) with 1, 2, 5, 10, 20 RK4 sub-steps,
  called from Python with floats once per step as the plant FMU does, and batched over the
  trajectory with ``Function.map`` (the arithmetic alone); with the deviation of each from the
  20-sub-step result, so cost can be weighed against accuracy.
"""

from __future__ import annotations

import numpy as np

from benchmarks.nmpc import closed_loop
from benchmarks.timing import Figure, Scalar, figure, time_calls
from controller.nlp.formulation import FormulationSettings
from cosim.master import interrupts
from fmu_src import leg
from fmu_src.leg import HoppingParameters

HORIZONS = (15, 30, 50)
SUBSTEPS = (1, 2, 5, 10, 20)


def run(horizons: tuple[int, ...], duration: float, substeps: tuple[int, ...],
        states: np.ndarray, excitation: np.ndarray, scalar_repetitions: int,
        batched_repetitions: int) -> dict:
    """Horizon and sub-step scaling; ``states`` (n, 4) fibre-length states of a hop."""
    figures: list[Figure] = []
    scalars: list[Scalar] = []
    horizon_runs: dict[str, dict] = {}
    for n in horizons:
        interrupts.check()   # a Ctrl-C that CasADi's wrappers swallowed stops here
        r = closed_loop("rti", duration, FormulationSettings(horizon_steps=n))
        base = f"scaling.horizon_{horizons[0]}.solve" if n != horizons[0] else None
        figures.append(figure(f"scaling.horizon_{n}.solve", f"rti solve, N = {n}", r["solve_s"],
                              "us", warm_up=3, baseline=base, scale=1e6))
        horizon_runs[str(n)] = {**r["counts"], "construction_s": r["build_s"],
                                "wall_time_s": r["wall_s"]}
    med = {f.id: f.median for f in figures}
    for n in horizons[1:]:
        scalars.append(Scalar(f"scaling.horizon_{n}.ratio", f"rti solve N = {n} / N = "
                              f"{horizons[0]} (median)", med[f"scaling.horizon_{n}.solve"]
                              / med[f"scaling.horizon_{horizons[0]}.solve"], "x"))

    params = HoppingParameters()
    n_frames = states.shape[0]
    rows = [list(map(float, row)) for row in states]
    es = [float(v) for v in excitation]
    x_matrix = np.ascontiguousarray(states.T)
    u_row = np.zeros((1, n_frames))
    e_row = np.asarray(excitation, dtype=float)[None, :]
    results = {}
    plant_runs: dict[str, dict] = {}
    for s in substeps:
        interrupts.check()   # a Ctrl-C that CasADi's wrappers swallowed stops here
        fn = leg.rk4_step_function(params, 1e-3, s)
        reps = min(scalar_repetitions, n_frames)
        samples = time_calls(lambda i, f=fn: f(rows[i], 0.0, es[i]), reps, max(10, reps // 10))
        base = f"scaling.substeps_{substeps[0]}" if s != substeps[0] else None
        what = f"plant RK4 1 ms step, {s} sub-step{'s' if s > 1 else ''}"
        figures.append(figure(f"scaling.substeps_{s}.scalar", f"{what}, Python call", samples,
                              "us/step", max(10, reps // 10),
                              baseline=f"{base}.scalar" if base else None, scale=1e-3))
        mapped = fn.map(f"plant_steps_{s}_{n_frames}", "serial", n_frames, [], [], {})
        samples = time_calls(lambda _i, f=mapped: f(x_matrix, u_row, e_row), batched_repetitions,
                             max(2, batched_repetitions // 10))
        figures.append(figure(f"scaling.substeps_{s}.map", f"{what}, CasADi map over {n_frames}",
                              samples, "us/step",
                              max(2, batched_repetitions // 10),
                              baseline=f"{base}.map" if base else None, scale=1e-3 / n_frames))
        results[s] = np.asarray(mapped(x_matrix, u_row, e_row))
    finest = results[max(substeps)]
    for s in substeps:
        deviation = np.abs(results[s] - finest)
        plant_runs[str(s)] = {"max_abs_deviation_from_finest": {
            name: float(np.max(deviation[i])) for i, name in enumerate(leg.STATE_NAMES)}}
    med = {f.id: f.median for f in figures}
    for s in substeps[1:]:
        scalars.append(Scalar(f"scaling.substeps_{s}.ratio", f"plant map {s} / {substeps[0]} "
                              "sub-steps (median)", med[f"scaling.substeps_{s}.map"]
                              / med[f"scaling.substeps_{substeps[0]}.map"], "x"))
    return {"config": {"horizons": list(horizons), "duration_s": duration,
                       "substeps": list(substeps), "frames": n_frames,
                       "finest_substeps": max(substeps)},
            "figures": figures, "scalars": scalars, "goals": [],
            "horizons": horizon_runs, "plant_substeps": plant_runs}
