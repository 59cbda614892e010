"""Forecast of the muscle excitation over the NMPC's horizon from its measured history.

Hopping (and gait) repeats, but not exactly: each hop's period and pulse amplitude vary (period
CV of a few per cent, EMG amplitude CV of 10-20 %). :class:`PeriodicExcitationForecast` records
the measured excitation (one value per sample) and detects each pulse's onset as a rising
crossing of the mid level between the recent minimum and maximum (through a band of
:data:`CROSSING_BAND` x that range, and only where the range exceeds :data:`MIN_PULSE_RANGE`:
noise on a relaxed muscle is no pulse). With ``o`` the last onset,
``p`` the one before (or ``o - P_e`` with the expected period ``P_e`` while only one is known),
``m`` and ``s`` the mean and the sample standard deviation of the last
:attr:`ForecastSettings.periods_kept` measured periods [samples] (``s`` = the prior CV x ``m``
until three are measured), ``k`` = :attr:`ForecastSettings.timing_sigmas` and ``n`` the current
sample, the next onset is forecast at

    o_next = max(o + round(m - k s), n + 1)

(the earliest onset the timing uncertainty admits, and "any moment now" once that is past), and
sample ``t = n + j`` ahead is the history sample

    h(t) = h[min(p + (t - o), o - 1)]   for t < o_next (the current period: the last period's
                                         samples aligned at the current onset, then its rest level)
    h(t) = h[min(o + (t - o_next), n)]  for t >= o_next (the last pulse, from its forecast onset),

with the current pulse's part scaled by e_n / h[p + n - o] (the measured amplitude now over the
last period's at the same phase, :attr:`ForecastSettings.scale_to_current_pulse`, both above 0.05).
With ``k = 0``, one period kept and no scaling this is the sample one period earlier: the
metronome forecast. Until an onset (and a period, measured or expected) is known, or when the
last onset is older than twice the mean period (the pattern stopped), the forecast is the measured
excitation held: the NMPC's "excitation" prediction. Everything is integer index arithmetic on
the history ring and a few scalars (no objects): a C twin is a ring buffer, a crossing test and
the formulas above. A forecast that turns out wrong costs nothing lasting: every sample the NMPC
starts again from the measurement.

Used by the NMPC's "periodic" activation prediction (:mod:`controller.nlp.formulation`): with an
actuator that lags, knowing that a pulse comes lets the controller build up force before it; the
earliest onset (``k`` > 0) makes it build up force early enough for a hop that comes early.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmu_src.checks import require_in_range

#: Amplitudes below this [1] are no pulse to scale by (:attr:`ForecastSettings.scale_to_current_pulse`).
PULSE_LEVEL = 0.05
#: The recent range of the excitation must exceed this for a crossing [1]: sensor noise on a
#: relaxed muscle (1 % of the range: about 0.07 peak to peak) is no pulse.
MIN_PULSE_RANGE = 0.1
#: A crossing rises from below level - band to at least level + band, band this fraction of the
#: recent range [1] (noise around the mid level of a slow rise makes one crossing, not several).
CROSSING_BAND = 0.1


@dataclass(frozen=True)
class ForecastSettings:
    """How :class:`PeriodicExcitationForecast` treats hop-to-hop variability (module docstring).

    The defaults are the metronome forecast (the sample one period earlier).

    Attributes:
        timing_sigmas: k, the next onset is forecast k standard deviations of the measured
            period before its mean [1].
        prior_period_variability: the period's CV assumed until three periods are measured [1].
        periods_kept: measured periods the mean and the standard deviation are taken over [1].
        scale_to_current_pulse: scale the current pulse's forecast to its measured amplitude.
    """

    timing_sigmas: float = 0.0
    prior_period_variability: float = 0.0
    periods_kept: int = 1
    scale_to_current_pulse: bool = False

    def __post_init__(self) -> None:
        require_in_range("timing_sigmas", self.timing_sigmas, 0.0, 10.0, low_inclusive=True)
        require_in_range("prior_period_variability", self.prior_period_variability, 0.0, 1.0,
                         low_inclusive=True)
        if (isinstance(self.periods_kept, bool) or int(self.periods_kept) != self.periods_kept
                or not 1 <= self.periods_kept <= 100):
            raise ValueError(f"periods_kept = {self.periods_kept!r} (allowed: integer in "
                             "[1, 100])")


class PeriodicExcitationForecast:
    """Recorder and forecaster of a hop excitation (module docstring).

    Args:
        sample_time: T_s [s].
        max_period: longest period detected [s] (the history kept is twice that).
        min_period: shortest period detected [s].
        expected_period: the period to assume once one crossing has been seen and before a
            second one gives the measured period [s] (e.g. from the expected hop frequency);
            0: none (the excitation is held until the period is measured).
        settings: the treatment of hop-to-hop variability (default: the metronome forecast).
    """

    def __init__(self, sample_time: float, max_period: float = 2.0, min_period: float = 0.05,
                 expected_period: float = 0.0, settings: ForecastSettings | None = None) -> None:
        require_in_range("sample_time", sample_time, 0.0, 1.0, "s")
        require_in_range("max_period", max_period, 0.0, 100.0, "s")
        require_in_range("min_period", min_period, 0.0, max_period, "s")
        require_in_range("expected_period", expected_period, 0.0, max_period, "s",
                         low_inclusive=True)
        self.sample_time = float(sample_time)
        self.settings = settings or ForecastSettings()
        self._max_lag = int(math.ceil(max_period / sample_time))
        self._min_lag = max(1, int(math.floor(min_period / sample_time)))
        expected = round(expected_period / sample_time)
        self._expected = expected if self._min_lag <= expected <= self._max_lag else None
        self._history = np.zeros(2 * self._max_lag + 1)
        self._periods = np.zeros(self.settings.periods_kept)   # ring of measured periods
        self._relax = 1.0 / self._max_lag
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self._history[:] = 0.0
        self._periods[:] = 0.0
        self._period_count = 0    # periods measured (the ring holds the last ones)
        self._count = 0           # samples recorded
        self._crossings: list[int] = []   # sample numbers of the last rising crossings
        self._armed = True        # below the band since the last crossing
        self._last = 0.0
        self._high = 0.0
        self._low = 0.0
        self._interval_key: tuple | None = None

    @property
    def period_samples(self) -> int | None:
        """The last period in samples (None: no valid period now)."""
        if not self._crossings:
            return None
        if len(self._crossings) < 2:
            period = self._expected
            if period is None:
                return None
        else:
            period = self._crossings[-1] - self._crossings[-2]
        if not self._min_lag <= period <= self._max_lag:
            return None
        if self._count - 1 - self._crossings[-1] > 2 * max(period, self._mean_period(period)):
            return None   # the pattern stopped
        return period

    def _mean_period(self, last_period: int) -> float:
        """The mean of the kept periods [samples] (the last one while none is measured)."""
        n = min(self._period_count, self._periods.size)
        return float(self._periods[:n].mean()) if n else float(last_period)

    def _period_deviation(self, mean: float) -> float:
        """The sample standard deviation of the kept periods [samples], the prior CV x ``mean``
        until three are measured."""
        n = min(self._period_count, self._periods.size)
        if n < 3:
            return self.settings.prior_period_variability * mean
        return float(self._periods[:n].std(ddof=1))

    def record(self, excitation: float) -> None:
        """Add the excitation measured at the current sample (non-finite: the last value held)."""
        e = float(excitation) if math.isfinite(excitation) else self._last
        previous = self._last
        self._history[self._count % self._history.size] = e
        self._count += 1
        self._last = e
        # envelope of the recent range: follows a new extreme at once, relaxes towards the other
        # over about max_period (scalar work: this runs every sample)
        relax = self._relax * (self._high - self._low)
        self._high = max(e, self._high - relax)
        self._low = min(e, self._low + relax)
        span = self._high - self._low
        if span > MIN_PULSE_RANGE:
            level = 0.5 * (self._low + self._high)
            band = CROSSING_BAND * span
            if e < level - band:
                self._armed = True
            if self._armed and previous < level <= e and e >= level + band:
                self._armed = False
                onset = self._count - 1
                if self._crossings:
                    period = onset - self._crossings[-1]
                    if self._min_lag <= period <= self._max_lag:
                        self._periods[self._period_count % self._periods.size] = period
                        self._period_count += 1
                self._crossings = [*self._crossings[-2:], onset]

    def forecast(self, offsets: np.ndarray) -> np.ndarray:
        """The excitation at the given sample offsets from the current sample (0 = the sample
        just recorded, which is returned as measured), as an array like ``offsets``."""
        offsets = np.asarray(offsets, dtype=int)
        return self._samples(offsets.ravel()).reshape(offsets.shape)

    def _samples(self, offsets: np.ndarray) -> np.ndarray:
        """The forecast at integer ``offsets`` (1-D), by the module docstring's formulas."""
        period = self.period_samples
        if period is None or self._count == 0:
            return np.full(offsets.shape, self._last)
        s = self.settings
        now = self._count - 1
        onset = self._crossings[-1]
        previous = self._crossings[-2] if len(self._crossings) > 1 else onset - period
        mean = self._mean_period(period)
        deviation = self._period_deviation(mean) if s.timing_sigmas > 0.0 else 0.0
        next_onset = max(onset + round(mean - s.timing_sigmas * deviation), now + 1)
        t = now + offsets
        current = t < next_onset
        source = np.where(current, np.minimum(previous + (t - onset), onset - 1),
                          np.minimum(onset + (t - next_onset), now))
        size = self._history.size
        np.maximum(source, now - size + 1, out=source)
        samples = self._history[source % size]
        if s.scale_to_current_pulse and now - onset < period:
            reference = self._history[(previous + now - onset) % size]
            if reference > PULSE_LEVEL and self._last > PULSE_LEVEL:
                samples = np.where(current, samples * (self._last / reference), samples)
        return np.where(offsets <= 0, self._last, samples)

    def interval_means(self, start: int, lengths: list[int]) -> np.ndarray:
        """Mean forecast excitation over consecutive intervals of ``lengths`` samples from offset
        ``start`` (the NMPC's shooting intervals after its delay)."""
        key = (start, tuple(lengths))
        if key != self._interval_key:   # the layout rarely changes: its index arrays once
            total = int(sum(lengths))
            self._interval_key = key
            self._interval_offsets = np.arange(start, start + total)
            self._interval_starts = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(int)
            self._interval_lengths = np.asarray(lengths, dtype=float)
        samples = self._samples(self._interval_offsets)
        return np.add.reduceat(samples, self._interval_starts) / self._interval_lengths

    def snapshot(self) -> dict:
        return {"history": self._history.copy(), "count": self._count,
                "crossings": list(self._crossings), "last": self._last, "high": self._high,
                "low": self._low, "periods": self._periods.copy(),
                "period_count": self._period_count, "armed": self._armed}

    def restore(self, state: dict) -> None:
        self._history[:] = state["history"]
        self._count = int(state["count"])
        self._crossings = list(state["crossings"])
        self._last = float(state["last"])
        self._high = float(state["high"])
        self._low = float(state["low"])
        self._periods[:] = state["periods"]
        self._period_count = int(state["period_count"])
        self._armed = bool(state["armed"])


__all__ = ["CROSSING_BAND", "MIN_PULSE_RANGE", "PULSE_LEVEL", "ForecastSettings",
           "PeriodicExcitationForecast"]
