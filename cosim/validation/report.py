"""The study's generated markdown report: our nRMSE beside the paper's, and where they differ."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

PAPER_MUSCLES = ("SOL", "TA", "MG", "LG")


def _cell(value, divergence: dict | None = None) -> str:
    if value is None:
        if divergence:
            part = divergence.get("nrmse_finite_part")
            finite = f"; {part:.3f} before" if isinstance(part, float) else ""
            return f"diverged at {divergence['diverged_at_s']:.2f} s{finite}"
        return "diverged"
    return f"{value:.3f}"


def _get(tree: dict, *keys):
    for k in keys:
        if not isinstance(tree, dict) or k not in tree:
            return "absent"
        tree = tree[k]
    return tree


def _model_table(summary: dict, source: dict, models: list[str], title: str) -> list[str]:
    columns = [(t, m) for t in summary["tasks"] for m in
               sorted({m for model in models for m in _get(source, model, t) or {}
                       if _get(source, model, t) != "absent"},
                      key=lambda x: PAPER_MUSCLES.index(x) if x in PAPER_MUSCLES else 99)]
    if not columns:
        return []
    lines = [f"**{title}**", "", "| model | " + " | ".join(f"{t} {m}" for t, m in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for model in models:
        if model not in source:
            continue
        cells = []
        for t, m in columns:
            v = _get(source, model, t, m)
            cells.append("–" if v == "absent" else _cell(v, _get(summary["divergence"], model, t, m)
                                                       if v is None else None))
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _paper_comparison(summary: dict) -> list[str]:
    paper = summary["paper_dynamometer"]
    ours = summary["nrmse"]
    if "dynamometer" not in summary["tasks"]:
        return ["The dynamometer task was not run, so there is nothing to set beside the paper's "
                "figures.", ""]
    lines = ["| model | muscle | ours | paper | ours − paper |", "|---|---|---|---|---|"]
    for model in ("linearised", "regression"):
        for m in PAPER_MUSCLES:
            v = _get(ours, model, "dynamometer", m)
            if v == "absent":
                continue
            p = paper[model][m]
            delta = "–" if v is None else f"{v - p:+.3f}"
            lines.append(f"| {model} | {m} | {_cell(v, _get(summary['divergence'], model, 'dynamometer', m))}"
                         f" | {p:.3f} | {delta} |")
    return [*lines, ""]


def _differences(summary: dict) -> list[str]:
    """Plain statements, computed from the numbers, of where we differ from the paper and why."""
    ours = summary["nrmse"]
    paper = summary["paper_dynamometer"]
    out = []
    if "dynamometer" in summary["tasks"]:
        lin = {m: _get(ours, "linearised", "dynamometer", m) for m in PAPER_MUSCLES}
        lin = {m: v for m, v in lin.items() if isinstance(v, float)}
        lower = [m for m, v in lin.items() if v <= paper["linearised"][m]]
        higher = [m for m, v in lin.items() if v > paper["linearised"][m]]
        if lower:
            out.append(f"- Linearised model, dynamometer: at or below the paper's figure for "
                       f"{', '.join(lower)}" + (f", above it for {', '.join(higher)}." if higher
                                                else "."))
        elif higher:
            out.append(f"- Linearised model, dynamometer: above the paper's figure for "
                       f"{', '.join(higher)}.")
        reg = {m: _get(ours, "regression", "dynamometer", m) for m in PAPER_MUSCLES}
        beats = [m for m in lin if isinstance(reg.get(m), float) and reg[m] < lin[m]]
        if beats:
            out.append(f"- Regression fitted on the same muscle and task beats the linearised "
                       f"model on the dynamometer for {', '.join(beats)} (as in the paper for "
                       "SOL and TA). The paper's regression was worse for MG and LG (0.15, "
                       "0.14); ours is fitted with an exact (algorithmic) Jacobian on the very "
                       "trajectory it is scored on, which is why it does not lose there.")
    out.extend([
        "- Why our dynamometer numbers are not the paper's: the paper's dynamometer recordings [22] "
        "are not public, so the activations here are synthetic (phase-locked bursts plus the "
        "near-zero and zero stretches of its Figs. 3 and 7), and the MTU lengths come from the "
        "generic gait2392 geometry at a fixed extended knee, not from the paper's subject.",
        "- Our CEINMS-style reference and the linearised model share the damping (0.1) and the "
        "tendon is the only large curve difference left (CEINMS reaches F0 at about 3.3 % strain, "
        "the De Groote tendon of the closed-form models at 4.9 %). The paper's closed-form curves "
        "were re-fitted to CEINMS (its Fig. 4); ours are the De Groote curves unchanged, plotted "
        "against CEINMS in fig4_curves.png.",
        "- Walking and running use the CEINMS-RT recordings of one subject (3.6, 4.5 and 8.1 km/h), "
        "not the paper's speeds (0.9 km/h and up): there is no 0.9 km/h trial to train on, so the "
        "speed-generalisation test trains on every trial and tests on the others.",
        "- Against the De Groote reference the closed-form models share its curves and tendon, so "
        "their gait errors measure the contraction dynamics alone (damping 0.1 against 0.01, and "
        "the linearised force-velocity curve).",
    ])
    return out


def _generalisation(summary: dict) -> list[str]:
    gen = summary["regression"].get("generalisation", {})
    lin = summary["nrmse"].get("linearised", {})
    if not gen:
        return []
    rows = ["| fitted on | on itself | other muscles, same task (median) | other tasks, same "
            "muscle (median) | elsewhere: loses to linearised | diverged elsewhere |",
            "|---|---|---|---|---|---|"]
    total_loses = total = 0
    for train, tested in gen.items():
        t_task, t_muscle = train.split("/")
        self_v = _get(tested, t_task, t_muscle)
        same_task = [v for m, v in tested.get(t_task, {}).items() if m != t_muscle and v is not None]
        same_muscle = [tested[t][t_muscle] for t in tested if t != t_task
                       and tested[t].get(t_muscle) is not None]
        loses = diverged = n = 0
        for task, row in tested.items():
            for muscle, v in row.items():
                if (task, muscle) == (t_task, t_muscle):
                    continue
                n += 1
                reference = _get(lin, task, muscle)
                if v is None:
                    diverged += 1
                    loses += 1
                elif isinstance(reference, float) and v > reference:
                    loses += 1
        total_loses += loses
        total += n

        def med(values):
            return f"{statistics.median(values):.3f}" if values else "–"

        rows.append(f"| {train} | {_cell(self_v) if self_v != 'absent' else '–'} | {med(same_task)} | "
                    f"{med(same_muscle)} | {loses}/{n} | {diverged}/{n} |")
    share = total_loses / total if total else math.nan
    return ["Each regression fit (cost eq. 5 on one task and muscle) tested on every other task "
            "and muscle, against that task's reference:", "", *rows, "",
            f"Over all fits, a regression model used away from what it was fitted on loses to the "
            f"linearised model (which is never fitted) in {total_loses} of {total} cases "
            f"({100 * share:.0f} %).", ""]


def write_report(summary: dict, path: Path) -> Path:
    """Write ``report.md`` from the study's summary."""
    models = ["undamped", "regression", "linearised", "ceinms", "degroote"]
    lines = ["# Validation of the closed-form contraction models (paper Section III.A)", "",
             f"Generated by `python -m cosim validate`{' --quick' if summary['settings']['quick'] else ''}"
             f" in {summary.get('runtime_s', math.nan):.0f} s. nRMSE = RMSE / peak reference "
             "tendon force. Muscle parameters: gait2392. Damping: "
             f"{summary['settings']['damping_linearised_and_ceinms']} (linearised, CEINMS), "
             f"{summary['settings']['damping_degroote']} (De Groote).", "", "## Tasks", ""]
    for name, task in summary["tasks"].items():
        lines.append(f"- **{name}** ({task['duration_s']:.0f} s, reference `{task['reference']}`): "
                     f"{task['description']}")
    lines += ["", "## Dynamometer: ours beside the paper", "", *_paper_comparison(summary),
              "## Where ours differ, and why", "", *_differences(summary), "",
              "## All nRMSE", ""]
    lines += _model_table(summary, summary["nrmse"], models,
                          "Against each task's own reference (CEINMS-style on the dynamometer, De "
                          "Groote on walking and running); the other reference appears as a row")
    for reference, table in summary["nrmse_by_reference"].items():
        lines += _model_table(summary, table, [m for m in models if m != reference],
                              f"Against the {reference} reference on every task")
    lines += ["## Divergence", ""]
    div = summary["divergence"]
    if div:
        lines += ["Runs whose tendon force stopped being finite (or exceeded 1000 x the reference "
                  "peak); their nRMSE is reported as diverged, with the nRMSE of the part before:",
                  "", "| model | task | muscle | diverged at [s] | finite share | nRMSE before |",
                  "|---|---|---|---|---|---|"]
        for model, tasks in div.items():
            for task, muscles in tasks.items():
                for muscle, d in muscles.items():
                    before = d.get("nrmse_finite_part")
                    lines.append(f"| {model} | {task} | {muscle} | {d['diverged_at_s']:.2f} | "
                                 f"{d['finite_fraction']:.2f} | "
                                 f"{'–' if before is None else f'{before:.3f}'} |")
        lines.append("")
    else:
        lines += ["No run diverged.", ""]
    if summary.get("failures"):
        lines += ["Runs that raised instead of returning a force:", ""]
        lines += [f"- {k}: {v}" for k, v in summary["failures"].items()] + [""]
    lines += ["## Regression: how it generalises", "", *_generalisation(summary)]
    check = summary.get("opensim_degroote_check")
    lines += ["## De Groote reference against OpenSim 4.6", ""]
    if check and "error" not in check:
        lines += [f"OpenSim `DeGrooteFregly2016Muscle` (explicit tendon, fibre damping 0) on the same "
                  f"MTU length and activation ({check['task']}, {check['muscle']}, "
                  f"{check['window_s']:.0f} s): nRMSE {check['nrmse_matched_settings']:.2e} with "
                  f"matched settings ({check['matched_settings']}), "
                  f"{check['nrmse_study_settings']:.4f} with the study's "
                  f"({check['study_settings']}).", ""]
    elif check:
        lines += [f"Not available: {check['error']}", ""]
    else:
        lines += ["Not run (no gait task).", ""]
    integ = summary.get("integration_check")
    if integ:
        changes = ", ".join(f"{k} {v:.1e}" for k, v in integ["max_change_at_double_substeps"].items())
        lines += ["## Numerical check", "",
                  f"Doubling the RK4 substeps on {integ['task']} {integ['muscle']} changes the "
                  f"force by at most (x reference peak): {changes}.", ""]
    if summary.get("figures"):
        lines += ["## Figures", ""] + [f"- [{f}]({f})" for f in summary["figures"]] + [""]
    path.write_text("\n".join(lines))
    return path
