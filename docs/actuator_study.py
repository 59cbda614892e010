"""The measurements behind ``docs/actuator.md`` (issue 16, Python level: plant library + controller
objects, no FMUs). Run from the repository root:

    python docs/actuator_study.py energy                 # why a lagging actuator raises the peak
    python docs/actuator_study.py ablation               # which remedy bought what
    python docs/actuator_study.py grid [--quick] [--relative FRACTION]
    python docs/actuator_study.py robustness             # the robustness study's cases, every controller
    python docs/actuator_study.py timing [--duration S]  # solve times, interleaved in one process
    python docs/actuator_study.py tune-pd                # re-derive the predictive PD's gains

Each prints markdown tables and writes JSON to ``--out`` (default ``results/actuator``). The NMPC
deadline is off everywhere (results do not depend on the machine's load); solve times are measured.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.baselines.predictive_pd import DEFAULT_GAINS, PdSettings, PredictivePdController, tune_gains
from controller.configurations import variants
from controller.nmpc import NmpcController
from cosim.studies import figures
from cosim.studies.compare import library as comparison
from cosim.studies.compare.library import ComparisonCase, evaluate, run_case

# -------------------------------------------------------------------------------------------------
# Why it overshoots: the energy balance per hop
# -------------------------------------------------------------------------------------------------


def hop_energy_table(case: ComparisonCase, record: figures.RunRecord, label: str) -> list[str]:
    """One row per hop: force peak (time after the pulse onset, MTU velocity there, applied force
    there), when the applied force peaks, actuator positive/negative work, flight apex (lowest
    MTU length), landing velocity and the landing's force peak."""
    rows = []
    t, f, v, fa = record.time, record.tendon_force, record.mtu_velocity, record.applied_force
    length = np.cumsum(v) * 1e-3   # MTU length change from the start [m] (only differences used)
    power = -fa * v
    _, peak_index = figures.hop_peaks(record)
    for h, w in enumerate(figures.hops(record)):
        onset = t[w[0]]
        i = peak_index[h]
        j = w[np.argmax(fa[w])]
        landing = w[(t[w] - onset > 0.12)]
        k = landing[np.argmax(f[landing])]
        contact = landing[f[landing] > 50.0]
        v_land = v[contact[0]] if contact.size else math.nan
        apex = float(length[w].min() - length[w[0]]) * 1e3
        rows.append(f"| {label} | {h} | {f[i]:.0f} | {(t[i] - onset) * 1e3:.0f} | {v[i]:+.2f} "
                    f"| {fa[i]:.0f} | {(t[j] - onset) * 1e3:.0f} ({fa[j]:.0f} N) "
                    f"| {np.clip(power[w], 0, None).sum() * 1e-3:.2f} "
                    f"| {np.clip(power[w], None, 0).sum() * 1e-3:.2f} | {apex:+.1f} "
                    f"| {v_land:+.2f} | {f[k]:.0f} |")
    return rows


def energy(args) -> dict:
    header = ["| run | hop | force peak N | at ms | V_MT there m/s | applied there N "
              "| applied peak at ms | W+ J | W- J | apex (L_MT min - L_MT at onset) mm "
              "| landing V_MT m/s | landing peak N |", "|---" * 12 + "|"]
    lines = list(header)
    runs = {"unassisted": (ComparisonCase(), None),
            "default NMPC, ideal actuator": (ComparisonCase(), "default"),
            "default NMPC, unmodelled lag 20 ms": (ComparisonCase(actuator_time_constant=0.02,
                                                                   known=False), "default"),
            "default NMPC told the lag (15 x 1 ms, lag state, no penalty)":
                (ComparisonCase(actuator_time_constant=0.02), "known_lag_only"),
            "actuator-aware NMPC, unmodelled lag 20 ms": (ComparisonCase(actuator_time_constant=0.02,
                                                                          known=False), "actuator_aware"),
            "actuator-aware NMPC, known lag 20 ms": (ComparisonCase(actuator_time_constant=0.02),
                                                     "actuator_aware")}
    for label, (case, name) in runs.items():
        if name == "known_lag_only":
            model = case.controller_model("actuator_aware")
            controller = NmpcController(replace(variants.DEFAULT_SETTINGS, actuator_model="lag"),
                                        variants.runtime_for("default", model), deadline=None)
            record = run_case(case, controller)
            controller.close()
        else:
            record = run_case(case, name)
        lines += hop_energy_table(case, record, label)
    print("\n".join(lines))
    return {"table": lines}


# -------------------------------------------------------------------------------------------------
# Ablation: which remedy bought what
# -------------------------------------------------------------------------------------------------

_E = {"eliminate_states": True}
ABLATION = {
    "A default (15 x 1 ms, ideal)": ({}, {}),
    "B + lag state (when told)": ({"actuator_model": "lag", **_E}, {}),
    "C default + positive-work penalty": ({"positive_work_penalty": True, **_E},
                                          {"positive_work_weight": variants.AWARE_POSITIVE_WORK_WEIGHT}),
    "D = B + C": ({"actuator_model": "lag", "positive_work_penalty": True, **_E},
                  {"positive_work_weight": variants.AWARE_POSITIVE_WORK_WEIGHT}),
    "E = D + 8 x 1 + 6 x 5 ms horizon": ({"actuator_model": "lag", "positive_work_penalty": True,
                                          "horizon_steps": 8, "coarse_steps": 6, **_E},
                                         {"positive_work_weight": variants.AWARE_POSITIVE_WORK_WEIGHT}),
    "F = E + periodic excitation forecast (actuator-aware)": (None, None),
    "G = F without the penalty": ({"actuator_model": "lag", "horizon_steps": 8, "coarse_steps": 6,
                                   "activation_prediction": "periodic", **_E}, {}),
}
ABLATION_CASES = [ComparisonCase()] + [
    ComparisonCase(actuator_time_constant=tau, actuator_delay=d)
    for tau in (0.010, 0.020, 0.030) for d in (0.0, 0.003)] + [
    ComparisonCase(actuator_time_constant=tau, known=False) for tau in (0.010, 0.020, 0.030)]


def ablation_controller(name: str, case: ComparisonCase):
    settings_changes, runtime_changes = ABLATION[name]
    told = case.controller_model("actuator_aware")
    if settings_changes is None:
        return comparison.make_controller("actuator_aware", case)
    if settings_changes.get("actuator_model") == "lag" and not told.actuator.has_lag:
        settings_changes = {**settings_changes, "actuator_model": "ideal"}
    if settings_changes.get("actuator_model") != "lag":   # an ideal model: told nothing of a lag
        told = replace(told, actuator=replace(told.actuator, time_constant=0.0))
    settings = replace(variants.DEFAULT_SETTINGS, **settings_changes)
    runtime = replace(variants.runtime_for("default", told, case.force_threshold,
                                           case.actuator_force_max),
                      expected_excitation_period=1.0 / case.hop_frequency, **runtime_changes)
    return NmpcController(settings, runtime, deadline=None)


def ablation(args) -> dict:
    names = list(ABLATION)
    unassisted = run_case(ComparisonCase(), None)
    out: dict = {}
    lines = ["| variant | " + " | ".join(c.label.replace("amplitude 1, 2.5 Hz, ", "") for c in
                                         ABLATION_CASES) + " |",
             "|---" * (len(ABLATION_CASES) + 1) + "|"]
    for name in names:
        cells = []
        for case in ABLATION_CASES:
            controller = ablation_controller(name, case)
            e = evaluate(case, run_case(case, controller), unassisted)
            controller.close()
            out.setdefault(name, []).append({"case": case.label, **e})
            mark = " HARM" if e["harm"] else (" sat" if not e["goal_holds"]
                                              and e["saturated_before_worst_peak"] else "")
            cells.append(f"{e['worst_peak_N']:.0f}{mark}")
            print(f"{name:<55} {case.label:<55} {e['worst_peak_N']:7.1f} {e['verdict']}",
                  file=sys.stderr, flush=True)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    return {"table": lines, "results": out}


# -------------------------------------------------------------------------------------------------
# The comparison grid
# -------------------------------------------------------------------------------------------------

def grid(args) -> dict:
    cases = comparison.comparison_grid(quick=args.quick, threshold_fraction=args.relative)

    def progress(e: dict) -> None:
        print(f"{e['controller']:<14} {e['label']:<80} {e['worst_peak_N']:7.1f} "
              f"{'HARM ' if e.get('harm') else ''}{e['verdict']}", file=sys.stderr, flush=True)

    result = comparison.run_comparison(cases, progress=progress)
    print(comparison.format_report(result))
    return result


# -------------------------------------------------------------------------------------------------
# The robustness study's cases with every controller
# -------------------------------------------------------------------------------------------------

ROBUSTNESS_CONTROLLERS = ("paper", "default", "default_penalty", "actuator_aware",
                          "robust", "predictive_pd")


def robustness_controller(name: str, case):
    """A controller for a :class:`cosim.studies.robustness.Case`: told the scenario (its inner model,
    threshold, limit, hop frequency), nothing of the faults."""
    model, r = case.controller_model, case.runtime
    if name == "predictive_pd":
        return PredictivePdController(DEFAULT_GAINS, PdSettings(r.force_threshold,
                                                                r.actuator_force_max))
    if name == "default_penalty":
        settings = replace(variants.DEFAULT_SETTINGS, positive_work_penalty=True, eliminate_states=True)
        runtime = replace(variants.runtime_for("default", model, r.force_threshold,
                                               r.actuator_force_max),
                          positive_work_weight=variants.AWARE_POSITIVE_WORK_WEIGHT)
        return NmpcController(settings, runtime, deadline=None)
    return variants.make_nmpc(name, model, r.force_threshold, r.actuator_force_max,
                              case.pulses.frequency, deadline=None)


def robustness(args) -> dict:
    from cosim.studies import robustness as study

    cases = study.study_cases(study.calibrate(), quick=args.quick)
    results: dict = {}
    lines = ["| group | case | threshold N | unassisted N | " + " | ".join(ROBUSTNESS_CONTROLLERS)
             + " |", "|---" * (4 + len(ROBUSTNESS_CONTROLLERS)) + "|"]
    harm: dict = {name: [] for name in ROBUSTNESS_CONTROLLERS}
    for case in cases:
        unassisted = study.unassisted_peaks(case)
        cells = []
        for name in ROBUSTNESS_CONTROLLERS:
            controller = robustness_controller(name, case)
            try:
                record = study.run_loop(case, controller)   # the study's closed loop and fault layers
            finally:
                controller.close()
            e = study.evaluate(case, record, unassisted)
            results.setdefault(case.name, {})[name] = e
            if e.get("worse_than_unassisted"):
                harm[name].append(case.name)
            over = e["worst_peak_ratio"] - 1.0
            mark = " HARM" if e.get("worse_than_unassisted") else ""
            verdict = "" if e["goal_holds"] else (" sat" if e["saturated_at_worst_peak"] else " miss")
            cells.append(f"{e['worst_peak_after_first_hop_N']:.0f} ({over * 100:+.1f} %){verdict}{mark}")
            print(f"{case.name:<30} {name:<22} {e['worst_peak_after_first_hop_N']:7.1f} {e['verdict']}"
                  f"{mark}", file=sys.stderr, flush=True)
        lines.append(f"| {case.group} | {case.name} | {case.runtime.force_threshold:.0f} "
                     f"| {unassisted[1:].max():.0f} | " + " | ".join(cells) + " |")
    lines += ["", "Assistance raised the worst peak above the unassisted one in: "
              + "; ".join(f"{n}: {', '.join(c) if c else 'no case'}" for n, c in harm.items())]
    print("\n".join(lines))
    return {"table": lines, "harm": harm, "results": results}


# -------------------------------------------------------------------------------------------------
# Solve times, interleaved
# -------------------------------------------------------------------------------------------------

TIMING_RUNS = {
    "default (today's rti)": ("default", ComparisonCase()),
    "paper": ("paper", ComparisonCase()),
    "actuator-aware, ideal actuator": ("actuator_aware", ComparisonCase()),
    "actuator-aware, lag 20 ms": ("actuator_aware", ComparisonCase(actuator_time_constant=0.02)),
    "actuator-aware, lag 30 ms + delay 3 ms": ("actuator_aware", ComparisonCase(actuator_time_constant=0.03,
                                                                            actuator_delay=0.003)),
    "predictive PD": ("predictive_pd", ComparisonCase()),
}


def timing(args) -> dict:
    """Every run's closed loop advanced one sample in turn (the same machine load for all);
    the solve times exclude the 3 warm-up solves of construction."""
    import gc

    from fmu_src import leg

    loops = []
    for label, (name, case) in TIMING_RUNS.items():
        case = replace(case, hops=max(2, int(round((args.duration - 0.05) * case.hop_frequency))))
        plant = case.plant
        lag = plant.actuator.has_lag
        step = (leg.actuated_rk4_step_function if lag else leg.rk4_step_function)(plant, 1e-3, 10)
        from fmu_src.actuator import TransportDelay

        loops.append({"label": label, "controller": comparison.make_controller(name, case),
                      "step": step, "plant": plant, "lag": lag, "pulses": case.pulses,
                      "delay": TransportDelay(plant.actuator.delay_steps(1e-3)),
                      "x": np.append(leg.standing_state(plant), 0.0) if lag
                      else np.asarray(leg.standing_state(plant), float)})
    n = int(round(args.duration / 1e-3))
    m = np.zeros(5)
    cpu = time.thread_time_ns
    for run in loops:
        run["cpu"] = np.zeros(n, dtype=np.int64)
    gc.collect()
    gc.freeze()
    start = time.perf_counter()
    for k in range(n):
        for run in loops:
            x = run["x"]
            m[0:4] = leg.fiber_state_to_force_state(x[:4], run["plant"])
            m[4] = run["pulses"](k * 1e-3)
            t0 = cpu()
            command = run["controller"].step(m).actuator_force
            run["cpu"][k] = cpu() - t0
            run["x"] = np.asarray(run["step"](x, run["delay"].push(command), m[4])).ravel()
    wall = time.perf_counter() - start
    base = base_cpu = base_p99 = None
    lines = ["| run | solve median us (wall) | p99 | max | median / today's | step CPU time median us "
             "| p99 | max | CPU median / today's | CPU p99 / today's |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    out = {}
    for run in loops:
        c = run["controller"]
        us = np.asarray(c.stats.solve_times) * 1e6
        med, p99, mx = float(np.median(us)), float(np.percentile(us, 99)), float(us.max())
        cpu_us = run["cpu"] / 1e3
        c_med, c_p99, c_max = (float(np.median(cpu_us)), float(np.percentile(cpu_us, 99)),
                               float(cpu_us.max()))
        base, base_cpu, base_p99 = base or med, base_cpu or c_med, base_p99 or c_p99
        out[run["label"]] = {"median": med, "p99": p99, "max": mx, "ratio": med / base,
                             "over_1ms": int(np.count_nonzero(us > 1000.0)), "solves": int(us.size),
                             "cpu_median": c_med, "cpu_p99": c_p99, "cpu_max": c_max,
                             "cpu_ratio": c_med / base_cpu, "cpu_p99_ratio": c_p99 / base_p99,
                             "cpu_over_1ms": int(np.count_nonzero(cpu_us > 1000.0))}
        lines.append(f"| {run['label']} | {med:.0f} | {p99:.0f} | {mx:.0f} | {med / base:.2f} "
                     f"| {c_med:.0f} | {c_p99:.0f} | {c_max:.0f} | {c_med / base_cpu:.2f} "
                     f"| {c_p99 / base_p99:.2f} |")
        c.close()
    import os

    lines.append(f"\n{n} samples each, interleaved; wall {wall:.0f} s; load average "
                 f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.")
    print("\n".join(lines))
    return {"table": lines, "runs": out, "load_average": os.getloadavg()}


def tune_pd(args) -> dict:
    result = tune_gains()
    print(f"selected {result.gains}: worst peak {result.worst_peak:.1f} N, impulse per hop "
          f"{result.impulse_per_hop:.2f} N s (DEFAULT_GAINS = {DEFAULT_GAINS})")
    return {"gains": vars(result.gains), "worst_peak_N": result.worst_peak,
            "impulse_per_hop_Ns": result.impulse_per_hop,
            "table": [[vars(g), w, i] for g, w, i in result.table]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("energy", "ablation", "grid", "robustness", "timing",
                                            "tune-pd"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--relative", type=float, default=None,
                        help="grid: threshold = this fraction of each case's unassisted peak")
    parser.add_argument("--duration", type=float, default=4.0, help="timing: seconds per loop")
    parser.add_argument("--out", type=Path, default=Path("results/actuator"))
    args = parser.parse_args(argv)
    result = {"energy": energy, "ablation": ablation, "grid": grid, "robustness": robustness,
              "timing": timing, "tune-pd": tune_pd}[args.command](args)
    args.out.mkdir(parents=True, exist_ok=True)
    tag = args.command + ("_quick" if args.quick else "") + (
        f"_relative{args.relative:g}" if args.relative else "")
    (args.out / f"{tag}.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
