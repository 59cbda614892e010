"""The robustness study's report: markdown and JSON."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from controller.configurations import variants
from cosim.files import write_json


def format_report(report: dict[str, Any]) -> str:
    """The markdown report."""
    lines = ["# Robustness of the tendon-force NMPC", "",
             "Plant: the library's hopping leg (RK4, 10 sub-steps per 1 ms); NMPC: configuration "
             f"{report.get('configuration', variants.DEFAULT_CONFIGURATION)}, linearised "
             "inner model with nominal muscle parameters, rti back-end; "
             f"solve deadline {report['deadline']}. Peaks are per hop after the first (the first "
             f"starts from standing). Goal: worst peak <= {report['goal_tolerance']:g} x threshold.",
             "",
             "Sensor-fault scale (range of each input in the default scenario, unassisted): "
             + ", ".join(f"{k} {v:.4g}" for k, v in report["calibration"]["channel_ranges"].items())
             + f"; hold / NaN windows start {report['calibration']['window_offset_s'] * 1e3:.0f} ms "
               "after each pulse onset (10 ms before the unassisted force crosses the threshold).",
             "",
             *([f"**Incomplete: {report['interrupted']} (Ctrl-C).**", ""]
               if report.get("interrupted") else []),
             "| group | case | threshold N | unassisted peak N | worst peak N | over threshold N "
             "| ratio | peaks per hop N | command min..max N | applied min..max N | failures "
             "| invalid inputs | fallbacks | goal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["cases"]:
        c = r["controller"]
        lines.append(
            f"| {r['group']} | {r['name']} | {r['threshold_N']:.0f} "
            f"| {r.get('unassisted_worst_peak_after_first_hop_N', math.nan):.0f} "
            f"| {r['worst_peak_after_first_hop_N']:.1f} | {r['worst_peak_over_threshold_N']:+.1f} "
            f"| {r['worst_peak_ratio']:.4f} "
            f"| {' / '.join(f'{p:.0f}' for p in r['hop_peaks_N'][1:])} "
            f"| {r['commanded_force_min_N']:.0f}..{r['commanded_force_max_N']:.0f} "
            f"| {r['applied_force_min_N']:.0f}..{r['applied_force_max_N']:.0f} "
            f"| {c['failures']} | {c['invalid_inputs']} | {c['fallbacks']} | {r['verdict']} |")
    bounds = all(r["commanded_within_bounds"] for r in report["cases"])
    failed = [r for r in report["cases"] if not r["goal_holds"]]
    worse = [r["name"] for r in report["cases"] if r.get("worse_than_unassisted")]
    fallbacks = [f"{r['name']} ({r['controller']['fallbacks']})" for r in report["cases"]
                 if r["controller"]["fallbacks"]]
    lines += ["", "## Findings", "",
              f"- Actuator command finite and within [0, u_max] in every case: "
              f"{'yes' if bounds else 'NO'}.",
              f"- The goal holds in {len(report['cases']) - len(failed)} of "
              f"{len(report['cases'])} cases."]
    for r in failed:
        lines.append(f"- {r['name']}: worst peak {r['worst_peak_after_first_hop_N']:.1f} N "
                     f"({(r['worst_peak_ratio'] - 1) * 100:+.1f} %), {r['verdict']}.")
    lines.append("- Assistance raised the worst peak above the unassisted one in: "
                 + (", ".join(worse) if worse else "no case") + ".")
    lines.append("- Controller fallbacks (previous plan shifted, 0 N once it is used up): "
                 + (", ".join(fallbacks) if fallbacks else "none") + "; solver failures: "
                 + str(sum(r["controller"]["failures"] for r in report["cases"])) + ".")
    lines += ["", "## Cases", ""]
    for r in report["cases"]:
        lines.append(f"- **{r['name']}** ({r['group']}): {r['description']}.")
    checks = report.get("fmu_cross_check")
    if checks:
        lines += ["", "## Cross-check through the FMUs (fmpy master, copy_shared off, faults "
                      "between the FMUs)", "",
                  "| case | Python worst peak N | FMU worst peak N | max abs F_T difference N "
                  "| FMU command range N |", "|---|---|---|---|---|"]
        for c in checks:
            lo, hi = c["fmu_commanded_force_range_N"]
            lines.append(f"| {c['name']} | {c['python_worst_peak_N']:.1f} "
                         f"| {c['fmu_worst_peak_N']:.1f} "
                         f"| {c['max_tendon_force_difference_N']:.3g} | {lo:.0f}..{hi:.0f} |")
    lines += ["", f"Wall time of the Python cases: {report['wall_time_s']:.0f} s.", ""]
    return "\n".join(lines)


def write_report(report: dict[str, Any], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / "robustness.json"
    md_path = out / "robustness.md"
    write_json(json_path, report)
    md_path.write_text(format_report(report), encoding="utf-8")
    return md_path, json_path


__all__ = ["format_report", "write_report"]
