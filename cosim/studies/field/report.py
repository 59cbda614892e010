"""The field study's report: markdown and JSON."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.files import write_json


def format_report(report: dict[str, Any]) -> str:
    """The markdown table: one row per case and seed."""
    s = report["summary"]
    lines = [f"# Field conditions: the robust NMPC, {report['seed_set']} seeds "
             f"{', '.join(map(str, report['seeds']))}", "",
             f"Threshold {report['threshold_N']:.0f} N; held = worst peak after hop 1 <= "
             f"{report['goal_tolerance']:g} x threshold; harm = assisted worst > unassisted "
             "worst. Noise sigma = fraction x each signal's scale (cosim.master.noise.SIGNAL_SCALES: "
             + ", ".join(f"{k} {v:.4g}" for k, v in report["noise_scale"].items())
             + "). Yardstick: the bang-bang rule (controller.baselines.bang_bang), best tau of "
               "10 / 20 / 50 ms, the same noise.", "",
             "| case | seed | unassisted N | robust worst N | ratio | held | harm "
             "| impulse/hop N s | yardstick worst N | yardstick impulse/hop N s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for e in report["cases"]:
        lines.append(f"| {e['name']} | {e['seed']} | {e['unassisted_worst_peak_N']:.0f} "
                     f"| {e['worst_peak_N']:.1f} | {e['worst_peak_ratio']:.3f} "
                     f"| {'yes' if e['held'] else '**no**'} | {'**yes**' if e['harm'] else 'no'} "
                     f"| {e['impulse_per_hop_Ns']:.2f} | {e['yardstick_worst_peak_N']:.1f} "
                     f"| {e['yardstick_impulse_per_hop_Ns']:.2f} |")
    lines += ["", f"Held {s['held']} of {s['runs']} (the yardstick {s['yardstick_held']}); "
                  f"missed where the yardstick held: {s['missed_where_yardstick_held']}; harm in "
                  f"{s['harm']}; commands within [0, u_max]: "
                  f"{'yes' if s['within_bounds'] else 'NO'}.", ""]
    return "\n".join(lines)


def write_report(report: dict[str, Any], folder: Path) -> tuple[Path, Path]:
    md = folder / "field.md"
    md.write_text(format_report(report))
    js = folder / "field.json"
    write_json(js, report)
    return md, js


__all__ = ["format_report", "write_report"]
