"""The periodic excitation forecast in C (controller/clib/csrc/excitation_forecast.c, bound
by controller.excitation): a snapshot restored into a fresh instance continues bit for bit, a
forged state is refused by its field, the largest settings run and larger ones are refused by
name, non-finite excitations leave every output finite, and the interval means sum as numpy
does (the Python the C replaced took them with numpy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.configurations import variants
from controller.excitation import MAX_PERIODS_KEPT, ForecastSettings, PeriodicExcitationForecast
from cosim.studies.validation.storage import read_storage
from cosim.studies.validation.tasks import PACKAGED_DATA_DIR
from fmu_src.activation import PulseTrain
from tests.c_sanitized import run_sanitized

#: irregular hops (period CV 10 %, amplitude CV 20 %) with 1 % noise: sums of its samples round
NOISY_HOPS = PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=12)
#: the NMPC's intervals (8 x 1 ms, 6 x 5 ms) and longer ones (numpy's blocks of 8 and 128)
LENGTHS = [1] * 8 + [5] * 6 + [9, 17, 200]


def _excitation(samples: int, seed: int = 3) -> np.ndarray:
    noise = np.random.default_rng(seed).standard_normal(samples)
    return np.array([NOISY_HOPS(k * 1e-3) for k in range(samples)]) + 0.01 * noise


def _outputs(forecast: PeriodicExcitationForecast) -> tuple:
    return (forecast.period_samples, forecast.forecast(np.arange(-2, 300)).tobytes(),
            forecast.interval_means(1, LENGTHS).tobytes())


def test_a_snapshot_restored_into_a_fresh_instance_continues_bit_for_bit():
    signal = _excitation(4000)
    running = PeriodicExcitationForecast(1e-3, expected_period=0.4,
                                         settings=variants.ROBUST_EXCITATION_FORECAST)
    for e in signal[:2500]:
        running.record(e)
    fresh = PeriodicExcitationForecast(1e-3, expected_period=0.4,
                                       settings=variants.ROBUST_EXCITATION_FORECAST)
    fresh.restore(running.snapshot())
    for e in signal[2500:]:
        running.record(e)
        fresh.record(e)
        assert _outputs(fresh) == _outputs(running)
    assert running.period_samples is not None   # the hops were followed


def test_a_forged_state_is_refused_by_its_field_and_the_forecast_kept():
    forecast = PeriodicExcitationForecast(1e-3)
    for e in _excitation(1500):
        forecast.record(e)
    before = _outputs(forecast)
    state = forecast.snapshot()
    history_bytes = 8 * (2 * 4000 + 1)
    periods_bytes = 8 * MAX_PERIODS_KEPT
    # the int64 fields after the two rings: period_count, count, onset_count, onset, ...
    fields = {"period_count": -1, "count": -5, "onset_count": 7, "onset": 10 ** 9}
    for index, (name, value) in enumerate(fields.items()):
        forged = state.copy()
        offset = history_bytes + periods_bytes + 8 * index
        forged[offset:offset + 8] = np.frombuffer(np.int64(value).tobytes(), np.uint8)
        with pytest.raises(ValueError, match=f"{name} is not one"):
            forecast.restore(forged)
    forged = state.copy()
    forged[:8] = np.frombuffer(np.float64(math.nan).tobytes(), np.uint8)
    with pytest.raises(ValueError, match="history is not one"):
        forecast.restore(forged)
    with pytest.raises(ValueError, match="bytes"):
        forecast.restore(state[:-1])
    assert _outputs(forecast) == before


def test_the_largest_settings_run_and_larger_ones_are_refused_by_name():
    largest = PeriodicExcitationForecast(
        1e-3, max_period=4.0, settings=ForecastSettings(timing_sigmas=10.0,
                                                        prior_period_variability=1.0,
                                                        periods_kept=MAX_PERIODS_KEPT,
                                                        scale_to_current_pulse=True))
    for e in _excitation(12000):
        largest.record(e)
    assert largest.period_samples is not None
    assert np.all(np.isfinite(largest.interval_means(0, LENGTHS)))
    with pytest.raises(ValueError, match=r"max_period = 4.5 s is 4500 samples.*at most 4000"):
        PeriodicExcitationForecast(1e-3, max_period=4.5)
    with pytest.raises(ValueError, match=r"max_period = 2.0 s is 8000 samples"):
        PeriodicExcitationForecast(2.5e-4)
    with pytest.raises(ValueError, match=rf"periods_kept = {MAX_PERIODS_KEPT + 1}"):
        ForecastSettings(periods_kept=MAX_PERIODS_KEPT + 1)
    with pytest.raises(ValueError, match="interval lengths"):
        largest.interval_means(0, [1, 0, 5])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_excitations_hold_the_last_value_and_keep_every_output_finite(bad):
    forecast = PeriodicExcitationForecast(1e-3, expected_period=0.4,
                                          settings=variants.ROBUST_EXCITATION_FORECAST)
    forecast.record(bad)   # before any finite value: 0 held
    assert np.array_equal(forecast.forecast(np.arange(3)), np.zeros(3))
    signal = _excitation(3000)
    for k, e in enumerate(signal):
        forecast.record(bad if k % 97 == 0 or 1300 <= k < 1320 else e)
        if k % 50 == 0:
            assert np.all(np.isfinite(forecast.interval_means(0, LENGTHS)))
            assert np.all(np.isfinite(forecast.forecast(np.arange(-5, 400))))
    forecast.record(bad)
    assert forecast.forecast(np.array([0]))[0] == signal[-1]
    assert forecast.period_samples is not None   # the pulses were followed through the bad ones


def test_interval_means_are_numpys_sums_of_the_forecast_samples():
    forecast = PeriodicExcitationForecast(1e-3, settings=variants.ROBUST_EXCITATION_FORECAST)
    start = 3
    starts = np.concatenate(([0], np.cumsum(LENGTHS)[:-1]))
    for k, e in enumerate(_excitation(3000)):
        forecast.record(e)
        if k % 37 == 0:
            samples = forecast.forecast(np.arange(start, start + sum(LENGTHS)))
            expected = np.add.reduceat(samples, starts) / np.asarray(LENGTHS, dtype=float)
            assert forecast.interval_means(start, LENGTHS).tobytes() == expected.tobytes()


# -- the state check's ranges and the header's forecast rules, worked by hand -------------------
#: bytes of the two rings before the int64 fields (period_count, count, onset_count, onset,
#: previous_onset), the doubles last, high, low, then the int armed
_HISTORY_BYTES = 8 * (2 * 4000 + 1)
_INTS_AT = _HISTORY_BYTES + 8 * MAX_PERIODS_KEPT
_INT_FIELDS = ("period_count", "count", "onset_count", "onset", "previous_onset")


def _recorded(samples: np.ndarray, forecast: PeriodicExcitationForecast | None = None,
              ) -> PeriodicExcitationForecast:
    """``forecast`` (default: a 1 ms one with the default settings) after recording every
    sample of ``samples``."""
    forecast = forecast or PeriodicExcitationForecast(1e-3)
    for value in samples:
        forecast.record(value)
    return forecast


def _state_counts(forecast: PeriodicExcitationForecast) -> dict[str, int]:
    """The state's int64 fields (:data:`_INT_FIELDS`), read from a snapshot's bytes."""
    values = forecast.snapshot()[_INTS_AT:_INTS_AT + 8 * len(_INT_FIELDS)].view(np.int64)
    return dict(zip(_INT_FIELDS, values.tolist(), strict=True))


def _pulses(onsets: list[int], samples: int, width: int = 40, base: float = 0.1,
            high: float = 0.7) -> np.ndarray:
    """A pulse train of `high` [1] for `width` samples from each onset on a `base` level."""
    e = np.full(samples, base)
    for onset in onsets:
        e[onset:onset + width] = high
    return e


def test_a_kept_period_shorter_than_min_period_or_an_armed_flag_not_0_or_1_is_refused():
    forecast = PeriodicExcitationForecast(1e-3)            # min_period 0.05 s: 50 samples
    for e in _pulses([50, 200, 350], 400):
        forecast.record(e)
    state = forecast.snapshot()
    for period in (49.0, 1.0):
        forged = state.copy()
        forged[_HISTORY_BYTES:_HISTORY_BYTES + 8] = np.frombuffer(np.float64(period).tobytes(),
                                                                  np.uint8)
        with pytest.raises(ValueError, match="periods is not one"):
            forecast.restore(forged)
    armed_at = _INTS_AT + 8 * 8
    for armed in (2, -1):
        forged = state.copy()
        forged[armed_at:armed_at + 4] = np.frombuffer(np.int32(armed).tobytes(), np.uint8)
        with pytest.raises(ValueError, match="armed is not one"):
            forecast.restore(forged)
    assert forecast.snapshot().tobytes() == state.tobytes()


def test_the_onset_count_stops_at_two_and_such_a_state_restores():
    """onset_count counts "none, one, two or more" onsets (the header: at most 2 counted)."""
    forecast = PeriodicExcitationForecast(1e-3)
    for e in _pulses([50, 200, 350, 500, 650], 700):
        forecast.record(e)
    onset_count_at = _INTS_AT + 2 * 8
    state = forecast.snapshot()
    assert int(state[onset_count_at:onset_count_at + 8].view(np.int64)[0]) == 2
    fresh = PeriodicExcitationForecast(1e-3)
    fresh.restore(state)
    assert fresh.period_samples == forecast.period_samples == 150


def test_a_pulse_past_its_last_period_is_not_scaled():
    """Periods 150, 150, 150, 100 (mean 137.5, o_next = o + 138): 110 samples after the last
    onset the last period is over, so the samples up to o_next are h[o - 1] (the header's
    min(p + (t - o), o - 1)) unscaled, though e_n (0.5) differs from h[p + n - o] (0.7)."""
    settings = ForecastSettings(periods_kept=4, scale_to_current_pulse=True)
    forecast = PeriodicExcitationForecast(1e-3, settings=settings)
    e = _pulses([50, 200, 350, 500, 600], 711)
    e[600:] = 0.7
    e[650:] = 0.5                 # the current pulse lower than the last one
    _recorded(e, forecast)
    assert forecast.period_samples == 100
    now, onset = 710, 600
    ahead = forecast.forecast(np.arange(1, onset + 138 - now))
    assert np.array_equal(ahead, np.full(ahead.size, e[onset - 1]))
    assert forecast.forecast(np.array([onset + 138 - now]))[0] == e[onset]


def test_the_current_pulse_is_scaled_to_its_amplitude_within_its_period():
    """The same train 60 samples after the last onset: the current period's samples h[p + (t -
    o)] times e_n / h[p + n - o] (0.5 / 0.7)."""
    settings = ForecastSettings(periods_kept=4, scale_to_current_pulse=True)
    forecast = PeriodicExcitationForecast(1e-3, settings=settings)
    e = _pulses([50, 200, 350, 500, 600], 661)
    e[630:] = 0.5
    _recorded(e, forecast)
    now, onset, previous = 660, 600, 500
    offsets = np.arange(1, 20)
    expected = e[previous + (now + offsets - onset)] * (0.5 / e[previous + now - onset])
    assert forecast.forecast(offsets) == pytest.approx(expected, rel=1e-15, abs=0)


def _drifting_pulses(onsets: list[int], samples: int) -> np.ndarray:
    """:func:`_pulses` on a slow drift (1e-4 a sample, far below a crossing's step): every sample
    of the history differs, so a forecast that reads one sample off shows."""
    return _pulses(onsets, samples) + 1e-4 * np.arange(samples)


def _header_forecast(e: np.ndarray, now: int, onset: int, previous: int, next_onset: int,
                     offsets: np.ndarray) -> np.ndarray:
    """The header's h(t), t = now + offsets > now, unscaled and within the ring: the last
    period's samples aligned at the onset before next_onset, the last pulse from it."""
    t = now + offsets
    current = np.minimum(previous + (t - onset), onset - 1)
    last_pulse = np.minimum(onset + (t - next_onset), now)
    return np.where(t < next_onset, e[current], e[last_pulse])


def _assert_forecasts_the_header(forecast: PeriodicExcitationForecast, e: np.ndarray,
                                 onset: int, previous: int, next_onset: int,
                                 offsets: np.ndarray) -> None:
    """``forecast``, which recorded ``e`` (n = its last sample), forecasts :func:`_header_forecast`
    with these o, p and o_next at ``offsets``, bit for bit."""
    expected = _header_forecast(e, e.size - 1, onset, previous, next_onset, offsets)
    assert forecast.forecast(offsets).tolist() == expected.tolist()


@pytest.mark.parametrize(("periods", "rounded"), [((150, 151), 150), ((151, 152), 152)])
def test_the_next_onset_rounds_the_mean_period_half_to_even(periods, rounded):
    """Two periods, both kept, k = 0: o_next = o + round(m) with m = 150.5 -> 150 (the even
    neighbour, Python's round) and 151.5 -> 152, so the last pulse is forecast from sample
    o + rounded on and the last period's rest before it (the header's h(t))."""
    assert round(sum(periods) / 2) == rounded
    onsets = [50, 50 + periods[0], 50 + sum(periods)]
    now = onsets[-1] + 60
    e = _pulses(onsets, now + 1)
    forecast = _recorded(e, PeriodicExcitationForecast(
        1e-3, settings=ForecastSettings(periods_kept=2)))
    assert forecast.period_samples == periods[1]
    next_onset = onsets[-1] + rounded
    _assert_forecasts_the_header(forecast, e, onsets[-1], onsets[-2], next_onset,
                                 np.arange(1, 200))
    # the pulse starts at o + rounded, not a sample later or earlier
    assert forecast.forecast(np.array([next_onset - 1 - now, next_onset - now])).tolist() == [
        0.1, 0.7]


def test_the_timing_deviation_is_the_sample_std_of_the_kept_periods():
    """Irregular periods 150, 160, 140 (three kept, so the measured deviation, not the prior):
    m = 150 and s = numpy's std(ddof=1) = 10 (ddof=0 would be 8.2), so with k = 1.5 the next
    onset is o + round(150 - 15) = o + 135, and h(t) follows the header from it."""
    onsets = [50, 200, 360, 500]
    periods = np.diff(onsets)
    mean, deviation = periods.mean(), periods.std(ddof=1)
    assert (mean, deviation) == (150.0, 10.0)
    settings = ForecastSettings(timing_sigmas=1.5, prior_period_variability=0.5, periods_kept=3)
    e = _drifting_pulses(onsets, 561)
    forecast = _recorded(e, PeriodicExcitationForecast(1e-3, settings=settings))
    next_onset = onsets[-1] + round(mean - 1.5 * deviation)
    assert next_onset == 635
    _assert_forecasts_the_header(forecast, e, onsets[-1], onsets[-2], next_onset,
                                 np.arange(1, 120))


def test_the_onset_is_the_sample_that_crosses_and_the_forecast_is_timed_from_it():
    """Onsets at 50, 200, 350 (the samples where the pulse rises), one period kept, k = 1 and
    a prior CV of 0.1 (fewer than three periods): s = 15, o_next = 350 + round(150 - 15) = 485.
    On a drift every sample differs, so h(t) of the header pins the onset to the sample."""
    settings = ForecastSettings(timing_sigmas=1.0, prior_period_variability=0.1)
    e = _drifting_pulses([50, 200, 350], 401)
    forecast = _recorded(e, PeriodicExcitationForecast(1e-3, settings=settings))
    assert forecast.period_samples == 150
    _assert_forecasts_the_header(forecast, e, 350, 200, 485, np.arange(1, 200))


def test_the_pattern_stops_when_the_last_onset_is_older_than_twice_the_mean_period():
    """Period 150, last onset at sample 350: at n = 350 + 2 x 150 the pattern still runs (the
    header: older than twice the mean period stops it), one sample later the excitation is
    held (no period, the forecast e_n)."""
    e = _pulses([50, 200, 350], 652)
    forecast = _recorded(e[:651])
    assert forecast.period_samples == 150                  # n = 650: 300 samples after o
    forecast.record(e[651])
    assert forecast.period_samples is None                 # n = 651: 301 > 2 x 150
    assert np.array_equal(forecast.forecast(np.arange(1, 200)), np.full(199, e[651]))


def test_the_envelope_remembers_the_last_pulse_so_a_small_bump_is_no_onset():
    """Pulses 0.1 -> 0.7 every 150 samples, then a bump to 0.25 (a range of 0.15, above
    MIN_PULSE_RANGE) 30 samples after the last pulse ends. The envelope's maximum relaxes towards
    the minimum (0.1) by 1 / max_period (2000 samples) of the range a sample, so it is still
    0.1 + 0.6 (1 - 1/2000)^30 (to the few 1e-6 the relaxation of the minimum during the pulse
    shifts it): the mid level about 0.395, and the bump, below it, is no onset."""
    e = _pulses([50, 200, 350], 450)
    e[420:430] = 0.25
    forecast = _recorded(e[:420])
    high, low = forecast.snapshot()[_INTS_AT + 6 * 8:_INTS_AT + 8 * 8].view(np.float64)
    assert high == pytest.approx(0.1 + 0.6 * (1 - 1 / 2000) ** 30, abs=1e-5)
    assert low == 0.1
    assert _recorded(e[420:], forecast).period_samples == 150


def test_a_reset_forgets_everything_its_state_all_zero_but_armed():
    """A reset forgets the history (the header): no samples, no periods, no onsets (o = p = 0),
    a zero envelope and armed = 1, so after a pulse train its bytes are zeros but the int armed
    (the field after the doubles last, high, low). p is read only once two onsets are seen, by
    when it has been overwritten, so only the state shows a reset that leaves p behind: a
    snapshot of a reset forecast is then not the same bytes as one of a fresh state."""
    forecast = _recorded(_pulses([50, 200, 350], 400))
    forecast.reset()
    assert _state_counts(forecast) == dict.fromkeys(_INT_FIELDS, 0)
    state = forecast.snapshot()
    expected = np.zeros_like(state)
    armed_at = _INTS_AT + 8 * 8
    expected[armed_at:armed_at + 4] = np.frombuffer(np.int32(1).tobytes(), np.uint8)
    assert state.tobytes() == expected.tobytes()
    assert forecast.period_samples is None


def _header_onsets(e: np.ndarray, max_period: int) -> list[int]:
    """The onsets of excitation_forecast.h written out in numpy: the envelope follows a new
    extreme at once and relaxes towards the other by 1 / max_period of the range a sample;
    where the range exceeds MIN_PULSE_RANGE (0.1), an onset is the first sample at or above
    level + band (band 0.1 x the range) since one below level - band (armed at the start).
    The first sample starts the envelope."""
    high = low = e[0]
    armed, onsets = True, []
    for n, value in enumerate(e):
        relax = (high - low) / max_period
        high, low = max(high - relax, value), min(low + relax, value)
        if not high - low > 0.1:
            continue
        level, band = 0.5 * (low + high), 0.1 * (high - low)
        armed = armed or value < level - band
        if armed and value >= level + band:
            armed = False
            onsets.append(n)
    return onsets


@pytest.mark.parametrize("rise", [1, 2, 10, 30, 80])
def test_a_pulse_rising_over_many_samples_is_one_onset_at_the_first_sample_past_the_band(rise):
    """Pulses 0.1 -> 0.7 rising linearly over `rise` samples (a filtered EMG envelope rises over
    tens of milliseconds, not in one sample) every 150 samples: each is one onset, at the
    header's sample (the first at or above level + band since one below level - band, the
    envelope worked in numpy; the first pulse meets an envelope that has seen no pulse, so its
    onset comes earlier), and the period is 150 for every rise time."""
    e = np.full(700, 0.1)
    for start in (50, 200, 350, 500):
        e[start:start + rise + 40] = 0.1 + 0.6 * np.minimum(1.0, np.arange(1, rise + 41) / rise)
    onsets = _header_onsets(e, max_period=2000)
    # (the first pulse meets an envelope that has not seen a pulse: its onset comes earlier)
    assert len(onsets) == 4 and np.diff(onsets)[1:].tolist() == [150] * 2, onsets
    forecast = _recorded(e)                                # max_period 2 s: 2000 samples
    assert forecast.period_samples == 150
    counts = _state_counts(forecast)                       # (at most 2 onsets counted)
    assert (counts["onset_count"], counts["onset"], counts["previous_onset"]) == (
        2, onsets[-1], onsets[-2])


def test_a_recorded_running_soleus_envelope_is_followed_at_the_stride_period():
    """CEINMS-RT's run81 (the project's copy, Apache-2.0): the soleus's filtered EMG envelope
    (100 Hz, linearly interpolated to 1 ms samples; it rises over tens of samples) as the
    measured excitation. Over the trial's second half the forecast always has a period, and its
    median is the stride period of another signal of the same trial, the recorded right ankle
    angle (its autocorrelation's first peak past 0.3 s: 0.77 s), within 2 %."""
    emg = read_storage(PACKAGED_DATA_DIR / "run81" / "emgFilt.sto")
    ankle = read_storage(PACKAGED_DATA_DIR / "run81" / "ik.sto")
    angle = ankle.column("ankle_angle_r") - ankle.column("ankle_angle_r").mean()
    correlation = np.correlate(angle, angle, "full")[angle.size - 1:]
    first, last = round(0.3 * ankle.sample_rate), round(2.0 * ankle.sample_rate)
    stride = (first + np.argmax(correlation[first:last])) / ankle.sample_rate   # [s]
    assert 0.6 < stride < 0.9, stride                      # a running stride
    time = np.arange(emg.time[0], emg.time[-1], 1e-3)
    excitation = np.interp(time, emg.time, emg.column("soleus_r"))
    forecast = PeriodicExcitationForecast(1e-3)
    periods = []
    for n, value in enumerate(excitation):
        forecast.record(value)
        if n >= excitation.size // 2 and n % 100 == 0:
            periods.append(forecast.period_samples)
    assert None not in periods
    assert np.median(periods) * 1e-3 == pytest.approx(stride, rel=0.02)


def test_a_recording_that_starts_mid_pulse_has_no_onset_at_its_first_sample():
    """The first sample starts the envelope (high = low = e_0): a recording that starts inside
    a pulse (0.7 for 20 samples, then rest at 0.1) has its first onset at the next rise (sample
    120, the header's rule in numpy), not at sample 0 against a reset's zeros, so one onset is
    known and, with no expected period, no period yet."""
    e = np.full(200, 0.1)
    e[:20] = 0.7
    e[120:160] = 0.7
    assert _header_onsets(e, max_period=2000) == [120]
    forecast = _recorded(e)
    counts = _state_counts(forecast)
    assert (counts["onset_count"], counts["onset"]) == (1, 120)
    assert forecast.period_samples is None


def test_the_first_onset_is_forecast_with_the_expected_period():
    """One onset (sample 300) and an expected period P_e = 150 samples (0.15 s): the header's p
    is o - P_e = 150 while only one onset is known (the reset's previous onset, 0, is no
    onset), o_next = o + 150 with k = 0, and h(t) follows from them (a drift makes every
    sample differ)."""
    e = _drifting_pulses([300], 361)
    forecast = _recorded(e, PeriodicExcitationForecast(1e-3, expected_period=0.15))
    assert forecast.period_samples == 150
    _assert_forecasts_the_header(forecast, e, 300, 150, 450, np.arange(1, 200))


def test_the_c_forecast_runs_clean_under_the_sanitizers(tmp_path):
    """The largest ring reset, three rings' worth of a period-150 pulse train recorded, its
    forecasts and interval means read, under AddressSanitizer/UBSan (a write past the ring,
    into the struct's next member that the reset then clears, shows nowhere else)."""
    done = run_sanitized("excitation_forecast", ["excitation_forecast.c"], tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]
    assert int(done.stdout) == 150
