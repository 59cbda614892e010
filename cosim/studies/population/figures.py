"""The population's figures (PNG), from the typed rows of ``subjects.csv``:

- ``worst_ratio.png``: worst peak after hop 1 / threshold per controller, histogram and CDF,
  with the goal (:data:`cosim.studies.figures.GOAL_TOLERANCE`) marked;
- ``held_share.png``: the share of subjects held per controller against fibre type and against
  F0 (quartile bins);
- ``impulse.png``: the impulse per hop of the robust NMPC against the PD's, subject by subject
  (filled: both hold).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cosim.studies.figures import GOAL_TOLERANCE
from cosim.studies.population.subjects import FIBER_TYPES
from cosim.studies.population.summary import by_subject

RATIO_FILE = "worst_ratio.png"
HELD_FILE = "held_share.png"
IMPULSE_FILE = "impulse.png"
#: F0 bins of the held-share figure: the population's quartiles.
FORCE_BINS = 4


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ok(rows: list[dict[str, Any]], name: str) -> list[dict[str, Any]]:
    return [r for r in rows if r["controller"] == name and r["status"] == "ok"]


def plot_ratios(rows: list[dict[str, Any]], controllers: Sequence[str], path: Path) -> bool:
    """Histogram and CDF of worst peak / threshold per controller; False if nothing to draw."""
    series = {n: np.sort([r["worst_ratio"] for r in _ok(rows, n)]) for n in controllers}
    series = {n: v for n, v in series.items() if v.size}
    if not series:
        return False
    plt = _pyplot()
    fig, (hist, cdf) = plt.subplots(1, 2, figsize=(11, 4.2))
    low = min(v.min() for v in series.values())
    high = max(v.max() for v in series.values())
    bins = np.linspace(min(low, 0.9), max(high, 1.1), 31)
    for name, values in series.items():
        hist.hist(values, bins=bins, histtype="step", linewidth=1.5, label=name)
        cdf.step(values, np.arange(1, values.size + 1) / values.size, where="post", label=name)
    for ax in (hist, cdf):
        ax.axvline(GOAL_TOLERANCE, color="k", linestyle="--", linewidth=1)
        ax.axvline(1.0, color="0.6", linestyle=":", linewidth=1)
        ax.set_xlabel("worst peak after hop 1 / threshold [1]")
        ax.legend(fontsize=8)
    hist.set_ylabel("subjects")
    cdf.set_ylabel("share of subjects")
    hist.set_title(f"held: <= {GOAL_TOLERANCE:g} (dashed)")
    cdf.set_title("cumulative")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _share(rows: list[dict[str, Any]]) -> float:
    return sum(1 for r in rows if r["status"] == "ok" and r["held"]) / len(rows) if rows else math.nan


def plot_held_share(rows: list[dict[str, Any]], controllers: Sequence[str], path: Path) -> bool:
    """Held share per controller against fibre type and against F0 quartiles."""
    runs = [r for r in rows if r["status"] != "skipped"]
    names = [n for n in controllers if any(r["controller"] == n for r in runs)]
    if not names:
        return False
    plt = _pyplot()
    fig, (types, forces) = plt.subplots(1, 2, figsize=(11, 4.2))
    width = 0.8 / len(names)
    fibers = list(FIBER_TYPES)
    for j, name in enumerate(names):
        mine = [r for r in runs if r["controller"] == name]
        shares = [_share([r for r in mine if r["fiber_type"] == f]) for f in fibers]
        types.bar(np.arange(len(fibers)) + (j - (len(names) - 1) / 2) * width, shares, width,
                  label=name)
    counts = [len({r["subject"] for r in runs if r["fiber_type"] == f}) for f in fibers]
    types.set_xticks(range(len(fibers)),
                     [f"{f} ({FIBER_TYPES[f]:g} l_opt/s, n={c})" for f, c in zip(fibers, counts,
                                                                                   strict=True)])
    types.set_ylabel("share of subjects held")
    types.set_ylim(0, 1.05)
    types.set_title("against fibre type (v_max)")
    types.legend(fontsize=8)
    force = np.array(sorted({r["subject"]: r["max_isometric_force_N"] for r in runs}.values()))
    edges = np.quantile(force, np.linspace(0, 1, FORCE_BINS + 1))
    centres = 0.5 * (edges[:-1] + edges[1:])
    styles = ("o-", "s--", "^:", "d-.")
    for j, name in enumerate(names):
        mine = [r for r in runs if r["controller"] == name]
        shares = []
        for k in range(FORCE_BINS):
            last = k == FORCE_BINS - 1
            shares.append(_share([r for r in mine if edges[k] <= r["max_isometric_force_N"]
                                  and (r["max_isometric_force_N"] <= edges[k + 1] if last
                                       else r["max_isometric_force_N"] < edges[k + 1])]))
        # equal shares would hide one another: each controller its own marker and line
        forces.plot(centres, shares, styles[j % len(styles)], markersize=8 - 1.5 * j, label=name)
    forces.set_xlabel("F0 [N] (quartile bins, bin centres)")
    forces.set_ylabel("share of subjects held")
    forces.set_ylim(0, 1.05)
    forces.set_title("against F0")
    forces.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_impulse(rows: list[dict[str, Any]], path: Path) -> bool:
    """Impulse per hop, robust NMPC against the PD, per subject (filled where both hold)."""
    pairs = [(s["predictive_pd"], s["robust"]) for s in by_subject(rows).values()
             if s.get("robust", {}).get("status") == "ok"
             and s.get("predictive_pd", {}).get("status") == "ok"]
    if not pairs:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    both = np.array([p["held"] and r["held"] for p, r in pairs], dtype=bool)
    x = np.array([p["impulse_per_hop_Ns"] for p, _ in pairs])
    y = np.array([r["impulse_per_hop_Ns"] for _, r in pairs])
    ax.scatter(x[both], y[both], s=18, label="both hold")
    ax.scatter(x[~both], y[~both], s=18, facecolors="none", edgecolors="C3",
               label="one or both miss")
    top = max(float(x.max()), float(y.max()), 1.0) * 1.05
    ax.plot([0, top], [0, top], color="0.5", linewidth=1, linestyle="--")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_xlabel("predictive PD: impulse per hop [N s]")
    ax.set_ylabel("robust NMPC: impulse per hop [N s]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_all(rows: list[dict[str, Any]], controllers: Sequence[str], out: Path) -> list[str]:
    """Every figure into ``out``; the file names written."""
    written = []
    if plot_ratios(rows, controllers, out / RATIO_FILE):
        written.append(RATIO_FILE)
    if plot_held_share(rows, controllers, out / HELD_FILE):
        written.append(HELD_FILE)
    if plot_impulse(rows, out / IMPULSE_FILE):
        written.append(IMPULSE_FILE)
    return written


__all__ = ["HELD_FILE", "IMPULSE_FILE", "RATIO_FILE", "plot_all", "plot_held_share",
           "plot_impulse", "plot_ratios"]
