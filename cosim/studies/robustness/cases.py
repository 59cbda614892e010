"""The robustness study's cases: model mismatch, scenario range, sensor and actuator faults,
scaled by a calibration on the default scenario unassisted."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from controller.nlp.formulation import RuntimeParameters
from cosim.studies.figures import RunRecord
from cosim.studies.robustness.faults import SAMPLE_TIME, ActuatorFaults, SensorFaults
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters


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
        """The onset of hop ``hops`` (the end of the last hop of the run), on the 1 ms grid [s]."""
        steps = math.ceil(self.pulses.hop_onset(self.hops) / SAMPLE_TIME - 1e-9)
        return steps * SAMPLE_TIME

    @property
    def actuator_limit(self) -> float:
        """The force the actuator can really apply [N]."""
        limit = self.runtime.actuator_force_max
        if self.actuator.saturation is not None:
            limit = min(limit, self.actuator.saturation)
        return limit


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
    second = hopping.hop_windows(trajectory.excitation)[1]   # the first starts from standing
    start = trajectory.time[second[0]]
    crossing = second[trajectory.tendon_force[second] > threshold]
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


__all__ = ["Calibration", "Case", "calibrate", "channel_ranges", "perturbed", "study_cases"]
