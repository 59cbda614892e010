"""The hop-to-hop peak feedback (controller/clib/csrc/hop_peak_feedback.h): its rule against the
formula written out here in numpy and its state's checks (fast: the C mutation driver's selection,
tests/c_mutation.py; the closed loop is tests/test_peak_feedback_closed_loop.py)."""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from controller.estimation.peak_feedback import (
    MAX_WINDOW,
    CSettings,
    CStateFields,
    HopPeakFeedback,
    PeakFeedbackSettings,
    c_functions,
)
from tests.c_sanitized import run_sanitized
from tests.settings_ranges import JUST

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
    """The margin after each hop, by the rule of hop_peak_feedback.h written out again, from
    the start that a calibration with the force noise ``noise`` [N] gives."""
    average = np.array([force[max(0, i - s.window + 1):i + 1].mean() for i in range(force.size)])
    onsets = [i for i in range(force.size)
              if excitation[i] > s.onset_excitation
              and (i == 0 or excitation[i - 1] < s.rest_excitation)]
    band = s.dead_band * threshold + s.noise_sigmas * noise / math.sqrt(s.window)
    margin = min(s.noise_margin * noise, s.max_noise_margin * threshold)
    margins = []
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
    settings = PeakFeedbackSettings(noise_margin=0.0)    # the band alone, no start
    force, excitation = hop_signals([FIRST, 1530.0])
    quiet, noisy = HopPeakFeedback(T_S, settings), HopPeakFeedback(T_S, settings)
    noisy.calibrate(THRESHOLD, 18.0)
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
    with pytest.raises(ValueError, match=REFUSED_STATE):
        feedback.restore(bad, THRESHOLD)
    assert bytes(feedback.snapshot()) == bytes(saved)


#: The whole message of a refused restore (anchored: a changed message fails).
REFUSED_STATE = (r"^peak feedback state: a count, an index or the margin is outside its limits "
                 r"\(allowed: a snapshot of this mechanism\)$")

def _out_of_range(field: str, value, allowed: str) -> tuple:
    return field, value, {}, f"{field} = {value!r} is out of range (allowed: {allowed})"


@pytest.mark.parametrize("field, value, others, refusal", [
    ("rise_gain", 1e-9, {}, None), ("rise_gain", 1.0, {}, None),
    _out_of_range("rise_gain", 0.0, "(0, 1]"), _out_of_range("rise_gain", 1.0 + JUST, "(0, 1]"),
    ("fall_gain", 0.0, {}, None), ("fall_gain", 1.0, {}, None),
    _out_of_range("fall_gain", -JUST, "[0, 1]"), _out_of_range("fall_gain", 1.0 + JUST, "[0, 1]"),
    ("max_margin", 0.0, {"max_noise_margin": 0.0}, None), ("max_margin", 0.5, {}, None),
    _out_of_range("max_margin", -JUST, "[0, 0.5]"),
    _out_of_range("max_margin", 0.5 + JUST, "[0, 0.5]"),
    ("dead_band", 0.0, {}, None), ("dead_band", 0.5, {}, None),
    _out_of_range("dead_band", -JUST, "[0, 0.5]"),
    _out_of_range("dead_band", 0.5 + JUST, "[0, 0.5]"),
    ("noise_sigmas", 0.0, {}, None), ("noise_sigmas", 100.0, {}, None),
    _out_of_range("noise_sigmas", -JUST, "[0, 100]"),
    _out_of_range("noise_sigmas", 100.0 * (1.0 + JUST), "[0, 100]"),
    ("noise_margin", 0.0, {}, None), ("noise_margin", 100.0, {}, None),
    _out_of_range("noise_margin", -JUST, "[0, 100]"),
    _out_of_range("noise_margin", 100.0 * (1.0 + JUST), "[0, 100]"),
    ("max_noise_margin", 0.0, {}, None), ("max_noise_margin", 0.2, {}, None),
    _out_of_range("max_noise_margin", -JUST, "[0, 0.2]"),
    _out_of_range("max_noise_margin", 0.2 * (1.0 + JUST), "[0, 0.2]"),
    ("onset_excitation", 1e-9, {"rest_excitation": 0.0}, None),
    ("onset_excitation", 1.0, {}, None),
    ("onset_excitation", 0.0, {"rest_excitation": 0.0},
     "onset_excitation = 0.0 is out of range (allowed: (0, 1])"),
    _out_of_range("onset_excitation", 1.0 + JUST, "(0, 1]"),
    ("rest_excitation", 0.0, {}, None), ("rest_excitation", 0.2, {}, None),
    _out_of_range("rest_excitation", -JUST, "[0, 0.2]"),
    _out_of_range("rest_excitation", 0.2 * (1.0 + JUST), "[0, 0.2]"),
    ("assisted_impulse", 0.0, {}, None), ("assisted_impulse", 1e6, {}, None),
    _out_of_range("assisted_impulse", -JUST, "[0, 1e+06] N s"),
    _out_of_range("assisted_impulse", 1e6 * (1.0 + JUST), "[0, 1e+06] N s"),
    ("window", 1, {}, None), ("window", 16, {}, None),
    ("window", 0, {}, "window = 0 (allowed: an integer in 1..16)"),
    ("window", 17, {}, "window = 17 (allowed: an integer in 1..16)"),
    ("window", True, {}, "window = True (allowed: an integer in 1..16)"),
    ("window", 2.5, {}, "window = 2.5 (allowed: an integer in 1..16)"),
    ("ignored_hops", 0, {}, None), ("ignored_hops", 1000, {}, None),
    ("ignored_hops", -1, {}, "ignored_hops = -1 (allowed: an integer in 0..1000)"),
    ("ignored_hops", 1001, {}, "ignored_hops = 1001 (allowed: an integer in 0..1000)"),
    ("ignored_hops", False, {}, "ignored_hops = False (allowed: an integer in 0..1000)"),
    ("ignored_hops", 0.5, {}, "ignored_hops = 0.5 (allowed: an integer in 0..1000)"),
])
def test_the_settings_keep_their_documented_ranges_and_name_what_they_refuse(field, value, others,
                                                                              refusal):
    """Each setting at both ends of its range (the docstring's) and just past each: accepted,
    or refused with the whole message (the name, the value and the allowed range, its unit)."""
    if refusal is None:
        assert getattr(PeakFeedbackSettings(**{field: value}, **others), field) == value
    else:
        with pytest.raises(ValueError) as refused:
            PeakFeedbackSettings(**{field: value}, **others)
        assert str(refused.value) == refusal


@pytest.mark.parametrize("field, value", [("rise_gain", 0.0), ("fall_gain", 1.5),
                                          ("window", 17), ("rest_excitation", 0.5),
                                          ("ignored_hops", -1),
                                          ("max_margin", -0.1)])
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        PeakFeedbackSettings(**{field: value})


# The C checks themselves (the binding's settings refuse most of these first, so they are driven
# here through the C structs): each documented range (PeakFeedbackSettings' docstring and
# checks, hop_peak_feedback.h) at its ends and just outside them.

def c_settings(**fields) -> CSettings:
    """The default settings' C struct (T_s = 1 ms) with ``fields`` replaced."""
    s = PeakFeedbackSettings()
    values = {"rise_gain": s.rise_gain, "fall_gain": s.fall_gain, "max_margin": s.max_margin,
              "dead_band": s.dead_band, "noise_sigmas": s.noise_sigmas,
              "onset_excitation": s.onset_excitation, "rest_excitation": s.rest_excitation,
              "assisted_impulse": s.assisted_impulse, "sample_time": T_S,
              "noise_margin": s.noise_margin, "max_noise_margin": s.max_noise_margin,
              "window": s.window, "ignored_hops": s.ignored_hops}
    return CSettings(**{**values, **fields})


@pytest.mark.parametrize("fields, accepted", [
    ({}, True),
    ({"rise_gain": 0.0}, False), ({"rise_gain": 1e-3}, True), ({"rise_gain": 1.0}, True),
    ({"rise_gain": 1.0 + JUST}, False), ({"rise_gain": math.nan}, False),
    ({"fall_gain": 0.0}, True), ({"fall_gain": -JUST}, False), ({"fall_gain": 1e-3}, True),
    ({"fall_gain": 1.0}, True), ({"fall_gain": 1.0 + JUST}, False),
    ({"max_margin": 0.0, "max_noise_margin": 0.0}, True), ({"max_margin": -JUST}, False),
    ({"max_margin": 1e-3, "max_noise_margin": 1e-3}, True),
    ({"max_margin": 0.5}, True), ({"max_margin": 0.5 + JUST}, False),
    ({"dead_band": 0.0}, True), ({"dead_band": -JUST}, False), ({"dead_band": 1e-3}, True),
    ({"dead_band": 0.5}, True), ({"dead_band": 0.5 + JUST}, False),
    ({"noise_sigmas": 0.0}, True), ({"noise_sigmas": -JUST}, False),
    ({"noise_sigmas": 1e-3}, True), ({"noise_sigmas": 100.0}, True),
    ({"noise_sigmas": 100.0 * (1.0 + JUST)}, False), ({"noise_sigmas": math.inf}, False),
    ({"onset_excitation": 1e-3, "rest_excitation": 0.0}, True),
    ({"onset_excitation": 0.0, "rest_excitation": 0.0}, False),
    ({"onset_excitation": -JUST, "rest_excitation": 0.0}, False),
    ({"onset_excitation": 1.0}, True), ({"onset_excitation": 1.0 + JUST}, False),
    ({"onset_excitation": math.nan}, False),
    ({"rest_excitation": 0.0}, True), ({"rest_excitation": -JUST}, False),
    ({"rest_excitation": 1e-3}, True), ({"rest_excitation": 0.2}, True),
    ({"rest_excitation": 0.2 * (1.0 + JUST)}, False),
    ({"assisted_impulse": 0.0}, True), ({"assisted_impulse": -JUST}, False),
    ({"assisted_impulse": 1e-3}, True), ({"assisted_impulse": 1e6}, True),
    ({"assisted_impulse": 1e6 * (1.0 + JUST)}, False),
    ({"sample_time": 0.0}, False), ({"sample_time": 0.9e-6}, False),
    ({"sample_time": 1e-6}, True), ({"sample_time": 1.5e-6}, True), ({"sample_time": 1.0}, True),
    ({"sample_time": 1.0 + JUST}, False), ({"sample_time": math.inf}, False),
    ({"noise_margin": 0.0}, True), ({"noise_margin": -JUST}, False),
    ({"noise_margin": 100.0}, True), ({"noise_margin": 100.0 * (1.0 + JUST)}, False),
    ({"noise_margin": math.nan}, False),
    ({"max_noise_margin": 0.0}, True), ({"max_noise_margin": -JUST}, False),
    ({"max_noise_margin": 0.2}, True), ({"max_noise_margin": 0.2 * (1.0 + JUST)}, False),
    ({"max_noise_margin": 0.3, "max_margin": 0.3}, True),
    ({"max_noise_margin": 0.3, "max_margin": 0.3 * (1.0 - JUST)}, False),
    ({"max_noise_margin": math.inf}, False),
    ({"window": 0}, False), ({"window": 1}, True), ({"window": MAX_WINDOW}, True),
    ({"window": MAX_WINDOW + 1}, False),
    ({"ignored_hops": -1}, False), ({"ignored_hops": 0}, True), ({"ignored_hops": 1000}, True),
    ({"ignored_hops": 1001}, False),
])
def test_the_c_settings_check_keeps_the_documented_ranges(fields, accepted):
    settings = c_settings(**fields)
    assert (c_functions()["check_settings"](ctypes.addressof(settings)) == 0) == accepted


def learned_state() -> tuple[HopPeakFeedback, bytes]:
    """A feedback (the defaults: window 5, one ignored hop) three hops in, a margin learned and a
    commanded impulse counted: its snapshot."""
    feedback = HopPeakFeedback(T_S)
    force, excitation = hop_signals([FIRST, 1600.0, 1550.0])
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0)
    margin_after_each_hop(feedback, force, excitation, commands)
    return feedback, bytes(feedback.snapshot())


LARGEST = PeakFeedbackSettings().max_margin * THRESHOLD   # max_margin F_max [N]


@pytest.mark.parametrize("field, value, accepted", [
    ("count", -1, False), ("count", 0, True), ("count", 5, True), ("count", 6, False),
    ("next", -1, False), ("next", 0, True), ("next", 4, True), ("next", 5, False),
    ("next", 6, False), ("next", MAX_WINDOW, False), ("count", MAX_WINDOW, False),
    ("peak", math.nan, False), ("peak", math.inf, False), ("peak", -math.inf, True),
    ("peak", 1600.0, True),
    ("impulse", -JUST, False), ("impulse", 0.0, True), ("impulse", 1e9, True),
    ("impulse", 1e9 * (1.0 + JUST), False), ("impulse", math.nan, False),
    ("force_noise", -JUST, False), ("force_noise", 0.0, True), ("force_noise", 1e9, True),
    ("force_noise", 1e9 * (1.0 + JUST), False), ("force_noise", math.nan, False),
    ("margin", -JUST, False), ("margin", 0.0, True), ("margin", LARGEST, True),
    ("margin", LARGEST * (1.0 + JUST), False), ("margin", math.nan, False),
    ("in_pulse", -1, False), ("in_pulse", 0, True), ("in_pulse", 1, True),
    ("in_pulse", 2, False),
    ("hops", -1, False), ("hops", 0, True), ("hops", 1, True), ("hops", 2, False),
])
def test_a_restored_state_keeps_the_documented_ranges(field, value, accepted):
    """hop_peak_feedback.h's state: counts and indices within the window, hops up to
    ignored_hops, a finite peak or -inf (no hop), impulse and noise in [0, 1e9], the margin in
    [0, max_margin F_max], in_pulse a flag; a refused one leaves the state as it was."""
    feedback, saved = learned_state()
    state = CStateFields.from_buffer_copy(saved)
    assert state.count == 5 and state.hops == 1 and state.impulse > 0.0 and state.margin > 0.0
    setattr(state, field, value)
    feedback.reset()
    if accepted:
        feedback.restore(bytes(state), THRESHOLD)
        assert bytes(feedback.snapshot()) == bytes(state)
    else:
        with pytest.raises(ValueError, match=REFUSED_STATE):
            feedback.restore(bytes(state), THRESHOLD)
        assert CStateFields.from_buffer_copy(bytes(feedback.snapshot())).margin == 0.0


@pytest.mark.parametrize("slot, value", [(0, math.nan), (4, math.inf), (2, -math.inf)])
def test_a_restored_state_with_a_non_finite_force_in_its_average_is_refused(slot, value):
    feedback, saved = learned_state()
    state = CStateFields.from_buffer_copy(saved)
    state.recent[slot] = value
    with pytest.raises(ValueError, match=REFUSED_STATE):
        feedback.restore(bytes(state), THRESHOLD)
    assert bytes(feedback.snapshot()) == saved


def test_an_infinite_margin_is_refused_even_against_an_infinite_threshold():
    """The margin is a force [N]: finite whatever threshold it is checked against."""
    feedback, saved = learned_state()
    state = CStateFields.from_buffer_copy(saved)
    state.margin = math.inf
    with pytest.raises(ValueError, match=REFUSED_STATE):
        feedback.restore(bytes(state), math.inf)


@pytest.mark.parametrize("force_noise, force_threshold, accepted", [
    (0.0, THRESHOLD, True), (18.0, THRESHOLD, True), (1e9, THRESHOLD, True),
    (-JUST, THRESHOLD, False), (-18.0, THRESHOLD, False), (1e9 * (1.0 + JUST), THRESHOLD, False),
    (math.nan, THRESHOLD, False), (math.inf, THRESHOLD, False), (-math.inf, THRESHOLD, False),
    (18.0, 0.0, True), (18.0, 1e9, True), (18.0, -JUST, False), (18.0, 1e9 * (1.0 + JUST), False),
    (18.0, math.nan, False), (18.0, math.inf, False)])
def test_calibrate_takes_a_finite_noise_and_threshold_and_refuses_the_rest(
        force_noise, force_threshold, accepted):
    feedback, saved = learned_state()
    if accepted:
        feedback.calibrate(force_threshold, force_noise)
        assert CStateFields.from_buffer_copy(bytes(feedback.snapshot())).force_noise == force_noise
    else:
        with pytest.raises(ValueError, match="force_noise"):
            feedback.calibrate(force_threshold, force_noise)
        assert bytes(feedback.snapshot()) == saved


@pytest.mark.parametrize("fields, noise, start", [
    ({}, 0.0, 0.0),                                        # exact measurements: no margin
    ({}, 2.5, 30.0),                                       # 12 x 2.5 N, under the cap
    ({}, 9.0, 75.0),                                       # 108 N capped at 0.05 x 1500 N
    ({"noise_margin": 0.0}, 9.0, 0.0),
    ({"noise_margin": 3.0, "max_noise_margin": 0.2}, 9.0, 27.0),
    ({"max_noise_margin": 0.0}, 9.0, 0.0),
])
def test_calibration_starts_the_margin_at_a_multiple_of_the_noise_capped(fields, noise, start):
    """m_0 = min(noise_margin sigma_F, max_noise_margin F_max), by hand."""
    feedback = HopPeakFeedback(T_S, PeakFeedbackSettings(**fields))
    feedback.calibrate(THRESHOLD, noise)
    assert feedback.margin == pytest.approx(start, abs=1e-12)


def test_calibration_never_lowers_a_learned_margin():
    """A margin hops taught (learned_state: 92.5 N) above the start stays; below, it is raised."""
    feedback, _ = learned_state()
    learned = feedback.margin
    assert learned > 75.0
    feedback.calibrate(THRESHOLD, 2.5)                     # start 30 N < learned
    assert feedback.margin == learned
    small = HopPeakFeedback(T_S, PeakFeedbackSettings(max_noise_margin=0.2))
    small.calibrate(THRESHOLD, 1.0)                        # 12 N
    small.calibrate(THRESHOLD, 20.0)                       # 240 N: raised
    assert small.margin == pytest.approx(240.0, abs=1e-12)


def test_update_says_when_a_hop_ended_and_the_margin_changed():
    """1 exactly at the onsets after which the margin is another, else 0 (hop_peak_feedback.h,
    the C function's return; the binding's bool is the same)."""
    force, excitation = hop_signals([FIRST, 1600.0, 1560.0, 1503.0, 1400.0, 2400.0, 2400.0])
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0)
    feedback = HopPeakFeedback(T_S)
    said, moved = [], []
    for f, e, u in zip(force, excitation, commands, strict=True):
        before = feedback.margin
        said.append(c_functions()["update"](*feedback.c_arguments, THRESHOLD, f, e))
        moved.append(int(feedback.margin != before))
        feedback.record(u)
    assert said == moved
    # hops 1, 2, 4, 5 move it (hop 3 is in the dead band; hop 6 is clipped at max_margin F_max)
    assert [i // 400 for i, s in enumerate(said) if s] == [2, 3, 5, 6]


def test_the_impulse_counts_the_positive_finite_commands_of_the_hop_only():
    """Commands before the first onset (no hop), negative or non-finite ones add nothing; the
    others add command T_s [N s], and an onset starts the next hop's impulse from 0."""
    feedback = HopPeakFeedback(T_S)
    for command in (800.0, 900.0):                 # standing: no hop yet
        feedback.update(THRESHOLD, 300.0, 0.0)
        feedback.record(command)
    assert CStateFields.from_buffer_copy(bytes(feedback.snapshot())).impulse == 0.0
    feedback.update(THRESHOLD, 300.0, 0.9)          # an onset
    for command in (400.0, -300.0, -0.5, math.nan, math.inf, 0.0, 0.05, 250.0):
        feedback.record(command)
    assert CStateFields.from_buffer_copy(bytes(feedback.snapshot())).impulse == pytest.approx(
        (400.0 + 0.05 + 250.0) * T_S, rel=1e-15)
    feedback.update(THRESHOLD, 300.0, 0.0)          # re-armed
    feedback.update(THRESHOLD, 300.0, 0.9)          # the next onset
    assert CStateFields.from_buffer_copy(bytes(feedback.snapshot())).impulse == 0.0


@pytest.mark.parametrize("fields, noise", [
    ({"window": 1}, 0.0), ({"window": 3, "rise_gain": 0.5}, 0.0),
    ({"window": MAX_WINDOW}, 25.0), ({"ignored_hops": 0, "fall_gain": 1.0}, 0.0),
    ({"ignored_hops": 2, "dead_band": 0.0}, 0.0), ({"fall_gain": 0.0}, 8.0),
    ({"max_margin": 0.08}, 0.0),
    ({"assisted_impulse": 0.8, "noise_sigmas": 0.0}, 30.0),
    ({"noise_margin": 2.0, "max_noise_margin": 0.1}, 25.0),
    ({"noise_margin": 0.0}, 25.0), ({"max_noise_margin": 0.0}, 30.0),
])
def test_margin_follows_the_rule_written_out_for_other_settings(fields, noise):
    """The window, the gains, the ignored hops, the dead band and the assisted impulse each
    away from their defaults, against the same numpy rule (a noisy, sharp-peaked force: a
    moving average of another length has another peak)."""
    settings = PeakFeedbackSettings(**fields)
    peaks = [FIRST, 1620.0, 1580.0, 1450.0, 1380.0, 1530.0, 1700.0, 1420.0]
    force, excitation = hop_signals(peaks)
    force = force + np.random.default_rng(3).normal(0.0, 20.0, force.size)
    hop = np.arange(force.size) // 400
    # 0.8 N s on even hops, 0.5 N s (= assisted_impulse by default) on odd ones
    commands = np.where(np.arange(force.size) % 400 == 150, np.where(hop % 2 == 0, 800.0, 500.0),
                        0.0)
    feedback = HopPeakFeedback(T_S, settings)
    feedback.calibrate(THRESHOLD, noise)
    got = margin_after_each_hop(feedback, force, excitation, commands)
    want = expected_margins(force, excitation, commands, settings, THRESHOLD, noise)
    assert got == pytest.approx(want, abs=1e-9)
    assert len({round(m, 6) for m in want}) >= 3, want     # the margin moves more than once


def margins_by_sample(feedback: HopPeakFeedback, force, excitation, commands) -> np.ndarray:
    """The margin after every sample, through C."""
    out = []
    for f, e, u in zip(force, excitation, commands, strict=True):
        feedback.update(THRESHOLD, f, e)
        feedback.record(u)
        out.append(feedback.margin)
    return np.array(out)


def test_standing_before_the_first_hop_counts_no_hop():
    """Samples before the first onset are no hop: the margins are those of the hops alone."""
    peaks = [FIRST, 1600.0, 1400.0, 1620.0]
    force, excitation = hop_signals(peaks)
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0)
    standing = 150
    padded = [np.concatenate([np.full(standing, value), signal]) for value, signal in
              ((300.0, force), (0.0, excitation), (900.0, commands))]
    got = margins_by_sample(HopPeakFeedback(T_S), *padded)[standing + 400::400]
    want = expected_margins(force, excitation, commands, PeakFeedbackSettings(), THRESHOLD)
    assert got == pytest.approx(want, abs=1e-9)
    assert want[1] > 0.0 and want[2] < want[1]


def test_the_excitation_must_cross_the_onset_and_rest_levels_not_touch_them():
    """A hop starts when e rises *above* onset_excitation and the onset re-arms when e falls
    *below* rest_excitation (hop_peak_feedback.h): a pulse that only reaches the onset level
    starts no hop, a rest at the rest level re-arms nothing."""
    s = PeakFeedbackSettings()
    force, excitation = hop_signals([FIRST, 1600.0, 1600.0, 1600.0])
    commands = np.zeros(force.size)
    touching = excitation.copy()
    touching[400:440] = s.onset_excitation          # hop 1's pulse only reaches the level
    assert margin_after_each_hop(HopPeakFeedback(T_S), force, touching, commands)[1] == 0.0
    resting = excitation.copy()
    resting[840:1200] = s.rest_excitation            # after hop 2's pulse e rests at the level
    clean = margin_after_each_hop(HopPeakFeedback(T_S), force, excitation, commands)
    held = margin_after_each_hop(HopPeakFeedback(T_S), force, resting, commands)
    assert clean[1] > 0.0 and clean[2] > clean[1]
    # hop 3's onset is not armed: hops 2 and 3 are one hop, learned once at hop 4's onset
    assert held[1] == clean[1] and held[2] == clean[1] and held[3] == clean[2]


def test_a_sample_with_a_non_finite_value_is_skipped_whole():
    """hop_peak_feedback.h: a sample whose force or excitation is not finite is skipped, the
    force and the excitation both: the margins are those of the signals without that sample
    (at a hop's onset, the onset moves to the next sample; a force spike with an unknown
    excitation does not count)."""
    force, excitation = hop_signals([FIRST, 1600.0, 1600.0])
    commands = np.zeros(force.size)

    def final_margin(f, e) -> float:
        return margins_by_sample(HopPeakFeedback(T_S), f, e, np.zeros(f.size))[-1]

    for sample, bad_force, bad_excitation in ((400, math.nan, 0.9),    # hop 1's onset
                                              (600, 2500.0, math.nan),  # a spike at its peak
                                              (600, math.inf, 0.0)):
        holed_force, holed_excitation = force.copy(), excitation.copy()
        holed_force[sample], holed_excitation[sample] = bad_force, bad_excitation
        without = final_margin(np.delete(force, sample), np.delete(excitation, sample))
        assert without > 0.0
        assert final_margin(holed_force, holed_excitation) == pytest.approx(without, abs=1e-9)
    spiked = force.copy()
    spiked[600] = 2500.0
    assert final_margin(spiked, excitation) > without + 50.0      # a spike that counts
    assert margin_after_each_hop(HopPeakFeedback(T_S), force, excitation, commands)[1] > 0.0


@pytest.mark.parametrize("window", [5, MAX_WINDOW])
def test_every_snapshot_restores_standing_in_a_pulse_and_between_hops(window):
    """A snapshot is the state's bytes; whenever it is taken (standing with a full window and
    no hop yet, in a pulse, between pulses) restoring it gives back the same bytes and the same
    margins afterwards."""
    settings = PeakFeedbackSettings(window=window)
    force, excitation = hop_signals([FIRST, 1600.0, 1560.0])
    standing = 2 * window
    force = np.concatenate([np.full(standing, 300.0), force])
    excitation = np.concatenate([np.zeros(standing), excitation])
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0)
    reference = margins_by_sample(HopPeakFeedback(T_S, settings), force, excitation, commands)
    for cut in (standing, standing + 420, standing + 600, standing + 820):
        feedback = HopPeakFeedback(T_S, settings)
        margins_by_sample(feedback, force[:cut], excitation[:cut], commands[:cut])
        saved = feedback.snapshot()
        restored = HopPeakFeedback(T_S, settings)
        restored.restore(saved, THRESHOLD)
        assert bytes(restored.snapshot()) == bytes(saved)
        rest = margins_by_sample(restored, force[cut:], excitation[cut:], commands[cut:])
        assert rest == pytest.approx(reference[cut:], abs=1e-9)
    assert reference[-1] > 0.0


def test_the_c_source_runs_clean_under_the_sanitizers(tmp_path):
    """The longest window (a loop one past the ring or before it reads another member or
    outside the struct: no result the binding sees need change), standing, then hops with the
    state checked after every sample, under AddressSanitizer/UBSan (tests/c_drivers/
    hop_peak_feedback.c); its final margin is the numpy rule's."""
    done = run_sanitized("hop_peak_feedback", ["hop_peak_feedback.c"], tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]
    settings = PeakFeedbackSettings(window=MAX_WINDOW)
    force, excitation = hop_signals([FIRST, 1600.0, 1560.0, 1480.0, 1400.0, 1530.0])
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0)
    want = expected_margins(force, excitation, commands, settings, THRESHOLD)
    assert want[-1] > 0.0 and max(want) > want[-1]
    assert float(done.stdout) == pytest.approx(want[-1], abs=1e-9)


def flat_hops(peaks: list[float], period: int = 400, pulse: int = 40,
              rest_force: float = 300.0) -> tuple[np.ndarray, np.ndarray]:
    """(tendon force [N], excitation [1]) of hops whose force is ``rest_force`` but for a
    plateau at the hop's peak in mid-hop (so the moving average's peak is the peak itself), a
    pulse at each start, and one more onset after the last hop."""
    force, excitation = [], []
    for peak in [*peaks, rest_force]:
        k = np.arange(period)
        force.append(np.where((k >= 100) & (k < 300), peak, rest_force))
        excitation.append(np.where(k < pulse, 0.9, 0.0))
    return np.concatenate(force), np.concatenate(excitation)


def test_the_margin_is_clipped_at_zero_and_a_small_one_is_kept():
    """The header's clip(., 0, max_margin F_max) from below, by hand with the defaults (dead
    band D = 0.005 x 1500 = 7.5 N, rise 1, fall 0.3, every hop assisted): +10 N; a fall of
    0.3 x 35 N = 10.5 N to -0.5 N, clipped to 0; +0.05 N, kept; a fall of 60 N, clipped to 0;
    +10 N again."""
    band = 7.5
    peaks = [FIRST, THRESHOLD + band + 10.0, THRESHOLD - band - 35.0, THRESHOLD + band + 0.05,
             THRESHOLD - band - 200.0, THRESHOLD + band + 10.0]
    force, excitation = flat_hops(peaks)
    commands = np.where(np.arange(force.size) % 400 == 150, 800.0, 0.0)
    got = margin_after_each_hop(HopPeakFeedback(T_S), force, excitation, commands)
    assert got == pytest.approx([0.0, 10.0, 0.0, 0.05, 0.0, 10.0], abs=1e-9)
    assert got == pytest.approx(expected_margins(force, excitation, commands,
                                                 PeakFeedbackSettings(), THRESHOLD), abs=1e-9)


@pytest.mark.parametrize("tendon_force, excitation", [(math.nan, 0.9), (1600.0, math.inf)])
def test_a_skipped_sample_changes_no_margin_even_at_a_hop_end(tendon_force, excitation):
    """update's return for a non-finite sample is 0 (no hop ended, nothing changed), even
    where a finite one would end a hop and move the margin."""
    force, excitation_signal = hop_signals([FIRST, 1600.0])
    feedback = HopPeakFeedback(T_S)
    margins_by_sample(feedback, force[:800], excitation_signal[:800], np.zeros(800))
    saved = bytes(feedback.snapshot())
    assert c_functions()["update"](*feedback.c_arguments, THRESHOLD, tendon_force, excitation) == 0
    assert bytes(feedback.snapshot()) == saved
    assert feedback.update(THRESHOLD, force[800], excitation_signal[800]) is True


def test_a_hop_that_starts_from_a_slack_tendon_is_learned():
    """At a hop's onset the tendon may be slack (0 N): the hop's peak is still the largest
    moving average that follows, against the numpy rule."""
    force, excitation = hop_signals([FIRST, 1600.0, 1580.0], rest_force=0.0)
    commands = np.zeros(force.size)
    got = margin_after_each_hop(HopPeakFeedback(T_S), force, excitation, commands)
    want = expected_margins(force, excitation, commands, PeakFeedbackSettings(), THRESHOLD)
    assert got == pytest.approx(want, abs=1e-9)
    assert 0.0 < want[1] < want[2]
