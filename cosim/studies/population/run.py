"""One subject of the population study: the leg alone, then each controller on it, on the one
Python closed loop (:func:`controller.nmpc.simulate_closed_loop`, the plant library's RK4,
Gauss-Seidel at 1 ms), and the figures of each run (:func:`cosim.studies.figures.run_figures`).

The task of a subject (:func:`subject_rows`): the leg unassisted gives the subject's worst peak
after hop 1 and so its threshold (``threshold_fraction`` x that peak, rounded to 0.1 N); then

- **robust**: the controller FMU's default configuration
  (:data:`controller.named_configurations.DEFAULT_CONFIGURATION`) built as the FMU builds it
  (:func:`controller.fmu.configuration.configure` of the FMU's parameter values, the ones a
  study sets marked as set by the host, then :func:`controller.fmu.configuration.
  make_controller` with the FMU's solver options), its solve deadline off;
- **predictive_pd**: the predictive PD with its default gains;
- **yardstick**: the bang-bang rule, the best of its three taus
  (:func:`controller.baselines.bang_bang.best_prediction_time`);
- **oracle** (the first ``oracle`` subjects): the NMPC task solved with the plant's own model,
  state and excitation (no sensor noise: it reads the state). It models an ideal actuator, so
  it is skipped on a subject whose plant has a lag;
- **robust_native** (with ``native_fmu``, when :data:`cosim.studies.cases.native.
  NATIVE_CONFIGURATIONS` names the robust NMPC's configuration): the native controller FMU
  with the robust NMPC's start values in the same loop (:mod:`.native`), compared with the
  robust NMPC's run sample by sample (:func:`cosim.studies.cases.twins.twin_comparison`); a
  subject it refuses at initialisation is a row "not_served" with the FMU's line.

Every controller is told the subject's body weight, its mean hop frequency and the actuator as
configured (ideal, 1000 N), the nominal muscle otherwise. The plant has the subject's muscle,
tendon, body and actuator lag (not told). With sensor noise every controller but the oracle
receives the same noise (:class:`cosim.master.noise.MeasurementNoise`, the subject's seed, the
generator restarted for each run).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from controller.baselines.bang_bang import BangBangSettings, best_prediction_time
from controller.baselines.oracle import OracleController, OracleSettings
from controller.baselines.predictive_pd import DEFAULT_GAINS, PdSettings, PredictivePdController
from controller.fmu.configuration import configure, make_controller
from controller.fmu.parameters import CONTROLLER as CONTROLLER_TABLE
from controller.named_configurations import DEFAULT_CONFIGURATION
from controller.nlp.formulation import RuntimeParameters
from controller.nmpc import StepResult, simulate_closed_loop
from cosim.master import Interrupted, interrupts
from cosim.master.noise import MeasurementNoise, derived_seed
from cosim.studies import figures
from cosim.studies.cases.native import NATIVE_CONFIGURATIONS
from cosim.studies.cases.twins import twin_comparison
from cosim.studies.figures import RunRecord
from cosim.studies.population.native import FmuController, NotServed, start_values
from cosim.studies.population.subjects import Subject
from fmu_src.activation import PulseTrain

SAMPLE_TIME = 1e-3
#: The controllers, side by side (the oracle only on the first subjects).
CONTROLLERS = ("robust", "predictive_pd", "yardstick", "oracle")
#: The robust NMPC's native twin (with ``native_fmu``) and the controller it is the twin of.
NATIVE = "robust_native"
TWIN_OF = "robust"
#: Hop-to-hop variability of ``--hop-variability``: CV of the period and of the amplitude [1].
HOP_PERIOD_VARIABILITY = 0.05
HOP_AMPLITUDE_VARIABILITY = 0.10


@dataclass(frozen=True)
class PopulationOptions:
    """What a population study runs.

    Attributes:
        subjects: how many subjects (>= 1).
        seed: the population's seed (subjects, hops and noise derive from it).
        threshold_fraction: threshold / the subject's unassisted worst peak after hop 1 [1].
        hop_variability: each hop's period and amplitude drawn (CV
            :data:`HOP_PERIOD_VARIABILITY`, :data:`HOP_AMPLITUDE_VARIABILITY`).
        sensor_noise: sigma of the measurement noise as a fraction of each signal's scale [1].
        actuator_lag_max: the subjects' unmodelled lags are drawn from [0, this] [s].
        oracle: the oracle runs on subjects 0 .. oracle - 1.
        hops: pulse periods simulated after the onset.
        actuator_force_max: u_max [N].
        native_fmu: the native controller FMU's path: each subject also runs the robust NMPC's
            native twin ("" : none). It adds rows, it changes none: not in the digest.
    """

    subjects: int = 200
    seed: int = 2026
    threshold_fraction: float = 0.85
    hop_variability: bool = False
    sensor_noise: float = 0.0
    actuator_lag_max: float = 0.0
    oracle: int = 0
    hops: int = 6
    actuator_force_max: float = 1000.0
    native_fmu: str = ""

    def __post_init__(self) -> None:
        if int(self.subjects) != self.subjects or self.subjects < 1:
            raise ValueError(f"subjects = {self.subjects!r} (allowed: a whole number >= 1)")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r} (allowed: a whole number >= 0)")
        if not (math.isfinite(self.threshold_fraction) and 0.0 < self.threshold_fraction <= 2.0):
            raise ValueError(f"threshold_fraction = {self.threshold_fraction!r} (allowed: (0, 2])")
        if not (math.isfinite(self.sensor_noise) and 0.0 <= self.sensor_noise <= 1.0):
            raise ValueError(f"sensor_noise = {self.sensor_noise!r} (allowed: [0, 1])")
        if not (math.isfinite(self.actuator_lag_max) and 0.0 <= self.actuator_lag_max <= 0.2):
            raise ValueError(f"actuator_lag_max = {self.actuator_lag_max!r} s (allowed: [0, 0.2] s)")
        if int(self.oracle) != self.oracle or self.oracle < 0:
            raise ValueError(f"oracle = {self.oracle!r} (allowed: a whole number >= 0)")
        if int(self.hops) != self.hops or not 3 <= self.hops <= 100:
            raise ValueError(f"hops = {self.hops!r} (allowed: a whole number in [3, 100])")

    @property
    def digest(self) -> str:
        """What makes a subject's rows the same in two invocations (not the population's size
        nor the oracle's count: a resumed study may grow them), 12 hex digits."""
        values = {k: v for k, v in asdict(self).items()
                  if k not in ("subjects", "oracle", "native_fmu")}
        return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:12]

    @property
    def native(self) -> bool:
        """The robust NMPC's native twin runs (a native FMU given, and its configuration one
        that gets a twin)."""
        return bool(self.native_fmu) and DEFAULT_CONFIGURATION in NATIVE_CONFIGURATIONS

    @property
    def columns(self) -> tuple[str, ...]:
        """Every controller of the study, in the report's order."""
        return CONTROLLERS + ((NATIVE,) if self.native else ())

    def controllers_of(self, index: int) -> tuple[str, ...]:
        """The controllers subject ``index`` runs."""
        own = CONTROLLERS if index < self.oracle else CONTROLLERS[:-1]
        return own + ((NATIVE,) if self.native else ())


def pulses_of(subject: Subject, options: PopulationOptions) -> PulseTrain:
    """The subject's excitation (its own hop draws with ``hop_variability``)."""
    if not options.hop_variability:
        return subject.pulses()
    seed = derived_seed(options.seed, f"hops of subject {subject.index}")
    return subject.pulses(HOP_PERIOD_VARIABILITY, HOP_AMPLITUDE_VARIABILITY, seed)


def noise_seed(subject: Subject, options: PopulationOptions) -> int:
    """The seed of the subject's measurement noise."""
    return derived_seed(options.seed, f"noise of subject {subject.index}")


def duration_of(pulses: PulseTrain, hops: int) -> float:
    """The onset of hop ``hops`` (from the pulse train: irregular hops too) plus half a mean
    period, on the 1 ms grid [s]: the run records that onset, so it has ``hops`` complete hops."""
    end = pulses.hop_onset(hops) + 0.5 * pulses.period
    return math.ceil(end / SAMPLE_TIME - 1e-9) * SAMPLE_TIME


def robust_controller(subject: Subject, threshold: float, actuator_force_max: float,
                      configuration: str | None = None):
    """The controller FMU's default configuration (or ``configuration``) for ``subject``, built
    as the FMU builds it: its parameter values with the ones a study sets (threshold, limit, the
    told model, the hop frequency, no solve deadline) marked as set by the host."""
    values = {v.name: v.start for v in CONTROLLER_TABLE.parameters()}
    chosen = start_values(subject, threshold, actuator_force_max,
                          configuration or DEFAULT_CONFIGURATION)
    if configuration is None:
        del chosen["configuration"]       # the FMU's own start value
    values.update(chosen)
    configuration = configure(values, chosen=chosen)
    # the FMU's options of its solver (controller.fmu.tendon_force_nmpc)
    options = ({"max_iterations": int(values["sqp_iterations"]), "qp": str(values["qp_solver"])}
               if values["solver"] == "rti" else {})
    return make_controller(configuration, solver=str(values["solver"]), solver_options=options,
                           deadline=None, record_solve_times=False,
                           input_delay_steps=int(values["input_delay_steps"]))


def _record(trajectory, results: Sequence[StepResult], threshold: float,
            actuator_force_max: float, stats: dict[str, int], wall_time: float) -> RunRecord:
    n = trajectory.time.size
    status = np.full(n, -1, dtype=int)
    solve_time = np.zeros(n)
    # the last sample's step is never applied: it has no status (as a master's last row)
    status[:n - 1] = [int(r.status) for r in results[:n - 1]]
    solve_time[:n - 1] = [r.solve_time for r in results[:n - 1]]
    return RunRecord.of_trajectory(trajectory, status=status, solve_time=solve_time, stats=stats,
                                   wall_time=wall_time, threshold=threshold,
                                   actuator_force_max=actuator_force_max)


def closed_loop(controller: Any, subject: Subject, pulses: PulseTrain, duration: float,
                threshold: float, options: PopulationOptions,
                state_feedback: bool = False) -> RunRecord:
    """One closed loop of ``controller`` on the subject's plant (with its noise unless
    ``state_feedback``)."""
    start = time.perf_counter()
    hooks = []
    if options.sensor_noise > 0.0 and not state_feedback:
        hooks.append(MeasurementNoise(options.sensor_noise, noise_seed(subject, options)))
    results: list[StepResult] = []
    trajectory = simulate_closed_loop(controller, duration, subject.plant, pulses, hooks=hooks,
                                      state_feedback=state_feedback, step=SAMPLE_TIME,
                                      step_results=results)
    s = controller.stats
    stats = {"steps": s.steps, "solves": s.solves, "failures": s.failures,
             "invalid_inputs": s.invalid_inputs, "fallbacks": s.fallbacks}
    return _record(trajectory, results, threshold, options.actuator_force_max, stats,
                   time.perf_counter() - start)


def _figures(record: RunRecord) -> tuple[float, float, RunRecord]:
    """(worst peak after hop 1 [N], mean impulse per hop [N s], the record): the yardstick's
    score of a run."""
    return (figures.peak_after_first_hop(record),
            float(np.mean(figures.impulse_per_hop(record))), record)


def run_controller(name: str, subject: Subject, pulses: PulseTrain, duration: float,
                   threshold: float, options: PopulationOptions) -> tuple[RunRecord, dict[str, Any]]:
    """(the record, the controller's own columns) of ``name`` on the subject."""
    limit = options.actuator_force_max
    if name == "robust":
        controller = robust_controller(subject, threshold, limit)
        try:
            return closed_loop(controller, subject, pulses, duration, threshold, options), {}
        finally:
            controller.close()
    if name == "predictive_pd":
        controller = PredictivePdController(DEFAULT_GAINS, PdSettings(threshold, limit))
        return closed_loop(controller, subject, pulses, duration, threshold, options), {}
    if name == "yardstick":
        choice = best_prediction_time(
            lambda c: _figures(closed_loop(c, subject, pulses, duration, threshold, options)),
            BangBangSettings(threshold, limit), model=subject.told_model)
        return choice.result, {"yardstick_tau_s": choice.prediction_time}
    if name == "oracle":
        runtime = RuntimeParameters(force_threshold=threshold, actuator_force_max=limit,
                                    weight_force=0.0)
        oracle = OracleController(subject.plant, runtime, OracleSettings(), pulses)
        return closed_loop(oracle, subject, pulses, duration, threshold, options,
                           state_feedback=True), {}
    if name == NATIVE and options.native_fmu:
        return native_run(subject, pulses, duration, threshold, options), {}
    raise ValueError(f"controller = {name!r} is unknown (allowed: {', '.join(options.columns)})")


def native_run(subject: Subject, pulses: PulseTrain, duration: float, threshold: float,
               options: PopulationOptions, configuration: str = DEFAULT_CONFIGURATION
               ) -> RunRecord:
    """The native controller FMU (``options.native_fmu``) with the start values of the robust
    NMPC in ``configuration`` on the subject (:class:`.native.NotServed` if it refuses them)."""
    values = start_values(subject, threshold, options.actuator_force_max, configuration)
    controller = FmuController(options.native_fmu, values, SAMPLE_TIME)
    try:
        return closed_loop(controller, subject, pulses, duration, threshold, options)
    finally:
        controller.close()


def twin_row(native: RunRecord, twin: RunRecord, unassisted_worst_peak: float) -> dict[str, Any]:
    """The native row's comparison columns (:data:`TWIN_COLUMNS`) against its twin's run."""
    c = twin_comparison(native, twin, unassisted_worst_peak)
    return {"twin_of": TWIN_OF,
            "max_tendon_force_difference_N": c["max_tendon_force_difference_N"],
            "max_command_difference_N": c["max_command_difference_N"],
            "same_verdicts": c["same_verdicts"],
            "twin_held": c["verdicts"]["pythonfmu"]["goal_holds"],
            "twin_harm": c["verdicts"]["pythonfmu"]["harm"]}


def subject_rows(subject: Subject, options: PopulationOptions,
                 controllers: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """The rows of ``subject`` (one per controller of ``controllers``, default every one it
    runs): its values, the threshold, the unassisted and assisted figures. A run that fails is a
    row with ``status`` "failed" and its error (one line); a skipped one "skipped"."""
    controllers = options.controllers_of(subject.index) if controllers is None else controllers
    pulses = pulses_of(subject, options)
    duration = duration_of(pulses, options.hops)
    start = time.perf_counter()
    reference = RunRecord.of_trajectory(simulate_closed_loop(None, duration, subject.plant, pulses))
    unassisted = figures.peak_after_first_hop(reference)
    threshold = round(options.threshold_fraction * unassisted, 1)
    base = {**subject.row(), "population_digest": options.digest,
            "threshold_N": threshold, "unassisted_worst_peak_N": unassisted,
            "unassisted_wall_time_s": time.perf_counter() - start,
            "sensor_noise": options.sensor_noise,
            "noise_seed": noise_seed(subject, options) if options.sensor_noise > 0 else ""}
    rows = []
    records: dict[str, RunRecord] = {}
    for name in controllers:
        interrupts.check()
        row = {**base, "point_id": point_id(options, subject.index, name), "controller": name}
        if name == "oracle" and subject.plant.actuator.has_lag:
            rows.append({**row, "status": "skipped",
                         "error": "the oracle models an ideal actuator; this plant has a lag"})
            continue
        try:
            record, extra = run_controller(name, subject, pulses, duration, threshold, options)
            f = figures.run_figures(record, unassisted)
            if name == NATIVE:
                # its twin's run of this call, or again (a resumed study may have it already)
                twin = records.get(TWIN_OF) or run_controller(
                    TWIN_OF, subject, pulses, duration, threshold, options)[0]
                extra = {**extra, **twin_row(record, twin, unassisted)}
            elif name == TWIN_OF and NATIVE in controllers:
                records[name] = record
        except (KeyboardInterrupt, Interrupted):
            raise
        except NotServed as exc:
            rows.append({**row, "status": "not_served",
                         "error": " ".join(str(exc).split())[:600]})
            continue
        except Exception as exc:  # noqa: BLE001 - a failed run is a row, the study goes on
            rows.append({**row, "status": "failed",
                         "error": " ".join(str(exc).split())[:300] or type(exc).__name__})
            continue
        rows.append({**row, **extra, "status": "ok", "error": "",
                     "worst_peak_N": f.worst_peak, "worst_ratio": f.worst_peak_ratio,
                     "held": f.goal_holds, "harm": f.harm, "saturated": f.saturated,
                     "impulse_per_hop_Ns": float(np.mean(f.impulse_per_hop)),
                     "commanded_max_N": f.commanded_max,
                     "commanded_within_bounds": f.commanded_within_bounds,
                     "fallbacks": record.stats.get("fallbacks", 0),
                     "wall_time_s": record.wall_time})
    return rows


def point_id(options: PopulationOptions, index: int, controller: str) -> str:
    """The row's key in ``subjects.csv``: population, subject, controller."""
    return f"{options.digest}-{index:04d}-{controller}"


#: The columns of ``subjects.csv`` (units in the names; ratios and flags have none).
COLUMNS = ["point_id", "population_digest", "subject", "controller", "status", "error",
           "threshold_N", "unassisted_worst_peak_N", "worst_peak_N", "worst_ratio", "held",
           "harm", "saturated", "impulse_per_hop_Ns", "commanded_max_N",
           "commanded_within_bounds", "fallbacks", "yardstick_tau_s", "body_mass_kg", "height_m",
           "body_weight_N", "max_isometric_force_N", "optimal_fiber_length_m",
           "tendon_slack_length_m", "pennation_angle_rad", "tendon_strain_at_F0",
           "tendon_stiffness_N_per_mm", "fiber_type", "max_contraction_velocity_lopt_per_s",
           "hop_frequency_Hz", "excitation_amplitude", "actuator_lag_s", "sensor_noise",
           "noise_seed", "wall_time_s", "unassisted_wall_time_s"]
#: The columns a study with the native twin adds (its row's comparison with the twin's run).
TWIN_COLUMNS = ["twin_of", "max_tendon_force_difference_N", "max_command_difference_N",
                "same_verdicts", "twin_held", "twin_harm"]


__all__ = ["COLUMNS", "CONTROLLERS", "HOP_AMPLITUDE_VARIABILITY", "HOP_PERIOD_VARIABILITY", "NATIVE",
           "TWIN_COLUMNS", "TWIN_OF", "PopulationOptions", "closed_loop", "duration_of",
           "native_run", "noise_seed", "point_id", "pulses_of", "robust_controller",
           "run_controller", "subject_rows", "twin_row"]
