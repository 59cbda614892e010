"""``report.md`` and the console table of the population study, from ``summary.json``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from cosim.studies.cases import twins
from cosim.studies.cases.native import NATIVE_FMU


def _f(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def summary_table(summary: dict[str, Any]) -> str:
    """One row per controller: subjects, held (share), harm, failed, worst ratio median / p95 /
    max, median impulse per hop."""
    lines = ["| controller | subjects | held (<= 1.03 x threshold) | harm | failed | worst / "
             "threshold median | p95 | max | impulse per hop N s (median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, c in summary["controllers"].items():
        w = c["worst_ratio"]
        served = f" ({c['not_served']} not served)" if c.get("not_served") else ""
        lines.append(f"| {name} | {c['subjects']}{served} | {c['held']} "
                     f"({_f(100 * c['held_share'], 0)} %) | {c['harm']} | {c['failed']} "
                     f"| {_f(w['median'])} | {_f(w['p95'])} | {_f(w['max'])} "
                     f"| {_f(c['impulse_per_hop_Ns']['median'], 1)} |")
    return "\n".join(lines)


def render(summary: dict[str, Any], command: str, figures: Sequence[str],
           wall_time: float) -> str:
    """The markdown report."""
    o = summary["options"]
    conditions = [f"threshold {o['threshold_fraction']:g} x each subject's unassisted worst peak "
                  "after hop 1",
                  f"{o['hops']} hops simulated (hop 0 starts from standing and is left out)",
                  ("hop-to-hop variability: period CV 5 %, amplitude CV 10 %"
                   if o["hop_variability"] else "regular hops (no variability)"),
                  (f"sensor noise {o['sensor_noise']:g} x each signal's scale"
                   if o["sensor_noise"] else "exact measurements"),
                  (f"an unmodelled actuator lag per subject drawn from [0, "
                   f"{1e3 * o['actuator_lag_max']:g}] ms"
                   if o["actuator_lag_max"] else "an ideal actuator"),
                  f"actuator limit {o['actuator_force_max']:g} N", f"seed {o['seed']}"]
    yard = summary["robust_where_yardstick_holds"]
    both = summary["impulse_per_hop_where_robust_and_pd_hold_Ns"]
    lines = ["# Virtual population", "",
             f"`{command}`: {summary['subjects']} subjects ({summary['subjects_run_now']} run by "
             f"this invocation, {wall_time:.0f} s wall; the others were in subjects.csv).", "",
             "Conditions: " + "; ".join(conditions) + ". Every controller is told the "
             "subject's body weight, mean hop frequency and the actuator as configured (ideal), "
             "the nominal muscle otherwise. The distributions and their sources: "
             "docs/population.md.", "",
             "## Per controller", "", summary_table(summary), "",
             f"Where the yardstick holds ({yard['subjects']} subjects) the robust NMPC holds "
             f"{yard['robust_held']} ({_f(100 * yard['share'], 0)} %). Where the robust NMPC and "
             f"the PD both hold ({both['subjects']} subjects) the median impulse per hop is "
             f"{_f(both['robust_median'], 1)} N s (robust) and "
             f"{_f(both['predictive_pd_median'], 1)} N s (PD).", "",
             "Held share by fibre type:", "",
             "| controller | " + " | ".join(sorted({f for s in summary["held_share_by_fiber_type"]
                                                    .values() for f in s})) + " |"]
    fibers = sorted({f for s in summary["held_share_by_fiber_type"].values() for f in s})
    lines.append("|---|" + "---|" * len(fibers))
    for name, shares in summary["held_share_by_fiber_type"].items():
        lines.append(f"| {name} | " + " | ".join(
            f"{100 * shares[f]:.0f} %" if f in shares else "" for f in fibers) + " |")
    lines.append("")
    if "native_vs_pythonfmu" in summary:
        lines += twins.section(summary["native_vs_pythonfmu"],
                               [(case, t) for case, t in summary["native_vs_pythonfmu_subjects"]],
                               NATIVE_FMU)
    if figures:
        lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figures] + [""]
    lines += ["Per subject and controller: `subjects.csv`; these figures as JSON: `summary.json`.",
              ""]
    return "\n".join(lines)


__all__ = ["render", "summary_table"]
