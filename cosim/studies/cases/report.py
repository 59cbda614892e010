"""The outputs of a controller study: the summary per controller, the table per case, the heatmaps.

A study's result (JSON-ready) holds ``controllers`` (names, in order) and ``scenarios`` (the
entries of :func:`cosim.studies.cases.runner.run_group`). Heatmaps: one panel per controller,
rows and columns the scenarios' ``row`` / ``column`` labels, colour = worst peak after hop 1 /
threshold (the same scale in every panel), a red frame and "H" where assistance raised the peak
above the unassisted one (harm), "s" where the actuator was saturated before the worst peak.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE

#: Colour scale of the heatmaps: worst peak / threshold.
RATIO_RANGE = (0.8, 1.4)


def _runs(result: dict[str, Any], name: str) -> list[dict[str, Any]]:
    return [s["controllers"][name] for s in result["scenarios"]
            if "worst_peak_ratio" in s["controllers"].get(name, {})]


def summary_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Per controller: runs, goal held, saturated misses, other misses, harm, skipped / failed,
    worst and median ratio, largest harm margin, impulse per hop, solve-time median and p99."""
    rows = []
    for name in result["controllers"]:
        mine = _runs(result, name)
        entries = [s["controllers"].get(name, {}) for s in result["scenarios"]]
        rows.append({
            **figures.controller_summary(name, mine),
            "largest_harm_margin_N": max((r["harm_margin_N"] for r in mine), default=math.nan),
            "skipped": sum("skipped" in e for e in entries),
            "failed": sum("error" in e for e in entries),
            "not served": sum("not_served" in e for e in entries)})
    return rows


def summary_table(result: dict[str, Any]) -> str:
    lines = [f"| controller | runs | holds (<= {GOAL_TOLERANCE:g} x threshold) | saturated misses "
             "| other misses "
             "| harm | largest (assisted - unassisted) N | worst peak / threshold | median "
             "| impulse per hop N s | solve median us | solve p99 (worst run) us |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary_rows(result):
        extra = "".join(f" ({r[k]} {k})" for k in ("skipped", "failed", "not served") if r[k])
        lines.append(f"| {r['controller']} | {r['cases']}{extra} | {r['holds']} | {r['saturated']} "
                     f"| {r['missed']} | {r['harm']} | {r['largest_harm_margin_N']:+.1f} "
                     f"| {r['worst_ratio']:.3f} | {r['median_ratio']:.3f} "
                     f"| {r['impulse_per_hop_Ns']:.1f} | {r['solve_median_us']:.0f} "
                     f"| {r['solve_p99_us']:.0f} |")
    return "\n".join(lines)


def case_table(result: dict[str, Any]) -> str:
    """One row per scenario: unassisted peak, threshold, then per controller the worst peak /
    threshold with marks (sat: missed, saturated; HARM), and the impulse per hop (x the oracle's
    where it ran)."""
    names = result["controllers"]
    lines = ["| case | unassisted N | threshold N | " + " | ".join(names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for s in result["scenarios"]:
        cells = []
        for name in names:
            r = s["controllers"].get(name, {})
            if "worst_peak_ratio" not in r:
                cells.append(not_run(r) if r else "")
                continue
            text = f"{r['worst_peak_ratio']:.3f}"
            if "impulse_over_oracle" in r and r.get("impulse_over_oracle") != 1.0:
                text += f" / {r['impulse_over_oracle']:.2f}x"
            else:
                text += f" / {r['impulse_per_hop_Ns']:.1f} Ns"
            if r["saturated_before_worst_peak"] and not r["goal_holds"]:
                text += " sat"
            if r["harm"]:
                text += f" **HARM** {r['harm_margin_N']:+.1f} N"
            cells.append(text)
        lines.append(f"| {s['name']} | {s['unassisted']['worst_peak_N']:.0f} | {s['threshold_N']:.0f} | "
                     + " | ".join(cells) + " |")
    lines += ["", "Cells: worst peak after hop 1 / threshold, then the actuator impulse per hop "
              "(N s, or x the oracle's where the oracle ran); sat = missed with the actuator "
              "saturated before the worst peak; **HARM** +x N = assisted worst peak after hop 1 "
              "x N above the unassisted one."]
    return "\n".join(lines)


def not_run(entry: dict[str, Any]) -> str:
    """Why a controller's entry has no figures: "skipped", "not served" (its FMU refused the
    case at initialisation) or "failed"."""
    return ("skipped" if "skipped" in entry else "not served" if "not_served" in entry
            else "failed")


def failures(result: dict[str, Any]) -> list[str]:
    return [f"- {s['name']}, {name}: {r['error']}" for s in result["scenarios"]
            for name, r in s["controllers"].items() if "error" in r]


def plot_heatmaps(result: dict[str, Any], path: Path, title: str) -> bool:
    """The heatmaps (PNG at ``path``); False without matplotlib or without a finished run."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    scenarios = result["scenarios"]
    rows = list(dict.fromkeys(s["row"] for s in scenarios))
    columns = list(dict.fromkeys(s["column"] for s in scenarios))
    names = [n for n in result["controllers"] if _runs(result, n)]
    if not names:
        return False
    n = len(names)
    ncols = min(n, 4)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, squeeze=False, layout="constrained",
                             figsize=(2.0 + (0.8 * len(columns) + 0.6) * ncols,
                                      1.0 + (0.3 * len(rows) + 1.0) * nrows))
    image = None
    for index, name in enumerate(names):
        ax = axes[index // ncols][index % ncols]
        grid = np.full((len(rows), len(columns)), np.nan)
        marks = {}
        for s in scenarios:
            r = s["controllers"].get(name, {})
            if "worst_peak_ratio" not in r:
                continue
            i, j = rows.index(s["row"]), columns.index(s["column"])
            grid[i, j] = r["worst_peak_ratio"]
            marks[i, j] = ("H" if r["harm"] else "") + (
                "s" if r["saturated_before_worst_peak"] and not r["goal_holds"] else "")
        image = ax.imshow(grid, cmap="RdYlGn_r", vmin=RATIO_RANGE[0], vmax=RATIO_RANGE[1],
                          aspect="auto")
        for (i, j), mark in marks.items():
            ax.text(j, i, f"{grid[i, j]:.2f}{(' ' + mark) if mark else ''}", ha="center",
                    va="center", fontsize=6)
            if "H" in mark:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False,
                                           edgecolor="red", linewidth=2))
        ax.set_title(name, fontsize=9)
        ax.set_xticks(range(len(columns)), columns, fontsize=6, rotation=45, ha="right")
        ax.set_yticks(range(len(rows)), rows if index % ncols == 0 else [""] * len(rows),
                      fontsize=6)
    for index in range(n, nrows * ncols):
        axes[index // ncols][index % ncols].axis("off")
    fig.suptitle(f"{title}: worst peak after hop 1 / threshold (H, red frame: harm; "
                 "s: missed, actuator saturated)", fontsize=9)
    fig.colorbar(image, ax=axes, shrink=0.8, label="worst peak / threshold")
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return True


__all__ = ["RATIO_RANGE", "case_table", "failures", "not_run", "plot_heatmaps", "summary_rows",
           "summary_table"]
