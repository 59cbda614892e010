"""Hop-to-hop variability of the excitation (fmu_src.activation.PulseTrain): the counter-based
draws, each hop's period and amplitude, the onsets, and the hops of a simulated run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_src import hopping
from fmu_src.activation import PulseTrain, hop_normal, splitmix64
from fmu_src.leg import HoppingParameters


def test_splitmix64_is_the_published_generator():
    """splitmix64 seeded with 0 (counter 0, 1, 2): the outputs of the reference C code
    (Vigna, prng.di.unimi.it/splitmix64.c), as xoshiro's seeding lists them."""
    assert [splitmix64(k * 0x9E3779B97F4A7C15 % 2 ** 64) for k in range(3)] == [
        0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]


def test_hop_draws_are_standard_normal_and_reproducible():
    z = np.array([hop_normal(7, hop, 0) for hop in range(4000)])
    assert abs(z.mean()) < 0.05 and abs(z.std() - 1.0) < 0.03
    assert np.all(np.abs(z) <= 6.0)
    other = np.array([hop_normal(7, hop, 1) for hop in range(4000)])
    assert abs(np.corrcoef(z, other)[0, 1]) < 0.05           # the streams are independent
    assert hop_normal(7, 123, 0) == z[123]                     # counter-based: any hop alone
    assert hop_normal(8, 123, 0) != z[123]


def test_no_variability_is_the_metronome():
    """Variability 0 (any seed) is the periodic train of the nominal period and amplitude."""
    plain, seeded = PulseTrain(), PulseTrain(seed=99)
    t = np.arange(3001) * 1e-3
    assert [plain(x) for x in t] == [seeded(x) for x in t]
    assert plain.onsets(2.0) == [plain.onset + k * plain.period for k in range(5)]
    assert [plain.hop_period(i) for i in range(5)] == [plain.period] * 5


@pytest.mark.parametrize("cv", [0.03, 0.1, 0.3])
def test_periods_vary_with_the_coefficient_of_variation(cv):
    pulses = PulseTrain(period_variability=cv, seed=11)
    periods = np.diff(pulses.onsets(pulses.onset + 3000 * pulses.period))
    assert np.all(periods >= 0.5 * pulses.period * (1 - 1e-9))
    assert np.all(periods <= 1.5 * pulses.period * (1 + 1e-9))
    # the truncation at 0.5 / 1.5 T trims the spread at large CVs: compare with numpy's normal
    # clipped there
    clipped = np.clip(1.0 + cv * np.random.default_rng(0).standard_normal(10 ** 6), 0.5, 1.5)
    assert np.std(periods) / pulses.period == pytest.approx(np.std(clipped), rel=0.1)
    assert np.mean(periods) == pytest.approx(pulses.period, rel=0.01)


def test_amplitudes_vary_and_stay_in_zero_one():
    pulses = PulseTrain(amplitude=0.9, amplitude_variability=0.2, seed=5)
    amplitudes = np.array([pulses.hop_amplitude(i) for i in range(3000)])
    assert amplitudes.min() >= 0.0 and amplitudes.max() == 1.0     # clipped at 1
    unclipped = amplitudes[amplitudes < 1.0]
    assert np.median(amplitudes) == pytest.approx(0.9, abs=0.02)
    assert np.std(unclipped) > 0.1


def test_the_excitation_follows_the_hops():
    """Each pulse starts at its onset, lasts duty x its own period, at its own amplitude."""
    pulses = PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=3)
    onsets = pulses.onsets(4.0)
    assert onsets[0] == pulses.onset and len(onsets) >= 8
    for hop, start in enumerate(onsets):
        width = pulses.duty_cycle * pulses.hop_period(hop)
        assert pulses(start) == pulses.hop_amplitude(hop)
        assert pulses(start + 0.999 * width) == pulses.hop_amplitude(hop)
        assert pulses(start + 1.001 * width) == 0.0
        assert pulses.hop_at(start + 0.5 * width) == hop
        assert pulses.hop_onset(hop) == start
    assert pulses(pulses.onset - 1e-6) == 0.0 and pulses.hop_at(0.0) == -1
    assert pulses.switch_times(4.0)[::2] == onsets            # each pulse: on, then off
    assert len(set(onsets[k + 1] - onsets[k] for k in range(len(onsets) - 1))) > 1


def test_same_seed_same_hops():
    a = PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=42)
    b = PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=42)
    c = PulseTrain(period_variability=0.1, amplitude_variability=0.2, seed=43)
    assert a.onsets(10.0) == b.onsets(10.0) != c.onsets(10.0)


@pytest.mark.parametrize("kwargs, name", [
    ({"period_variability": -0.01}, "hop_period_variability"),
    ({"period_variability": 0.6}, "hop_period_variability"),
    ({"amplitude_variability": 1.5}, "excitation_amplitude_variability"),
    ({"amplitude_variability": math.nan}, "excitation_amplitude_variability"),
    ({"seed": -1}, "variability_seed"),
    ({"seed": 2 ** 31}, "variability_seed"),
    ({"seed": 1.5}, "variability_seed"),
])
def test_bad_variability_is_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PulseTrain(**kwargs)


def test_simulated_hops_are_cut_at_the_drawn_onsets():
    """The leg driven by irregular pulses: its hops (rising edges of the recorded excitation)
    start at the pulse onsets on the sample grid, and their periods differ."""
    pulses = PulseTrain(period_variability=0.1, amplitude_variability=0.15, seed=1)
    run = hopping.simulate_rk4(HoppingParameters(), 3.0, excitation=pulses)
    starts = hopping.pulse_onsets(run.excitation)
    expected = [math.ceil(t / 1e-3 - 1e-9) for t in pulses.onsets(3.0)]
    assert starts.tolist() == expected
    peaks = hopping.hop_peaks(run.tendon_force, run.excitation)
    assert len(peaks) == len(expected) - 1
    assert np.ptp(peaks[1:]) > 20.0                      # unequal hops, unequal peaks [N]
