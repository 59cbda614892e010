"""The robustness study's fault layers: measurement delay, stale values, noise and NaN bursts
between the plant outputs and the controller inputs; a saturation and a lag between the
controller output and the plant input. :class:`FaultLayers` puts both on a closed loop as hooks.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.nlp.formulation import MEASUREMENT_NAMES
from cosim.master.noise import MeasurementNoise
from fmu_src.activation import PulseTrain

SAMPLE_TIME = 1e-3


@dataclass(frozen=True)
class SensorFaults:
    """Faults between the plant outputs and the controller inputs.

    Attributes:
        noise_fraction: Gaussian noise sigma on every measured input as a fraction of that
            signal's range (``channel_ranges``) [1]: :class:`cosim.master.noise.MeasurementNoise`
            with these ranges as its scales.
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
        self._noise = MeasurementNoise(faults.noise_fraction, faults.seed,
                                       scales=dict(zip(MEASUREMENT_NAMES, faults.channel_ranges,
                                                       strict=True)))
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
        self._noise.to_controller(round(time / self.step), time, measured)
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


class FaultLayers:
    """The two fault layers of a case as hooks of a closed loop (the master's,
    :meth:`cosim.master.CoSimulation.run`, or the Python loop's,
    :func:`controller.nmpc.simulate_closed_loop`): the measurement channel on the values the
    plant passes to the controller (named ``to_controller``), the actuator on the commanded force
    the controller passes to the plant (named ``to_plant``)."""

    def __init__(self, sensor: SensorFaults, actuator: ActuatorFaults, pulses: PulseTrain,
                 to_controller: Sequence[str] = MEASUREMENT_NAMES,
                 to_plant: Sequence[str] = ("actuator_force",)) -> None:
        self.channel = MeasurementChannel(sensor, pulses)
        self.actuator = Actuator(actuator) if actuator.active else None
        self._order = [list(to_controller).index(n) for n in MEASUREMENT_NAMES]
        self._command = list(to_plant).index("actuator_force")

    def to_controller(self, k: int, _t: float, values) -> None:
        faulty = self.channel(k * SAMPLE_TIME, [values[i] for i in self._order])
        for j, i in enumerate(self._order):
            values[i] = float(faulty[j])

    def to_plant(self, _k: int, _t: float, values) -> None:
        if self.actuator is not None:
            values[self._command] = self.actuator(values[self._command])


__all__ = ["SAMPLE_TIME", "Actuator", "ActuatorFaults", "FaultLayers", "MeasurementChannel",
           "SensorFaults"]
