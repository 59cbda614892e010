"""Forecast of the muscle excitation over the NMPC's horizon from its measured history.

Hopping (and gait) repeats, but not exactly: each hop's period and pulse amplitude vary (period
CV of a few per cent, EMG amplitude CV of 10-20 %). :class:`PeriodicExcitationForecast` records
the measured excitation (one value per sample), detects each pulse's onset as a rising crossing
of the mid level between the recent minimum and maximum (through a band about
it, and only where the range exceeds a pulse's: noise on a relaxed muscle is no pulse; the
constants are the header's), and forecasts the next pulse from the last ones: the
last period's samples aligned at the current onset, then the last pulse from the next onset,
which is forecast :attr:`ForecastSettings.timing_sigmas` standard deviations of the measured
period before its mean (:attr:`ForecastSettings.periods_kept` periods; the prior CV until three
are measured), the current pulse at its measured amplitude
(:attr:`ForecastSettings.scale_to_current_pulse`). With the defaults this is the sample one
period earlier: the metronome forecast. Until an onset (and a period, measured or expected) is
known, or when the last onset is older than twice the mean period (the pattern stopped), the
forecast is the measured excitation held: the NMPC's "excitation" prediction. A forecast that
turns out wrong costs nothing lasting: every sample the NMPC starts again from the measurement.

The mechanism is written once, in C (``controller/clib/csrc/excitation_forecast.h`` has
the formulas, ``excitation_forecast.c`` the code), run by both controller FMUs; this module
checks the settings, fills the C settings struct and keeps the C state
(:mod:`controller.clib`).

Used by the NMPC's "periodic" activation prediction (:mod:`controller.nlp.formulation`): with an
actuator that lags, knowing that a pulse comes lets the controller build up force before it; the
earliest onset (``k`` > 0) makes it build up force early enough for a hop that comes early.
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass

import numpy as np

from controller import clib
from fmu_src.checks import require_in_range

#: The most periods :attr:`ForecastSettings.periods_kept` may keep (the C state's ring,
#: ``EXCITATION_FORECAST_MAX_PERIODS_KEPT``; the binding checks that the library agrees).
MAX_PERIODS_KEPT = 100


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
                or not 1 <= self.periods_kept <= MAX_PERIODS_KEPT):
            raise ValueError(f"periods_kept = {self.periods_kept!r} (allowed: integer in "
                             f"[1, {MAX_PERIODS_KEPT}])")


class _Settings(ctypes.Structure):
    """``ExcitationForecastSettings`` of ``csrc/excitation_forecast.h``."""

    _fields_ = [("max_period", ctypes.c_longlong), ("min_period", ctypes.c_longlong),
                ("expected_period", ctypes.c_longlong), ("periods_kept", ctypes.c_longlong),
                ("timing_sigmas", ctypes.c_double), ("prior_period_variability", ctypes.c_double),
                ("scale_to_current_pulse", ctypes.c_int)]


class _Library:
    """The forecast's C functions (``csrc/excitation_forecast.h``) and limits."""

    def __init__(self) -> None:
        p, i64 = ctypes.c_void_p, ctypes.c_longlong
        declare = clib.declare
        self.reset = declare("excitation_forecast_reset", None, p, p)
        self.record = declare("excitation_forecast_record", None, p, p, ctypes.c_double)
        self.period_samples = declare("excitation_forecast_period_samples", i64, p, p)
        self.samples = declare("excitation_forecast_samples", None, p, p, p, i64, p)
        self.interval_means = declare("excitation_forecast_interval_means", None, p, p, i64, p,
                                      i64, p)
        self.state_check = declare("excitation_forecast_state_check", i64, p, p)
        self.state_field = declare("excitation_forecast_state_field", ctypes.c_char_p, i64)
        self.state_size = declare("excitation_forecast_state_size", i64)()
        self.max_period_samples = declare("excitation_forecast_max_period_samples", i64)()
        settings_size = declare("excitation_forecast_settings_size", i64)()
        max_periods_kept = declare("excitation_forecast_max_periods_kept", i64)()
        if settings_size != ctypes.sizeof(_Settings) or max_periods_kept != MAX_PERIODS_KEPT:
            raise clib.EstimationLibraryError(
                f"csrc/excitation_forecast.h does not match controller/excitation.py (settings "
                f"{settings_size} bytes, periods kept {max_periods_kept}; the binding has "
                f"{ctypes.sizeof(_Settings)}, {MAX_PERIODS_KEPT})")


@functools.cache
def _library() -> _Library:
    return _Library()


class PeriodicExcitationForecast:
    """Recorder and forecaster of a hop excitation (module docstring), a binding of the C
    mechanism (``csrc/excitation_forecast.h``).

    Args:
        sample_time: T_s [s].
        max_period: longest period detected [s] (the history kept is twice that); at most
            ``EXCITATION_FORECAST_MAX_PERIOD_SAMPLES`` (4000) samples.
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
        self._c = _library()
        max_lag = int(math.ceil(max_period / sample_time))
        if max_lag > self._c.max_period_samples:
            raise ValueError(f"max_period = {max_period!r} s is {max_lag} samples of "
                             f"{sample_time!r} s (allowed: at most {self._c.max_period_samples} "
                             "samples, EXCITATION_FORECAST_MAX_PERIOD_SAMPLES)")
        self.sample_time = float(sample_time)
        self.settings = settings or ForecastSettings()
        min_lag = max(1, int(math.floor(min_period / sample_time)))
        expected = round(expected_period / sample_time)
        s = self.settings
        self._settings = _Settings(
            max_period=max_lag, min_period=min_lag,
            expected_period=expected if min_lag <= expected <= max_lag else 0,   # 0: none
            periods_kept=s.periods_kept, timing_sigmas=s.timing_sigmas,
            prior_period_variability=s.prior_period_variability,
            scale_to_current_pulse=int(s.scale_to_current_pulse))
        self._state = clib.CState(self._c.state_size)
        # the C calls' first two arguments, as addresses (the cheapest for ctypes to pass)
        self._pointers = (ctypes.addressof(self._settings), ctypes.addressof(self._state.buffer))
        self._interval_key: tuple | None = None
        self.reset()

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build writes
        into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._settings

    def reset(self) -> None:
        """Forget the history."""
        self._c.reset(*self._pointers)

    @property
    def period_samples(self) -> int | None:
        """The last period in samples (None: no valid period now)."""
        return self._c.period_samples(*self._pointers) or None

    def record(self, excitation: float) -> None:
        """Add the excitation measured at the current sample (non-finite: the last value held)."""
        self._c.record(*self._pointers, float(excitation))

    def forecast(self, offsets: np.ndarray) -> np.ndarray:
        """The excitation at the given sample offsets from the current sample (0 = the sample
        just recorded, which is returned as measured), as an array like ``offsets``."""
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        out = np.empty(offsets.shape)
        self._c.samples(*self._pointers, offsets.ctypes.data, offsets.size, out.ctypes.data)
        return out

    def interval_means(self, start: int, lengths: list[int]) -> np.ndarray:
        """Mean forecast excitation over consecutive intervals of ``lengths`` samples (each at
        least 1) from offset ``start`` (the NMPC's shooting intervals after its delay)."""
        key = (start, tuple(lengths))
        if key != self._interval_key:   # the layout rarely changes: its C arrays once
            if any(int(n) != n or n < 1 for n in lengths):
                raise ValueError(f"interval lengths = {list(lengths)!r} (allowed: whole "
                                 "numbers >= 1)")
            self._interval_key = key
            self._interval_lengths = np.asarray(lengths, dtype=np.int64)
            self._interval_means = np.empty(len(lengths))
            self._interval_call = (int(start), self._interval_lengths.ctypes.data, len(lengths),
                                   self._interval_means.ctypes.data)
        self._c.interval_means(*self._pointers, *self._interval_call)
        return self._interval_means.copy()

    def snapshot(self) -> np.ndarray:
        """The C state's bytes (history, periods, onsets, envelope) as a uint8 array (the FMU
        state format's data: :mod:`fmu_src.fmi.state_format`)."""
        return np.frombuffer(self._state.snapshot(), dtype=np.uint8).copy()

    def restore(self, state: bytes | np.ndarray) -> None:
        """Return to a :meth:`snapshot` of a forecast with the same settings; a state of
        another size, or one whose indices or values these settings cannot reach (a forged or
        corrupted one), is refused by the field, the forecast left as it was."""
        data = np.ascontiguousarray(state, dtype=np.uint8).tobytes() if isinstance(
            state, np.ndarray) else bytes(state)
        candidate = clib.CState(len(self._state.buffer))
        candidate.restore(data)   # refuses another size
        field = self._c.state_check(ctypes.addressof(self._settings),
                                    ctypes.addressof(candidate.buffer))
        if field:
            name = self._c.state_field(field).decode()
            raise ValueError(f"excitation forecast state: {name} is not one this forecast can "
                             "have (allowed: a snapshot of a forecast with the same settings)")
        self._state.restore(data)


__all__ = ["MAX_PERIODS_KEPT", "ForecastSettings", "PeriodicExcitationForecast"]
