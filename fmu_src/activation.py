"""Excitation patterns and first-order activation dynamics (De Groote 2016 / OpenSim form)."""

from __future__ import annotations

import bisect
import functools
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


#: splitmix64's constants (Steele, Lea, Flood 2014, the seeding generator of Java's
#: SplittableRandom and of xoshiro): an increment, then two multiply-xorshift rounds.
_GOLDEN_GAMMA = 0x9E3779B97F4A7C15
_MIX_1 = 0xBF58476D1CE4E5B9
_MIX_2 = 0x94D049BB133111EB
_MASK_64 = (1 << 64) - 1
#: Uniforms summed per normal draw (Irwin-Hall): their sum minus 6 has mean 0 and variance 1.
NORMAL_TERMS = 12
#: Draw streams of a hop: its period and its amplitude.
PERIOD_STREAM, AMPLITUDE_STREAM = 0, 1
#: A hop's period stays within these fractions of the nominal period (the truncation).
PERIOD_FACTOR_MIN, PERIOD_FACTOR_MAX = 0.5, 1.5
#: Times this close below a pulse onset [s] count as the onset (so that sample k of a grid
#: that meets an onset up to rounding is "on").
_SNAP = 1e-12


def splitmix64(key: int) -> int:
    """splitmix64's output for counter ``key`` (integers modulo 2^64: the same bits in C's
    ``uint64_t``)."""
    z = (key + _GOLDEN_GAMMA) & _MASK_64
    z = ((z ^ (z >> 30)) * _MIX_1) & _MASK_64
    z = ((z ^ (z >> 27)) * _MIX_2) & _MASK_64
    return z ^ (z >> 31)


def hop_normal(seed: int, hop: int, stream: int) -> float:
    """The standard normal draw [1] of hop ``hop`` (0 = the first pulse) in ``stream``
    (:data:`PERIOD_STREAM` or :data:`AMPLITUDE_STREAM`) for ``seed``: counter-based, so any hop's
    draw is known without the ones before it.

    Each of :data:`NORMAL_TERMS` uniforms is the top 53 bits of ``splitmix64(seed * 2^32 +
    counter)`` times 2^-53 (exact), counter = (2 hop + stream) 12 + j; their sum minus 6, added
    in that order, is an Irwin-Hall normal: mean 0, variance 1, bounded to [-6, 6]. Only integer
    operations, exact products and sums in a fixed order: every IEEE-754 host (and the native
    plant's C, ``mtu_leg_plant_model.c``) draws the same bits (no log or cos of a libm)."""
    base = (seed << 32) + (2 * hop + stream) * NORMAL_TERMS
    total = 0.0
    for j in range(NORMAL_TERMS):
        total += (splitmix64((base + j) & _MASK_64) >> 11) * 2.0 ** -53
    return total - 6.0


@dataclass(frozen=True)
class PulseTrain:
    """Square excitation pulses, one per hop: pulse i starts at the onset t_i of hop i and is
    ``A_i`` for ``duty_cycle`` of that hop's period ``T_i``, else 0.

    With no variability (the default) every hop is the same: T_i = T = 1 / ``frequency``,
    A_i = ``amplitude``, t_i = ``onset`` + i T (a metronome). With variability each hop draws
    its own (:func:`hop_normal`, standard normals z_i and z'_i of ``seed``):

        T_i = T clip(1 + ``period_variability`` z_i, 0.5, 1.5)
        A_i = clip(``amplitude`` (1 + ``amplitude_variability`` z'_i), 0, 1)
        t_0 = ``onset``,  t_{i+1} = t_i + T_i

    The period is truncated to [0.5, 1.5] T so that a hop stays positive and within a factor
    of 1.5 of the nominal one (this cuts only draws beyond 1 / (2 CV) standard deviations: none
    at a CV of 0.1, which the Irwin-Hall bound of 6 already excludes, 5 % at 0.25); the pulse
    always ends before the next onset (the duty cycle is of the hop's own period). A pulse whose
    amplitude clips to 0 leaves its hop without excitation. :meth:`onsets` lists the t_i.

    Attributes:
        frequency: nominal pulses per second 1 / T [Hz].
        duty_cycle: fraction of each hop's period that its pulse is on, in (0, 1) [1].
        amplitude: nominal excitation while on, in [0, 1] [1].
        onset: time of the first pulse [s]; 0.05 s leaves the first 50 ms at zero activation, as
            in the paper's Fig. 7.
        period_variability: coefficient of variation of each hop's period [1] (0: every period
            T). FMU parameter ``hop_period_variability``.
        amplitude_variability: coefficient of variation of each pulse's amplitude [1] (0: every
            amplitude the nominal one). FMU parameter ``excitation_amplitude_variability``.
        seed: the draws' seed (the same seed gives the same hops in every host and in both plant
            FMUs). FMU parameter ``variability_seed``.
    """

    # refusals name the plant FMU's parameters
    frequency: float = bounded(2.5, low=0.0, high=20.0, unit="Hz", name="hop_frequency")
    duty_cycle: float = bounded(0.10, low=0.0, high=1.0, high_inclusive=False)
    amplitude: float = bounded(1.0, low=0.0, high=1.0, low_inclusive=True,
                               name="excitation_amplitude")
    onset: float = bounded(0.05, low=0.0, high=3600.0, unit="s", low_inclusive=True,
                           name="excitation_onset")
    period_variability: float = bounded(0.0, low=0.0, high=0.5, low_inclusive=True,
                                        name="hop_period_variability")
    amplitude_variability: float = bounded(0.0, low=0.0, high=1.0, low_inclusive=True,
                                           name="excitation_amplitude_variability")
    seed: int = bounded(0, low=0, high=2 ** 31 - 1, low_inclusive=True, integer=True,
                        name="variability_seed")

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def period(self) -> float:
        """Nominal pulse period T [s] (each hop's own: :meth:`hop_period`)."""
        return 1.0 / self.frequency

    @property
    def variable(self) -> bool:
        """True if hops differ (a period or amplitude variability above 0)."""
        return self.period_variability > 0.0 or self.amplitude_variability > 0.0

    def hop_period(self, hop: int) -> float:
        """T_i [s] of hop ``hop`` (0 = the hop of the first pulse)."""
        if self.period_variability == 0.0:
            return self.period
        z = hop_normal(self.seed, hop, PERIOD_STREAM)
        factor = min(max(1.0 + self.period_variability * z, PERIOD_FACTOR_MIN), PERIOD_FACTOR_MAX)
        return self.period * factor

    def hop_amplitude(self, hop: int) -> float:
        """A_i [1] of hop ``hop``'s pulse."""
        if self.amplitude_variability == 0.0:
            return self.amplitude
        z = hop_normal(self.seed, hop, AMPLITUDE_STREAM)
        return min(max(self.amplitude * (1.0 + self.amplitude_variability * z), 0.0), 1.0)

    def hop_onset(self, hop: int) -> float:
        """t_i [s]: the start of hop ``hop``'s pulse (and the end of hop ``hop`` - 1)."""
        if not self.variable:
            return self.onset + hop * self.period
        return _schedule(self).onset(hop)

    def onsets(self, duration: float) -> list[float]:
        """The pulse onsets t_i [s] in [0, ``duration``): the hop starts, in order."""
        times = []
        hop = 0
        while (start := self.hop_onset(hop)) < duration:
            times.append(start)
            hop += 1
        return times

    def hop_at(self, time: float) -> int:
        """Index of the hop under way at ``time`` [s] (-1 before the first onset); a time just
        below an onset by rounding (1e-9 of a period without variability, as the studies' hop
        windows always counted; 1e-12 s with it, as :meth:`__call__`) is in the hop that
        starts there."""
        if time < self.onset:
            return -1
        if not self.variable:
            return math.floor((time - self.onset) / self.period + 1e-9)
        return _schedule(self).hop_at(time)

    def __call__(self, time: float) -> float:
        """Excitation at ``time`` [s]; the pulse covers [t_i, t_i + duty T_i)."""
        if time < self.onset:
            return 0.0
        if not self.variable:
            phase = math.fmod(time - self.onset, self.period)
            # snap phases a hair below a period boundary to it, so that k * period is always "on"
            if self.period - phase < _SNAP:
                phase = 0.0
            return self.amplitude if phase < self.duty_cycle * self.period - _SNAP else 0.0
        schedule = _schedule(self)
        hop = schedule.hop_at(time)
        phase = time - schedule.onset(hop)
        on = phase < self.duty_cycle * self.hop_period(hop) - _SNAP
        return self.hop_amplitude(hop) if on else 0.0

    def switch_times(self, duration: float) -> list[float]:
        """Times in (0, duration) at which the excitation jumps (for piecewise integration)."""
        times = []
        for hop, start in enumerate(self.onsets(duration)):
            for t in (start, start + self.duty_cycle * self.hop_period(hop)):
                if 0.0 < t < duration:
                    times.append(t)
        return times


class _Schedule:
    """The onsets of a variable pulse train, summed once in hop order (t_{i+1} = t_i + T_i, the
    order the native plant sums them in) and extended as later hops are asked for."""

    def __init__(self, pulses: PulseTrain) -> None:
        self._pulses = pulses
        self._onsets = [pulses.onset]

    def onset(self, hop: int) -> float:
        while len(self._onsets) <= hop:
            last = len(self._onsets) - 1
            self._onsets.append(self._onsets[-1] + self._pulses.hop_period(last))
        return self._onsets[hop]

    def hop_at(self, time: float) -> int:
        """The largest i with t_i - 1e-12 <= time (time >= t_0)."""
        while self.onset(len(self._onsets)) - _SNAP <= time:   # extend past ``time``
            pass
        # the last onset listed lies beyond time: search the ones before it
        return bisect.bisect_right(self._onsets, time, key=lambda t: t - _SNAP) - 1


@functools.lru_cache(maxsize=64)
def _schedule(pulses: PulseTrain) -> _Schedule:
    return _Schedule(pulses)
