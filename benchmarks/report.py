"""The printed tables of a benchmark run (Markdown, so docs/benchmarks.md can show them as they are).

``python -m benchmarks.report [FILE]`` prints the summary of a results file again (default
``benchmarks/results.json``) without measuring anything.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: (figure or scalar id, short label) of the summary table, in order.
SUMMARY_ROWS = (
    ("model.linearised.scalar", "model, linearised: scalar Python call [us/frame]"),
    ("model.linearised.map", "model, linearised: CasADi map, 10 000 frames [us/frame]"),
    ("model.linearised.compiled", "model, linearised: compiled map [us/frame]"),
    ("model.linearised.compiled_numpy", "model, linearised: compiled map, numpy via CasADi [us/frame]"),
    ("model.linearised.compiled_ctypes", "model, linearised: compiled map, numpy via ctypes [us/frame]"),
    ("model.degroote.compiled", "model, De Groote reference: compiled map [us/frame]"),
    ("nmpc.ipopt.solve", "NMPC ipopt solve, N = 15 [us]"),
    ("nmpc.rti.solve", "NMPC rti solve, N = 15 [us]"),
    ("nmpc.rti-qrqp.solve", "NMPC rti solve with the qrqp baseline QP, N = 15 [us]"),
    ("nmpc.sqp.solve", "NMPC converged sqp solve, N = 15 [us]"),
    ("nmpc.speedup_rti_median", "ipopt / rti (median)"),
    ("cosim.python_robust.step", "FMU loop step, PythonFMU plant + NMPC, robust (FMU default) [us]"),
    ("cosim.python_robust.controller_doStep", "  controller doStep [us]"),
    ("cosim.python_robust.nmpc_solve", "    of which NMPC solve [us]"),
    ("cosim.python_robust.real_time_factor", "  real-time factor"),
    ("cosim.python.step", "FMU loop step, PythonFMU plant + NMPC, default configuration [us]"),
    ("cosim.python.plant_doStep", "  plant doStep [us]"),
    ("cosim.python.controller_doStep", "  controller doStep [us]"),
    ("cosim.python.nmpc_solve", "    of which NMPC solve [us]"),
    ("cosim.python.master_and_exchange", "  master + get/set [us]"),
    ("cosim.python.real_time_factor", "  real-time factor"),
    ("cosim.trivial.step", "FMU loop step, trivial FMUs (call overhead) [us]"),
    ("cosim.trivial.real_time_factor", "  real-time factor"),
    ("cosim.export.native.step", "FMU loop step, native C FMUs [us]"),
    ("cosim.export.native.real_time_factor", "  real-time factor"),
    ("scaling.horizon_15.solve", "rti solve, N = 15 [us]"),
    ("scaling.horizon_30.solve", "rti solve, N = 30 [us]"),
    ("scaling.horizon_50.solve", "rti solve, N = 50 [us]"),
    ("scaling.substeps_1.scalar", "plant 1 ms step, 1 RK4 sub-step, Python call [us]"),
    ("scaling.substeps_10.scalar", "plant 1 ms step, 10 sub-steps (the FMU's), Python call [us]"),
    ("scaling.substeps_20.scalar", "plant 1 ms step, 20 sub-steps, Python call [us]"),
    ("solvers.qrqp.c_loop", "rti solve from C, qrqp (baseline), 4 s closed loop [us]"),
    ("solvers.condensed.c_loop", "rti solve from C, condensed, 4 s closed loop [us]"),
    ("solvers.acados.c_loop", "acados SQP_RTI + FC-HPIPM from C, same states [us]"),
    ("solvers.qrqp.c_random", "rti solve from C, qrqp, random cold starts [us]"),
    ("solvers.condensed.c_random", "rti solve from C, condensed, random cold starts [us]"),
    ("solvers.qrqp.python", "rti solve from Python, qrqp [us]"),
    ("solvers.condensed.python", "rti solve from Python, condensed [us]"),
    ("solvers.acados.python", "acados from Python (acados_template) [us]"),
    ("solvers.qrqp.native_step", "native NMPC FMU doStep, qrqp, C host [us]"),
    ("solvers.condensed.native_step", "native NMPC FMU doStep, condensed, C host [us]"),
    ("solvers.condensed.qp_warm", "dense_qp_solve alone on the loop's QPs, warm, from C [us]"),
    ("solvers.condensed.qp_cold", "dense_qp_solve alone on the same QPs, cold, from C [us]"),
    ("solvers.qrqp.instructions", "qrqp instructions per closed-loop solve (callgrind)"),
    ("solvers.condensed.instructions", "condensed instructions per closed-loop solve (callgrind)"),
    ("solvers.condensed.qp_warm_instructions", "  of which dense_qp_solve (warm; callgrind)"),
    ("solvers.speedup_c_loop", "qrqp / condensed, C closed loop (median)"),
    ("solvers.speedup_instructions", "qrqp / condensed, instructions"),
)

SECTION_TITLES = {
    "model": "Closed-form model evaluation per frame (paper: 6 us/frame)",
    "nmpc": "NMPC solve time per back-end (closed loop, deadline fallback off)",
    "cosim": "Closed loop through the FMUs (fmpy master, 1 ms steps)",
    "scaling": "Cost growth: horizon length, plant RK4 sub-steps",
    "solvers": "QP solvers of the rti back-end side by side (qrqp baseline, condensed, acados)",
}


def _number(value: float) -> str:
    if not math.isfinite(value):
        return str(value)
    if abs(value) >= 100:
        return f"{value:,.0f}".replace(",", " ")
    if abs(value) >= 10:
        return f"{value:.1f}"
    if abs(value) >= 1:
        return f"{value:.2f}"
    return f"{value:.3g}"


def _goals(results: dict) -> list[str]:
    goals = results.get("goals", [])
    if not goals:
        return []
    lines = ["", "### Goals (issue 7)", "", "| goal | measured | limit | met |", "|---|---:|---:|---|"]
    lines += [f"| {g['text']} | {_number(g['value'])} | {g['comparison']} {_number(g['limit'])} | "
              f"{'yes' if g['met'] else '**no**'} |" for g in goals]
    return lines


def _machine(results: dict) -> list[str]:
    m = results["machine"]
    start, end = m["load_average_start"], m.get("load_average_end", [math.nan] * 3)
    return ["", f"Machine: {m['cpu_model']}, {m['nproc']} CPUs (pinned to core "
            f"{m['pinned_core']}), Python {m['python']}, casadi {m['versions']['casadi']}; "
            f"load average {start[0]:.2f} at start, {end[0]:.2f} at end; {m['started_utc']}"
            + (" (quick configuration: numbers not meaningful)" if results["quick"] else "")
            + "."]


def summary(results: dict) -> str:
    """The key figures in one table (median / p99 / max; derived numbers in the median column),
    the goals and the machine."""
    figures = {f["id"]: f for s in results["sections"].values() for f in s["figures"]}
    scalars = {x["id"]: x for s in results["sections"].values() for x in s["scalars"]}
    lines = ["| figure | median | p99 | max |", "|---|---:|---:|---:|"]
    for key, label in SUMMARY_ROWS:
        if key in figures:
            f = figures[key]
            lines.append(f"| {label} | {_number(f['median'])} | {_number(f['p99'])} | "
                         f"{_number(f['max'])} |")
        elif key in scalars:
            lines.append(f"| {label} | {_number(scalars[key]['value'])} {scalars[key]['unit']} | | |")
    for name, run in results["sections"].get("nmpc", {}).get("runs", {}).items():
        lines.append(f"| NMPC {name}: solves over 1 ms | {run['solves_over_1ms']} of "
                     f"{run['solves']} | | |")
    for section in results["sections"].values():
        for key, loop in section.get("loops", {}).items():
            if isinstance(loop, dict) and "skipped" in loop:
                lines.append(f"| FMU loop step, {key}: skipped ({loop['skipped']}) | | | |")
    return "\n".join(lines + _goals(results) + _machine(results))


def table(results: dict) -> str:
    """Per section: figures (median / p99 / max, unit, x faster than the baseline), derived
    numbers; then every goal with met / not met; then the machine and its load."""
    lines: list[str] = []
    for name, section in results["sections"].items():
        lines += ["", f"### {SECTION_TITLES.get(name, name)}", "",
                  "| figure | median | p99 | max | unit | baseline / this (median) |",
                  "|---|---:|---:|---:|---|---:|"]
        by_id = {f["id"]: f for f in section["figures"]}
        for f in section["figures"]:
            base = by_id.get(f["baseline"]) if f["baseline"] else None
            ratio = f"{_number(base['median'] / f['median'])}x" if base and f["median"] > 0 else ""
            lines.append(f"| {f['label']} | {_number(f['median'])} | {_number(f['p99'])} | "
                         f"{_number(f['max'])} | {f['unit']} | {ratio} |")
        if section["scalars"]:
            lines += ["", "| derived | value |", "|---|---:|"]
            lines += [f"| {s['label']} | {_number(s['value'])} {s['unit']} |"
                      for s in section["scalars"]]
        skipped = {k: v["skipped"] for k, v in section.get("loops", {}).items()
                   if isinstance(v, dict) and "skipped" in v}
        for key, why in skipped.items():
            lines.append(f"\n{key} loop skipped: {why}")
    lines += _goals(results) + _machine(results)
    return "\n".join(lines).lstrip("\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.report",
                                     description="Print the summary table of a results file.")
    parser.add_argument("file", nargs="?", type=Path,
                        default=Path(__file__).resolve().parent / "results.json",
                        help="a results file of python -m benchmarks (default: the committed "
                             "benchmarks/results.json)")
    parser.add_argument("--full", action="store_true", help="every figure, not only the summary")
    args = parser.parse_args(argv)
    try:
        results = json.loads(args.file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        print(f"error: cannot read {args.file}: {exc}", file=sys.stderr)
        return 2
    print(table(results) if args.full else summary(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
