"""``sweep_summary.png``: peak tendon force and actuator work against each swept parameter."""

from __future__ import annotations

import math
from pathlib import Path

from cosim.studies.sweep.grid import Axis

PLOT_FILE = "sweep_summary.png"

#: Units of the standard inputs, for plot labels.
UNITS = {"threshold": "N", "actuator_limit": "N", "hop_frequency": "Hz", "duty_cycle": "1",
         "body_weight": "N", "max_isometric_force": "N", "tendon_slack_length": "m"}


# ---------------------------------------------------------------- plots
def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def plot_summary(rows: list[dict[str, str]], axes: list[Axis], path: Path) -> bool:
    """Peak tendon force and actuator work against each parameter that varies; False if none
    varies (or no point succeeded) and nothing was drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [row for row in rows if row["status"] == "ok"]
    varying = [a for a in axes if len(a.values) > 1
               and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in a.values)]
    if not ok or not varying:
        return False
    # at least 6.4 in wide: one varying parameter's panels must still hold the whole title
    fig, grid = plt.subplots(2, len(varying), figsize=(max(4.2 * len(varying), 6.4), 7),
                             squeeze=False)
    series = (("unassisted_peak_tendon_force_N", "unassisted", "r", 0),
              ("assisted_peak_tendon_force_N", "assisted", "b", 0),
              ("actuator_positive_work_J", "positive (delivered)", "g", 1),
              ("actuator_negative_work_J", "negative (absorbed), magnitude", "m", 1))
    thresholds = {row["threshold"] for row in ok}
    for j, axis in enumerate(varying):
        x_all = np.array([_float(row[axis.column]) for row in ok])
        xs = np.array(sorted(set(x_all[np.isfinite(x_all)])))
        for column, label, color, panel in series:
            y_all = np.abs(np.array([_float(row[column]) for row in ok]))
            if not np.any(np.isfinite(y_all)):
                continue
            ax = grid[panel][j]
            stats = []
            for x in xs:
                y = y_all[(x_all == x) & np.isfinite(y_all)]
                stats.append((np.mean(y), np.min(y), np.max(y)) if y.size else (np.nan,) * 3)
            mean, low, high = (np.array(s) for s in zip(*stats, strict=True))
            ax.plot(x_all, y_all, ".", color=color, alpha=0.25, ms=4)
            ax.plot(xs, mean, "-o", color=color, lw=1.4, ms=3, label=label)
            if np.any(high > low):
                ax.fill_between(xs, low, high, color=color, alpha=0.12, lw=0)
        unit = UNITS.get(axis.column, "")
        for panel in (0, 1):
            grid[panel][j].set_xlabel(f"{axis.column} [{unit}]" if unit else axis.column)
            grid[panel][j].grid(alpha=0.3)
        if axis.column == "threshold":
            grid[0][j].plot(xs, xs, "k--", lw=0.9, label="threshold")
        elif len(thresholds) == 1 and math.isfinite(_float(next(iter(thresholds)))):
            grid[0][j].axhline(_float(next(iter(thresholds))), color="k", ls="--", lw=0.9,
                               label="threshold")
        grid[0][j].set_title(f"peak tendon force vs {axis.column}", fontsize=10)
        grid[1][j].set_title(f"actuator work vs {axis.column}", fontsize=10)
    grid[0][0].set_ylabel("peak tendon force [N]")
    grid[1][0].set_ylabel("actuator work per run [J]")
    for panel in (0, 1):
        if grid[panel][0].get_legend_handles_labels()[0]:
            grid[panel][0].legend(fontsize=8)
        else:
            grid[panel][0].text(0.5, 0.5, "no assisted runs", ha="center",
                                transform=grid[panel][0].transAxes)
    fig.suptitle(f"{len(ok)} points\nline: mean over the other parameters, band: min..max, "
                 "dots: each point", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


__all__ = ["PLOT_FILE", "UNITS", "plot_summary"]
