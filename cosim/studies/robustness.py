"""Robustness study of the tendon-force NMPC: model mismatch, scenario range, sensor and actuator
faults (``python -m cosim robustness [--out DIR] [--quick]``).

Every case is a closed loop of the plant library (:func:`fmu_src.leg.rk4_step_function`, 1 ms
steps of 10 RK4 sub-steps, exactly the plant FMU's integrator) and the NMPC
(:class:`controller.nmpc.NmpcController`, the controller FMU's object), Gauss-Seidel as the
master steps them. Between them sit two fault layers:

- :class:`MeasurementChannel` between the plant outputs and the controller inputs: measurement
  delay, stale (held) measurements, Gaussian noise, NaN bursts;
- :class:`Actuator` between the controller output and the plant input: a saturation below the
  limit the NMPC assumes, and a first-order lag.

The same two layers can sit between the FMUs as master hooks (:class:`FaultLayers` on a
:class:`cosim.master.CoSimulation` with start values per FMU, so that the plant can differ from
the NMPC's inner model); the study cross-checks a few cases through the FMUs.

The NMPC always keeps the linearised inner model with the nominal muscle parameters; the plant
gets the perturbed muscle or another contraction model. In the scenario cases the NMPC is told the
scenario (body weight, threshold): those are settings, not mismatch. The solve-time deadline is
disabled in the study (``deadline=None``, FMU ``solve_deadline = 0``): with it, results depend on
machine load (a late solve applies the previous plan), which would make the study
non-reproducible; solve times are reported instead.

Per case the report gives the peak tendon force of each hop after the first (the first starts
from standing), its excess over the threshold, the actuator range (commanded and applied), and
the controller's failures, invalid inputs and fallbacks. Where the threshold cannot be held
because the actuator is saturated at the worst peak (too weak for the load), the verdict says
so; the actuator force stays within [0, u_max] in every case regardless.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.formulation import MEASUREMENT_NAMES, FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController, StepStatus
from controller.parameters import CONTROLLER as CONTROLLER_TABLE
from cosim.arguments import DefaultsHelpFormatter
from cosim.defaults import CONTROLLER_FMU, FMU_DIR, PLANT_FMU
from cosim.errors import UserError
from cosim.export.pythonfmu import build_all
from cosim.files import output_folder, write_json
from cosim.master import CONTROLLER, PLANT, CoSimulation, Interrupted, describe_system, interrupts
from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.fmi.parameters import PLANT as PLANT_TABLE
from fmu_src.leg import HoppingParameters
from fmu_src.statistics import median_p99_max

SAMPLE_TIME = 1e-3
PLANT_SUBSTEPS = hopping.DEFAULT_SUBSTEPS_PER_MS


# ------------------------------------------------------------------------------------------------
# Fault layers
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SensorFaults:
    """Faults between the plant outputs and the controller inputs.

    Attributes:
        noise_fraction: Gaussian noise sigma on every measured input as a fraction of that
            signal's range (``channel_ranges``) [1].
        channel_ranges: range of each measured input, in :data:`MEASUREMENT_NAMES` order
            (tendon force [N], MTU length [m], MTU velocity [m/s], activation [1], excitation [1]).
        delay_steps: measurement delay in samples (1 ms each) [1].
        hold_duration: length of a stale-measurement window: the controller keeps receiving the
            sample taken at the window start [s].
        nan_duration: length of a NaN burst: every input is NaN [s].
        window_offset: time after each pulse onset at which the hold / NaN window starts [s].
        first_window_hop: index of the first hop with a window (0: the first hop).
        seed: seed of the noise generator (reproducible noise).
    """

    noise_fraction: float = 0.0
    channel_ranges: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0)
    delay_steps: int = 0
    hold_duration: float = 0.0
    nan_duration: float = 0.0
    window_offset: float = 0.0
    first_window_hop: int = 1
    seed: int = 2026

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_fraction) and 0.0 <= self.noise_fraction <= 1.0):
            raise ValueError(f"noise_fraction = {self.noise_fraction!r} (allowed: [0, 1])")
        if len(self.channel_ranges) != len(MEASUREMENT_NAMES):
            raise ValueError(f"channel_ranges needs {len(MEASUREMENT_NAMES)} values")
        if int(self.delay_steps) != self.delay_steps or not 0 <= self.delay_steps <= 1000:
            raise ValueError(f"delay_steps = {self.delay_steps!r} (allowed: integer in [0, 1000])")
        for name in ("hold_duration", "nan_duration", "window_offset"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 10.0):
                raise ValueError(f"{name} = {value!r} s (allowed: [0, 10] s)")

    @property
    def active(self) -> bool:
        return bool(self.noise_fraction or self.delay_steps or self.hold_duration
                    or self.nan_duration)


class MeasurementChannel:
    """The measurement path of one run: call once per sample with the true plant outputs.

    Order: delay, then a stale window (the sample at the window start is repeated), then noise,
    then a NaN burst. Window times are relative to the pulse onsets of ``pulses``.
    """

    def __init__(self, faults: SensorFaults, pulses: PulseTrain, step: float = SAMPLE_TIME) -> None:
        self.faults = faults
        self.pulses = pulses
        self.step = step
        self._history: deque[np.ndarray] = deque(maxlen=faults.delay_steps + 1)
        self._held: np.ndarray | None = None
        self._rng = np.random.default_rng(faults.seed)
        self._sigma = faults.noise_fraction * np.asarray(faults.channel_ranges, dtype=float)
        self.held_samples = 0
        self.nan_samples = 0

    def _in_window(self, time: float, duration: float) -> bool:
        if duration <= 0.0 or time < self.pulses.onset:
            return False
        period = self.pulses.period
        hop = math.floor((time - self.pulses.onset) / period + 1e-9)
        if hop < self.faults.first_window_hop:
            return False
        start = self.pulses.onset + hop * period + self.faults.window_offset
        return start - 1e-9 <= time < start + duration - 1e-9

    def __call__(self, time: float, true_measurement: Sequence[float]) -> np.ndarray:
        sample = np.array(true_measurement, dtype=float)
        self._history.append(sample)
        measured = self._history[0].copy()      # delay_steps samples old once the buffer is full
        if self._in_window(time, self.faults.hold_duration):
            if self._held is None:
                self._held = measured
            measured = self._held.copy()
            self.held_samples += 1
        else:
            self._held = None
        if self.faults.noise_fraction > 0.0:
            measured = measured + self._rng.normal(0.0, 1.0, measured.size) * self._sigma
        if self._in_window(time, self.faults.nan_duration):
            measured[:] = np.nan
            self.nan_samples += 1
        return measured


@dataclass(frozen=True)
class ActuatorFaults:
    """Faults between the controller output and the plant input.

    Attributes:
        saturation: the actuator's real force limit [N] (None: as the NMPC assumes).
        lag_time_constant: first-order lag of the applied force behind the command [s] (0: none),
            discretised exactly for a command held over each sample.
    """

    saturation: float | None = None
    lag_time_constant: float = 0.0

    def __post_init__(self) -> None:
        if self.saturation is not None and not (math.isfinite(self.saturation)
                                                and self.saturation >= 0.0):
            raise ValueError(f"saturation = {self.saturation!r} N (allowed: finite, >= 0)")
        if not (math.isfinite(self.lag_time_constant) and 0.0 <= self.lag_time_constant <= 10.0):
            raise ValueError(f"lag_time_constant = {self.lag_time_constant!r} s (allowed: [0, 10])")

    @property
    def active(self) -> bool:
        return self.saturation is not None or self.lag_time_constant > 0.0


class Actuator:
    """Commanded force -> applied force over the next sample (saturation, then the lag)."""

    def __init__(self, faults: ActuatorFaults, step: float = SAMPLE_TIME) -> None:
        self.faults = faults
        self._alpha = (1.0 - math.exp(-step / faults.lag_time_constant)
                       if faults.lag_time_constant > 0.0 else 1.0)
        self.force = 0.0

    def __call__(self, command: float) -> float:
        limit = self.faults.saturation
        target = min(max(command, 0.0), limit) if limit is not None else command
        self.force += self._alpha * (target - self.force)
        return self.force


# ------------------------------------------------------------------------------------------------
# Cases and closed loops
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Case:
    """One closed-loop experiment.

    Attributes:
        name: short label.
        group: "nominal", "model mismatch", "scenario", "sensor faults" or "actuator faults".
        description: what differs from the default scenario.
        plant: the plant's model (contraction model, muscle, body weight).
        controller_model: the NMPC's inner model (linearised, nominal muscle).
        pulses: the excitation.
        runtime: the NMPC's threshold, actuator limit and weights.
        sensor, actuator: the fault layers.
        hops: full hop periods simulated after the onset.
    """

    name: str
    group: str
    description: str
    plant: HoppingParameters = field(default_factory=HoppingParameters)
    controller_model: HoppingParameters = field(default_factory=HoppingParameters)
    pulses: PulseTrain = field(default_factory=PulseTrain)
    runtime: RuntimeParameters = field(default_factory=RuntimeParameters)
    sensor: SensorFaults = field(default_factory=SensorFaults)
    actuator: ActuatorFaults = field(default_factory=ActuatorFaults)
    hops: int = 5

    @property
    def duration(self) -> float:
        """Onset plus ``hops`` periods, on the 1 ms grid [s]."""
        steps = math.ceil((self.pulses.onset + self.hops * self.pulses.period) / SAMPLE_TIME - 1e-9)
        return steps * SAMPLE_TIME

    @property
    def actuator_limit(self) -> float:
        """The force the actuator can really apply [N]."""
        limit = self.runtime.actuator_force_max
        if self.actuator.saturation is not None:
            limit = min(limit, self.actuator.saturation)
        return limit


def make_controller(case: Case, deadline: float | None = None) -> NmpcController:
    """The NMPC for ``case``: linearised nominal inner model, the case's runtime parameters."""
    runtime = replace(case.runtime, model=case.controller_model)
    return NmpcController(FormulationSettings(), runtime, solver="rti", deadline=deadline)


def run_case(case: Case, deadline: float | None = None) -> RunRecord:
    """Simulate ``case`` in Python (plant library + a fresh NMPC + fault layers), Gauss-Seidel
    at 1 ms, as the master steps the FMUs. ``deadline``: the NMPC's solve budget (None: off)."""
    nmpc = make_controller(case, deadline)
    try:
        return _loop(case, nmpc)
    finally:
        nmpc.close()


def _loop(case: Case, nmpc: NmpcController) -> RunRecord:
    params = case.plant
    step_fn = leg.rk4_step_function(params, SAMPLE_TIME, PLANT_SUBSTEPS)
    outputs_fn = leg.outputs_function(params)
    channel = MeasurementChannel(case.sensor, case.pulses)
    actuator = Actuator(case.actuator)
    n = int(round(case.duration / SAMPLE_TIME))
    x = np.asarray(leg.standing_state(params), dtype=float)
    force = np.empty(n + 1)
    excitation = np.empty(n + 1)
    measured = np.full((n + 1, 5), np.nan)
    commanded = np.zeros(n + 1)
    applied = np.zeros(n + 1)
    status = np.full(n + 1, -1, dtype=int)
    solve_time = np.zeros(n + 1)
    for k in range(n + 1):
        t = k * SAMPLE_TIME
        f_t = float(outputs_fn(x)[0])
        force[k] = f_t
        e = excitation[k] = case.pulses(t)
        if k == n:
            break
        m = channel(t, (f_t, x[1], x[2], x[3], e))
        measured[k] = m
        result = nmpc.step(m)
        commanded[k] = result.actuator_force
        status[k] = int(result.status)
        solve_time[k] = result.solve_time
        applied[k] = actuator(result.actuator_force)
        x = np.asarray(step_fn(x, applied[k], e)).ravel()
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"{case.name}: the plant state became non-finite at "
                                     f"t = {t + SAMPLE_TIME:.3f} s")
    s = nmpc.stats
    stats = {"steps": s.steps, "solves": s.solves, "failures": s.failures,
             "deadline_misses": s.deadline_misses, "invalid_inputs": s.invalid_inputs,
             "fallbacks": s.fallbacks, "held_samples": channel.held_samples,
             "nan_samples": channel.nan_samples}
    # the MTU velocity is not recorded: the study reports no work
    return RunRecord(np.arange(n + 1) * SAMPLE_TIME, force, excitation, commanded, applied,
                     np.full(n + 1, np.nan), case.runtime.force_threshold,
                     case.runtime.actuator_force_max, case.actuator_limit, status=status,
                     solve_time=solve_time, measured=measured, stats=stats)


def unassisted_peaks(case: Case) -> np.ndarray:
    """Per-hop peaks of the case's plant without assistance [N]."""
    trajectory = hopping.simulate_rk4(case.plant, case.duration, step=SAMPLE_TIME,
                                      excitation=case.pulses)
    return figures.hop_peaks(RunRecord.of_trajectory(trajectory))[0]


# ------------------------------------------------------------------------------------------------
# Evaluation
# ------------------------------------------------------------------------------------------------

def evaluate(case: Case, record: RunRecord, unassisted: np.ndarray | None = None) -> dict[str, Any]:
    """The figures of one case (JSON-ready, :func:`cosim.studies.figures.run_figures`; the
    saturation is against the actuator's real limit, :attr:`Case.actuator_limit`)."""
    threshold = case.runtime.force_threshold
    u_max = case.runtime.actuator_force_max
    limit = case.actuator_limit
    reference = (float(unassisted[1:].max()) if unassisted is not None and unassisted.size > 1
                 else None)
    f = figures.run_figures(replace(record, threshold=threshold, actuator_force_max=u_max,
                                    actuator_limit=limit), reference)
    later = np.asarray(f.hop_peaks[1:])
    worst_peak, holds, saturated = f.worst_peak, f.goal_holds, f.saturated
    if holds:
        verdict = "holds"
    elif saturated:
        verdict = (f"cannot hold: the actuator is saturated at {limit:.0f} N before the peak "
                   "(too weak for the load)")
    else:
        verdict = "missed (actuator not saturated)"
    statuses = record.status[record.stepped]
    result = {
        "name": case.name, "group": case.group, "description": case.description,
        "plant_model": case.plant.contraction_model,
        "threshold_N": threshold, "actuator_force_max_N": u_max,
        "actuator_real_limit_N": limit,
        "hop_peaks_N": [round(p, 3) for p in f.hop_peaks],
        "worst_peak_after_first_hop_N": worst_peak,
        "worst_peak_over_threshold_N": worst_peak - threshold,
        "worst_peak_ratio": worst_peak / threshold,
        "hop_peak_spread_N": float(later.max() - later.min()),
        "commanded_force_min_N": f.commanded_min,
        "commanded_force_max_N": f.commanded_max,
        "applied_force_min_N": f.applied_min,
        "applied_force_max_N": f.applied_max,
        "commanded_within_bounds": f.commanded_within_bounds,
        "saturated_at_worst_peak": saturated,
        "goal_holds": holds,
        "verdict": verdict,
        "status_counts": {s.name.lower(): int(np.count_nonzero(statuses == int(s)))
                          for s in StepStatus},
        "controller": record.stats,
        "solve_time_us": median_p99_max(record.solve_time[record.stepped & (record.solve_time > 0)],
                                        1e6),
    }
    if reference is not None:
        result["unassisted_worst_peak_after_first_hop_N"] = reference
        # assistance that raises the peak above the unassisted one is worse than none
        result["worse_than_unassisted"] = f.harm
    return result


# ------------------------------------------------------------------------------------------------
# The case list
# ------------------------------------------------------------------------------------------------

def perturbed(params: HoppingParameters, **factors: float) -> HoppingParameters:
    """``params`` with muscle / contraction fields scaled: max_isometric_force,
    tendon_slack_length, damping (factor 1.1 = +10 %)."""
    muscle_changes = {name: getattr(params.muscle, name) * factor
                      for name, factor in factors.items() if name != "damping"}
    contraction = params.contraction
    if "damping" in factors:
        contraction = replace(contraction, damping=contraction.damping * factors["damping"])
    return replace(params, muscle=params.muscle.with_(**muscle_changes), contraction=contraction)


def channel_ranges(record: RunRecord | hopping.Trajectory) -> tuple[float, ...]:
    """Range (max - min) of each measured signal of a run, in :data:`MEASUREMENT_NAMES` order."""
    if isinstance(record, hopping.Trajectory):
        columns = [record.tendon_force, record.mtu_length, record.mtu_velocity, record.activation,
                   record.excitation]
    else:
        columns = [record.measured[:-1, i] for i in range(5)]
    return tuple(float(np.nanmax(c) - np.nanmin(c)) for c in columns)


@dataclass(frozen=True)
class Calibration:
    """What the fault cases are scaled by, from the default scenario unassisted.

    Attributes:
        ranges: range of each measured input [N, m, m/s, 1, 1].
        window_offset: hold / NaN windows start this long after each pulse onset [s]: 10 ms
            before the unassisted tendon force crosses the threshold (the rise the NMPC acts on).
    """

    ranges: tuple[float, ...]
    window_offset: float


def calibrate(threshold: float = RuntimeParameters().force_threshold) -> Calibration:
    pulses = PulseTrain()
    trajectory = hopping.simulate_rk4(HoppingParameters(), pulses.onset + 3 * pulses.period,
                                      excitation=pulses)
    start = pulses.onset + pulses.period     # the second hop (the first starts from standing)
    inside = (trajectory.time >= start) & (trajectory.time < start + pulses.period)
    crossing = np.flatnonzero(inside & (trajectory.tendon_force > threshold))
    offset = trajectory.time[crossing[0]] - start - 0.010 if crossing.size else 0.03
    return Calibration(channel_ranges(trajectory), round(max(offset, 0.0), 3))


def study_cases(calibration: Calibration, quick: bool = False) -> list[Case]:
    """Every case of the study (``quick``: a subset with fewer hops)."""
    nominal = HoppingParameters()
    hops = 3 if quick else 5
    ranges, offset = calibration.ranges, calibration.window_offset
    cases = [Case("nominal", "nominal", "default scenario, no faults", hops=hops)]
    for model in ("ceinms", "degroote"):
        cases.append(Case(f"plant {model}", "model mismatch",
                          f"plant uses the {model} reference model",
                          plant=replace(nominal, contraction_model=model), hops=hops))
    for name, label in (("max_isometric_force", "F0"), ("tendon_slack_length", "l_Ts"),
                        ("damping", "damping")):
        for factor in ((0.9, 1.1) if not quick or name != "damping" else (1.1,)):
            sign = "+" if factor > 1 else "-"
            cases.append(Case(f"{label} {sign}10 %", "model mismatch",
                              f"plant {label} x {factor:g}, NMPC nominal",
                              plant=perturbed(nominal, **{name: factor}), hops=hops))
    scenario: list[tuple[str, dict]] = [
        ("2.0 Hz", {"frequency": 2.0}), ("3.0 Hz", {"frequency": 3.0}),
        ("duty 5 %", {"duty_cycle": 0.05}), ("duty 20 %", {"duty_cycle": 0.20}),
        ("W 600 N", {"body_weight": 600.0}), ("W 900 N", {"body_weight": 900.0}),
        ("threshold 1200 N", {"force_threshold": 1200.0}),
        ("threshold 1800 N", {"force_threshold": 1800.0}),
    ]
    if not quick:
        scenario.append(("3.0 Hz, 20 %, 900 N, 1200 N", {"frequency": 3.0, "duty_cycle": 0.20,
                                                         "body_weight": 900.0,
                                                         "force_threshold": 1200.0}))
    else:
        scenario = [scenario[i] for i in (1, 3, 5, 6)]
    for label, change in scenario:
        pulses = PulseTrain(frequency=change.get("frequency", 2.5),
                            duty_cycle=change.get("duty_cycle", 0.10))
        weight = change.get("body_weight", nominal.body_weight)
        model = replace(nominal, body_weight=weight)
        runtime = RuntimeParameters(force_threshold=change.get("force_threshold", 1500.0))
        cases.append(Case(label, "scenario", ", ".join(f"{k} {v:g}" for k, v in change.items()),
                          plant=model, controller_model=model, pulses=pulses, runtime=runtime,
                          hops=hops))
    sensor: list[tuple[str, str, SensorFaults]] = [
        ("noise 1 %", "Gaussian noise, sigma 1 % of each input's range",
         SensorFaults(noise_fraction=0.01, channel_ranges=ranges)),
        ("delay 1 ms", "every input 1 sample late", SensorFaults(delay_steps=1)),
        ("delay 2 ms", "every input 2 samples late", SensorFaults(delay_steps=2)),
        ("delay 3 ms", "every input 3 samples late", SensorFaults(delay_steps=3)),
        ("stale 10 ms", f"inputs held for 10 ms from {offset * 1e3:.0f} ms after each pulse "
                        "onset (hops 2..)",
         SensorFaults(hold_duration=0.010, window_offset=offset)),
        ("NaN burst 5 ms", f"every input NaN for 5 ms from {offset * 1e3:.0f} ms after each "
                           "pulse onset (hops 2..)",
         SensorFaults(nan_duration=0.005, window_offset=offset)),
        ("NaN burst 30 ms", f"every input NaN for 30 ms from {offset * 1e3:.0f} ms after each "
                            "pulse onset (hops 2..): longer than the 15 ms plan",
         SensorFaults(nan_duration=0.030, window_offset=offset)),
    ]
    if quick:
        sensor = [sensor[i] for i in (0, 3, 4, 5)]
    for label, text, faults in sensor:
        cases.append(Case(label, "sensor faults", text, sensor=faults, hops=hops))
    actuator = [("saturation 500 N", "actuator limit 500 N, NMPC assumes 1000 N",
                 ActuatorFaults(saturation=500.0)),
                ("saturation 300 N", "actuator limit 300 N, NMPC assumes 1000 N",
                 ActuatorFaults(saturation=300.0)),
                ("lag 5 ms", "first-order actuator lag, tau 5 ms",
                 ActuatorFaults(lag_time_constant=0.005)),
                ("lag 20 ms", "first-order actuator lag, tau 20 ms",
                 ActuatorFaults(lag_time_constant=0.020))]
    if quick:
        actuator = [actuator[i] for i in (1, 3)]
    for label, text, faults in actuator:
        cases.append(Case(label, "actuator faults", text, actuator=faults, hops=hops))
    return cases


# ------------------------------------------------------------------------------------------------
# The FMU path: the same fault layers between the FMUs
# ------------------------------------------------------------------------------------------------

class FaultLayers:
    """The two fault layers of a case as master hooks (:meth:`cosim.master.CoSimulation.run`):
    the measurement channel on the values the plant passes to the controller, the actuator on
    the commanded force the controller passes to the plant."""

    def __init__(self, case: Case, to_controller: Sequence[str], to_plant: Sequence[str]) -> None:
        self.channel = MeasurementChannel(case.sensor, case.pulses)
        self.actuator = Actuator(case.actuator) if case.actuator.active else None
        self._order = [list(to_controller).index(n) for n in MEASUREMENT_NAMES]
        self._command = list(to_plant).index("actuator_force")

    def to_controller(self, k: int, _t: float, values) -> None:
        faulty = self.channel(k * SAMPLE_TIME, [values[i] for i in self._order])
        for j, i in enumerate(self._order):
            values[i] = float(faulty[j])

    def to_plant(self, _k: int, _t: float, values) -> None:
        if self.actuator is not None:
            values[self._command] = self.actuator(values[self._command])


def faulty_cosimulation(case: Case, plant_fmu: Path, controller_fmu: Path,
                        deadline: float = 0.0) -> tuple[CoSimulation, FaultLayers]:
    """A :class:`cosim.master.CoSimulation` of ``case`` through the FMUs and its fault layers.

    Start values are set per FMU (the plant gets the case's plant, the controller its nominal
    inner model), so nothing is copied from plant to controller (``copy_shared=False``).
    ``deadline``: the controller's ``solve_deadline`` (0: none, reproducible).
    """
    plant_values, controller_values = fmu_start_values(case, deadline)
    system = describe_system(plant_fmu, controller_fmu, step=SAMPLE_TIME, copy_shared=False,
                             component_parameters={PLANT: plant_values,
                                                   CONTROLLER: controller_values})
    cosim = CoSimulation(system)
    return cosim, FaultLayers(case, system.to_controller, system.to_plant)


def fmu_start_values(case: Case, deadline: float = 0.0) -> tuple[dict[str, object], dict[str, object]]:
    """(plant start values, controller start values) of ``case``: every parameter that the
    case's library objects hold, by the FMUs' variable tables."""
    plant = PLANT_TABLE.values_of(model=case.plant, pulses=case.pulses)
    # the study's NMPC is the library's default NmpcController: configuration "default" (the
    # FMU's own default, robust, estimates and identifies its actuator)
    controller = {**CONTROLLER_TABLE.values_of(model=case.controller_model, runtime=case.runtime),
                  "solve_deadline": deadline, "configuration": "default"}
    return plant, controller


def run_fmu_case(case: Case, plant_fmu: Path, controller_fmu: Path) -> RunRecord:
    """``case`` through the FMUs and the master (deadline off); the record as :func:`run_case`'s
    (the applied force is the plant's input: the command through the actuator layer)."""
    cosim, faults = faulty_cosimulation(case, plant_fmu, controller_fmu)
    with cosim:
        cols = cosim.run(case.duration, hooks=[faults]).columns
    commanded = cols["actuator_force"].copy()
    commanded[-1] = 0.0
    # the applied force is a deterministic function of the commands: replay the actuator layer
    replay = Actuator(case.actuator)
    applied_trace = [replay(u) for u in commanded[:-1]] + [0.0]
    status = cols["solver_status"].astype(int)
    status[-1] = -1
    measured = np.column_stack([cols[n] for n in MEASUREMENT_NAMES])
    stats = {"steps": len(commanded) - 1,
             "failures": int(cols["solver_failures"][-1]),
             "deadline_misses": int(cols["deadline_misses"][-1]),
             "invalid_inputs": int(cols["invalid_inputs"][-1]),
             "fallbacks": int(np.count_nonzero(status[:-1] > 0))}
    return RunRecord(cols["time"], cols["tendon_force"], cols["excitation"], commanded,
                     np.asarray(applied_trace), cols["mtu_velocity"], case.runtime.force_threshold,
                     case.runtime.actuator_force_max, case.actuator_limit, status=status,
                     solve_time=cols["solve_time"], measured=measured, stats=stats)


# ------------------------------------------------------------------------------------------------
# The study and its report
# ------------------------------------------------------------------------------------------------

def run_study(quick: bool = False, fmu_dir: Path | None = None,
              progress=None) -> dict[str, Any]:
    """Run every case; with ``fmu_dir`` (built FMUs) also cross-check some through the FMUs."""
    calibration = calibrate()
    cases = study_cases(calibration, quick)
    results = []
    start = time.perf_counter()
    interrupted = None
    for case in cases:
        t0 = time.perf_counter()
        try:
            interrupts.check()         # also a Ctrl-C that CasADi's wrappers swallowed
            record = run_case(case)
            entry = evaluate(case, record, unassisted_peaks(case))
        except (KeyboardInterrupt, Interrupted):   # Ctrl-C: the report keeps the cases done
            interrupted = f"interrupted after {len(results)} of {len(cases)} cases"
            break
        entry["wall_time_s"] = time.perf_counter() - t0
        results.append(entry)
        if progress:
            progress(entry)
    report: dict[str, Any] = {
        "goal_tolerance": GOAL_TOLERANCE,
        "quick": quick,
        "deadline": "disabled (reproducible; a late solve would apply the previous plan)",
        "calibration": {"channel_ranges": dict(zip(MEASUREMENT_NAMES, calibration.ranges,
                                                   strict=True)),
                        "window_offset_s": calibration.window_offset},
        "cases": results,
        "wall_time_s": time.perf_counter() - start,
    }
    if interrupted:
        report["interrupted"] = interrupted
    elif fmu_dir is not None:
        try:
            interrupts.check()
            report["fmu_cross_check"] = fmu_cross_check(cases, fmu_dir, quick)
        except (KeyboardInterrupt, Interrupted):
            report["interrupted"] = "interrupted in the cross-check through the FMUs"
    return report


def fmu_cross_check(cases: list[Case], fmu_dir: Path, quick: bool) -> list[dict[str, Any]]:
    """A few cases again through the FMUs and the master: worst peak and max deviation."""
    wanted = ("plant degroote", "noise 1 %") if quick else (
        "nominal", "plant ceinms", "plant degroote", "F0 -10 %", "noise 1 %", "stale 10 ms",
        "NaN burst 5 ms", "saturation 300 N", "lag 20 ms")
    checks = []
    for case in cases:
        if case.name not in wanted:
            continue
        python = run_case(case)
        fmu = run_fmu_case(case, fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU)
        py_peak = figures.peak_after_first_hop(python)
        fmu_peak = figures.peak_after_first_hop(fmu)
        checks.append({"name": case.name, "python_worst_peak_N": float(py_peak),
                       "fmu_worst_peak_N": float(fmu_peak),
                       "max_tendon_force_difference_N": float(
                           np.max(np.abs(python.tendon_force - fmu.tendon_force))),
                       "fmu_commanded_force_range_N": [float(fmu.commanded_force[:-1].min()),
                                                       float(fmu.commanded_force[:-1].max())]})
    return checks


def format_report(report: dict[str, Any]) -> str:
    """The markdown report."""
    lines = ["# Robustness of the tendon-force NMPC", "",
             "Plant: the library's hopping leg (RK4, 10 sub-steps per 1 ms); NMPC: linearised "
             "inner model with nominal muscle parameters, rti back-end, N = 15 x 1 ms; "
             f"solve deadline {report['deadline']}. Peaks are per hop after the first (the first "
             f"starts from standing). Goal: worst peak <= {report['goal_tolerance']:g} x threshold.",
             "",
             "Sensor-fault scale (range of each input in the default scenario, unassisted): "
             + ", ".join(f"{k} {v:.4g}" for k, v in report["calibration"]["channel_ranges"].items())
             + f"; hold / NaN windows start {report['calibration']['window_offset_s'] * 1e3:.0f} ms "
               "after each pulse onset (10 ms before the unassisted force crosses the threshold).",
             "",
             *([f"**Incomplete: {report['interrupted']} (Ctrl-C).**", ""]
               if report.get("interrupted") else []),
             "| group | case | threshold N | unassisted peak N | worst peak N | over threshold N "
             "| ratio | peaks per hop N | command min..max N | applied min..max N | failures "
             "| invalid inputs | fallbacks | goal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["cases"]:
        c = r["controller"]
        lines.append(
            f"| {r['group']} | {r['name']} | {r['threshold_N']:.0f} "
            f"| {r.get('unassisted_worst_peak_after_first_hop_N', math.nan):.0f} "
            f"| {r['worst_peak_after_first_hop_N']:.1f} | {r['worst_peak_over_threshold_N']:+.1f} "
            f"| {r['worst_peak_ratio']:.4f} "
            f"| {' / '.join(f'{p:.0f}' for p in r['hop_peaks_N'][1:])} "
            f"| {r['commanded_force_min_N']:.0f}..{r['commanded_force_max_N']:.0f} "
            f"| {r['applied_force_min_N']:.0f}..{r['applied_force_max_N']:.0f} "
            f"| {c['failures']} | {c['invalid_inputs']} | {c['fallbacks']} | {r['verdict']} |")
    bounds = all(r["commanded_within_bounds"] for r in report["cases"])
    failed = [r for r in report["cases"] if not r["goal_holds"]]
    worse = [r["name"] for r in report["cases"] if r.get("worse_than_unassisted")]
    fallbacks = [f"{r['name']} ({r['controller']['fallbacks']})" for r in report["cases"]
                 if r["controller"]["fallbacks"]]
    lines += ["", "## Findings", "",
              f"- Actuator command finite and within [0, u_max] in every case: "
              f"{'yes' if bounds else 'NO'}.",
              f"- The goal holds in {len(report['cases']) - len(failed)} of "
              f"{len(report['cases'])} cases."]
    for r in failed:
        lines.append(f"- {r['name']}: worst peak {r['worst_peak_after_first_hop_N']:.1f} N "
                     f"({(r['worst_peak_ratio'] - 1) * 100:+.1f} %), {r['verdict']}.")
    lines.append("- Assistance raised the worst peak above the unassisted one in: "
                 + (", ".join(worse) if worse else "no case") + ".")
    lines.append("- Controller fallbacks (previous plan shifted, 0 N once it is used up): "
                 + (", ".join(fallbacks) if fallbacks else "none") + "; solver failures: "
                 + str(sum(r["controller"]["failures"] for r in report["cases"])) + ".")
    lines += ["", "## Cases", ""]
    for r in report["cases"]:
        lines.append(f"- **{r['name']}** ({r['group']}): {r['description']}.")
    checks = report.get("fmu_cross_check")
    if checks:
        lines += ["", "## Cross-check through the FMUs (fmpy master, copy_shared off, faults "
                      "between the FMUs)", "",
                  "| case | Python worst peak N | FMU worst peak N | max abs F_T difference N "
                  "| FMU command range N |", "|---|---|---|---|---|"]
        for c in checks:
            lo, hi = c["fmu_commanded_force_range_N"]
            lines.append(f"| {c['name']} | {c['python_worst_peak_N']:.1f} "
                         f"| {c['fmu_worst_peak_N']:.1f} "
                         f"| {c['max_tendon_force_difference_N']:.3g} | {lo:.0f}..{hi:.0f} |")
    lines += ["", f"Wall time of the Python cases: {report['wall_time_s']:.0f} s.", ""]
    return "\n".join(lines)


def write_report(report: dict[str, Any], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / "robustness.json"
    md_path = out / "robustness.md"
    write_json(json_path, report)
    md_path.write_text(format_report(report), encoding="utf-8")
    return md_path, json_path


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "robustness", formatter_class=DefaultsHelpFormatter,
        help="robustness study: model mismatch, scenario range, sensor and actuator faults",
        description="Robustness study of the NMPC: model mismatch, scenario range, sensor and "
                    "actuator faults; writes DIR/robustness.md and DIR/robustness.json.")
    parser.add_argument("--out", type=Path, default=Path("results/robustness"),
                        help="output folder (default results/robustness)")
    parser.add_argument("--quick", action="store_true", help="a subset of the cases, 3 hops each")
    parser.add_argument("--no-fmu", action="store_true",
                        help="skip the cross-check through the FMUs")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR,
                        help=f"where the project's FMUs are built (default {FMU_DIR})")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    """``python -m cosim robustness [--out DIR] [--quick] [--no-fmu] [--fmu-dir DIR]``."""
    output_folder(args.out)      # before the build and the study
    fmu_dir = None
    if not args.no_fmu:
        try:
            build_all(args.fmu_dir, force=False)
        except Exception as exc:  # noqa: BLE001 - a failed build is one line for the user
            raise UserError(f"building the FMUs in {args.fmu_dir} failed: {exc}") from None
        fmu_dir = args.fmu_dir

    def progress(entry: dict[str, Any]) -> None:
        print(f"{entry['group']:>16} | {entry['name']:<28} worst peak "
              f"{entry['worst_peak_after_first_hop_N']:7.1f} N ({entry['verdict']})",
              file=sys.stderr)

    report = run_study(args.quick, fmu_dir, progress)
    md_path, json_path = write_report(report, args.out)
    if report.get("interrupted"):
        raise Interrupted(f"{report['interrupted']}; the cases done are in {md_path} and "
                          f"{json_path}")
    print(format_report(report))
    print(f"wrote {md_path}, {json_path}")
    return 0


__all__ = ["Actuator", "ActuatorFaults", "Calibration", "Case", "RunRecord",
           "MeasurementChannel", "SensorFaults", "calibrate", "evaluate", "faulty_cosimulation",
           "fmu_start_values", "FaultLayers", "run_case", "run_fmu_case", "run_study", "study_cases",
           "unassisted_peaks", "write_report"]
