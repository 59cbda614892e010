"""The force-velocity slope estimator in C (controller/clib/csrc/force_velocity_slope.c)
behind its Python binding (controller/estimation/slope.py): a snapshot continues bit for bit in
a fresh instance, the largest sizes are refused by name, non-finite and held inputs add nothing,
and the fit is the weighted least squares of the pairs it took."""

from __future__ import annotations

import ctypes
import functools
import math

import numpy as np
import pytest

from controller.estimation.slope import (
    MAX_MIN_SAMPLES,
    ForceVelocitySlopeEstimator,
    SlopeEstimatorSettings,
    max_span,
    slope_regressor_function,
)
from controller.nlp.formulation import MODEL_PARAMETER_NAMES, FormulationSettings
from controller.nmpc import NmpcController
from cosim.studies.mismatch.library import regression_plant
from fmu_src import hopping, leg
from fmu_src.fmi import state_format
from tests import hand_written_model as hw
from tests.c_sanitized import run_sanitized
from tests.hand_written_model import HandWrittenLeg
from tests.settings_ranges import check_range_case, range_cases
from tests.slope_state import SlopeState

SLOPE = FormulationSettings(force_velocity_slope_parameter=True)


@pytest.fixture(scope="module")
def controller():
    nmpc = NmpcController(SLOPE, deadline=None)
    yield nmpc
    nmpc.close()


@functools.cache
def _measurements() -> np.ndarray:
    """Unassisted hops of the regression plant (its small slope takes the estimate out of the
    deadband), as the controller measures them: [F_T N, L_MT m, V_MT m/s, a 1, e 1] per ms."""
    plant = regression_plant()
    trajectory = hopping.simulate_rk4(plant, 1.2)
    forces = np.array([leg.fiber_state_to_force_state(x, plant) for x in trajectory.states])
    return np.column_stack([forces, trajectory.excitation])


def _outputs(estimator: ForceVelocitySlopeEstimator, measurements, model) -> list[tuple]:
    return [(estimator.update(m, model), estimator.estimate, estimator.samples,
             estimator.last_regressor) for m in measurements]


def test_a_snapshot_restored_into_a_fresh_instance_continues_bit_for_bit(controller):
    measurements, model = _measurements(), controller.model_vector
    first = ForceVelocitySlopeEstimator(controller)
    _outputs(first, measurements[:480], model)   # mid-stance: the history holds a stance
    saved = first.snapshot()
    # through the FMU state format, as fmi2SerializeFMUstate stores it
    _, _, decoded = state_format.decode(state_format.encode("x", None, {"s": saved}))
    fresh = ForceVelocitySlopeEstimator(controller)
    fresh.restore(decoded["s"])
    assert fresh.slope == first.slope and fresh.samples == first.samples
    expected = _outputs(first, measurements[480:], model)
    assert _outputs(fresh, measurements[480:], model) == expected
    assert expected[-1][0] != first.nominal   # the estimate is in use: the state mattered


def test_the_largest_sizes_are_refused_by_name(controller):
    assert max_span() == 64
    longest = ForceVelocitySlopeEstimator(controller, SlopeEstimatorSettings(span=max_span()))
    _outputs(longest, _measurements()[:400], controller.model_vector)
    assert longest.samples > 0
    with pytest.raises(ValueError, match=r"span = 65 \(allowed: integer in \[1, 64\]\)"):
        SlopeEstimatorSettings(span=max_span() + 1)
    with pytest.raises(ValueError, match="min_samples"):
        SlopeEstimatorSettings(min_samples=MAX_MIN_SAMPLES + 1)
    SlopeEstimatorSettings(min_samples=MAX_MIN_SAMPLES)


def test_a_state_of_other_settings_or_corrupt_bytes_is_refused(controller):
    estimator = ForceVelocitySlopeEstimator(controller)
    _outputs(estimator, _measurements()[:300], controller.model_vector)
    before = estimator.snapshot()
    longer = ForceVelocitySlopeEstimator(controller, SlopeEstimatorSettings(span=10))
    _outputs(longer, _measurements()[:308], controller.model_vector)   # its ring at index 8
    with pytest.raises(ValueError, match="span = 5"):
        estimator.restore(longer.snapshot())
    with pytest.raises(ValueError, match="bytes"):
        estimator.restore({**before, "state": before["state"][:-1]})
    after = estimator.snapshot()   # a refused state leaves the estimator as it was
    assert after["state"].tobytes() == before["state"].tobytes()


def _mid_stance_state(controller) -> tuple[ForceVelocitySlopeEstimator, dict, SlopeState]:
    """An estimator mid-stance (its last sample added a pair), its snapshot and the snapshot's
    fields, the mirror checked against what the binding reads from the same bytes."""
    estimator = ForceVelocitySlopeEstimator(controller)
    _outputs(estimator, _measurements()[:480], controller.model_vector)
    saved = estimator.snapshot()
    fields = SlopeState.from_buffer_copy(saved["state"].tobytes())
    assert ctypes.sizeof(SlopeState) == saved["state"].size   # the header's layout
    span = estimator.settings.span
    assert (fields.length, fields.next, fields.has_regressor) == (span, 480 % span, 1)
    assert (fields.regressor_y, fields.regressor_phi) == estimator.last_regressor
    assert (fields.samples, fields.slope) == (estimator.samples, estimator.slope)
    assert list(fields.usable[:span]) == [1] * span and not any(fields.usable[span:])
    return estimator, saved, fields


_REFUSED_STATE = ("state: not a slope estimator's state with span = 5 "
                  "(allowed: a snapshot of one built alike)")


@pytest.mark.parametrize("field, slot, value, accepted", [
    ("has_regressor", None, -1, False), ("has_regressor", None, 2, False),
    ("has_regressor", None, 0, True), ("has_regressor", None, 1, True),
    ("usable", 0, 2, False), ("usable", 0, -1, False), ("usable", 0, 0, True),
    ("usable", 4, 2, False), ("usable", 63, -1, False), ("usable", 63, 1, True),
])
def test_a_restored_states_flags_are_zero_or_one(controller, field, slot, value, accepted):
    """force_velocity_slope.h: a restored state's flags (has_regressor, and usable in every one
    of the MAX_SPAN = 64 slots, the first and the last included) are 0 or 1; a forged snapshot
    with another value is refused with the binding's whole message and leaves the estimator as
    it was, one with 0 or 1 is taken byte for byte."""
    estimator, saved, fields = _mid_stance_state(controller)
    if slot is None:
        setattr(fields, field, value)
    else:
        getattr(fields, field)[slot] = value
    forged = {"state": np.frombuffer(bytes(fields), dtype=np.uint8), "theta": saved["theta"]}
    if accepted:
        estimator.restore(forged)
        assert estimator.snapshot()["state"].tobytes() == bytes(fields)
        if field == "has_regressor":   # the flag is the one the binding reads
            assert (estimator.last_regressor is not None) == bool(value)
        return
    with pytest.raises(ValueError) as refused:
        estimator.restore(forged)
    assert str(refused.value) == _REFUSED_STATE
    assert estimator.snapshot()["state"].tobytes() == saved["state"].tobytes()


def test_non_finite_inputs_add_nothing_and_keep_the_outputs_finite(controller):
    measurements, model = _measurements(), controller.model_vector
    estimator = ForceVelocitySlopeEstimator(controller, SlopeEstimatorSettings(deadband=0.0))
    _outputs(estimator, measurements[:440], model)
    bad_model = np.array(model, dtype=float)
    bad_model[MODEL_PARAMETER_NAMES.index("damping")] = np.nan   # y NaN, a f_L finite
    for k, m in enumerate(measurements[440:640]):   # a stance
        samples = estimator.samples
        m = m.copy()
        if k % 3 == 0:
            m[k // 3 % 4] = (np.nan, np.inf, -np.inf)[k // 3 % 3]   # every channel, each kind
            slope = estimator.update(m, model)
        elif k % 3 == 1:
            slope = estimator.update(m, bad_model)   # a model that gives no finite regressor
        else:
            slope = estimator.update(m, model)
            continue
        assert estimator.samples == samples and estimator.last_regressor is None
        assert np.isfinite(slope) and np.isfinite(estimator.estimate)
        assert 0.05 <= slope <= 10.0


def test_a_held_measurement_adds_no_pair(controller):
    measurements, model = _measurements(), controller.model_vector
    span = SlopeEstimatorSettings().span
    estimator = ForceVelocitySlopeEstimator(controller)
    _outputs(estimator, measurements[:480], model)
    assert estimator.last_regressor is not None   # mid-stance: every sample adds a pair
    samples = estimator.samples
    estimator.update(measurements[479], model)    # the same again: held
    assert estimator.samples == samples and estimator.last_regressor is None
    outputs = _outputs(estimator, measurements[480:480 + span + 1], model)
    # the held entry is the partner of the span-th sample after it: that one adds no pair
    added = [regressor is not None for *_, regressor in outputs]
    assert added == [True] * (span - 1) + [False, True]


def test_a_measurement_held_over_many_samples_adds_no_pair_on_any_repeat(controller):
    """A sensor that holds one value repeats it over many samples (the robustness study's stale
    window): each repeat equals the newest entry, which is itself a held one from the second
    repeat on, and the header's "a held, unchanged measurement has no force rate" holds for
    every repeat (the held test once compared only with a usable newest entry, so repeats 2, 4
    and 6 added pairs). After the hold, the span samples whose partners are repeats add none,
    the next one does."""
    measurements, model = _measurements(), controller.model_vector
    span = SlopeEstimatorSettings().span
    estimator = ForceVelocitySlopeEstimator(controller)
    _outputs(estimator, measurements[:480], model)
    samples = estimator.samples
    held = _outputs(estimator, np.repeat(measurements[479:480], 6, axis=0), model)
    assert [regressor for *_, regressor in held] == [None] * 6
    assert estimator.samples == samples
    after = _outputs(estimator, measurements[480:480 + span + 1], model)
    assert [regressor is not None for *_, regressor in after] == [False] * span + [True]


def test_the_fit_is_the_weighted_least_squares_of_its_pairs(controller):
    """theta minimises sum_k lambda^(n-k) (y_k - s phi_k - c)^2 + lambda^n |theta - theta_0|^2
    weighted by P_0^-1 (the prior), over the pairs the estimator reports."""
    settings = SlopeEstimatorSettings(forgetting_samples=50.0)
    estimator = ForceVelocitySlopeEstimator(controller, settings)
    pairs = [r for *_, r in _outputs(estimator, _measurements()[:900], controller.model_vector)
             if r is not None]
    n, lam = len(pairs), 1.0 - 1.0 / settings.forgetting_samples
    assert n == estimator.samples > 100
    weights = lam ** np.arange(n - 1, -1, -1)
    h = np.array([[phi, 1.0] for _, phi in pairs])
    y = np.array([y for y, _ in pairs])
    prior = np.diag([settings.prior_samples * 0.01, settings.prior_samples]) * lam**n
    theta0 = np.array([estimator.nominal, 0.0])
    normal = h.T @ (weights[:, None] * h) + prior
    theta = np.linalg.solve(normal, h.T @ (weights * y) + prior @ theta0)
    assert estimator.snapshot()["theta"] == pytest.approx(theta, rel=1e-8, abs=1e-10)
    assert estimator.estimate == estimator.snapshot()["theta"][0]


def test_the_c_estimator_runs_clean_under_the_sanitizers_and_fits_an_exact_line(tmp_path):
    """Its ring, held test and least squares under AddressSanitizer/UBSan (an out-of-bounds
    write the binding's results cannot show fails here), on pairs of the exact line y = 2 phi +
    0.1 (a hand-written regressor): the fit recovers it (a prior of 1e-6 samples)."""
    done = run_sanitized("force_velocity_slope", ["force_velocity_slope.c"], tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]
    slope, intercept, pairs = done.stdout.split()
    assert int(pairs) == 197   # 200 samples, a span of 3: every later one pairs
    assert float(slope) == pytest.approx(2.0, abs=1e-6)
    assert float(intercept) == pytest.approx(0.1, abs=1e-6)


def test_a_measurement_is_held_only_when_every_channel_repeats(controller):
    """The held test compares all four measured values: a stance with the activation frozen
    (its force, length and velocity moving) still adds a pair on every sample."""
    measurements, model = _measurements(), controller.model_vector
    estimator = ForceVelocitySlopeEstimator(controller)
    _outputs(estimator, measurements[:480], model)
    frozen = measurements[480:500].copy()
    frozen[:, 3] = measurements[479, 3]
    samples = estimator.samples
    added = [r is not None for *_, r in _outputs(estimator, frozen, model)]
    assert all(added) and estimator.samples == samples + 20


# -- the settings' ranges, written out by hand ---------------------------------------------------

#: (field, low, high, low inclusive, the refusal's allowed text): SlopeEstimatorSettings' ranges.
_RANGES = [
    ("forgetting_samples", 1.0, 1e9, True, "[1, 1e+09]"),
    ("prior_samples", 0.0, 1e9, False, "(0, 1e+09]"),
    ("min_tendon_force", 0.0, 1e6, True, "[0, 1e+06] N"),
    ("min_active_force", 0.0, 1.0, True, "[0, 1]"),
    ("deadband", 0.0, 1.0, True, "[0, 1]"),
    ("min_slope", 0.0, 100.0, False, "(0, 100]"),
    ("max_slope", 0.0, 100.0, False, "(0, 100]"),
]


def _settings(**changed) -> SlopeEstimatorSettings:
    """SlopeEstimatorSettings with the slope range opened to (0, 100] around the one changed, so
    that min_slope <= max_slope does not refuse it first."""
    opened = {"min_slope": 1e-9, "max_slope": 100.0}
    opened.update(changed)
    return SlopeEstimatorSettings(**opened)


@pytest.mark.parametrize("field, value, allowed", list(range_cases(_RANGES)))
def test_the_settings_keep_their_ranges_and_name_what_they_refuse(field, value, allowed):
    """Each SlopeEstimatorSettings number at both ends of its range and just past each:
    accepted, or refused with the whole message (name, value, the allowed range, its unit)."""
    check_range_case(_settings, field, value, allowed)


@pytest.mark.parametrize("field, low, high", [("span", 1, 64), ("min_samples", 0, 10**15)])
def test_the_integer_settings_keep_their_ranges(field, low, high):
    """span in [1, the C state's 64] and min_samples in [0, 10^15], whole numbers only: the
    ends accepted, one past each, a fraction and a bool refused, the whole message compared."""
    assert (max_span(), MAX_MIN_SAMPLES) == (64, 10**15)    # the documented sizes
    for value in (low, high):
        assert getattr(SlopeEstimatorSettings(**{field: value}), field) == value
    for value in (low - 1, high + 1, low + 0.5, True):
        with pytest.raises(ValueError) as refused:
            SlopeEstimatorSettings(**{field: value})
        assert str(refused.value) == f"{field} = {value!r} (allowed: integer in [{low}, {high}])"


def test_min_slope_above_max_slope_is_refused_and_equal_ones_are_kept():
    same = SlopeEstimatorSettings(min_slope=2.0, max_slope=2.0)
    assert (same.min_slope, same.max_slope) == (2.0, 2.0)
    with pytest.raises(ValueError) as refused:
        SlopeEstimatorSettings(min_slope=2.0, max_slope=math.nextafter(2.0, 0.0))
    assert str(refused.value) == ("min_slope = 2.0 > max_slope = 1.9999999999999998 "
                                  "(allowed: min_slope <= max_slope)")


def test_the_c_settings_carry_every_setting(controller):
    """The C struct (what C runs and what a native build writes as constants) holds each
    setting under its own name, with the controller's sample time and library slope: every
    value here differs from its default and from the others, so a field left out (C keeps 0)
    or two swapped show."""
    settings = SlopeEstimatorSettings(span=7, forgetting_samples=123.0, prior_samples=4.5,
                                      min_tendon_force=250.0, min_active_force=0.15,
                                      min_samples=33, min_slope=0.07, max_slope=8.5,
                                      deadband=0.3)
    c = ForceVelocitySlopeEstimator(controller, settings).c_settings
    assert {name: getattr(c, name) for name, _ in c._fields_} == {
        "span": 7, "sample_time": 0.001, "forgetting_samples": 123.0, "prior_samples": 4.5,
        "min_tendon_force": 250.0, "min_active_force": 0.15, "min_samples": 33,
        "min_slope": 0.07, "max_slope": 8.5, "deadband": 0.3,
        "library_slope": controller.model.contraction.force_velocity_slope}
    assert controller.model.contraction.force_velocity_slope == pytest.approx(2.45, abs=0.01)


def _hand_written_regressor(f0, f1, l0, l1, v0, v1, a0, a1, h):
    """The module docstring's (y, phi, a f_L, v) on the midpoint of a pair, in numpy with the
    curves of tests/hand_written_model.py (the inverse and the stiffness of the one-sided
    De Groote tendon worked out by hand)."""
    leg_ = HandWrittenLeg()
    k = hw.TENDON_SHARPNESS
    force = max(0.5 * (f0 + f1), 1.0)
    rate = (f1 - f0) / h
    raw = (k * force / leg_.f0 + np.log(-np.expm1(-k * force / leg_.f0))) / k   # softplus^-1
    exponential = raw + hw.TENDON_C3                       # c1 exp(kT (l~T - c2))
    l_t = leg_.l_ts * (hw.TENDON_C2 + np.log(exponential / hw.TENDON_C1) / hw.TENDON_KT)
    sigmoid = 1.0 / (1.0 + np.exp(-k * raw))                # d softplus / d raw
    k_t = leg_.f0 * sigmoid * hw.TENDON_KT * exponential / leg_.l_ts
    along = 0.5 * (l0 + l1) - l_t                          # the fibre's projection on the MTU
    l_m = np.hypot(along, leg_.height)
    cos_a = along / l_m
    v = cos_a * (0.5 * (v0 + v1) - rate / k_t) / (leg_.v_max * leg_.l_opt)
    active = 0.5 * (a0 + a1) * hw.active_force_length(l_m / leg_.l_opt)
    y = (force / (leg_.f0 * cos_a) - hw.passive_force_length(l_m / leg_.l_opt) - active
         - hw.DAMPING * v)
    return np.array([y, active * v, active, v])


@pytest.mark.parametrize("f0, f1", [(1200.0, 1260.0), (900.0, 700.0), (0.4, 1.2)])
def test_the_regressor_is_the_hand_written_midpoint_relation(controller, f0, f1):
    """slope_regressor_function against the docstring's relation written out in numpy: a
    rising and a falling force, and a nearly slack pair whose mean force (0.8 N) is floored at
    1 N (the inverse tendon curve is singular at 0 N)."""
    hand = HandWrittenLeg()
    l_mt = hand.standing_state()[1]
    pair = (f0, f1, l_mt - 1e-3, l_mt - 1.2e-3, -0.05, -0.04, 0.5, 0.55, 5e-3)
    regressor = slope_regressor_function()
    model = controller.model_vector[:len(MODEL_PARAMETER_NAMES)]   # the inner model's constants
    got = np.array([float(out) for out in regressor(*pair, model)])
    np.testing.assert_allclose(got, _hand_written_regressor(*pair), rtol=1e-9, atol=1e-12)


def test_a_restored_fit_is_the_snapshots_theta_and_the_settings_stay(controller):
    """restore writes theta into the state after its bytes (a caller may start the fit from a
    chosen one), and nothing into the settings."""
    estimator = ForceVelocitySlopeEstimator(controller)
    settings_before = bytes(estimator.c_settings)
    snapshot = estimator.snapshot()
    snapshot["theta"] = np.array([1.75, -0.02])
    estimator.restore(snapshot)
    assert estimator.snapshot()["theta"].tolist() == [1.75, -0.02]
    assert bytes(estimator.c_settings) == settings_before


def _slopes_after_fits(estimator: ForceVelocitySlopeEstimator, fits, model) -> list[float]:
    """The slope in use after each chosen fit theta = [s, 0] (restored, then one non-finite
    sample: it adds no pair, and the slope in use follows the fit at every sample)."""
    slopes = []
    for s in fits:
        snapshot = estimator.snapshot()
        snapshot["theta"] = np.array([s, 0.0])
        estimator.restore(snapshot)
        slopes.append(estimator.update([np.nan] * 4, model))
        assert estimator.estimate == s and estimator.samples == 0   # no pair taken
    return slopes


def test_the_deadband_returns_to_the_library_slope_within_half_of_it(controller):
    """force_velocity_slope.h: the slope in use is the estimate clipped to [min_slope,
    max_slope] unless it is within deadband x s_library of the library slope, within half of
    that once it has left the band. With min_samples = 0 and the default deadband 0.2 (band
    0.2 s_library, half band 0.1 s_library), estimates 0.15 s_library away keep the library
    slope from inside the band but keep the estimate once it has left; 0.05 away returns to
    the library slope, and above max_slope the estimate in use is max_slope."""
    library = controller.model.contraction.force_velocity_slope
    estimator = ForceVelocitySlopeEstimator(controller, SlopeEstimatorSettings(min_samples=0))
    fits_and_slopes = [
        (0.85 * library, library),        # inside the band: the library slope stays
        (0.70 * library, 0.70 * library),  # 0.3 away: out of the band, the estimate
        (0.85 * library, 0.85 * library),  # 0.15 away, past the half band: still the estimate
        (0.95 * library, library),        # 0.05 away: within the half band, back
        (0.85 * library, library),        # back in the band: the whole band holds again
        (1.30 * library, 1.30 * library),  # out above the library slope
        (1.15 * library, 1.15 * library),  # past the half band above: the estimate
        (1.05 * library, library),        # within the half band above: back
        (20.0, 10.0),                     # out, clipped to max_slope
    ]
    fits, expected = zip(*fits_and_slopes, strict=True)
    assert _slopes_after_fits(estimator, fits, controller.model_vector) == list(expected)


@pytest.mark.parametrize("newest", [480, 500])   # a rising pair (old end smaller), a falling one
def test_a_pair_whose_smaller_tendon_force_is_min_tendon_force_is_taken(controller, newest):
    """force_velocity_slope.h: a pair is informative when both tendon forces are >=
    min_tendon_force (the bound inclusive). A fresh estimator (span 5) fed six mid-stance
    samples has one pair, (newest - 5, newest); with min_tendon_force exactly its smaller
    force it is taken, with its (y, phi) the hand-written midpoint relation's, and with
    min_tendon_force one ulp above that force (the larger one still far above) it is not."""
    span = SlopeEstimatorSettings().span
    samples = _measurements()[newest - span:newest + 1]
    old, new = samples[0], samples[-1]
    smaller = float(min(old[0], new[0]))
    assert (old[0] < new[0]) == (newest == 480) and max(old[0], new[0]) > smaller + 100.0
    y, phi, active, _ = _hand_written_regressor(old[0], new[0], old[1], new[1], old[2], new[2],
                                                old[3], new[3], span * controller.settings.sample_time)
    assert active >= SlopeEstimatorSettings().min_active_force   # only the force is at the edge
    for threshold, taken in ((smaller, True), (math.nextafter(smaller, math.inf), False)):
        estimator = ForceVelocitySlopeEstimator(
            controller, SlopeEstimatorSettings(min_tendon_force=threshold))
        outputs = _outputs(estimator, samples, controller.model_vector)
        assert [r is not None for *_, r in outputs[:-1]] == [False] * span   # no partner yet
        assert estimator.samples == int(taken), f"min_tendon_force = {threshold!r}"
        if taken:
            assert estimator.last_regressor == pytest.approx((y, phi), rel=1e-9, abs=1e-12)
        else:
            assert estimator.last_regressor is None
