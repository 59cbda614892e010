"""Figures of a run: summary.json, the printed table and hopping.png (the paper's Fig. 7)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cosim.master import RunResult
from fmu_src.statistics import median_p99_max


def summarise(assisted: RunResult | None, unassisted: RunResult, threshold: float,
              actuator_limit: float, solver: str, sample_time: float) -> dict:
    """The summary.json contract (``docs/background.md`` section 5), computed from the recorded columns."""
    plant_force = unassisted.columns["tendon_force"]
    summary: dict = {
        "threshold_N": threshold,
        "actuator_limit_N": actuator_limit,
        "simulated_time_s": unassisted.simulated_time,
        "wall_time_s": unassisted.wall_time + (assisted.wall_time if assisted else 0.0),
        "unassisted": {"peak_tendon_force_N": float(np.max(plant_force)),
                       "wall_time_s": unassisted.wall_time,
                       "real_time_factor": unassisted.real_time_factor},
    }
    if assisted is None:
        summary["real_time_factor"] = unassisted.real_time_factor
        return summary
    cols = assisted.columns
    force = cols["tendon_force"]
    step = float(cols["time"][1] - cols["time"][0]) if len(cols["time"]) > 1 else sample_time
    actuator = cols.get("actuator_force", np.zeros_like(force))
    summary["real_time_factor"] = assisted.real_time_factor
    summary["assisted"] = {
        "peak_tendon_force_N": float(np.max(force)),
        "max_actuator_force_N": float(np.max(actuator)),
        "min_actuator_force_N": float(np.min(actuator)),
        "time_over_threshold_s": float(np.count_nonzero(force > threshold) * step),
        "actuator_impulse_Ns": float(np.sum(actuator[:-1]) * step),
        "wall_time_s": assisted.wall_time,
        "real_time_factor": assisted.real_time_factor,
    }
    # the last row repeats the last step's outputs: statistics are over the steps taken
    solve_time = cols.get("solve_time", np.array([np.nan]))[:-1]
    status = cols.get("solver_status", np.zeros(1))[:-1]
    # solver_status of our NMPC: 0 ok, 1 solver failure, 2 deadline miss, 3 invalid input;
    # every non-zero status applied the previous plan (a fallback)
    summary["controller"] = {
        "solver": solver,
        "solve_time_us": median_p99_max(solve_time, 1e6),
        "deadline_misses": int(np.count_nonzero(solve_time > sample_time)),
        "failures": int(np.count_nonzero(status == 1)),
        "invalid_inputs": int(np.count_nonzero(status == 3)),
        "fallbacks": int(np.count_nonzero(status != 0)),
    }
    return summary


def write_summary(summary: dict, path: Path) -> None:
    path.write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")


def format_table(summary: dict) -> str:
    """A short plain-text table of the run's main figures."""
    rows = [("threshold", f"{summary['threshold_N']:.0f} N"),
            ("unassisted peak tendon force", f"{summary['unassisted']['peak_tendon_force_N']:.1f} N")]
    if "assisted" in summary:
        a = summary["assisted"]
        c = summary["controller"]
        over = a["peak_tendon_force_N"] / summary["threshold_N"] - 1.0
        rows += [
            ("assisted peak tendon force", f"{a['peak_tendon_force_N']:.1f} N ({over:+.2%} of threshold)"),
            ("actuator force range", f"{a['min_actuator_force_N']:.1f} .. {a['max_actuator_force_N']:.1f} N "
                                     f"(limit {summary['actuator_limit_N']:.0f} N)"),
            ("time over threshold", f"{a['time_over_threshold_s'] * 1e3:.0f} ms"),
            (f"solve time ({c['solver']})", f"median {c['solve_time_us']['median']:.0f} us, "
                                            f"p99 {c['solve_time_us']['p99']:.0f} us, "
                                            f"max {c['solve_time_us']['max']:.0f} us"),
            ("deadline misses / failures / fallbacks",
             f"{c['deadline_misses']} / {c['failures']} / {c['fallbacks']}"),
        ]
    times = f"{summary['simulated_time_s']:.3f} s / {summary['wall_time_s']:.2f} s"
    rows += [("simulated / wall time", times),
             ("real-time factor", f"{summary['real_time_factor']:.1f}")]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def plot_hopping(assisted: RunResult | None, unassisted: RunResult, threshold: float,
                 path: Path) -> None:
    """The paper's Fig. 7: (a) tendon force assisted vs unassisted with the threshold and the
    actuator force, (b) activation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True,
                                      gridspec_kw={"height_ratios": [2, 1]})
    t_u = unassisted.columns["time"]
    top.plot(t_u, unassisted.columns["tendon_force"], "r-.", lw=1.2, label="tendon force, unassisted")
    if assisted is not None:
        t = assisted.columns["time"]
        top.plot(t, assisted.columns["tendon_force"], "b-", lw=1.4, label="tendon force, assisted")
        if "actuator_force" in assisted.columns:
            top.plot(t, assisted.columns["actuator_force"], "g-", lw=1.2, label="actuator force")
        bottom.plot(t, assisted.columns["activation"], "b-", lw=1.2, label="activation, assisted")
        if "excitation" in assisted.columns:
            bottom.plot(t, assisted.columns["excitation"], color="0.6", lw=0.8, label="excitation")
    else:
        bottom.plot(t_u, unassisted.columns["activation"], "b-", lw=1.2, label="activation")
    top.axhline(threshold, color="k", ls="--", lw=0.9, label=f"threshold {threshold:.0f} N")
    top.set_ylabel("force [N]")
    top.set_title("(a) lumped triceps surae tendon force and actuator force")
    top.legend(loc="upper right", fontsize=8)
    top.grid(alpha=0.3)
    bottom.set_ylabel("activation [1]")
    bottom.set_xlabel("time [s]")
    bottom.set_title("(b) activation dynamics")
    bottom.legend(loc="upper right", fontsize=8)
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
