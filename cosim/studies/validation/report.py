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


def _floats(tree: dict, model: str) -> dict[tuple[str, str], float | None]:
    return {(t, m): v for t, row in tree.get(model, {}).items() for m, v in row.items()}


def _differences(summary: dict) -> list[str]:
    """Plain statements, computed from the numbers, of where we differ from the paper and why."""
    ours = summary["nrmse"]
    paper = summary["paper_dynamometer"]
    out = []
    lin_all = _floats(ours, "linearised")
    reg_all = _floats(ours, "regression")
    if "dynamometer" in summary["tasks"]:
        lin = {m: v for (t, m), v in lin_all.items() if t == "dynamometer" and isinstance(v, float)
               and m in PAPER_MUSCLES}
        lower = [m for m, v in lin.items() if v <= paper["linearised"][m]]
        higher = [m for m, v in lin.items() if v > paper["linearised"][m]]
        if lin:
            out.append("- Linearised model, dynamometer: "
                       + (f"at or below the paper's figure for {', '.join(lower)}" if lower else "")
                       + ("; " if lower and higher else "")
                       + (f"above it for {', '.join(higher)}" if higher else "") + ".")
        by_degroote = summary["nrmse_by_reference"].get("degroote", {})
        same_curves = [v for v in by_degroote.get("linearised", {}).get("dynamometer", {}).values()
                       if isinstance(v, float)]
        curves_gap = [v for v in by_degroote.get("ceinms", {}).get("dynamometer", {}).values()
                      if isinstance(v, float)]
        if same_curves and curves_gap:
            out.append(f"- On the dynamometer the linearised model is within {max(same_curves):.3f} "
                       f"(nRMSE) of the exact De Groote model, which has the same curves, while "
                       f"the two references differ by up to {max(curves_gap):.3f}: most of the "
                       "linearised model's error against CEINMS is the difference between the "
                       "CEINMS spline curves and the De Groote curves (fig4_curves.png: the CEINMS "
                       "tendon reaches F0 at about 3.3 % strain, De Groote's at 4.9 %; F-L and F-V "
                       "differ too), not its linearisation. The paper re-fitted its closed-form "
                       "curves to CEINMS (its Fig. 4); ours are the De Groote curves unchanged.")
    wins = [k for k, v in reg_all.items() if isinstance(v, float) and isinstance(lin_all.get(k), float)
            and v < lin_all[k]]
    losses = [k for k, v in reg_all.items() if isinstance(v, float)
              and isinstance(lin_all.get(k), float) and v >= lin_all[k]]
    if wins or losses:
        text = (f"- Regression fitted on a muscle and task, scored on that same pair: better than "
                f"the linearised model in {len(wins)} of {len(wins) + len(losses)} pairs")
        if losses:
            text += ("; not better on " + ", ".join(
                f"{t} {m} ({reg_all[(t, m)]:.3f} vs {lin_all[(t, m)]:.3f})" for t, m in losses)
                + ". There eq. 4, fitted by eq. 5 to the same reference, does not follow it as well "
                "as the linearised model does")
        out.append(text + ".")
        dyn_mg_lg = [m for m in ("MG", "LG") if isinstance(reg_all.get(("dynamometer", m)), float)
                     and isinstance(lin_all.get(("dynamometer", m)), float)
                     and reg_all[("dynamometer", m)] < lin_all[("dynamometer", m)]]
        if dyn_mg_lg:
            out.append(f"- The paper's regression did worse than its linearised model on the "
                       f"dynamometer for MG and LG (0.15, 0.14); ours does better for "
                       f"{', '.join(dyn_mg_lg)}. The paper does not say how its fit was run; ours "
                       "minimises eq. 5 with an exact (algorithmic) Jacobian on the same synthetic "
                       "trajectory it is then scored on, a smooth task that favours a fitted model.")
    full = _floats(ours, "full_range")
    pairs = [k for k, v in full.items() if isinstance(v, float) and isinstance(lin_all.get(k), float)]
    if pairs:
        better = [k for k in pairs if full[k] < lin_all[k]]
        worst = max(pairs, key=lambda k: full[k] - lin_all[k])
        increase = full[worst] - lin_all[worst]
        out.append(f"- Full-range model (the De Groote force-velocity curve instead of its tangent, "
                   f"the same damper): lower nRMSE than the linearised model in {len(better)} of "
                   f"{len(pairs)} pairs; median {statistics.median(full[k] for k in pairs):.3f} "
                   f"against {statistics.median(lin_all[k] for k in pairs):.3f}; "
                   + (f"the largest increase {increase:+.4f} ({worst[0]} {worst[1]})."
                      if increase > 0 else "never higher."))
    und = _floats(ours, "undamped")
    gait = [k for k in und if k[0] != "dynamometer"]
    if gait:
        finite = [k for k in gait if isinstance(und[k], float)]
        if finite:
            better = [k for k in finite if isinstance(lin_all.get(k), float) and und[k] < lin_all[k]]
            at = [d.get("activation_at_divergence") for t, row in
                  summary["divergence"].get("undamped", {}).items() if t != "dynamometer"
                  for d in row.values()]
            at = [a for a in at if isinstance(a, float)]
            where = (f" (activation at the moment of divergence {min(at):.3f}..{max(at):.3f})"
                     if at else "")
            out.append(f"- The undamped baseline diverged in {len(gait) - len(finite)} of "
                       f"{len(gait)} walking/running pairs{where}. Where it stayed finite it "
                       f"was closer to the De Groote reference than the linearised model in "
                       f"{len(better)} of {len(finite)} pairs: its logistic F-V is a fit of "
                       "De Groote's curve, while the linearised model uses the tangent; its "
                       "flaw is the divergence, not its accuracy.")
    out.extend([
        "- The paper's dynamometer recordings [22] are not public, so the activations here are "
        "synthetic (phase-locked bursts plus the near-zero and zero stretches of its Figs. 3 and "
        "7), and the MTU lengths come from the generic gait2392 geometry at a fixed extended knee, "
        "not from the paper's subject, so our numbers cannot reproduce the paper's exactly.",
        "- Walking and running are the CEINMS-RT recordings of one subject at 3.6, 4.5 and 8.1 "
        "km/h, not the paper's speeds (it trained at 0.9 km/h): there is no 0.9 km/h trial, so "
        "every trial is used for training and tested on the others.",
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
    speeds = [t for t in ("walk36", "walk45", "run81") if t in summary["tasks"]]
    speed_rows = []
    for train, tested in gen.items():
        t_task, t_muscle = train.split("/")
        if t_task in speeds and len(speeds) > 1:
            cells = [_cell(_get(tested, t, t_muscle)) if _get(tested, t, t_muscle) != "absent"
                     else "–" for t in speeds]
            lin_cells = [_cell(_get(lin, t, t_muscle)) for t in speeds]
            speed_rows.append(f"| {train} | " + " | ".join(f"{c} (lin. {lc})" for c, lc
                                                         in zip(cells, lin_cells, strict=True))
                              + " |")
    if speed_rows:
        speed_rows = ["Across speeds (same muscle; the linearised model's nRMSE in brackets):", "",
                      "| fitted on | " + " | ".join(speeds) + " |", "|---|" + "---|" * len(speeds),
                      *speed_rows, ""]
    return ["Each regression fit (cost eq. 5 on one task and muscle) tested on every other task "
            "and muscle, against that task's reference:", "", *rows, "",
            f"Over all fits, a regression model used away from what it was fitted on loses to the "
            f"linearised model (which is never fitted) in {total_loses} of {total} cases "
            f"({100 * share:.0f} %).", "", *speed_rows]


def write_report(summary: dict, path: Path) -> Path:
    """Write ``report.md`` from the study's summary."""
    models = ["undamped", "regression", "linearised", "full_range", "ceinms", "degroote"]
    lines = ["# Validation of the closed-form contraction models (paper Section III.A)", "",
             f"Generated by `python -m cosim validate`{' --quick' if summary['settings']['quick'] else ''}"
             f" in {summary.get('runtime_s', math.nan):.0f} s. nRMSE = RMSE / peak reference "
             "tendon force. Muscle parameters: gait2392. Damping: "
             f"{summary['settings']['damping_linearised_and_ceinms']} (linearised, CEINMS), "
             f"{summary['settings']['damping_degroote']} (De Groote).", ""]
    if summary.get("timing_s"):
        lines += ["Wall time by stage [s]: " + ", ".join(
            f"{k.replace('_', ' ')} {v:.1f}" for k, v in summary["timing_s"].items()) + ".", ""]
    lines += ["## Tasks", ""]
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
