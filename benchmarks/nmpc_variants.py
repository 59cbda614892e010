"""The NMPC variants of issue 17 against today's rti in the same run:
``python -m benchmarks.nmpc_variants [--duration S] [--rounds N] [--out FILE]``.

Each variant (the default rti, the full-range inner model, the offset-free NMPC with the standing
calibration, both) runs the nominal closed loop (:func:`controller.nmpc.simulate_closed_loop`, 4 s,
deadline off so timing cannot change the trajectory) ``rounds`` times, interleaved (default,
variant, default, variant, ...), so that a load change on the shared machine hits every variant
alike. Figures: the solve (the controller's timed region: packing, warm start, solve, read-out)
and the whole step as the loop calls it (the estimator's update and one-interval prediction
included), median / p99 / max [us] of wall time, the step's CPU time of the thread too (on a
loaded machine the wall-time tail is the scheduler's: the CPU time is what the step costs), and
each variant's ratio to the default rti of the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.timing import machine_info, pin_to_one_core, quiet_collector
from controller.configurations.robust import EstimatingNmpc
from controller.estimation.calibration import StandingCalibration
from controller.estimation.offset import ForceRateOffsetEstimator
from controller.nlp.formulation import FormulationSettings
from controller.nmpc import NmpcController, simulate_closed_loop

GOAL_MEDIAN_US = 150.0
GOAL_P99_US = 500.0


def variants() -> dict[str, tuple[FormulationSettings, bool]]:
    """name -> (settings, estimation: the calibration and the offset estimator)."""
    d = FormulationSettings()
    full = replace(d, inner_model="full_range")
    return {"default": (d, False),
            "full_range": (full, False),
            "calibrated + offset": (replace(d, force_rate_offset=True), True),
            "full_range calibrated + offset": (replace(full, force_rate_offset=True), True)}


def one_loop(settings: FormulationSettings, estimation: bool, duration: float) -> dict:
    nmpc = NmpcController(settings, solver="rti", deadline=None)
    controller = (EstimatingNmpc(nmpc, ForceRateOffsetEstimator(nmpc), StandingCalibration())
                  if estimation else nmpc)
    steps = np.zeros(int(round(duration / settings.sample_time)) + 2, dtype=np.int64)
    cpu = np.zeros_like(steps)
    count = [0]
    inner = controller.step
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns

    def timed(measurement):
        c0, t0 = cpu_clock(), clock()
        result = inner(measurement)
        steps[count[0]] = clock() - t0
        cpu[count[0]] = cpu_clock() - c0
        count[0] += 1
        return result

    controller.step = timed  # type: ignore[method-assign]
    try:
        with quiet_collector():
            trajectory = simulate_closed_loop(controller, duration)
    finally:
        nmpc.close()
    # the steps held at 0 N while calibrating have no solve: time the solving steps only
    solves = len(nmpc.stats.solve_times)
    return {"solve_us": np.asarray(nmpc.stats.solve_times) * 1e6,
            "step_us": steps[:count[0]][-solves:] * 1e-3,
            "step_cpu_us": cpu[:count[0]][-solves:] * 1e-3,
            "peak_N": float(np.max(trajectory.tendon_force[int(0.45 / settings.sample_time):]))}


def _stats(samples: np.ndarray) -> dict[str, float]:
    s = samples[3:]   # the first solves after construction
    return {"median": float(np.median(s)), "p99": float(np.percentile(s, 99)), "max": float(s.max())}


def run(duration: float = 4.0, rounds: int = 2) -> dict:
    table = variants()
    kinds = ("solve_us", "step_us", "step_cpu_us")
    samples: dict[str, dict[str, list]] = {n: {**{k: [] for k in kinds}, "peak_N": []}
                                           for n in table}
    order = []
    for _ in range(rounds):
        for name in table:
            if name != "default":
                order += ["default", name]
    for name in order:
        r = one_loop(*table[name], duration)
        for key in kinds:
            samples[name][key].append(r[key])
        samples[name]["peak_N"].append(r["peak_N"])
    out = {}
    for name, s in samples.items():
        out[name] = {**{k: _stats(np.concatenate(s[k])) for k in kinds},
                     "worst_peak_after_first_hop_N": max(s["peak_N"]), "loops": len(s["peak_N"])}
    base = out["default"]
    for r in out.values():
        r["ratio_to_default"] = {kind: {k: r[kind][k] / base[kind][k] for k in ("median", "p99")}
                                 for kind in kinds}
        r["goals"] = {f"{kind} median <= 150 us": r[kind]["median"] <= GOAL_MEDIAN_US
                      for kind in ("solve_us", "step_cpu_us")}
        r["goals"].update({f"{kind} p99 <= 500 us": r[kind]["p99"] <= GOAL_P99_US
                           for kind in ("solve_us", "step_cpu_us")})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.nmpc_variants",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0, help="loop length [s] (4)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds (2)")
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = parser.parse_args(argv)
    core = pin_to_one_core()
    load = list(os.getloadavg())
    results = run(args.duration, args.rounds)
    report = {"machine": {**machine_info(), "pinned_core": core, "load_average_start": load,
                          "load_average_end": list(os.getloadavg())},
              "duration_s": args.duration, "rounds": args.rounds, "variants": results}
    if args.out:
        args.out.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    print("| variant | solve wall median / p99 / max us | step wall median / p99 us | step CPU "
          "median / p99 / max us | step CPU ratio to default (median / p99) | worst peak N |")
    print("|---|---|---|---|---|---|")
    for name, r in results.items():
        sv, st, cp = r["solve_us"], r["step_us"], r["step_cpu_us"]
        ratio = r["ratio_to_default"]["step_cpu_us"]
        print(f"| {name} | {sv['median']:.0f} / {sv['p99']:.0f} / {sv['max']:.0f} "
              f"| {st['median']:.0f} / {st['p99']:.0f} "
              f"| {cp['median']:.0f} / {cp['p99']:.0f} / {cp['max']:.0f} "
              f"| {ratio['median']:.2f} / {ratio['p99']:.2f} | {r['worst_peak_after_first_hop_N']:.1f} |")
    print(f"load average {load[0]:.2f} -> {os.getloadavg()[0]:.2f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
