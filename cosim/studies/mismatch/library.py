"""Python closed loops of the NMPC configurations, their ablations, the predictive PD and the
oracle on plants that are not their inner model (issue 17's mismatch cases):
``python -m cosim.studies.mismatch.library [--quick] [--out DIR]``.

Every loop is the plant library's hopping leg (:func:`fmu_src.hopping.simulate_rk4`: 1 ms steps
of 10 RK4 sub-steps from the plant's own standing equilibrium, Gauss-Seidel as the master steps
the FMUs), driven by :func:`controller.nmpc.simulate_closed_loop` (the NMPCs and the PD; the
oracle with the plant's state). No FMUs: the FMU study
(``python -m cosim mismatch``) is to reproduce these through the master.

Per case the threshold is ``threshold_fraction`` (0.8) times the plant's own unassisted worst peak
after the first hop (the nominal case keeps the task's 1500 N), the actuator limit 1000 N, and
the NMPC is told the scenario (body weight) but keeps the nominal muscle (its inner model's
constants); the oracle gets the plant itself. Figures per case and controller: worst peak after
hop 1 / threshold, harm (assisted worst peak above the unassisted one), the actuator impulse
(integral of the applied force over the run [N s]) and its ratio to the oracle's, the largest
force, whether the actuator was saturated before the worst peak, solver failures and solve times.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.baselines.oracle import OracleController, OracleSettings
from controller.baselines.predictive_pd import DEFAULT_GAINS, PdSettings, PredictivePdController
from controller.configurations.robust import EstimatingNmpc
from controller.estimation.calibration import CalibrationSettings, StandingCalibration
from controller.estimation.offset import EstimatorSettings, ForceRateOffsetEstimator
from controller.nlp.formulation import FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController, simulate_closed_loop
from cosim.arguments import OneLineParser
from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.contraction import ContractionParameters
from fmu_src.hopping import Trajectory
from fmu_src.leg import HoppingParameters

THRESHOLD_FRACTION = 0.8
ACTUATOR_FORCE_MAX = 1000.0


@dataclass(frozen=True)
class MismatchCase:
    """One plant against the controllers.

    Attributes:
        name: short label.
        plant: the plant's model.
        nmpc_model: the constants the NMPC is told (nominal muscle, the scenario's body weight).
        pulses: the excitation.
        hops: full hop periods after the onset.
        threshold_fraction: threshold / unassisted worst peak after hop 1 (None: ``threshold``).
        threshold: the fixed threshold [N] where ``threshold_fraction`` is None.
    """

    name: str
    plant: HoppingParameters
    nmpc_model: HoppingParameters = field(default_factory=HoppingParameters)
    pulses: PulseTrain = field(default_factory=PulseTrain)
    hops: int = 4
    threshold_fraction: float | None = THRESHOLD_FRACTION
    threshold: float = 1500.0

    @property
    def duration(self) -> float:
        # the onset of hop ``hops``: the end of the run's last hop, whatever the hops' periods
        steps = math.ceil(self.pulses.hop_onset(self.hops) / 1e-3 - 1e-9)
        return steps * 1e-3


#: The :attr:`StudyController.configuration` of the predictive PD (not an NMPC configuration).
PREDICTIVE_PD = "predictive_pd"


@dataclass(frozen=True)
class StudyController:
    """A controller of the study: a named configuration (or an ablation of it), NMPC settings
    with estimation, the predictive PD, or the oracle.

    Attributes:
        name: label (a configuration run unchanged is labelled by its name).
        settings: the NMPC's structural settings (None without ``configuration``: the oracle);
            ``force_rate_offset`` on means offset-free MPC with ``estimator``.
        calibration: the standing calibration of l_Ts
            (:class:`controller.estimation.calibration.StandingCalibration`).
        estimator: the offset estimator's tuning.
        calibration_settings: the calibration's.
        oracle: the oracle's settings (``settings`` None).
        configuration: a named configuration (:data:`controller.configurations.variants.CONFIGURATIONS`:
            "paper", "default", "actuator_aware", "robust") whose structure and run-time values
            are used (``settings`` then only says whether the offset parameter is added: its
            ``force_rate_offset``; for the estimating configuration, "robust", ``settings`` is
            ignored and its estimators are used), or :data:`PREDICTIVE_PD`: the PD of
            :mod:`controller.baselines.predictive_pd` with its default gains.
        changes: for an estimating ``configuration``: changes of its structural settings (an
            ablation, e.g. ``(("positive_work_penalty", False),)``).
        estimators: for an estimating ``configuration``: which of its estimators run
            ("calibration", "offset", "slope").
    """

    name: str
    settings: FormulationSettings | None = None
    calibration: bool = False
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    calibration_settings: CalibrationSettings = field(default_factory=CalibrationSettings)
    oracle: OracleSettings = field(default_factory=OracleSettings)
    configuration: str | None = None
    changes: tuple[tuple[str, Any], ...] = ()
    estimators: tuple[str, ...] = ("calibration", "offset", "slope")


def regression_plant(**changes) -> HoppingParameters:
    """The regression plant with the library's default fit (as the plant FMU fills it in)."""
    from fmu_src.regression import default_regression_coefficients

    coefficients = tuple(float(p) for p in default_regression_coefficients())
    return HoppingParameters(contraction=ContractionParameters(
        regression_coefficients=coefficients), contraction_model="regression", **changes)


def scaled_muscle(params: HoppingParameters, **factors: float) -> HoppingParameters:
    """``params`` with muscle fields multiplied (max_isometric_force=1.2 is +20 %)."""
    changes = {name: getattr(params.muscle, name) * factor for name, factor in factors.items()}
    return replace(params, muscle=params.muscle.with_(**changes))


def vmax_plant(vmax: float) -> HoppingParameters:
    d = HoppingParameters()
    return replace(d, muscle=d.muscle.with_(max_contraction_velocity=vmax))


def case_list(quick: bool = False) -> list[MismatchCase]:
    """Issue 17's mismatch cases (``quick``: a subset)."""
    d = HoppingParameters()
    heavy = HoppingParameters(body_weight=900.0)
    cases = [
        MismatchCase("nominal", d, threshold_fraction=None),
        MismatchCase("ceinms W 900 N", replace(heavy, contraction_model="ceinms"), heavy),
        MismatchCase("degroote", HoppingParameters(contraction_model="degroote")),
        MismatchCase("regression", regression_plant()),
        MismatchCase("l_Ts +10 %", scaled_muscle(d, tendon_slack_length=1.1)),
        MismatchCase("vmax 13/s", vmax_plant(13.0)),
    ]
    if not quick:
        for label, name in (("F0", "max_isometric_force"), ("l_Ts", "tendon_slack_length")):
            for factor in (0.8, 1.2):
                sign = "+" if factor > 1 else "-"
                cases.append(MismatchCase(f"{label} {sign}20 %", scaled_muscle(d, **{name: factor})))
        for vmax in (4.0, 6.0, 8.0, 15.0):
            cases.append(MismatchCase(f"vmax {vmax:g}/s", vmax_plant(vmax)))
        cases += [lag_case(0.01), lag_case(0.02), lag_case(0.03)]
    return cases


def lag_case(time_constant: float) -> MismatchCase:
    """The nominal plant whose actuator lags ``time_constant`` [s] behind the command, the NMPC
    told an ideal actuator (issue 16's unmodelled lag), at the task's 1500 N."""
    d = HoppingParameters()
    plant = replace(d, actuator=ActuatorParameters(time_constant=time_constant))
    return MismatchCase(f"lag {time_constant * 1e3:g} ms unmodelled", plant,
                        threshold_fraction=None)


def controller_catalogue() -> list[StudyController]:
    """Every controller the study knows (``--controllers`` picks by name)."""
    default = FormulationSettings()
    offset = replace(default, force_rate_offset=True)
    full = replace(default, inner_model="full_range")
    catalogue = [
        StudyController("default", default, configuration="default"),
        StudyController("offset", offset),
        StudyController("calibrated", default, calibration=True),
        StudyController("calibrated + offset", offset, calibration=True),
        StudyController("full_range", full),
        StudyController("full_range calibrated", full, calibration=True),
        StudyController("full_range calibrated + offset", replace(full, force_rate_offset=True),
                        calibration=True),
        StudyController("oracle"),
        StudyController("oracle held excitation",
                        oracle=OracleSettings(excitation_preview="held")),
        StudyController("oracle N 15 held", oracle=OracleSettings(horizon_steps=15,
                                                                  excitation_preview="held")),
    ]
    catalogue += [StudyController("paper", default, configuration="paper"),
                  StudyController("actuator_aware", default, configuration="actuator_aware"),
                  StudyController("actuator_aware calibrated + offset", offset, calibration=True,
                                  configuration="actuator_aware")]
    catalogue += [
        StudyController("robust", configuration="robust"),
        StudyController("robust no slope", configuration="robust",
                        estimators=("calibration", "offset")),
        StudyController("robust no penalty", configuration="robust",
                        changes=(("positive_work_penalty", False),)),
        StudyController("robust no estimation", configuration="robust", estimators=()),
        StudyController("predictive_pd", configuration=PREDICTIVE_PD),
    ]
    for n in (30, 60):
        catalogue.append(StudyController(f"default N {n}", replace(default, horizon_steps=n)))
        catalogue.append(StudyController(f"calibrated + offset N {n}",
                                         replace(offset, horizon_steps=n), calibration=True))
    return catalogue


#: The controllers of the main table.
DEFAULT_CONTROLLERS = ("default", "calibrated", "calibrated + offset", "full_range",
                       "full_range calibrated + offset", "calibrated + offset N 30",
                       "actuator_aware", "actuator_aware calibrated + offset", "oracle")


def default_controllers() -> list[StudyController]:
    """The controllers of the main table (:data:`DEFAULT_CONTROLLERS`)."""
    return [c for c in controller_catalogue() if c.name in DEFAULT_CONTROLLERS]


# ------------------------------------------------------------------------------------------------
# Closed loops and their figures
# ------------------------------------------------------------------------------------------------

def unassisted(case: MismatchCase) -> dict[str, Any]:
    """The plant alone: per-hop peaks, the worst after hop 1 and the case's threshold [N]."""
    trajectory = hopping.simulate_rk4(case.plant, case.duration, excitation=case.pulses)
    peaks, _ = figures.hop_peaks(RunRecord.of_trajectory(trajectory))
    worst = float(peaks[1:].max())
    threshold = (case.threshold if case.threshold_fraction is None
                 else case.threshold_fraction * worst)
    return {"hop_peaks_N": peaks.tolist(), "worst_peak_after_first_hop_N": worst,
            "threshold_N": threshold, "initial_tendon_force_N": float(trajectory.tendon_force[0]),
            "max_tendon_force_N": float(trajectory.tendon_force.max())}


def make_controller(case: MismatchCase, spec: StudyController, threshold: float):
    """The controller ``spec`` for the case (an object with the NMPC's ``step`` interface, or
    an :class:`OracleController`)."""
    if spec.settings is None and spec.configuration is None:   # the oracle
        runtime = RuntimeParameters(force_threshold=threshold, actuator_force_max=ACTUATOR_FORCE_MAX,
                                    weight_force=0.0)
        return OracleController(case.plant, runtime, spec.oracle, case.pulses)
    if spec.configuration == PREDICTIVE_PD:   # issue 16's baseline, its default gains
        return PredictivePdController(DEFAULT_GAINS, PdSettings(threshold, ACTUATOR_FORCE_MAX))
    if spec.configuration is not None:
        from controller.configurations import variants

        if spec.configuration in variants.ESTIMATING_CONFIGURATIONS:
            settings = replace(variants.settings_for(spec.configuration, case.nmpc_model),
                               **dict(spec.changes))
            runtime = variants.runtime_for(spec.configuration, case.nmpc_model, threshold,
                                           ACTUATOR_FORCE_MAX, case.pulses.frequency)
            nmpc = NmpcController(settings, runtime, solver="rti", deadline=None)
            wanted = set(spec.estimators)
            return variants.with_estimation(nmpc, "calibration" in wanted, "offset" in wanted,
                                            "slope" in wanted)
        settings = replace(variants.settings_for(spec.configuration, case.nmpc_model),
                           force_rate_offset=spec.settings.force_rate_offset)
        runtime = variants.runtime_for(spec.configuration, case.nmpc_model, threshold,
                                       ACTUATOR_FORCE_MAX, case.pulses.frequency)
        nmpc = NmpcController(settings, runtime, solver="rti", deadline=None)
    else:
        runtime = RuntimeParameters(force_threshold=threshold,
                                    actuator_force_max=ACTUATOR_FORCE_MAX, model=case.nmpc_model)
        nmpc = NmpcController(spec.settings, runtime, solver="rti", deadline=None)
    offset = (ForceRateOffsetEstimator(nmpc, spec.estimator)
              if nmpc.settings.force_rate_offset else None)
    calibration = StandingCalibration(spec.calibration_settings) if spec.calibration else None
    if offset is None and calibration is None:
        return nmpc
    return EstimatingNmpc(nmpc, offset, calibration)


def run(case: MismatchCase, spec: StudyController, reference: dict[str, Any]) -> dict[str, Any]:
    """One closed loop of ``spec`` on ``case``; its figures (JSON-ready)."""
    threshold = reference["threshold_N"]
    controller = make_controller(case, spec, threshold)
    started = time.perf_counter()
    try:
        trajectory = simulate_closed_loop(controller, case.duration, params=case.plant,
                                          excitation=case.pulses,
                                          state_feedback=isinstance(controller, OracleController))
    finally:
        if not isinstance(controller, OracleController):
            controller.close()
    wall = time.perf_counter() - started
    return evaluate(case, trajectory, reference, controller.stats, wall)


def evaluate(case: MismatchCase, trajectory: Trajectory, reference: dict[str, Any], stats,
             wall_time: float) -> dict[str, Any]:
    """The figures of one closed loop (JSON-ready, :func:`cosim.studies.figures.run_figures`):
    impulse and saturation are of the force the actuator applied (after its lag, if any)."""
    threshold = reference["threshold_N"]
    unassisted_worst = reference["worst_peak_after_first_hop_N"]
    f = figures.run_figures(RunRecord.of_trajectory(trajectory, threshold=threshold,
                                                    actuator_force_max=ACTUATOR_FORCE_MAX),
                            unassisted_worst)
    return {
        "hop_peaks_N": [round(p, 2) for p in f.hop_peaks],
        "worst_peak_after_first_hop_N": f.worst_peak,
        "worst_peak_ratio": f.worst_peak_ratio,
        "goal_holds": f.goal_holds,
        "harm": f.harm,
        "harm_margin_N": f.worst_peak - unassisted_worst,
        "impulse_Ns": f.impulse,
        # the studies' per-hop figure: hop 0 starts from standing (and holds the robust NMPC's
        # actuator probe), so the mean is over the later hops
        "impulse_per_hop_Ns": float(np.mean(f.impulse_per_hop)),
        "max_actuator_force_N": f.applied_max,
        "min_actuator_force_N": f.applied_min,
        "saturated_before_worst_peak": f.saturated,
        "failures": int(stats.failures), "fallbacks": int(stats.fallbacks),
        "solve_time_us": stats.solve_time_summary_us(), "wall_time_s": wall_time,
    }


def run_study(cases: list[MismatchCase], controllers: list[StudyController],
              progress=None) -> dict[str, Any]:
    """Every controller on every case; impulse ratios against the oracle where it ran."""
    results = []
    for case in cases:
        reference = unassisted(case)
        entry = {"name": case.name, "plant_model": case.plant.contraction_model,
                 "unassisted": reference, "controllers": {}}
        for spec in controllers:
            figures = run(case, spec, reference)
            entry["controllers"][spec.name] = figures
            if progress:
                progress(case, spec, figures, reference)
        oracle = entry["controllers"].get("oracle")
        if oracle and oracle["impulse_Ns"] > 0.0:
            for figures in entry["controllers"].values():
                figures["impulse_over_oracle"] = figures["impulse_Ns"] / oracle["impulse_Ns"]
        results.append(entry)
    return {"goal_tolerance": GOAL_TOLERANCE, "threshold_fraction": THRESHOLD_FRACTION,
            "actuator_force_max_N": ACTUATOR_FORCE_MAX, "controllers": [c.name for c in controllers],
            "cases": results}


def format_table(report: dict[str, Any]) -> str:
    """Markdown: one row per case, per controller worst peak / threshold, impulse / oracle, harm."""
    names = report["controllers"]
    lines = ["| case | unassisted N | threshold N | " + " | ".join(names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for entry in report["cases"]:
        cells = []
        for name in names:
            r = entry["controllers"][name]
            text = f"{r['worst_peak_ratio']:.3f}"
            if "impulse_over_oracle" in r and name != "oracle":
                text += f" / {r['impulse_over_oracle']:.2f}x"
            elif name == "oracle":
                text += f" / {r['impulse_Ns']:.1f} Ns"
            if r["saturated_before_worst_peak"]:
                text += " sat"
            if r["harm"]:
                text += " **HARM**"
            cells.append(text)
        u = entry["unassisted"]
        lines.append(f"| {entry['name']} | {u['worst_peak_after_first_hop_N']:.0f} "
                     f"| {u['threshold_N']:.0f} | " + " | ".join(cells) + " |")
    lines += ["", "Cells: worst peak after hop 1 / threshold, actuator impulse / the oracle's "
              "(the oracle's own impulse in N s); sat = actuator saturated before the worst peak; "
              "HARM = assisted worst peak above the unassisted one."]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m cosim.studies.mismatch.library",
                            description="The NMPC configurations and baselines on plants that "
                                        "are not their inner model, in Python closed loops (no "
                                        "FMUs); writes "
                                        "DIR/mismatch.json and DIR/mismatch.md.")
    parser.add_argument("--out", type=Path, default=Path("results/mismatch-python"),
                        help="output folder (default results/mismatch-python)")
    parser.add_argument("--quick", action="store_true", help="a subset of the cases")
    parser.add_argument("--cases", nargs="+", metavar="NAME", help="only these cases (names)")
    parser.add_argument("--controllers", nargs="+", metavar="NAME", help="only these controllers")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``python -m cosim.studies.mismatch.library [--quick] [--out DIR] [--cases ...]
    [--controllers ...]``."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    cases = case_list(args.quick)
    controllers = default_controllers()
    for wanted, available, what in ((args.cases, case_list(), "case"),
                                    (args.controllers, controller_catalogue(), "controller")):
        if wanted:
            names = [x.name for x in available]
            unknown = [w for w in wanted if w not in names]
            if unknown:
                print(f"error: {what} {unknown[0]!r} is unknown (allowed: {', '.join(names)})",
                      file=sys.stderr)
                return 2
    if args.cases:
        cases = [c for c in case_list() if c.name in args.cases]
    if args.controllers:
        controllers = [c for c in controller_catalogue() if c.name in args.controllers]
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: cannot create output folder {args.out}: {exc.strerror}", file=sys.stderr)
        return 1

    def progress(case, spec, figures, reference) -> None:
        print(f"{case.name:<16} {spec.name:<26} worst {figures['worst_peak_after_first_hop_N']:7.1f} N"
              f" / threshold {reference['threshold_N']:6.0f} N = {figures['worst_peak_ratio']:.3f}"
              f"  impulse {figures['impulse_Ns']:6.1f} Ns  max {figures['max_actuator_force_N']:5.0f} N"
              f"{'  HARM' if figures['harm'] else ''}  ({figures['wall_time_s']:.0f} s)",
              file=sys.stderr, flush=True)

    report = run_study(cases, controllers, progress)
    (args.out / "mismatch.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    table = format_table(report)
    (args.out / "mismatch.md").write_text(table + "\n", encoding="utf-8")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["DEFAULT_CONTROLLERS", "PREDICTIVE_PD", "MismatchCase", "StudyController", "case_list",
           "controller_catalogue", "default_controllers", "evaluate", "main", "run",
           "run_study", "unassisted"]
