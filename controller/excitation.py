"""Forecast of the muscle excitation over the NMPC's horizon from its measured history.

Hopping (and gait) repeats: the excitation of the coming samples is, to a good approximation, the
excitation one period earlier. :class:`PeriodicExcitationForecast` records the measured excitation
(one value per sample), detects its period from the rising crossings of the mid level between the
recent minimum and maximum, and forecasts sample j ahead as the sample one period (or a whole
number of periods) before. Until two crossings have been seen, or when the last crossing is older
than twice the period (the pattern stopped), the forecast is the measured excitation held: the
NMPC's "excitation" prediction. A forecast that turns out wrong costs nothing lasting: every
sample the NMPC starts again from the measurement.

Used by the NMPC's "periodic" activation prediction (:mod:`controller.nlp.formulation`): with an
actuator that lags, knowing that a pulse comes lets the controller build up force before it.
"""

from __future__ import annotations

import math

import numpy as np

from fmu_src.checks import require_in_range


class PeriodicExcitationForecast:
    """Recorder and forecaster of a periodic excitation.

    Args:
        sample_time: T_s [s].
        max_period: longest period detected [s] (the history kept is twice that).
        min_period: shortest period detected [s].
        expected_period: the period to assume once one crossing has been seen and before a
            second one gives the measured period [s] (e.g. from the expected hop frequency);
            0: none (the excitation is held until the period is measured).
    """

    def __init__(self, sample_time: float, max_period: float = 2.0, min_period: float = 0.05,
                 expected_period: float = 0.0) -> None:
        require_in_range("sample_time", sample_time, 0.0, 1.0, "s")
        require_in_range("max_period", max_period, 0.0, 100.0, "s")
        require_in_range("min_period", min_period, 0.0, max_period, "s")
        require_in_range("expected_period", expected_period, 0.0, max_period, "s",
                         low_inclusive=True)
        self.sample_time = float(sample_time)
        self._max_lag = int(math.ceil(max_period / sample_time))
        self._min_lag = max(1, int(math.floor(min_period / sample_time)))
        expected = round(expected_period / sample_time)
        self._expected = expected if self._min_lag <= expected <= self._max_lag else None
        self._history = np.zeros(2 * self._max_lag + 1)
        self._relax = 1.0 / self._max_lag
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self._history[:] = 0.0
        self._count = 0           # samples recorded
        self._crossings: list[int] = []   # sample numbers of the last rising crossings
        self._last = 0.0
        self._high = 0.0
        self._low = 0.0
        self._interval_key: tuple | None = None
        self._relative: tuple[int, np.ndarray] | None = None

    @property
    def period_samples(self) -> int | None:
        """The detected period in samples (None: no valid period now)."""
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
        if self._count - 1 - self._crossings[-1] > 2 * period:   # the pattern stopped
            return None
        return period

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
        if self._high - self._low > 1e-6:
            level = 0.5 * (self._low + self._high)
            if previous < level <= e:
                self._crossings = [*self._crossings[-2:], self._count - 1]

    def forecast(self, offsets: np.ndarray) -> np.ndarray:
        """The excitation at the given sample offsets from the current sample (0 = the sample
        just recorded, which is returned as measured), as an array like ``offsets``."""
        offsets = np.asarray(offsets, dtype=int)
        period = self.period_samples
        if period is None or self._count == 0:
            return np.full(offsets.shape, self._last)
        return self._history[self._indices(offsets, period)]

    def _indices(self, offsets: np.ndarray, period: int) -> np.ndarray:
        """History indices of the samples a whole number of periods before the offsets (offset
        0: the current sample), at most the history's length back."""
        now = self._count - 1
        back = np.where(offsets > 0, offsets - period * ((offsets - 1) // period + 1), 0)
        return np.maximum(now + back, now - self._history.size + 1) % self._history.size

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
        period = self.period_samples
        if period is None or self._count == 0:
            return np.full(len(lengths), self._last)
        if self._relative is None or self._relative[0] != period:
            self._relative = (period, self._indices(self._interval_offsets, period)
                              - (self._count - 1))   # relative to now (valid while period holds)
        index = self._relative[1] + (self._count - 1)
        np.maximum(index, self._count - self._history.size, out=index)
        index %= self._history.size
        samples = self._history.take(index)
        return np.add.reduceat(samples, self._interval_starts) / self._interval_lengths

    def snapshot(self) -> dict:
        return {"history": self._history.copy(), "count": self._count,
                "crossings": list(self._crossings), "last": self._last, "high": self._high,
                "low": self._low}

    def restore(self, state: dict) -> None:
        self._history[:] = state["history"]
        self._count = int(state["count"])
        self._crossings = list(state["crossings"])
        self._last = float(state["last"])
        self._high = float(state["high"])
        self._low = float(state["low"])


__all__ = ["PeriodicExcitationForecast"]
