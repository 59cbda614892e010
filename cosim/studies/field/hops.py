"""Hops that vary from hop to hop: each hop's period and pulse amplitude drawn from a seed.

A stand-in on the study's side until the plant's own hop-to-hop variability (PulseTrain
``period_variability``, ``amplitude_variability``, ``seed``; branch h-plant) is merged: then the
study's cases take that PulseTrain and this module goes. Hop i (0 first) lasts
T_i = T (1 + cv_T z_i) (z_i standard normal, clipped to +-3 so a period stays positive), its
pulse is on for ``duty_cycle`` x T_i at amplitude clip(A (1 + cv_A y_i), 0, 1).
"""

from __future__ import annotations

import math

import numpy as np

from fmu_src.activation import PulseTrain
from fmu_src.checks import require_in_range

#: Standard-normal draws are clipped to this many sigma (a period stays positive at CV 0.3).
CLIP_SIGMA = 3.0


class VariableHops:
    """A pulse train whose hops differ (module docstring); callable like :class:`PulseTrain`.

    Args:
        pulses: the nominal train (frequency, duty cycle, amplitude, onset).
        hops: hops drawn [1]; one more pulse closes the last hop (the study's hop windows end at
            the next onset).
        period_variability: coefficient of variation of each hop's period [1].
        amplitude_variability: coefficient of variation of each pulse's amplitude [1].
        seed: the draw's seed (the same seed, the same hops).
    """

    def __init__(self, pulses: PulseTrain, hops: int, period_variability: float = 0.0,
                 amplitude_variability: float = 0.0, seed: int = 0) -> None:
        require_in_range("hops", hops, 1, 10000)
        require_in_range("period_variability", period_variability, 0.0, 0.3, low_inclusive=True)
        require_in_range("amplitude_variability", amplitude_variability, 0.0, 0.5,
                         low_inclusive=True)
        self.pulses = pulses
        rng = np.random.default_rng(seed)
        z = np.clip(rng.standard_normal((2, hops + 1)), -CLIP_SIGMA, CLIP_SIGMA)
        #: each hop's period [s]
        self.periods = pulses.period * (1.0 + period_variability * z[0])
        #: each pulse's amplitude [1]
        self.amplitudes = np.clip(pulses.amplitude * (1.0 + amplitude_variability * z[1]),
                                  0.0, 1.0)
        #: each pulse's onset [s] (the last one closes hop ``hops - 1``)
        self.onsets = pulses.onset + np.concatenate(([0.0], np.cumsum(self.periods[:-1])))

    # the fields a PulseTrain's users read (the nominal ones)
    @property
    def onset(self) -> float:
        return self.pulses.onset

    @property
    def period(self) -> float:
        return self.pulses.period

    @property
    def frequency(self) -> float:
        return self.pulses.frequency

    @property
    def duration(self) -> float:
        """Up to 10 ms after the onset that closes the last hop, on the 1 ms grid [s]."""
        return math.ceil((self.onsets[-1] + 0.010) / 1e-3 - 1e-9) * 1e-3

    def __call__(self, time: float) -> float:
        """Excitation at ``time`` [s]."""
        i = int(np.searchsorted(self.onsets, time + 1e-12, side="right")) - 1
        if i < 0:
            return 0.0
        on = time - self.onsets[i] < self.pulses.duty_cycle * self.periods[i] - 1e-12
        return float(self.amplitudes[i]) if on else 0.0


__all__ = ["CLIP_SIGMA", "VariableHops"]
