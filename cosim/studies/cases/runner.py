"""One case of a controller study, through the FMUs: scenario + controller -> closed loop -> figures.

A :class:`Scenario` is the plant and the task: the plant's library parameters (turned into the
plant FMU's start values by its variable table, ``fmu_src.fmi.parameters.PLANT``), the excitation,
the threshold (fixed, or a fraction of this plant's own unassisted worst peak after hop 1), the
actuator limit, what the controllers are told of the muscle and body (``told_model``: the nominal
muscle, the scenario's body weight) and whether an actuator-aware controller is told the plant's
actuator (``actuator_known``).

A :class:`ControllerSpec` is a controller FMU (a file of the FMU folder) and its fixed parameter
values (``configuration``, ``inner_model``, estimation switches, ...), or the oracle
(:class:`controller.baselines.oracle.OracleController`): a Python-level yardstick with the plant's own
model, run at library level (:func:`controller.nmpc.simulate_closed_loop`, the plant library's
RK4, the same 1 ms Gauss-Seidel loop), never an FMU.

:func:`run_group` runs the plant FMU alone (the unassisted reference, and the threshold when it
is relative), then each controller through our master (:class:`cosim.master.CoSimulation` of
:func:`cosim.master.describe_system`, start values per FMU, nothing copied between them:
``copy_shared=False``, so the plant can differ from the controller's inner model), with a hook that
records what the plant really receives; instances are reused across cases by ``fmi2Reset``
(:class:`Loops`). The NMPC's solve deadline is off (``solve_deadline = 0``): results do not depend on
the machine's load; solve times are reported. :func:`figures` turns a run into the JSON-ready
figures: worst peak after hop 1 and its ratio to the threshold, time over the threshold, harm
(assisted worst peak above the unassisted one), actuator peak, impulse and work per hop,
saturation before the worst peak, solve-time median / p99 / max.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.baselines.oracle import OracleController, OracleSettings
from controller.fmu.parameters import CONTROLLER as CONTROLLER_TABLE
from controller.nlp.formulation import RuntimeParameters
from controller.nmpc import simulate_closed_loop
from cosim.master import (
    CONTROLLER,
    PLANT,
    CoSimulation,
    Interrupted,
    MasterError,
    describe_system,
    interrupts,
)
from cosim.master.noise import MeasurementNoise
from cosim.studies import figures as run_figures
from cosim.studies.cases.twins import twin_comparison
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord
from fmu_src.activation import PulseTrain
from fmu_src.fmi.parameters import MODEL as MODEL_ROWS
from fmu_src.fmi.parameters import PLANT as PLANT_TABLE
from fmu_src.leg import HoppingParameters

SAMPLE_TIME = 1e-3
#: Controller parameters every study sets when the FMU declares them (the others are the
#: controller's own, from :class:`ControllerSpec`).
_ACTUATOR_ROWS = ("actuator_time_constant", "actuator_delay")


@dataclass(frozen=True)
class Scenario:
    """The plant and the task of a case.

    Attributes:
        name: label (unique in a study).
        plant: the plant's parameters (contraction model, muscle, body, actuator).
        pulses: the excitation.
        hops: full pulse periods after the onset.
        threshold: the fixed threshold [N] (when ``threshold_fraction`` is None).
        threshold_fraction: threshold / this plant's unassisted worst peak after hop 1.
        actuator_force_max: the actuator limit [N].
        told_model: what the controllers are told of the muscle and body (None: the nominal
            muscle with the plant's body weight).
        actuator_known: an actuator-aware controller is told the plant's actuator (else an
            ideal one).
        oracle: the oracle runs on this scenario (it is slow on the implicit plants: a study
            may keep it to some).
        sensor_noise: white Gaussian noise on every measurement a controller FMU receives,
            sigma = this fraction x the signal's scale (:class:`cosim.master.noise.
            MeasurementNoise`) [1]; 0: none. The oracle takes the plant's state: no noise.
        noise_seed: the noise's seed: every controller of the case gets the same noise.
        row, column: where the case sits in the heatmaps.
        axes: the grid values of the case (JSON).
    """

    name: str
    plant: HoppingParameters = field(default_factory=HoppingParameters)
    pulses: PulseTrain = field(default_factory=PulseTrain)
    hops: int = 4
    threshold: float = 1500.0
    threshold_fraction: float | None = None
    actuator_force_max: float = 1000.0
    told_model: HoppingParameters | None = None
    actuator_known: bool = True
    oracle: bool = True
    sensor_noise: float = 0.0
    noise_seed: int = 0
    row: str = ""
    column: str = ""
    axes: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if int(self.hops) != self.hops or not 2 <= self.hops <= 100:
            raise ValueError(f"hops = {self.hops!r} (allowed: integer in [2, 100])")
        if self.threshold_fraction is not None and not 0.0 < self.threshold_fraction <= 2.0:
            raise ValueError(f"threshold_fraction = {self.threshold_fraction!r} (allowed: (0, 2])")
        MeasurementNoise(self.sensor_noise, self.noise_seed)    # refuses a bad value by name

    @property
    def duration(self) -> float:
        """The onset of hop ``hops`` (the end of the last hop of the run), on the 1 ms grid [s]."""
        return math.ceil(self.pulses.hop_onset(self.hops) / SAMPLE_TIME - 1e-9) * SAMPLE_TIME

    @property
    def model(self) -> HoppingParameters:
        """What the controllers are told of the muscle and body (no actuator)."""
        if self.told_model is not None:
            return self.told_model
        return HoppingParameters(body_weight=self.plant.body_weight)

    @property
    def actuator_ideal(self) -> bool:
        a = self.plant.actuator
        return a.time_constant == 0.0 and a.delay == 0.0

    def plant_values(self) -> dict[str, Any]:
        """The plant FMU's start values (every row of its table that the library objects hold)."""
        return PLANT_TABLE.values_of(model=self.plant, pulses=self.pulses)


@dataclass(frozen=True)
class ControllerSpec:
    """A controller of a study.

    Attributes:
        name: label (unique in a study).
        fmu: the controller FMU's file name in the FMU folder (None: the oracle, library level).
        parameters: its fixed FMU parameter values (name, value).
        actuator_aware: it is told the plant's actuator when the scenario says it is known.
        nmpc: it is an NMPC FMU (takes the inner model, ``solve_deadline``, ``hop_frequency``).
        oracle: the oracle's settings (``fmu`` None).
        twin_of: the name of the study's controller this one is the native twin of (the same
            values, another FMU: :mod:`cosim.studies.cases.native`); a case its FMU refuses at
            initialisation is "not served", and each case both ran is compared sample by sample.
    """

    name: str
    fmu: str | None
    parameters: tuple[tuple[str, Any], ...] = ()
    actuator_aware: bool = False
    nmpc: bool = True
    oracle: OracleSettings | None = None
    twin_of: str | None = None

    def run_key(self, scenario: Scenario) -> tuple:
        """Runs with equal keys are the same closed loop (e.g. known and unknown actuator for a
        controller that is never told it)."""
        told = self.actuator_aware and scenario.actuator_known
        return (self.name, scenario.plant, scenario.pulses, scenario.hops, scenario.threshold,
                scenario.threshold_fraction, scenario.actuator_force_max, scenario.model, told,
                scenario.sensor_noise, scenario.noise_seed)

    def fmu_values(self, scenario: Scenario, threshold: float,
                   declared: Sequence[str]) -> dict[str, Any]:
        """The controller FMU's start values for ``scenario`` (only the common rows the FMU
        ``declared``; the spec's own values always, so a missing one is an error)."""
        values: dict[str, Any] = {"force_threshold": threshold,
                                  "actuator_force_max": scenario.actuator_force_max}
        if self.nmpc:
            values.update({k: v for k, v in CONTROLLER_TABLE.values_of(model=scenario.model).items()
                           if k in MODEL_ROWS})
            values["solve_deadline"] = 0.0
            values["hop_frequency"] = scenario.pulses.frequency
        actuator = (scenario.plant.actuator if self.actuator_aware and scenario.actuator_known
                    else None)
        values["actuator_time_constant"] = actuator.time_constant if actuator else 0.0
        values["actuator_delay"] = actuator.delay if actuator else 0.0
        values = {k: v for k, v in values.items() if k in declared}
        values.update(dict(self.parameters))
        return values


class InitialisationRefused(MasterError):
    """The controller FMU refused its start values at initialisation (the message ends with the
    line the FMU logged: the variable, its value and the allowed range)."""


class _PlantInput:
    """Master hook: remembers the force command the plant receives at each step (what the
    controller's output became after every hook before it)."""

    def __init__(self, to_plant: Sequence[str], steps: int) -> None:
        self.index = list(to_plant).index("actuator_force")
        self.values = np.zeros(steps + 1)

    def to_plant(self, k: int, _t: float, values) -> None:
        if k < self.values.size:
            self.values[k] = values[self.index]


class Loops:
    """The co-simulations of one process, one per (plant, controller) FMU pair, reused across
    cases by ``fmi2Reset`` (PythonFMU leaks memory on every instantiation)."""

    def __init__(self, fmu_dir: Path) -> None:
        self.fmu_dir = Path(fmu_dir)
        self._loops: dict[str | None, CoSimulation] = {}
        self._declared: dict[str, tuple[str, ...]] = {}

    def declared(self, fmu: str) -> tuple[str, ...]:
        """The parameter names the controller FMU ``fmu`` declares."""
        if fmu not in self._declared:
            system = describe_system(self.fmu_dir / "MtuLegPlant.fmu", self.fmu_dir / fmu,
                                     step=SAMPLE_TIME, copy_shared=False)
            self._declared[fmu] = tuple(system.components[1].names("parameter"))
        return self._declared[fmu]

    def run(self, controller: str | None, plant_values: Mapping[str, Any],
            controller_values: Mapping[str, Any] | None, duration: float,
            noise: tuple[float, int] = (0.0, 0)) -> tuple[dict, _PlantInput | None]:
        """One run of the plant FMU with ``controller`` (None: alone); ``noise``: (fraction,
        seed) of the sensor noise on the controller's inputs."""
        plant = self.fmu_dir / "MtuLegPlant.fmu"
        component_parameters = {PLANT: dict(plant_values)}
        if controller is not None:
            component_parameters[CONTROLLER] = dict(controller_values or {})
        system = describe_system(plant, self.fmu_dir / controller if controller else None,
                                 step=SAMPLE_TIME, copy_shared=False,
                                 component_parameters=component_parameters)
        loop = self._loops.get(controller)
        try:
            try:
                if loop is None:
                    loop = self._loops[controller] = CoSimulation(system)
                else:
                    loop.reset(system)
            except Interrupted:
                raise
            except MasterError as exc:
                # the controller's own refusal ("controller.<call> returned fmi2Error: <its
                # line>", "controller: setting ..."), not the plant's
                if controller is not None and str(exc).startswith((f"{CONTROLLER}.",
                                                                   f"{CONTROLLER}:")):
                    raise InitialisationRefused(str(exc)) from None
                raise
            hook = (_PlantInput(system.to_plant, int(round(duration / SAMPLE_TIME)))
                    if controller is not None else None)
            hooks = [hook] if hook else []
            if controller is not None and noise[0] > 0.0:
                hooks.insert(0, MeasurementNoise(*noise, names=system.to_controller))
            result = loop.run(duration, hooks=hooks)
        except BaseException:
            self.drop(controller)   # after an FMI error only fmi2FreeInstance is safe
            raise
        return result.columns, hook

    def drop(self, controller: str | None) -> None:
        loop = self._loops.pop(controller, None)
        if loop is not None:
            loop.close()

    def close(self) -> None:
        for name in list(self._loops):
            self.drop(name)


def _record(columns: dict[str, np.ndarray], plant_input: _PlantInput | None,
            wall_time: float, threshold: float = math.nan,
            actuator_force_max: float = math.nan) -> RunRecord:
    t = columns["time"]
    n = t.size
    stepped = np.zeros(n, dtype=bool)
    if plant_input is None:
        commanded = np.zeros(n)
        applied = np.zeros(n)
    else:
        stepped[:-1] = True
        commanded = plant_input.values[:n].copy()
        commanded[-1] = 0.0
        applied = (np.asarray(columns["applied_actuator_force"], float)
                   if "applied_actuator_force" in columns else commanded)
    solve = np.asarray(columns.get("solve_time", np.zeros(n)), float)
    stats = {name: int(columns[name][-1]) for name in ("solver_failures", "deadline_misses",
                                                      "invalid_inputs") if name in columns}
    if "solver_status" in columns:
        stats["fallbacks"] = int(np.count_nonzero(columns["solver_status"][:-1] > 0))
    return RunRecord(t, np.asarray(columns["tendon_force"], float),
                     np.asarray(columns["excitation"], float), commanded, applied,
                     np.asarray(columns["mtu_velocity"], float), threshold, actuator_force_max,
                     stepped=stepped, solve_time=solve, stats=stats, wall_time=wall_time)


def unassisted(scenario: Scenario, loops: Loops) -> RunRecord:
    """The plant FMU alone."""
    start = time.perf_counter()
    columns, _ = loops.run(None, scenario.plant_values(), None, scenario.duration)
    return _record(columns, None, time.perf_counter() - start)


def threshold_of(scenario: Scenario, reference: RunRecord) -> float:
    """The scenario's threshold [N]: fixed, or its fraction of the unassisted worst peak after
    hop 1 (rounded to 0.1 N)."""
    if scenario.threshold_fraction is None:
        return scenario.threshold
    return round(scenario.threshold_fraction * run_figures.peak_after_first_hop(reference), 1)


def controlled(scenario: Scenario, spec: ControllerSpec, threshold: float,
               loops: Loops) -> RunRecord:
    """One closed loop of ``spec`` on ``scenario``: through the FMUs, or the oracle in Python."""
    start = time.perf_counter()
    if spec.fmu is None:
        return _oracle(scenario, spec, threshold, start)
    values = spec.fmu_values(scenario, threshold, loops.declared(spec.fmu))
    columns, hook = loops.run(spec.fmu, scenario.plant_values(), values, scenario.duration,
                              noise=(scenario.sensor_noise, scenario.noise_seed))
    return _record(columns, hook, time.perf_counter() - start, threshold,
                   scenario.actuator_force_max)


def _oracle(scenario: Scenario, spec: ControllerSpec, threshold: float,
            start: float) -> RunRecord:
    if not scenario.actuator_ideal:
        raise ValueError("the oracle models an ideal actuator: it runs only where the plant's is")
    runtime = RuntimeParameters(force_threshold=threshold,
                                actuator_force_max=scenario.actuator_force_max, weight_force=0.0)
    oracle = OracleController(scenario.plant, runtime, spec.oracle or OracleSettings(),
                              scenario.pulses)
    trajectory = simulate_closed_loop(oracle, scenario.duration, scenario.plant, scenario.pulses,
                                      state_feedback=True)
    n = trajectory.time.size
    stepped = np.ones(n, dtype=bool)
    stepped[-1] = False
    commanded = np.asarray(trajectory.actuator_force, float).copy()
    commanded[-1] = 0.0
    s = oracle.stats
    stats = {"solver_failures": int(s.failures), "fallbacks": int(s.fallbacks),
             "idle_steps": int(getattr(oracle, "idle_steps", 0))}
    solve = np.zeros(n)
    times = getattr(s, "solve_times", None)
    if times is not None and len(times):
        solve[:min(len(times), n - 1)] = np.asarray(times, float)[:n - 1]
    return RunRecord(trajectory.time, trajectory.tendon_force, trajectory.excitation, commanded,
                     commanded, trajectory.mtu_velocity, threshold, scenario.actuator_force_max,
                     stepped=stepped, solve_time=solve, stats=stats,
                     wall_time=time.perf_counter() - start)


def figures(scenario: Scenario, threshold: float, record: RunRecord,
            unassisted_worst: float) -> dict[str, Any]:
    """The JSON-ready figures of one run (:func:`cosim.studies.figures.run_figures`). Hop 0
    starts from standing: it is left out of every per-hop figure. Impulse and work are of the
    applied force; harm is the assisted worst peak after hop 1 above the unassisted one."""
    f = run_figures.run_figures(replace(record, threshold=threshold,
                                        actuator_force_max=scenario.actuator_force_max),
                                unassisted_worst)
    return {**f.entry(record),
            "unassisted_worst_peak_N": unassisted_worst,
            "harm": f.harm,
            "harm_margin_N": f.worst_peak - unassisted_worst}


def run_group(scenarios: Sequence[Scenario], controllers: Sequence[ControllerSpec],
              loops: Loops) -> list[dict[str, Any]]:
    """Every controller on each of ``scenarios`` (the same plant, pulses and task, e.g. the
    actuator known and unknown): one JSON-ready entry per scenario. The plant alone runs once;
    a closed loop the controller cannot tell apart from one already run (:meth:`ControllerSpec.
    run_key`) is not run again. A controller that cannot run on a scenario (the oracle on a
    lagging actuator) gets ``skipped``; a run that fails gets ``error`` (one line) and the study
    goes on."""
    first = scenarios[0]
    for s in scenarios[1:]:
        if (s.plant, s.pulses, s.hops) != (first.plant, first.pulses, first.hops):
            raise ValueError("run_group: the scenarios of a group share the plant and the pulses")
    reference = unassisted(first, loops)
    peaks, _ = run_figures.hop_peaks(reference)
    done: dict[tuple, dict[str, Any]] = {}
    # the trajectories of the native twins and their PythonFMU controllers, for their comparison
    twinned = {s.twin_of for s in controllers if s.twin_of} | {
        s.name for s in controllers if s.twin_of}
    records: dict[tuple, RunRecord] = {}
    entries = []
    for scenario in scenarios:
        threshold = threshold_of(scenario, reference)
        worst = float(peaks[1:].max())
        entry: dict[str, Any] = {
            "name": scenario.name, "row": scenario.row, "column": scenario.column,
            "axes": dict(scenario.axes), "threshold_N": threshold,
            "sensor_noise": {"fraction": scenario.sensor_noise, "seed": scenario.noise_seed},
            "unassisted": {"hop_peaks_N": [round(float(p), 3) for p in peaks],
                           "worst_peak_N": worst, "worst_peak_ratio": worst / threshold,
                           "initial_tendon_force_N": float(reference.tendon_force[0]),
                           "wall_time_s": reference.wall_time},
            "controllers": {}}
        for spec in controllers:
            key = spec.run_key(scenario)
            if key not in done:
                done[key], record = _run_one(scenario, spec, threshold, worst, loops)
                if record is not None and spec.name in twinned:
                    records[key] = record
            entry["controllers"][spec.name] = dict(done[key])
        twins = _twins(scenario, controllers, entry["controllers"], records, worst)
        if twins:
            entry["native_vs_pythonfmu"] = twins
        oracle = next((entry["controllers"][s.name] for s in controllers
                       if s.fmu is None and "impulse_per_hop_Ns" in entry["controllers"][s.name]),
                      None)
        if oracle and oracle["impulse_per_hop_Ns"] > 0.0:
            for f in entry["controllers"].values():
                if "impulse_per_hop_Ns" in f:
                    f["impulse_over_oracle"] = f["impulse_per_hop_Ns"] / oracle["impulse_per_hop_Ns"]
        entries.append(entry)
    return entries


def _twins(scenario: Scenario, controllers: Sequence[ControllerSpec],
           results: Mapping[str, dict[str, Any]],
           records: Mapping[tuple, RunRecord],
           unassisted_worst: float) -> dict[str, dict[str, Any]]:
    """Native twin name -> its comparison with its PythonFMU controller on ``scenario``
    (:func:`cosim.studies.cases.twins.twin_comparison`), "not_served" with the FMU's line, or
    "not_compared" when one of the two has no run."""
    by_name = {s.name: s for s in controllers}
    result = {}
    for spec in controllers:
        if not spec.twin_of:
            continue
        native, pythonfmu = results[spec.name], results[spec.twin_of]
        twin = {"pythonfmu": spec.twin_of}
        if "not_served" in native:
            twin["not_served"] = native["not_served"]
        elif "worst_peak_ratio" not in native or "worst_peak_ratio" not in pythonfmu:
            failed = spec.name if "worst_peak_ratio" not in native else spec.twin_of
            twin["not_compared"] = f"{failed} has no run on this case"
        else:
            twin.update(twin_comparison(records[spec.run_key(scenario)],
                                        records[by_name[spec.twin_of].run_key(scenario)],
                                        unassisted_worst))
        result[spec.name] = twin
    return result


def _run_one(scenario: Scenario, spec: ControllerSpec, threshold: float, unassisted_worst: float,
             loops: Loops) -> tuple[dict[str, Any], RunRecord | None]:
    """(the JSON-ready entry, the record or None without a run)."""
    interrupts.check()
    if spec.fmu is None and not scenario.actuator_ideal:
        return {"skipped": "the oracle models an ideal actuator"}, None
    if spec.fmu is None and not scenario.oracle:
        return {"skipped": "the study runs the oracle on other scenarios of this plant"}, None
    try:
        record = controlled(scenario, spec, threshold, loops)
    except Interrupted:
        raise
    except InitialisationRefused as exc:
        if not spec.twin_of:
            return {"error": _one_line(exc)}, None
        return {"not_served": _one_line(exc, 600)}, None
    except Exception as exc:  # noqa: BLE001 - a failed run is an entry, not a stop
        return {"error": _one_line(exc)}, None
    return figures(scenario, threshold, record, unassisted_worst), record


def _one_line(exc: BaseException, limit: int = 300) -> str:
    return " ".join(str(exc).split())[:limit] or type(exc).__name__


def with_actuator(params: HoppingParameters, time_constant: float, delay: float) -> HoppingParameters:
    """``params`` with the plant actuator's lag [s] and transport delay [s]."""
    return replace(params, actuator=replace(params.actuator, time_constant=time_constant,
                                            delay=delay))


__all__ = ["GOAL_TOLERANCE", "ControllerSpec", "InitialisationRefused", "Loops", "Scenario",
           "controlled", "figures", "run_group", "threshold_of", "unassisted", "with_actuator"]
