"""Excitation patterns and first-order activation dynamics (De Groote 2016 / OpenSim form)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from fmu_src.checks import bounded, check_fields


@dataclass(frozen=True)
class ActivationParameters:
    """Activation dynamics constants.

    Attributes:
        activation_time_constant: tau_a [s] (De Groote/OpenSim 0.015).
        deactivation_time_constant: tau_d [s] (De Groote/OpenSim 0.060).
        smoothing: b of the tanh switch between activation and deactivation [1]. 0.1 is De
            Groote's and OpenSim 4.6's default (``activation_dynamics_smoothing``); it blends the
            two time constants. It is the value the project's hopping calibration used
            (unassisted steady peak 1885 N, ``docs/background.md`` section 1); larger
            values (OpenSim suggests > 0.1) switch more sharply.
    """

    activation_time_constant: float = bounded(0.015, low=0.0, high=1.0, unit="s")
    deactivation_time_constant: float = bounded(0.060, low=0.0, high=1.0, unit="s")
    smoothing: float = bounded(0.1, low=0.0, high=math.inf, high_inclusive=False)

    def __post_init__(self) -> None:
        check_fields(self)


def activation_derivative(excitation, activation, params: ActivationParameters = ActivationParameters()):
    """da/dt [1/s] of De Groote 2016 eq. 1-2: smooth switch between tau_a and tau_d."""
    f = 0.5 * ca.tanh(params.smoothing * (excitation - activation))
    z = 0.5 + 1.5 * activation
    rate = ((f + 0.5) / (params.activation_time_constant * z)
            + (0.5 - f) * z / params.deactivation_time_constant)
    return rate * (excitation - activation)


@dataclass(frozen=True)
class PulseTrain:
    """Periodic square excitation: ``amplitude`` for ``duty_cycle`` of each period, else 0.

    Attributes:
        frequency: pulses per second [Hz].
        duty_cycle: fraction of the period that the pulse is on, in (0, 1) [1].
        amplitude: excitation while on, in [0, 1] [1].
        onset: time of the first pulse [s]; 0.05 s leaves the first 50 ms at zero activation, as
            in the paper's Fig. 7.
    """

    # refusals name the plant FMU's parameters
    frequency: float = bounded(2.5, low=0.0, high=20.0, unit="Hz", name="hop_frequency")
    duty_cycle: float = bounded(0.10, low=0.0, high=1.0, high_inclusive=False)
    amplitude: float = bounded(1.0, low=0.0, high=1.0, low_inclusive=True,
                               name="excitation_amplitude")
    onset: float = bounded(0.05, low=0.0, high=3600.0, unit="s", low_inclusive=True,
                           name="excitation_onset")

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def period(self) -> float:
        """Pulse period [s]."""
        return 1.0 / self.frequency

    def __call__(self, time: float) -> float:
        """Excitation at ``time`` [s]; the pulse covers [start, start + duty * period)."""
        if time < self.onset:
            return 0.0
        phase = math.fmod(time - self.onset, self.period)
        # snap phases a hair below a period boundary to it, so that k * period is always "on"
        if self.period - phase < 1e-12:
            phase = 0.0
        return self.amplitude if phase < self.duty_cycle * self.period - 1e-12 else 0.0

    def switch_times(self, duration: float) -> list[float]:
        """Times in (0, duration) at which the excitation jumps (for piecewise integration)."""
        times = []
        k = 0
        while True:
            start = self.onset + k * self.period
            if start >= duration:
                break
            for t in (start, start + self.duty_cycle * self.period):
                if 0.0 < t < duration:
                    times.append(t)
            k += 1
        return times
