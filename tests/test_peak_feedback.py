"""The hop-to-hop peak feedback (controller/clib/csrc/hop_peak_feedback.h): its rule against the
formula written out here in numpy and its state's checks (fast: the C mutation driver's selection,
tests/c_mutation.py; the closed loop is tests/test_peak_feedback_closed_loop.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.estimation.peak_feedback import HopPeakFeedback, PeakFeedbackSettings

THRESHOLD = 1500.0
T_S = 1e-3


def hop_signals(peaks: list[float], period: int = 400, pulse: int = 40,
                rest_force: float = 300.0) -> tuple[np.ndarray, np.ndarray]:
    """(tendon force [N], excitation [1]) of hops with the given peaks: a pulse at each hop's
    start, a raised-cosine force bump peaking mid-hop, and one more onset after the last hop."""
    force, excitation = [], []
    for peak in [*peaks, rest_force]:
        k = np.arange(period)
        bump = 0.5 * (1.0 - np.cos(2.0 * np.pi * k / period))
        force.append(rest_force + (peak - rest_force) * bump)
        excitation.append(np.where(k < pulse, 0.9, 0.0))
    return np.concatenate(force), np.concatenate(excitation)


def expected_margins(force: np.ndarray, excitation: np.ndarray, commands: np.ndarray,
                     s: PeakFeedbackSettings, threshold: float, noise: float = 0.0) -> list[float]:
    """The margin after each hop, by the rule of hop_peak_feedback.h written out again."""
    average = np.array([force[max(0, i - s.window + 1):i + 1].mean() for i in range(force.size)])
    onsets = [i for i in range(force.size)
              if excitation[i] > s.onset_excitation
              and (i == 0 or excitation[i - 1] < s.rest_excitation)]
    band = s.dead_band * threshold + s.noise_sigmas * noise / math.sqrt(s.window)
    margin, margins = 0.0, []
    for hop, (start, stop) in enumerate(zip(onsets[:-1], onsets[1:], strict=True)):
        if hop < s.ignored_hops:      # from standing: it teaches nothing
            margins.append(margin)
            continue
        peak = average[start:stop].max()
        impulse = commands[start:stop].sum() * T_S
        excess = peak - threshold
        if excess > band:
            margin += s.rise_gain * (excess - band)
        elif excess < -band and impulse >= s.assisted_impulse:
            margin += s.fall_gain * (excess + band)
        margin = min(max(margin, 0.0), s.max_margin * threshold)
        margins.append(margin)
    return margins




def margin_after_each_hop(feedback: HopPeakFeedback, force, excitation, commands,
                          period: int = 400) -> list[float]:
    """The margin right after each hop's end (the next onset), sample by sample through C."""
    after = []
    for i, (f, e, u) in enumerate(zip(force, excitation, commands, strict=True)):
        feedback.update(THRESHOLD, f, e)
        feedback.record(u)
        if i % period == 0 and i > 0:
            after.append(feedback.margin)
    return after


#: hop 0 starts from standing and teaches nothing (PeakFeedbackSettings.ignored_hops)
FIRST = 2100.0


@pytest.mark.parametrize("peaks, assisted", [
    ([FIRST, 1600.0, 1560.0, 1480.0, 1400.0, 1530.0], True),   # above, then under, assisted
    ([FIRST, 1600.0, 1560.0, 1480.0, 1400.0, 1530.0], False),  # under, unassisted: m kept
    ([FIRST, 2400.0, 2400.0, 2400.0], True),                   # clipped at max_margin F_max
    ([FIRST, 1504.0, 1496.0, 1505.0], True),                   # within the dead band: nothing
])
def test_margin_follows_the_rule_written_out(peaks, assisted):
    settings = PeakFeedbackSettings()
    force, excitation = hop_signals(peaks)
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0) if assisted \
        else np.zeros(force.size)
    feedback = HopPeakFeedback(T_S, settings)
    got = margin_after_each_hop(feedback, force, excitation, commands)
    want = expected_margins(force, excitation, commands, settings, THRESHOLD)
    assert got == pytest.approx(want, abs=1e-9)
    # the cases move the margin, except the one within the dead band; never after hop 0
    assert want[0] == 0.0
    assert (max(want) > 0.0) == (peaks[1] > 1510.0)


def test_unassisted_hops_under_the_threshold_never_lower_the_margin():
    feedback = HopPeakFeedback(T_S)
    force, excitation = hop_signals([FIRST, 1650.0, 1300.0, 1200.0])
    margins = margin_after_each_hop(feedback, force, excitation, np.zeros(force.size))
    assert margins[0] == 0.0 and margins[1] > 100.0
    assert margins[1] == margins[2] == margins[3]


def test_the_first_hop_teaches_nothing_unless_asked():
    force, excitation = hop_signals([1800.0, 1500.0])
    zeros = np.zeros(force.size)
    default = HopPeakFeedback(T_S)
    assert margin_after_each_hop(default, force, excitation, zeros)[0] == 0.0
    every = HopPeakFeedback(T_S, PeakFeedbackSettings(ignored_hops=0))
    assert margin_after_each_hop(every, force, excitation, zeros)[0] > 250.0


def test_the_dead_band_grows_with_the_force_noise():
    settings = PeakFeedbackSettings()
    force, excitation = hop_signals([FIRST, 1530.0])
    quiet, noisy = HopPeakFeedback(T_S, settings), HopPeakFeedback(T_S, settings)
    noisy.set_force_noise(18.0)
    zeros = np.zeros(force.size)
    assert margin_after_each_hop(quiet, force, excitation, zeros)[1] == pytest.approx(
        expected_margins(force, excitation, zeros, settings, THRESHOLD)[1], abs=1e-9)
    assert margin_after_each_hop(noisy, force, excitation, zeros)[1] == pytest.approx(
        expected_margins(force, excitation, zeros, settings, THRESHOLD, noise=18.0)[1],
        abs=1e-9)
    assert noisy.margin < quiet.margin


def test_a_non_finite_measurement_is_skipped():
    force, excitation = hop_signals([FIRST, 1600.0, 1600.0])
    clean, holed = HopPeakFeedback(T_S), HopPeakFeedback(T_S)
    zeros = np.zeros(force.size)
    margin_after_each_hop(clean, force, excitation, zeros)
    holed_force = force.copy()
    holed_force[50] = math.nan       # early in the hop, far from its peak
    for f, e in zip(holed_force, excitation, strict=True):
        holed.update(THRESHOLD, f, e)
    assert math.isfinite(holed.margin) and holed.margin == pytest.approx(clean.margin, abs=1e-9)


def test_snapshot_round_trip_and_a_tampered_state_is_refused():
    feedback = HopPeakFeedback(T_S)
    force, excitation = hop_signals([FIRST, 1600.0, 1550.0])
    margin_after_each_hop(feedback, force, excitation, np.zeros(force.size))
    saved = feedback.snapshot()
    feedback.reset()
    assert feedback.margin == 0.0
    feedback.restore(saved, THRESHOLD)
    assert feedback.margin > 0.0 and bytes(feedback.snapshot()) == bytes(saved)
    bad = saved.copy()
    bad.view(np.float64)[16 + 2] = 0.9 * THRESHOLD   # margin above max_margin F_max
    with pytest.raises(ValueError, match="peak feedback state"):
        feedback.restore(bad, THRESHOLD)
    assert bytes(feedback.snapshot()) == bytes(saved)


@pytest.mark.parametrize("field, value", [("rise_gain", 0.0), ("fall_gain", 1.5),
                                          ("window", 17), ("rest_excitation", 0.5),
                                          ("ignored_hops", -1),
                                          ("max_margin", -0.1)])
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        PeakFeedbackSettings(**{field: value})
