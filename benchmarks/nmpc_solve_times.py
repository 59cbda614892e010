"""NMPC solve times and peaks over the default closed loop (plant library + controller, no FMUs).

    python benchmarks/nmpc_solve_times.py [--duration 4] [--solvers rti,sqp,ipopt]
                                          [--modes excitation,held] [--json out.json]

"rti" is the default real-time iteration, "sqp" the same code-generated solver iterated to
convergence (20 iterations at most, tol 1e-6), "ipopt" the interior-point reference. Prints, per
run, solve time median / p99 / max [us], solves over 1 ms, fallbacks and the hop peaks [N]. The
process is pinned to one core (if allowed) and the collector is frozen, as in
../shared/notes/nmpc-solvers.md section 7.5; the load of the machine still shows in p99 and max,
so ``os.getloadavg()`` is reported beside.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time

import numpy as np

from controller.formulation import FormulationSettings
from controller.nmpc import NmpcController, simulate_closed_loop
from fmu_src import hopping
from fmu_src.activation import PulseTrain

RUNS = {"rti": ("rti", {"max_iterations": 1}), "sqp": ("rti", {"max_iterations": 20}),
        "ipopt": ("ipopt", {})}


def run(name: str, mode: str, duration: float) -> dict:
    solver, options = RUNS[name]
    controller = NmpcController(FormulationSettings(activation_prediction=mode), solver=solver,
                                solver_options=options)
    gc.collect()
    gc.freeze()
    start = time.perf_counter()
    trajectory = simulate_closed_loop(controller, duration)
    wall = time.perf_counter() - start
    gc.unfreeze()
    stats = controller.stats
    controller.close()
    pulses = PulseTrain()
    peaks = hopping.hop_peaks(trajectory.time, trajectory.tendon_force, pulses.period, pulses.onset)
    times = np.asarray(stats.solve_times)
    return {"solver": name, "activation_prediction": mode, "duration_s": duration,
            "solve_time_us": stats.solve_time_summary_us(),
            "solves_over_1ms": int(np.sum(times > 1e-3)), "solves": stats.solves,
            "fallbacks": stats.fallbacks, "deadline_misses": stats.deadline_misses,
            "failures": stats.failures, "hop_peaks_N": [round(float(p), 2) for p in peaks],
            "max_peak_after_first_N": float(peaks[1:].max()) if peaks.size > 1 else None,
            "actuator_force_N": [float(trajectory.actuator_force.min()),
                                 float(trajectory.actuator_force.max())],
            "wall_time_s": wall, "load_average": os.getloadavg()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0, help="simulated time [s]")
    parser.add_argument("--solvers", default="rti,sqp,ipopt", help="comma list of rti, sqp, ipopt")
    parser.add_argument("--modes", default="excitation,held", help="comma list of activation modes")
    parser.add_argument("--json", help="write the results to this file")
    args = parser.parse_args(argv)
    solvers = [s for s in args.solvers.split(",") if s]
    unknown = [s for s in solvers if s not in RUNS]
    if unknown:
        print(f"error: unknown solver {', '.join(unknown)} (allowed: {', '.join(RUNS)})",
              file=sys.stderr)
        return 2
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
        except OSError:
            pass
    results = []
    for mode in [m for m in args.modes.split(",") if m]:
        for name in solvers:
            r = run(name, mode, args.duration)
            results.append(r)
            t = r["solve_time_us"]
            print(f"{name:6s} {mode:10s} median {t['median']:7.0f} us  p99 {t['p99']:7.0f} us  "
                  f"max {t['max']:7.0f} us  >1 ms {r['solves_over_1ms']:4d}  fallbacks "
                  f"{r['fallbacks']:3d}  peak after hop 1 {r['max_peak_after_first_N']:.1f} N  "
                  f"u {r['actuator_force_N'][0]:.1f}..{r['actuator_force_N'][1]:.1f} N  "
                  f"load {r['load_average'][0]:.1f}", flush=True)
    medians = {(r["solver"], r["activation_prediction"]): r["solve_time_us"]["median"]
               for r in results}
    for mode in {r["activation_prediction"] for r in results}:
        if ("ipopt", mode) in medians and ("rti", mode) in medians:
            print(f"ipopt / rti median ratio ({mode}): "
                  f"{medians[('ipopt', mode)] / medians[('rti', mode)]:.0f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(results, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
