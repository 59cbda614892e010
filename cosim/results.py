"""Figures of a run: summary.json, the printed table and hopping.png (the paper's Fig. 7).

``summary.json`` holds the keys of the DESIGN contract (``threshold_N``, ``actuator_limit_N``,
times, ``unassisted``, ``assisted``, ``controller``) and, beside them, what the run was
(:mod:`cosim.scenario`: ``scenario``, ``changed_parameters``, ``fmus``, ``versions``) and the
unit of every column of ``result.csv`` and ``unassisted.csv`` (``column_units``: the CSV headers
are the variable names, which masters and users read, so the units live here). A figure that does
not exist (no solve times from a controller without ``solve_time``, no complete hop after the
first) is ``null``: the file is strict JSON (:func:`cosim.files.json_text`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cosim.files import write_json
from cosim.master import RunResult, System
from fmu_src import hopping
from fmu_src.statistics import median_p99_max

#: Relative tolerance above which the actuator force counts as beyond its limit.
LIMIT_TOLERANCE = 1e-9


def peak_after_first_hop(result: RunResult) -> float | None:
    """The largest per-hop peak of the tendon force after the first hop (the first starts from
    standing), over the complete hops cut at the excitation's pulse onsets
    (:func:`fmu_src.hopping.peak_after_first_hop`); None without an ``excitation`` column or a
    second complete hop."""
    cols = result.columns
    if "excitation" not in cols:
        return None
    peak = hopping.peak_after_first_hop(cols["tendon_force"], cols["excitation"])
    return peak if math.isfinite(peak) else None


def summarise(assisted: RunResult | None, unassisted: RunResult, threshold: float,
              actuator_limit: float, solver: str, sample_time: float) -> dict:
    """The summary.json contract (``docs/background.md`` section 5), computed from the recorded columns.

    Statistics are over the steps taken: rows 0..n-1 of the n + 1 recorded (the last row holds
    the outputs at the end time, which no step follows), so a 4 s run at 1 ms has 4000 samples of
    1 ms each. The hops are cut at the recorded excitation's pulse onsets.
    """
    plant_force = unassisted.columns["tendon_force"]
    summary: dict = {
        "threshold_N": threshold,
        "actuator_limit_N": actuator_limit,
        "simulated_time_s": unassisted.simulated_time,
        "wall_time_s": unassisted.wall_time + (assisted.wall_time if assisted else 0.0),
        "unassisted": {"peak_tendon_force_N": float(np.max(plant_force)),
                       "peak_after_first_hop_N": peak_after_first_hop(unassisted),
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
    max_force, min_force = float(np.max(actuator)), float(np.min(actuator))
    tolerance = LIMIT_TOLERANCE * max(1.0, abs(actuator_limit))
    summary["real_time_factor"] = assisted.real_time_factor
    summary["assisted"] = {
        "peak_tendon_force_N": float(np.max(force)),
        "peak_after_first_hop_N": peak_after_first_hop(assisted),
        "max_actuator_force_N": max_force,
        "min_actuator_force_N": min_force,
        # outside [0, actuator_limit]: e.g. a controller that has no actuator_force_max
        "actuator_limit_exceeded": bool(max_force > actuator_limit + tolerance
                                        or min_force < -tolerance),
        "time_over_threshold_s": float(np.count_nonzero(force[:-1] > threshold) * step),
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


def column_units(system: System, names: list[str]) -> dict[str, str | None]:
    """The unit of each result column (``time`` in s, an FMU output in the unit its XML
    declares, ``unassisted_<name>`` in the unit of ``<name>``); None where none is declared."""
    declared: dict[str, str | None] = {"time": "s"}
    for component in system.components:
        for variable in component.variables.values():
            declared.setdefault(variable.name, variable.unit)
    units = {}
    for name in names:
        base = name.removeprefix("unassisted_") if name not in declared else name
        units[name] = declared.get(base)
    return units


def write_summary(summary: dict, path: Path) -> None:
    """``summary`` as strict JSON (a figure that is not finite is ``null``)."""
    write_json(path, summary)


def _number(value: float | None, digits: int = 0, unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f}{' ' + unit if unit else ''}"


def format_table(summary: dict) -> str:
    """A short plain-text table of the run's main figures."""
    unassisted = summary["unassisted"]
    rows = [("threshold", f"{summary['threshold_N']:.0f} N"),
            ("unassisted peak tendon force", f"{unassisted['peak_tendon_force_N']:.1f} N")]
    if unassisted.get("peak_after_first_hop_N") is not None:
        rows.append(("  after the first hop", _number(unassisted["peak_after_first_hop_N"], 1,
                                                      "N")))
    if "assisted" in summary:
        a = summary["assisted"]
        c = summary["controller"]
        limit = summary["actuator_limit_N"]
        over = a["peak_tendon_force_N"] / summary["threshold_N"] - 1.0
        rows.append(("assisted peak tendon force",
                     f"{a['peak_tendon_force_N']:.1f} N ({over:+.2%} of threshold)"))
        after = a.get("peak_after_first_hop_N")
        if after is not None:
            rows.append(("  after the first hop", f"{after:.1f} N "
                         f"({after / summary['threshold_N'] - 1.0:+.2%} of threshold)"))
        if a.get("actuator_limit_exceeded"):
            beyond = max(a["max_actuator_force_N"] - limit, -a["min_actuator_force_N"])
            limit_text = (f"limit {limit:.0f} N EXCEEDED by {beyond:.1f} N: the controller "
                          "does not keep the limit")
        else:
            limit_text = f"limit {limit:.0f} N"
        solve = c["solve_time_us"]
        rows += [
            ("actuator force range", f"{a['min_actuator_force_N']:.1f} .. "
                                     f"{a['max_actuator_force_N']:.1f} N ({limit_text})"),
            ("time over threshold", f"{a['time_over_threshold_s'] * 1e3:.0f} ms"),
            (f"solve time ({c['solver']})",
             f"median {_number(solve['median'], 0, 'us')}, p99 {_number(solve['p99'], 0, 'us')}, "
             f"max {_number(solve['max'], 0, 'us')}" if _number(solve["max"]) != "n/a"
             else "n/a (the controller has no solve_time output)"),
            ("deadline misses / failures / fallbacks",
             f"{c['deadline_misses']} / {c['failures']} / {c['fallbacks']}"),
        ]
        noise = summary.get("sensor_noise")
        if noise and noise["fraction"] > 0.0:
            rows.append(("sensor noise", f"{noise['fraction']:.3g} x each signal's scale "
                                         f"(seed {noise['seed']})"))
    times = f"{summary['simulated_time_s']:.3f} s / {summary['wall_time_s']:.2f} s"
    rows += [("simulated / wall time", times),
             ("real-time factor", _number(summary["real_time_factor"], 1))]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def plot_hopping(assisted: RunResult | None, unassisted: RunResult, threshold: float,
                 path: Path) -> None:
    """The paper's Fig. 7: (a) tendon force assisted vs unassisted with the threshold and the
    actuator force, (b) activation. Draws the columns that exist: a plant without an
    ``activation`` (or ``excitation``) output leaves panel (b) with a note."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True,
                                      gridspec_kw={"height_ratios": [2, 1]})
    t_u = unassisted.columns["time"]
    top.plot(t_u, unassisted.columns["tendon_force"], "r-.", lw=1.2, label="tendon force, unassisted")
    lower = []    # (time, values, style, label) of panel (b)
    if assisted is not None:
        cols = assisted.columns
        t = cols["time"]
        top.plot(t, cols["tendon_force"], "b-", lw=1.4, label="tendon force, assisted")
        if "actuator_force" in cols:
            top.plot(t, cols["actuator_force"], "g-", lw=1.2, label="actuator force")
        if "activation" in cols:
            lower.append((t, cols["activation"], {"color": "b", "lw": 1.2}, "activation, assisted"))
        if "excitation" in cols:
            lower.append((t, cols["excitation"], {"color": "0.6", "lw": 0.8}, "excitation"))
    elif "activation" in unassisted.columns:
        lower.append((t_u, unassisted.columns["activation"], {"color": "b", "lw": 1.2},
                      "activation"))
    top.axhline(threshold, color="k", ls="--", lw=0.9, label=f"threshold {threshold:.0f} N")
    top.set_ylabel("force [N]")
    top.set_title("(a) lumped triceps surae tendon force and actuator force")
    top.legend(loc="upper right", fontsize=8)
    top.grid(alpha=0.3)
    for time, values, style, label in lower:
        bottom.plot(time, values, label=label, **style)
    if lower:
        bottom.legend(loc="upper right", fontsize=8)
    else:
        bottom.text(0.5, 0.5, "the plant has no activation or excitation output",
                    ha="center", va="center", transform=bottom.transAxes)
    bottom.set_ylabel("activation [1]")
    bottom.set_xlabel("time [s]")
    bottom.set_title("(b) activation dynamics")
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
