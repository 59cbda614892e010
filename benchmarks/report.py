"""The printed table of a benchmark run (Markdown, so the README can show it as is)."""

from __future__ import annotations

import math

SECTION_TITLES = {
    "model": "Closed-form model evaluation per frame (paper: 6 us/frame)",
    "nmpc": "NMPC solve time per back-end (closed loop, deadline fallback off)",
    "cosim": "Closed loop through the FMUs (fmpy master, 1 ms steps)",
    "scaling": "Cost growth: horizon length, plant RK4 sub-steps",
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
    goals = results.get("goals", [])
    if goals:
        lines += ["", "### Goals (issue 7)", "", "| goal | measured | limit | met |",
                  "|---|---:|---:|---|"]
        lines += [f"| {g['text']} | {_number(g['value'])} | {g['comparison']} {_number(g['limit'])} | "
                  f"{'yes' if g['met'] else '**no**'} |" for g in goals]
    m = results["machine"]
    start, end = m["load_average_start"], m.get("load_average_end", [math.nan] * 3)
    lines += ["", f"Machine: {m['cpu_model']}, {m['nproc']} CPUs (pinned to core "
              f"{m['pinned_core']}), Python {m['python']}, casadi {m['versions']['casadi']}; "
              f"load average {start[0]:.2f} at start, {end[0]:.2f} at end"
              + (" (quick configuration: numbers not meaningful)" if results["quick"] else "")
              + "."]
    return "\n".join(lines).lstrip("\n")
