"""Controllers side by side: case definitions, a Python closed loop and the per-case figures.

The cases span excitation amplitude x hop frequency x actuator lag x transport delay, with the
actuator known to the controller or not (:func:`comparison_grid`); the controllers are the NMPC
configurations of :mod:`controller.configurations.variants` and the predictive PD
(:data:`CONTROLLERS`). A case runs the plant library (the plant FMU's RK4, with the actuator's
delay and lag in the plant) on the one Python closed loop,
:func:`controller.nmpc.simulate_closed_loop`, Gauss-Seidel at 1 ms with the controller
(:func:`run_case`); :func:`evaluate` turns any sampled run (this loop's or an FMU run's columns)
into the figures: worst per-hop peak after the first hop and its ratio to the threshold, time
over the threshold, harm (assisted worst peak above the unassisted one), actuator peak, impulse
and work per hop, saturation before the worst peak, solve times.

An FMU-level study uses the same :class:`ComparisonCase` objects (:meth:`ComparisonCase.
plant_parameters`, :func:`controller_parameters` give the FMU start values) and the same
:func:`evaluate` on its result columns.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

import numpy as np

from controller.baselines.predictive_pd import DEFAULT_GAINS, PdSettings, PredictivePdController
from controller.configurations.variants import CONFIGURATIONS, make_nmpc
from controller.nmpc import ControllerStats, StepResult, simulate_closed_loop
from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.checks import require_in_range
from fmu_src.leg import HoppingParameters

#: Controller names: the NMPC configurations by their names
#: (:data:`controller.configurations.variants.CONFIGURATIONS`: the paper's NMPC with activation
#: held, the default NMPC, the actuator-aware NMPC, the robust NMPC with its estimators,
#: :data:`controller.configurations.variants.DEFAULT_CONFIGURATION`) and the predictive PD.
CONTROLLERS = ("paper", "default", "actuator_aware", "predictive_pd", "robust")
#: Controllers that use what they are told about the actuator (the others model none).
ACTUATOR_AWARE = ("actuator_aware", "robust")
SAMPLE_TIME = 1e-3


class Controller(Protocol):
    """What the closed loop needs of a controller (the NMPC's and the PD's interface)."""

    stats: ControllerStats

    def step(self, measurement: np.ndarray, applied_force: float | None = None) -> StepResult: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ComparisonCase:
    """One scenario of the comparison.

    Attributes:
        excitation_amplitude: pulse amplitude [1].
        hop_frequency: pulses per second [Hz].
        actuator_time_constant: the plant actuator's lag [s].
        actuator_delay: the plant actuator's transport delay [s] (whole samples).
        known: the controller is told the actuator (only the actuator-aware NMPC uses it; told
            nothing, it models an ideal actuator).
        force_sensor: the controller gets the measured applied force.
        force_threshold, actuator_force_max: [N].
        hops: pulse periods simulated after the onset.
        threshold_fraction: if set, the study replaces ``force_threshold`` by this fraction of
            the case's unassisted worst peak after the first hop (:func:`resolve_threshold`):
            the task then means the same at every amplitude and frequency.
    """

    excitation_amplitude: float = 1.0
    hop_frequency: float = 2.5
    actuator_time_constant: float = 0.0
    actuator_delay: float = 0.0
    known: bool = True
    force_sensor: bool = False
    force_threshold: float = 1500.0
    actuator_force_max: float = 1000.0
    hops: int = 5
    threshold_fraction: float | None = None

    def __post_init__(self) -> None:
        if self.threshold_fraction is not None:
            require_in_range("threshold_fraction", self.threshold_fraction, 0.0, 2.0)
        ActuatorParameters(self.actuator_time_constant, self.actuator_delay).delay_steps(SAMPLE_TIME)
        self.pulses  # noqa: B018 - validates amplitude and frequency
        if int(self.hops) != self.hops or not 2 <= self.hops <= 100:
            raise ValueError(f"hops = {self.hops!r} (allowed: integer in [2, 100])")

    @property
    def actuator(self) -> ActuatorParameters:
        return ActuatorParameters(self.actuator_time_constant, self.actuator_delay)

    @property
    def pulses(self) -> PulseTrain:
        return PulseTrain(frequency=self.hop_frequency, amplitude=self.excitation_amplitude)

    @property
    def plant(self) -> HoppingParameters:
        """The plant: the default leg with this case's actuator."""
        return HoppingParameters(actuator=self.actuator)

    def controller_model(self, controller: str) -> HoppingParameters:
        """The inner model ``controller`` is given: the plant's actuator if it is told and uses
        it, else an ideal one."""
        told = self.known and controller in ACTUATOR_AWARE
        return HoppingParameters(actuator=self.actuator if told else ActuatorParameters())

    @property
    def duration(self) -> float:
        """The onset of hop ``hops`` (the end of the last hop of the run), on the 1 ms grid [s]."""
        return math.ceil(self.pulses.hop_onset(self.hops) / SAMPLE_TIME - 1e-9) * SAMPLE_TIME

    @property
    def label(self) -> str:
        act = (f"lag {self.actuator_time_constant * 1e3:g} ms, delay {self.actuator_delay * 1e3:g} ms"
               f", {'known' if self.known else 'unknown'}")
        return (f"amplitude {self.excitation_amplitude:g}, {self.hop_frequency:g} Hz, {act}"
                + (", force sensor" if self.force_sensor else "")
                + (f", threshold {self.force_threshold:.0f} N" if self.threshold_fraction else ""))

    def plant_parameters(self) -> dict[str, float]:
        """The plant FMU's start values of this case (FMU parameter names)."""
        return {"excitation_amplitude": self.excitation_amplitude,
                "hop_frequency": self.hop_frequency,
                "actuator_time_constant": self.actuator_time_constant,
                "actuator_delay": self.actuator_delay}


def resolve_threshold(case: ComparisonCase, unassisted: RunRecord) -> ComparisonCase:
    """``case`` with ``force_threshold`` = ``threshold_fraction`` x its unassisted worst peak
    after the first hop (rounded to 0.1 N); unchanged without a fraction."""
    if case.threshold_fraction is None:
        return case
    worst = figures.peak_after_first_hop(unassisted)
    return replace(case, force_threshold=round(case.threshold_fraction * worst, 1))


def controller_parameters(controller: str, case: ComparisonCase) -> dict[str, Any]:
    """The controller FMU's start values for ``case`` (FMU parameter names): threshold, limit,
    and what the controller is told of the actuator (an NMPC's structure is
    :func:`controller.configurations.variants.settings_for` of its configuration,
    :func:`configuration_of`)."""
    model = case.controller_model(controller)
    values: dict[str, Any] = {"force_threshold": case.force_threshold,
                              "actuator_force_max": case.actuator_force_max}
    if controller != "predictive_pd":
        values.update(actuator_time_constant=model.actuator.time_constant,
                      actuator_delay=model.actuator.delay)
    return values


def configuration_of(controller: str) -> str | None:
    """The configuration of an NMPC controller (:data:`controller.configurations.variants.CONFIGURATIONS`: its
    name), None for the PD."""
    return controller if controller in CONFIGURATIONS else None


def make_controller(controller: str, case: ComparisonCase, deadline: float | None = None) -> Controller:
    """A fresh ``controller`` for ``case`` (NMPC deadline off by default: reproducible)."""
    if controller == "predictive_pd":
        return PredictivePdController(DEFAULT_GAINS, PdSettings(case.force_threshold,
                                                                case.actuator_force_max))
    if controller not in CONFIGURATIONS:
        raise ValueError(f"controller = {controller!r} is unknown (allowed: {', '.join(CONTROLLERS)})")
    return make_nmpc(controller, case.controller_model(controller),
                     case.force_threshold, case.actuator_force_max, case.hop_frequency,
                     deadline=deadline)


def run_case(case: ComparisonCase, controller: Controller | str | None) -> RunRecord:
    """Simulate ``case`` with ``controller`` (an object, a name from :data:`CONTROLLERS` for a
    fresh one, or None: unassisted), Gauss-Seidel at 1 ms as the master steps the FMUs."""
    owned = isinstance(controller, str)
    ctl = make_controller(controller, case) if owned else controller
    start = time.perf_counter()
    try:
        return _loop(case, ctl, start)
    finally:
        if owned:
            ctl.close()


def _loop(case: ComparisonCase, ctl: Controller | None, start: float) -> RunRecord:
    task = {"threshold": case.force_threshold, "actuator_force_max": case.actuator_force_max}
    if ctl is None:
        trajectory = simulate_closed_loop(None, case.duration, case.plant, case.pulses)
        return RunRecord.of_trajectory(trajectory, status=np.full(trajectory.time.size, -1),
                                       solve_time=np.zeros(trajectory.time.size),
                                       wall_time=time.perf_counter() - start, **task)
    results: list[StepResult] = []
    trajectory = simulate_closed_loop(ctl, case.duration, case.plant, case.pulses,
                                      force_sensor=case.force_sensor, step=SAMPLE_TIME,
                                      step_results=results)
    n = trajectory.time.size
    status = np.full(n, -1, dtype=int)
    solve_time = np.zeros(n)
    # the last sample's step is never applied: it has no status (as a master's last row)
    status[:n - 1] = [int(r.status) for r in results[:n - 1]]
    solve_time[:n - 1] = [r.solve_time for r in results[:n - 1]]
    s = ctl.stats
    stats = {"steps": s.steps, "solves": s.solves, "failures": s.failures,
             "deadline_misses": s.deadline_misses, "invalid_inputs": s.invalid_inputs,
             "fallbacks": s.fallbacks}
    return RunRecord.of_trajectory(trajectory, status=status, solve_time=solve_time, stats=stats,
                                   wall_time=time.perf_counter() - start, **task)


def evaluate(case: ComparisonCase, record: RunRecord,
             unassisted: RunRecord | None = None) -> dict[str, Any]:
    """The figures of one run (JSON-ready, :func:`cosim.studies.figures.run_figures`). Hop 0
    starts from standing and is left out of every per-hop figure; impulse and work are of the
    applied force."""
    f = figures.run_figures(replace(record, threshold=case.force_threshold,
                                    actuator_force_max=case.actuator_force_max), unassisted)
    result: dict[str, Any] = {
        **f.entry(record),
        "worst_peak_over_threshold_N": f.worst_peak - case.force_threshold,
    }
    if unassisted is not None:
        result["unassisted_worst_peak_N"] = f.unassisted_worst_peak
        result["harm"] = f.harm
    return result


# -------------------------------------------------------------------------------------------------
# The grid and the study
# -------------------------------------------------------------------------------------------------

AMPLITUDES = (0.5, 0.75, 1.0)
FREQUENCIES = (2.0, 2.5, 3.0)
LAGS = (0.0, 0.010, 0.020, 0.030)
DELAYS = (0.0, 0.003)


def comparison_grid(quick: bool = False, amplitudes: Iterable[float] | None = None,
                    frequencies: Iterable[float] | None = None, lags: Iterable[float] | None = None,
                    delays: Iterable[float] | None = None, hops: int = 5,
                    threshold_fraction: float | None = None) -> list[ComparisonCase]:
    """excitation amplitude x hop frequency x lag x delay x (known, unknown); the ideal actuator
    once (known and unknown are the same). ``quick``: amplitude 0.5 and 1.0, 2 and 3 Hz,
    lag 0 and 20 ms, delay 0 and 3 ms, 4 hops. ``threshold_fraction``: thresholds relative to
    each case's unassisted peak (else the default 1500 N)."""
    if quick:
        amplitudes, frequencies, lags, delays, hops = (0.5, 1.0), (2.0, 3.0), (0.0, 0.020), DELAYS, 4
    cases = []
    for a in amplitudes or AMPLITUDES:
        for f in frequencies or FREQUENCIES:
            for tau in lags or LAGS:
                for d in delays or DELAYS:
                    for known in ((True,) if tau == 0.0 and d == 0.0 else (True, False)):
                        cases.append(ComparisonCase(a, f, tau, d, known, hops=hops,
                                                    threshold_fraction=threshold_fraction))
    return cases


def _shared_key(case: ComparisonCase, controller: str) -> tuple:
    """Runs that must give the same result: a controller that ignores what it is told."""
    told = case.known and controller in ACTUATOR_AWARE
    return (controller, case.excitation_amplitude, case.hop_frequency, case.actuator_time_constant,
            case.actuator_delay, told, case.force_sensor, case.force_threshold,
            case.actuator_force_max, case.hops)


def run_comparison(cases: list[ComparisonCase], controllers: Iterable[str] = CONTROLLERS,
                   progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Every case with every controller (a run a controller cannot tell apart from another,
    known and unknown for a controller that models no actuator, is simulated once) and each
    case unassisted; the JSON-ready results."""
    controllers = list(controllers)
    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"controller = {name!r} is unknown (allowed: {', '.join(CONTROLLERS)})")
    start = time.perf_counter()
    unassisted: dict[tuple, RunRecord] = {}
    done: dict[tuple, dict[str, Any]] = {}
    entries = []
    for case in cases:
        plant_key = (case.excitation_amplitude, case.hop_frequency, case.hops)
        if plant_key not in unassisted:   # the actuator does not matter without commands
            unassisted[plant_key] = run_case(case, None)
        case = resolve_threshold(case, unassisted[plant_key])
        for name in controllers:
            key = _shared_key(case, name)
            if key not in done:
                done[key] = evaluate(case, run_case(case, name), unassisted[plant_key])
            entry = {"controller": name, "case": asdict(case), "label": case.label, **done[key]}
            entries.append(entry)
            if progress:
                progress(entry)
    return {"goal_tolerance": GOAL_TOLERANCE, "controllers": controllers, "results": entries,
            "wall_time_s": time.perf_counter() - start}


def summary_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Per controller: cases, goal held, saturated misses, other misses, harm, worst ratio,
    mean impulse per hop, solve-time medians."""
    rows = []
    for name in result["controllers"]:
        mine = [r for r in result["results"] if r["controller"] == name]
        if not mine:
            continue
        rows.append(figures.controller_summary(name, mine))
    return rows


def format_report(result: dict[str, Any]) -> str:
    """Markdown: the summary per controller, then one row per case and controller."""
    lines = [f"| controller | cases | holds (<= {GOAL_TOLERANCE:g} x threshold) | saturated misses "
             "| other misses "
             "| harm | worst peak / threshold | median | impulse per hop N s "
             "| solve median us | solve p99 (worst case) us |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary_rows(result):
        lines.append(f"| {r['controller']} | {r['cases']} | {r['holds']} | {r['saturated']} "
                     f"| {r['missed']} | {r['harm']} | {r['worst_ratio']:.3f} "
                     f"| {r['median_ratio']:.3f} | {r['impulse_per_hop_Ns']:.1f} "
                     f"| {r['solve_median_us']:.0f} | {r['solve_p99_us']:.0f} |")
    lines += ["", "| case | controller | worst peak N | / threshold | unassisted N | harm "
                  "| time over s | applied max N | impulse/hop N s | W+/hop J | W-/hop J | verdict |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["results"]:
        lines.append(f"| {r['label']} | {r['controller']} | {r['worst_peak_N']:.1f} "
                     f"| {r['worst_peak_ratio']:.3f} | {r.get('unassisted_worst_peak_N', math.nan):.0f} "
                     f"| {'HARM' if r.get('harm') else 'no'} | {r['time_over_threshold_s']:.3f} "
                     f"| {r['applied_force_max_N']:.0f} | {r['impulse_per_hop_Ns']:.1f} "
                     f"| {r['positive_work_per_hop_J']:.2f} | {r['negative_work_per_hop_J']:.2f} "
                     f"| {r['verdict']} |")
    return "\n".join(lines) + "\n"


__all__ = ["ACTUATOR_AWARE", "AMPLITUDES", "CONTROLLERS", "DELAYS", "FREQUENCIES", "GOAL_TOLERANCE",
           "LAGS", "ComparisonCase", "Controller", "comparison_grid",
           "controller_parameters", "evaluate", "format_report", "make_controller",
           "configuration_of", "resolve_threshold",
           "run_case", "run_comparison", "summary_rows"]
