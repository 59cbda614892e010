"""The validation study: every contraction model against both reference models on every task.

Models (:mod:`fmu_src.contraction`): ``undamped`` (the explicit baseline of [16]), ``regression``
(eq. 4, p1..p8 fitted per muscle and task with cost eq. 5 by :mod:`fmu_src.regression`, then
tested on every other muscle and task), ``linearised`` (linearised force-velocity with a
parallel damper, no per-muscle fitting) and ``full_range`` (the damped De Groote equilibrium in
closed form, :mod:`fmu_src.full_range`: the full force-velocity curve, the same damper).
References (:mod:`fmu_src.reference`): ``ceinms`` (CEINMS-style damped equilibrium, spline
curves; the paper's reference on the dynamometer) and
``degroote`` (De Groote 2016 implicit; the paper's reference for walking and running). Every run
is :func:`fmu_src.prescribed.simulate_prescribed` on the task's L_MT(t) and a(t).

nRMSE = RMSE / peak reference tendon force. A model whose force leaves the finite range is a
result: its divergence time and the nRMSE over the finite part are recorded, its full nRMSE is
infinite (``null`` in the JSON, which has no infinity) and every report labels it.
"""

from __future__ import annotations

import csv
import json
import math
import time as wallclock
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cosim.master import Interrupted, interrupts
from cosim.studies.validation import tasks as task_module
from cosim.studies.validation.errors import ValidationInputError
from cosim.studies.validation.metrics import Comparison, compare
from cosim.studies.validation.tasks import Task
from fmu_src import prescribed, regression
from fmu_src.contraction import ContractionParameters
from fmu_src.muscles import GAIT2392, MuscleParameters

MODELS = ("undamped", "regression", "linearised", "full_range")
REFERENCES = ("ceinms", "degroote")
#: RK4 substeps per 10 ms sample. De Groote's damping 0.01 makes its tendon-fibre time constant
#: about 0.15 ms at zero activation, so it needs 16 (RK4 is unstable at 4); the others (damping
#: 0.1 or the closed forms) are converged at 4. The study re-checks this at twice the substeps.
SUBSTEPS = {"ceinms": 4, "degroote": 16, "undamped": 4, "regression": 4, "linearised": 4,
            "full_range": 4}
#: State of each run: De Groote in its own tendon-force form; the others in the fibre-length form,
#: the form in which :mod:`fmu_src.regression` fits eq. 4.
FORMS = {"ceinms": "fiber", "degroote": "force", "undamped": "fiber", "regression": "fiber",
         "linearised": "fiber", "full_range": "fiber"}
#: Residual evaluations of each regression fit (the fit's Jacobian is exact, from CasADi AD).
REGRESSION_EVALUATIONS = 100
#: The paper's dynamometer nRMSE (Section III.A), SOL / TA / MG / LG.
PAPER_DYNAMOMETER = {"linearised": {"SOL": 0.086, "TA": 0.07, "MG": 0.07, "LG": 0.09},
                     "regression": {"SOL": 0.081, "TA": 0.06, "MG": 0.15, "LG": 0.14}}
#: The issue's bound for the linearised model on walking and running.
GAIT_BOUND = 0.10


@dataclass
class PairResult:
    """One task and muscle: its inputs, every model's tendon force [N], and what failed.

    Attributes:
        task, muscle: names.
        time [s], mtu_length [m], activation [1], excitation [1]: the inputs.
        forces: model or reference name -> tendon force [N] at ``time`` (NaN where it diverged).
        failures: model name -> error message, for runs that raised instead of returning.
        fit: the regression fit on this pair (against the task's primary reference).
        runtime: model name -> wall time of its run [s].
    """

    task: str
    muscle: str
    time: np.ndarray
    mtu_length: np.ndarray
    activation: np.ndarray
    excitation: np.ndarray
    forces: dict[str, np.ndarray] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)
    fit: regression.RegressionFit | None = None
    runtime: dict[str, float] = field(default_factory=dict)


def muscle_parameters(name: str) -> MuscleParameters:
    """The study's muscle: gait2392, the model whose geometry gives the MTU lengths."""
    return GAIT2392[name]


def simulate(model: str, muscle: MuscleParameters, time: np.ndarray, mtu_length: np.ndarray,
             activation: np.ndarray, params: ContractionParameters,
             substeps: int | None = None) -> tuple[np.ndarray, str | None]:
    """Tendon force [N] of one model (NaN where it diverged) and an error message if the run
    raised (then the force is all NaN): a failing model is a result, not a crash."""
    try:
        result = prescribed.simulate_prescribed(
            model, muscle, time, mtu_length, activation, params, form=FORMS[model],
            substeps=substeps or SUBSTEPS[model])
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        return np.full(time.shape, np.nan), f"{type(exc).__name__}: {exc}"
    return np.asarray(result.tendon_force, dtype=float), None


def _run_pair(task: Task, muscle: str, params: ContractionParameters) -> PairResult:
    m = task.muscles[muscle]
    pair = PairResult(task.name, muscle, task.time, m.mtu_length, m.activation, m.excitation)
    for model in (*REFERENCES, "undamped", "linearised", "full_range"):
        started = wallclock.perf_counter()
        force, error = simulate(model, muscle_parameters(muscle), task.time, m.mtu_length,
                                m.activation, params)
        pair.runtime[model] = wallclock.perf_counter() - started
        pair.forces[model] = force
        if error:
            pair.failures[model] = error
    return pair


def _fit_regression(pair: PairResult, reference_name: str, params: ContractionParameters) -> None:
    """Eq. 5 fit on the pair against its primary reference; fills ``fit`` and the force."""
    reference_force = pair.forces[reference_name]
    started = wallclock.perf_counter()
    if not np.all(np.isfinite(reference_force)):
        pair.failures["regression"] = f"reference {reference_name} is not finite: nothing to fit"
        pair.forces["regression"] = np.full(pair.time.shape, np.nan)
        return
    task = regression.Task(pair.task, muscle_parameters(pair.muscle), pair.time, pair.mtu_length,
                           pair.activation)
    # the fit's velocity-level start simulates its reference with 4 RK4 substeps; De Groote
    # (damping 0.01) is unstable at that step near zero activation, the CEINMS model (0.1) is not,
    # so the start always comes from the CEINMS velocities; the cost (eq. 5) uses the real reference
    try:
        pair.fit = regression.fit_regression_coefficients(
            task, reference_force, params, reference_model="ceinms",
            max_evaluations=REGRESSION_EVALUATIONS)
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        pair.failures["regression"] = f"fit failed: {type(exc).__name__}: {exc}"
        pair.forces["regression"] = np.full(pair.time.shape, np.nan)
        return
    fitted = replace(params, regression_coefficients=pair.fit.coefficients)
    force, error = simulate("regression", muscle_parameters(pair.muscle), pair.time,
                            pair.mtu_length, pair.activation, fitted)
    pair.forces["regression"] = force
    pair.runtime["regression_fit"] = wallclock.perf_counter() - started
    if error:
        pair.failures["regression"] = error


def _integration_check(pair: PairResult, params: ContractionParameters) -> dict[str, float]:
    """Largest change of each model's force [N / reference peak] when the substeps double."""
    peak = float(np.max(np.abs(pair.forces["ceinms"]))) or 1.0
    changes = {}
    for model in (*REFERENCES, "linearised", "full_range"):
        finer, error = simulate(model, muscle_parameters(pair.muscle), pair.time, pair.mtu_length,
                                pair.activation, params, substeps=2 * SUBSTEPS[model])
        if error is None:
            changes[model] = float(np.max(np.abs(finer - pair.forces[model])) / peak)
    return changes


def _stage_timer():
    """A callable returning the seconds since its previous call (or its creation)."""
    last = [wallclock.perf_counter()]

    def lap() -> float:
        now = wallclock.perf_counter()
        elapsed, last[0] = now - last[0], now
        return elapsed

    return lap


def _nested(values: dict[tuple[str, str, str], float | None]) -> dict:
    out: dict = {}
    for (a, b, c), v in values.items():
        out.setdefault(a, {}).setdefault(b, {})[c] = v
    return out


def _per_pair(pairs: Sequence[PairResult], value) -> dict[str, dict]:
    """task -> muscle -> value(pair), for the pairs that have a regression fit."""
    out: dict[str, dict] = {}
    for p in pairs:
        if p.fit is not None:
            out.setdefault(p.task, {})[p.muscle] = value(p)
    return out


def _json_number(value: float) -> float | None:
    """JSON has no NaN or infinity: those become null (the divergence entries say why)."""
    return None if value is None or not math.isfinite(value) else float(f"{value:.6g}")


def _comparisons(pairs: Sequence[PairResult]) -> dict[str, dict[tuple[str, str, str], Comparison]]:
    """reference -> (model, task, muscle) -> Comparison, for every model and the other reference."""
    out: dict[str, dict[tuple[str, str, str], Comparison]] = {r: {} for r in REFERENCES}
    for pair in pairs:
        for reference_name in REFERENCES:
            ref = pair.forces[reference_name]
            if not np.all(np.isfinite(ref)):
                continue
            for model, force in pair.forces.items():
                if model != reference_name:
                    out[reference_name][(model, pair.task, pair.muscle)] = compare(pair.time,
                                                                                   force, ref)
    return out


def _generalisation(pairs: Sequence[PairResult], primary: dict[str, str],
                    params: ContractionParameters) -> dict[str, dict[str, dict[str, float | None]]]:
    """Each fitted coefficient set on every other task and muscle: "TRAIN_TASK/MUSCLE" -> task ->
    muscle -> nRMSE against that task's primary reference (None: diverged)."""
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for train in pairs:
        interrupts.check()
        if train.fit is None:
            continue
        fitted = replace(params, regression_coefficients=train.fit.coefficients)
        row: dict[str, dict[str, float | None]] = {}
        for test in pairs:
            if test is train:
                force = test.forces["regression"]
            else:
                force, _ = simulate("regression", muscle_parameters(test.muscle), test.time,
                                    test.mtu_length, test.activation, fitted)
            ref = test.forces[primary[test.task]]
            value = compare(test.time, force, ref).nrmse if np.all(np.isfinite(ref)) else math.nan
            row.setdefault(test.task, {})[test.muscle] = _json_number(value)
        out[f"{train.task}/{train.muscle}"] = row
    return out


def _write_csv(pair: PairResult, directory: Path) -> Path:
    path = directory / f"{pair.task}_{pair.muscle}.csv"
    names = [n for n in (*REFERENCES, *MODELS) if n in pair.forces]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time_s", "mtu_length_m", "activation", "excitation",
                         *(f"tendon_force_{n}_N" for n in names)])
        for k in range(pair.time.size):
            writer.writerow([f"{pair.time[k]:.4f}", f"{pair.mtu_length[k]:.7f}",
                             f"{pair.activation[k]:.6f}", f"{pair.excitation[k]:.6f}",
                             *(f"{pair.forces[n][k]:.4f}" for n in names)])
    return path


def _opensim_check(tasks: Sequence[Task], params: ContractionParameters) -> dict | None:
    """OpenSim 4.6 DeGrooteFregly2016Muscle against our De Groote reference on the first gait task
    (its first 3 s), for the muscle whose activation stays highest (OpenSim's explicit mode divides
    by the activation)."""
    from cosim.studies.validation.mtu_geometry import OpenSimError
    from cosim.studies.validation.opensim_check import check_against_opensim

    gait = [t for t in tasks if t.kind != "dynamometer"]
    if not gait:
        return None
    task = gait[0]
    muscle = max(task.muscles, key=lambda m: float(task.muscles[m].activation.min()))
    keep = task.time <= min(3.0, task.time[-1])
    m = task.muscles[muscle]
    try:
        check = check_against_opensim(muscle_parameters(muscle), task.time[keep],
                                      m.mtu_length[keep], m.activation[keep], params)
    except OpenSimError as exc:
        return {"task": task.name, "muscle": muscle, "error": str(exc)}
    return {"task": task.name, "muscle": muscle, "window_s": float(task.time[keep][-1]),
            "nrmse_matched_settings": _json_number(check.nrmse_matched),
            "nrmse_study_settings": _json_number(check.nrmse_study),
            "matched_settings": "fibre damping 1e-6, tendon softplus sharpness 2000",
            "study_settings": f"fibre damping {params.degroote_damping}, tendon softplus "
                              f"sharpness {params.tendon_sharpness}"}


def run_validation(data_dir: str | Path, out_dir: str | Path, tasks: Sequence[str] | None = None,
                   muscles: Sequence[str] | None = None, quick: bool = False,
                   params: ContractionParameters | None = None, figures: bool = True,
                   opensim: bool = True) -> dict:
    """See :func:`_run_validation`; a Ctrl-C raises :class:`Interrupted` (exit 130) naming the
    task/muscle pairs whose time series are on disk (each CSV is written when its pair is done;
    validation.json and report.md at the end)."""
    done: list[PairResult] = []
    try:
        return _run_validation(data_dir, out_dir, tasks, muscles, quick, params, figures,
                               opensim, done)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted after {len(done)} task/muscle pair"
                          f"{'s' if len(done) != 1 else ''}; their time series are in "
                          f"{Path(out_dir) / 'csv'} (validation.json and report.md are written "
                          "at the end)") from None


def _run_validation(data_dir: str | Path, out_dir: str | Path, tasks: Sequence[str] | None,
                    muscles: Sequence[str] | None, quick: bool,
                    params: ContractionParameters | None, figures: bool, opensim: bool,
                    done: list[PairResult]) -> dict:
    """Run the study and write ``out_dir``/validation.json, csv/TASK_MUSCLE.csv, figures/*.png
    and report.md; returns the JSON content.

    Args:
        done: the finished task/muscle pairs are appended here as they finish.
        data_dir: the CEINMS-RT LowerLimbModel data set (gait2392.osim, walk36/, ...).
        out_dir: output directory (created).
        tasks: task names (default all: dynamometer, walk36, walk45, run81).
        muscles: short muscle names (default SOL, TA, MG, LG).
        quick: 5 s dynamometer and 3 s gait windows.
        params: contraction constants shared by every model (default ContractionParameters()).
        figures: write the PNG figures.
        opensim: run the OpenSim De Groote cross-check.
    """
    started = wallclock.perf_counter()
    params = params or ContractionParameters()
    muscles = tuple(muscles) if muscles else task_module.STUDY_MUSCLES
    built = task_module.build_tasks(data_dir, tasks, muscles, quick)
    out = Path(out_dir)
    try:
        (out / "csv").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValidationInputError(f"cannot create output directory {out}: {exc}") from None

    primary = {t.name: t.reference for t in built}
    timing = {"tasks_and_geometry": wallclock.perf_counter() - started}
    pairs = done
    for task in built:
        for muscle in muscles:
            pair = _run_pair(task, muscle, params)
            _fit_regression(pair, task.reference, params)
            with interrupts.deferred():      # at once and whole: an interrupted study keeps it
                _write_csv(pair, out / "csv")
                pairs.append(pair)
            interrupts.check()                 # a Ctrl-C that CasADi's wrappers swallowed

    by_reference = _comparisons(pairs)
    stage = _stage_timer()
    nrmse: dict[tuple[str, str, str], float | None] = {}
    finite: dict[tuple[str, str, str], float | None] = {}
    divergence: dict[tuple[str, str, str], dict] = {}
    for pair in pairs:
        table = by_reference[primary[pair.task]]
        for model in (*MODELS, *(r for r in REFERENCES if r != primary[pair.task])):
            c = table.get((model, pair.task, pair.muscle))
            if c is None:
                continue
            nrmse[(model, pair.task, pair.muscle)] = _json_number(c.nrmse)
            finite[(model, pair.task, pair.muscle)] = _json_number(c.nrmse_finite)
            if c.diverged:
                divergence[(model, pair.task, pair.muscle)] = {
                    "diverged_at_s": c.diverged_at, "finite_fraction": round(c.finite_fraction, 4),
                    "activation_at_divergence": round(float(np.interp(c.diverged_at, pair.time,
                                                                      pair.activation)), 5),
                    "nrmse_finite_part": _json_number(c.nrmse_finite),
                    **({"error": pair.failures[model]} if model in pair.failures else {})}

    summary: dict = {
        "nrmse": _nested(nrmse),
        "reference_per_task": primary,
        "nrmse_finite_part": _nested(finite),
        "divergence": _nested(divergence),
        "nrmse_by_reference": {
            r: _nested({k: _json_number(c.nrmse) for k, c in table.items()})
            for r, table in by_reference.items()},
        "regression": {
            "coefficients": _per_pair(pairs, lambda p: list(p.fit.coefficients)),
            "fit_nrmse": _per_pair(pairs, lambda p: _json_number(p.fit.nrmse)),
            "start_nrmse": _per_pair(pairs, lambda p: _json_number(p.fit.start_nrmse)),
            "fit_message": _per_pair(pairs, lambda p: p.fit.message),
            "generalisation": _generalisation(pairs, primary, params),
        },
        "failures": {f"{p.task}/{p.muscle}/{m}": msg for p in pairs for m, msg in p.failures.items()},
        "paper_dynamometer": PAPER_DYNAMOMETER,
        "tasks": {t.name: {"description": t.description, "reference": t.reference,
                           "duration_s": t.duration, "samples": int(t.time.size),
                           "stretches_s": t.stretches} for t in built},
        "settings": {"muscle_parameters": "gait2392 (fmu_src.muscles.GAIT2392)",
                     "damping_linearised_and_ceinms": params.damping,
                     "damping_degroote": params.degroote_damping,
                     "force_velocity_slope": params.force_velocity_slope,
                     "tendon_strain_at_one_norm_force": params.tendon_strain_at_one_norm_force,
                     "substeps_per_sample": SUBSTEPS, "state_form": FORMS,
                     "regression_max_evaluations": REGRESSION_EVALUATIONS, "quick": quick},
    }
    timing["reference_runs"] = sum(p.runtime.get(r, 0.0) for p in pairs for r in REFERENCES)
    timing["closed_form_runs"] = sum(p.runtime.get(m, 0.0) for p in pairs
                                     for m in ("undamped", "linearised", "full_range"))
    timing["regression_fits"] = sum(p.runtime.get("regression_fit", 0.0) for p in pairs)
    timing["regression_generalisation"] = stage()
    interrupts.check()
    if pairs:
        summary["integration_check"] = {"task": pairs[0].task, "muscle": pairs[0].muscle,
                                        "max_change_at_double_substeps":
                                            _integration_check(pairs[0], params)}
    timing["integration_check"] = stage()
    interrupts.check()
    if opensim:
        summary["opensim_degroote_check"] = _opensim_check(built, params)
        timing["opensim_check"] = stage()
    interrupts.check()
    if figures:
        from cosim.studies.validation.figures import write_figures

        def on_pair(model: str, pair: PairResult, p: ContractionParameters):
            return simulate(model, muscle_parameters(pair.muscle), pair.time, pair.mtu_length,
                            pair.activation, p)

        written = write_figures(pairs, built, out, summary["nrmse"], params, on_pair)
        summary["figures"] = [str(p.relative_to(out)) for p in written]
        timing["csv_and_figures"] = stage()
    summary["runtime_s"] = round(wallclock.perf_counter() - started, 2)
    summary["timing_s"] = {k: round(v, 2) for k, v in timing.items()}
    from cosim.studies.validation.report import write_report

    (out / "validation.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    write_report(summary, out / "report.md")
    return summary


def format_table(summary: dict) -> str:
    """nRMSE table (model rows, task/muscle columns) as plain text."""
    nrmse = summary["nrmse"]
    columns = [(t, m) for t in summary["tasks"] for m in next(iter(nrmse.values()), {}).get(t, {})]
    lines = ["nRMSE against each task's reference (RMSE / peak reference force; 'div' = diverged)",
             "model        " + " ".join(f"{t[:5]}/{m:<3}" for t, m in columns)]
    for model in (*MODELS, *REFERENCES):
        if model not in nrmse:
            continue
        cells = []
        for t, m in columns:
            if m not in nrmse[model].get(t, {}):
                cells.append(f"{'-':>9}")
                continue
            v = nrmse[model][t][m]
            cells.append(f"{'div':>9}" if v is None else f"{v:9.3f}")
        lines.append(f"{model:<12} " + " ".join(cells))
    return "\n".join(lines)
