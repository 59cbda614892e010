"""Figures of the validation study, after the paper's Figs. 3-6 (matplotlib, Agg backend).

- fig3_undamped_near_zero_activation.png: the undamped baseline against the CEINMS reference on the
  tibialis anterior (dynamometer), with the activation and its near-zero and zero stretches.
- fig4_curves.png: the closed-form models' curves against CEINMS: (a) active force-length,
  (b) force-velocity with the linearised tangent and the baseline's logistic fit, (c) the
  20th-order tendon-stiffness polynomial against the CEINMS spline.
- fig5_regression.png / fig6_linearised.png: the model against the reference on SOL and MG
  (dynamometer) and SOL walking and running; fig5 also shows the SOL-dynamometer fit applied to
  the other panels (how it generalises).
- fig_nrmse_overview.png: every nRMSE of the study.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cosim.studies.validation.metrics import compare  # noqa: E402
from cosim.studies.validation.tasks import Task  # noqa: E402
from fmu_src import contraction, curves, tendon_polynomial  # noqa: E402

COLOURS = {"ceinms": "black", "degroote": "0.45", "undamped": "tab:red", "regression": "tab:orange",
           "linearised": "tab:blue", "full_range": "tab:cyan"}
LABELS = {"ceinms": "CEINMS-style reference", "degroote": "De Groote implicit reference",
          "undamped": "undamped baseline [16]", "regression": "regression (eq. 4)",
          "linearised": "linearised + damper", "full_range": "full range (De Groote F-V) + damper"}
PANELS = (("dynamometer", "SOL"), ("dynamometer", "MG"), ("walk36", "SOL"), ("run81", "SOL"))


def _label_nrmse(pair, model: str, reference: str) -> str:
    c = compare(pair.time, pair.forces[model], pair.forces[reference])
    if c.diverged:
        return f"{LABELS[model]} (diverged at {c.diverged_at:.2f} s)"
    return f"{LABELS[model]} (nRMSE {c.nrmse:.3f})"


def _shade(ax, task: Task) -> None:
    for name, (start, stop) in task.stretches.items():
        ax.axvspan(start, stop, color="tab:green" if "near" in name else "tab:purple", alpha=0.12,
                   lw=0, label=name)


def figure3(pairs, tasks: dict[str, Task], path: Path) -> Path | None:
    """Undamped baseline vs CEINMS on the dynamometer TA (or the first dynamometer muscle)."""
    candidates = [p for p in pairs if p.task == "dynamometer"]
    if not candidates:
        return None
    pair = next((p for p in candidates if p.muscle == "TA"), candidates[0])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1.3]})
    _shade(top, tasks[pair.task])
    top.plot(pair.time, pair.forces["ceinms"], color=COLOURS["ceinms"], lw=1.6,
             label=LABELS["ceinms"])
    undamped = pair.forces["undamped"]
    c = compare(pair.time, undamped, pair.forces["ceinms"])
    shown = np.where(np.abs(np.nan_to_num(undamped, nan=np.inf)) < 3 * c.peak_reference, undamped,
                     np.nan)
    top.plot(pair.time, shown, color=COLOURS["undamped"], lw=1.2,
             label=_label_nrmse(pair, "undamped", "ceinms"))
    if c.diverged:
        top.axvline(c.diverged_at, color=COLOURS["undamped"], ls=":", lw=1)
    top.plot(pair.time, pair.forces["linearised"], color=COLOURS["linearised"], lw=1.0, ls="--",
             label=_label_nrmse(pair, "linearised", "ceinms"))
    top.set_ylabel(f"{pair.muscle} tendon force [N]")
    top.set_ylim(bottom=min(0.0, float(np.nanmin(shown))) - 0.05 * c.peak_reference,
                 top=1.3 * c.peak_reference)
    top.legend(fontsize=8, loc="upper right")
    top.set_title(f"Undamped explicit model near zero activation ({pair.task}, {pair.muscle})")
    _shade(bottom, tasks[pair.task])
    bottom.plot(pair.time, pair.activation, color="tab:green")
    bottom.set_yscale("symlog", linthresh=0.01)
    bottom.set_ylabel("activation [1]")
    bottom.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def figure4(path: Path) -> Path:
    """Curves of the closed-form models against the CEINMS splines."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    length = np.linspace(0.4, 1.7, 300)
    axes[0].plot(length, curves.spline_numpy(curves.ceinms_spline("active_force_length"), length),
                 color="black", label="CEINMS spline")
    axes[0].plot(length, [float(curves.active_force_length(x)) for x in length],
                 color="tab:blue", label="De Groote (closed-form models)")
    axes[0].set_xlabel("normalised fibre length [1]")
    axes[0].set_ylabel("active force-length [1]")
    axes[0].set_title("(a) active F-L")
    velocity = np.linspace(-1.0, 1.0, 300)
    axes[1].plot(velocity, curves.spline_numpy(curves.ceinms_spline("force_velocity"), velocity),
                 color="black", label="CEINMS spline")
    axes[1].plot(velocity, [float(curves.force_velocity(v)) for v in velocity], color="0.45",
                 label="De Groote")
    c = contraction.logistic_force_velocity_constants()
    axes[1].plot(velocity, [float(contraction.logistic_force_velocity(v, c)) for v in velocity],
                 color="tab:red", ls="--", label="logistic fit (undamped baseline)")
    slope = curves.FORCE_VELOCITY_SLOPE_AT_ZERO
    axes[1].plot(velocity, 1.0 + slope * velocity, color="tab:blue", ls=":",
                 label=f"tangent 1 + {slope:.3f} v (linearised)")
    axes[1].set_ylim(-0.2, 2.2)
    axes[1].set_xlabel("normalised fibre velocity [1] (+ lengthening)")
    axes[1].set_ylabel("force-velocity [1]")
    axes[1].set_title("(b) F-V")
    low, high = tendon_polynomial.TENDON_POLYNOMIAL_STRAIN_RANGE
    strain = np.linspace(low, high, 400)
    spline = curves.spline_numpy(curves.ceinms_spline("tendon_force_strain"), strain, derivative=1)
    poly = np.array([float(tendon_polynomial.tendon_stiffness_polynomial(e)) for e in strain])
    k = curves.tendon_stiffness_constant()
    degroote = curves.TENDON_C1 * k * np.exp(k * strain)  # d f_T / d strain, l_T/l_Ts = 1 + strain
    error = tendon_polynomial.tendon_stiffness_polynomial_fit_error()
    axes[2].plot(strain, spline, color="black", label="CEINMS spline stiffness")
    axes[2].plot(strain, poly, color="tab:orange", ls="--",
                 label=f"20th-order polynomial (max err {error.get('max_abs', math.nan):.2g})")
    axes[2].plot(strain, degroote, color="tab:blue", lw=0.9, label="De Groote tendon (models)")
    axes[2].set_xlabel("tendon strain [1]")
    axes[2].set_ylabel("stiffness d f_T / d strain [F0]")
    axes[2].set_title("(c) tendon stiffness")
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _panel_pairs(pairs) -> list:
    by_key = {(p.task, p.muscle): p for p in pairs}
    chosen = [by_key[k] for k in PANELS if k in by_key]
    return chosen or list(pairs[:4])


def model_figure(pairs, tasks: dict[str, Task], model: str, path: Path, params,
                 simulate) -> Path | None:
    """A model against each panel's reference (paper Figs. 5 and 6)."""
    chosen = _panel_pairs(pairs)
    if not chosen:
        return None
    trained = next((p for p in pairs if p.task == "dynamometer" and p.muscle == "SOL" and p.fit),
                   None) if model == "regression" else None
    fig, axes = plt.subplots(len(chosen), 1, figsize=(9, 2.6 * len(chosen)), squeeze=False)
    for ax, pair in zip(axes[:, 0], chosen, strict=True):
        reference = tasks[pair.task].reference
        ax.plot(pair.time, pair.forces[reference], color=COLOURS[reference], lw=1.6,
                label=LABELS[reference])
        force = pair.forces.get(model)
        if force is not None:
            ax.plot(pair.time, force, color=COLOURS[model], lw=1.1, ls="--",
                    label=_label_nrmse(pair, model, reference)
                    + (" fitted here" if model == "regression" else ""))
        if trained is not None and pair is not trained:
            fitted = replace(params, regression_coefficients=trained.fit.coefficients)
            other, _ = simulate("regression", pair, fitted)
            c = compare(pair.time, other, pair.forces[reference])
            text = (f"diverged at {c.diverged_at:.2f} s" if c.diverged else f"nRMSE {c.nrmse:.3f}")
            ax.plot(pair.time, np.where(np.abs(np.nan_to_num(other, nan=np.inf))
                                        < 3 * c.peak_reference, other, np.nan),
                    color="tab:brown", lw=0.9, ls=":",
                    label=f"regression fitted on dynamometer SOL ({text})")
        ax.set_title(f"{pair.task}, {pair.muscle}", fontsize=9)
        ax.set_ylabel("tendon force [N]")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _column_order(column: tuple[str, str]) -> tuple[int, int, str]:
    task_order = ("dynamometer", "walk36", "walk45", "run81")
    muscle_order = ("SOL", "TA", "MG", "LG", "PB", "PL", "PT")
    task, muscle = column
    return (task_order.index(task) if task in task_order else 99,
            muscle_order.index(muscle) if muscle in muscle_order else 99, task + muscle)


def overview_figure(summary_nrmse: dict, path: Path) -> Path | None:
    """Bars of every model's nRMSE per task and muscle (diverged shown as a hatched bar)."""
    models = [m for m in ("undamped", "regression", "linearised", "full_range", "ceinms", "degroote")
              if m in summary_nrmse]
    columns = sorted({(t, m) for model in models for t, ms in summary_nrmse[model].items()
                      for m in ms}, key=_column_order)
    if not columns:
        return None
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(min(16.0, max(8.0, 0.8 * len(columns))), 4.2))
    width = 0.8 / len(models)
    finite = [v for model in models for row in summary_nrmse[model].values() for v in row.values()
              if isinstance(v, float)]
    cap = max(0.1, 1.25 * max(finite, default=0.1))
    for i, model in enumerate(models):
        for j, (t, m) in enumerate(columns):
            v = summary_nrmse[model].get(t, {}).get(m, "absent")
            if v == "absent":
                continue
            x = j + (i - (len(models) - 1) / 2) * width
            if v is None:
                ax.bar(x, cap, width, color="none", edgecolor=COLOURS[model], hatch="//")
            else:
                ax.bar(x, min(v, cap), width, color=COLOURS[model])
    ax.set_xticks(range(len(columns)), [f"{t.replace('dynamometer', 'dyn.')}\n{m}"
                                         for t, m in columns], fontsize=7)
    ax.set_ylabel(f"nRMSE [1] (axis ends at {cap:.2f})")
    ax.set_ylim(0, cap)
    handles = [Patch(color=COLOURS[m], label=LABELS[m]) for m in models]
    handles.append(Patch(facecolor="none", edgecolor="0.3", hatch="//", label="diverged"))
    ax.legend(handles=handles, fontsize=7, loc="upper right", ncol=3)
    ax.set_title("nRMSE against each task's reference (CEINMS on the dynamometer, De Groote on gait)",
                 fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_figures(pairs: Sequence, tasks: Sequence[Task], out: Path, summary_nrmse: dict,
                  params, simulate) -> list[Path]:
    """Every figure into ``out``/figures; returns the written paths."""
    directory = out / "figures"
    directory.mkdir(parents=True, exist_ok=True)
    by_name = {t.name: t for t in tasks}
    written = [figure3(pairs, by_name, directory / "fig3_undamped_near_zero_activation.png"),
               figure4(directory / "fig4_curves.png"),
               model_figure(pairs, by_name, "regression", directory / "fig5_regression.png",
                            params, simulate),
               model_figure(pairs, by_name, "linearised", directory / "fig6_linearised.png",
                            params, simulate),
               overview_figure(summary_nrmse, directory / "fig_nrmse_overview.png")]
    return [p for p in written if p is not None]
