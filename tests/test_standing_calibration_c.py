"""The standing calibration and the noise estimate in C (controller/clib/csrc/
standing_calibration.c, measurement_noise.c): what their Python bindings add to the older
tests: the C state as a snapshot, the window's size limit, non-finite samples, the C root
finder's tolerance, the median's two cases."""

from __future__ import annotations

import ctypes
import math
from dataclasses import replace

import numpy as np
import pytest

from controller.estimation.calibration import (
    CalibrationSettings,
    StandingCalibration,
    standing_residual_function,
    standing_tendon_slack_length,
)
from controller.estimation.noise import noise_sigma, still_noise_sigma
from fmu_src import leg, symbolic
from fmu_src.fmi import state_format
from fmu_src.leg import HoppingParameters
from tests.settings_ranges import check_range_case, range_cases

NOMINAL = HoppingParameters()
#: 1 % of each signal's range [F_T N, L_MT m, V_MT m/s, a, e]
ONE_PERCENT = 0.01 * np.array([1785.0, 0.0285, 0.722, 0.794, 1.0])


def _standing(plant: HoppingParameters = NOMINAL) -> np.ndarray:
    x = leg.standing_state(plant)
    return np.array([float(leg.tendon_force_of_state(x, plant)), x[1], x[2], x[3], 0.0])


def _noisy(samples: int, sigma: np.ndarray = ONE_PERCENT, seed: int = 4) -> np.ndarray:
    return _standing() + np.random.default_rng(seed).normal(size=(samples, 5)) * sigma


def _outputs(calibration: StandingCalibration) -> tuple:
    return (calibration.waited, calibration.done, calibration.tendon_slack_length,
            calibration.body_weight, calibration.noise, calibration.error)


def test_a_snapshot_restored_into_a_fresh_instance_continues_bit_for_bit():
    stream = _noisy(80)
    stream[:7, 2] += 0.05                      # moving first: the window fills, then refills
    first = StandingCalibration()
    for sample in stream[:15]:                 # mid-window, not yet calibrated
        assert first.update(sample, NOMINAL) is None
    # through the FMU state format (fmi2SerializeFMUstate: plain data only)
    _, _, decoded = state_format.decode(state_format.encode("calibration", None,
                                                            {"s": first.snapshot()}))
    fresh = StandingCalibration()
    fresh.restore(decoded["s"])
    assert _outputs(fresh) == _outputs(first)
    for sample in stream[15:]:
        a, b = first.update(sample, NOMINAL), fresh.update(sample, NOMINAL)
        assert (a is None) == (b is None) and a == b
        assert _outputs(fresh) == _outputs(first)
        assert fresh.snapshot()["state"].tobytes() == first.snapshot()["state"].tobytes()
    assert first.calibrated is not None and fresh.calibrated == first.calibrated
    with pytest.raises(ValueError, match="bytes"):
        fresh.restore({"state": b"short", "calibrated": None})


def test_a_restored_state_with_a_window_beyond_its_size_is_refused_and_changes_nothing():
    calibration = StandingCalibration()
    for sample in _noisy(10):
        calibration.update(sample, NOMINAL)
    before = calibration.snapshot()
    # the window's count follows the outputs struct (C99: members in order, no padding before
    # an int after a struct of doubles and ints whose size is a multiple of 8)
    count_at = _outputs_size()
    for count in (501, -1, 2 ** 30):
        bad = before["state"].copy()
        bad[count_at:count_at + 4] = np.frombuffer(np.int32(count).tobytes(), dtype=np.uint8)
        with pytest.raises(ValueError, match="outside its limits"):
            calibration.restore({"state": bad, "calibrated": None})
        assert calibration.snapshot()["state"].tobytes() == before["state"].tobytes()
    for outcome in (3, -1):
        bad = before["state"].copy()
        bad[0:4] = np.frombuffer(np.int32(outcome).tobytes(), dtype=np.uint8)
        with pytest.raises(ValueError, match="outside its limits"):
            calibration.restore({"state": bad, "calibrated": None})
    fine = before["state"].copy()                 # a count within the C window is run on
    fine[count_at:count_at + 4] = np.frombuffer(np.int32(500).tobytes(), dtype=np.uint8)
    calibration.restore({"state": fine, "calibrated": None})
    assert calibration.update(_standing(), NOMINAL) is None   # the window refills from 19
    assert calibration.waited == 11


def _outputs_size() -> int:
    from controller.estimation.calibration import _c
    return int(_c()["outputs_size"]())


def test_reset_forgets_the_window_and_the_outcome():
    calibration = StandingCalibration(CalibrationSettings(samples=5))
    for sample in _noisy(4, 0.0 * ONE_PERCENT):
        calibration.update(sample, NOMINAL)
    calibration.reset()
    assert _outputs(calibration) == (0, False, None, None, None, None)
    for _ in range(4):                          # a full window again before it calibrates
        assert calibration.update(_standing(), NOMINAL) is None
    assert calibration.update(_standing(), NOMINAL) is not None


def test_the_largest_window_calibrates_and_a_larger_one_is_refused_by_name():
    largest = 500
    with pytest.raises(ValueError, match=rf"samples = {largest + 1} \(allowed: integer in "
                                         rf"\[1, {largest}\]"):
        CalibrationSettings(samples=largest + 1)
    with pytest.raises(ValueError, match="max_wait = 2147483648"):
        CalibrationSettings(max_wait=2 ** 31)
    calibration = StandingCalibration(CalibrationSettings(samples=largest, max_wait=2 * largest))
    stream = _noisy(largest, 0.01 * ONE_PERCENT)   # within the fixed bounds at 10 sigma
    model = None
    for sample in stream:
        model = model or calibration.update(sample, NOMINAL)
    assert model is not None and calibration.waited == largest
    assert calibration.body_weight == pytest.approx(stream[:, 0].mean(), rel=1e-12)
    np.testing.assert_allclose(calibration.noise, 0.01 * ONE_PERCENT, rtol=0.2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_sample_restarts_the_window_and_every_output_stays_finite(bad):
    stream = _noisy(60)
    broken = stream.copy()
    broken[10, 4] = bad
    broken[25, 1] = bad                        # the last one: the window restarts after it
    calibration = StandingCalibration()
    model = None
    for k, sample in enumerate(broken):
        model = model or calibration.update(sample, NOMINAL)
        if model is not None and k < 25 + 20:
            pytest.fail(f"calibrated at sample {k}, within 20 samples of a non-finite one")
    assert model is not None and calibration.waited == 26 + 20
    assert all(math.isfinite(v) for v in calibration.noise)
    clean = StandingCalibration()
    for sample in stream[26:46]:               # the same 20 finite samples alone
        clean.update(sample, NOMINAL)
    assert clean.tendon_slack_length == calibration.tendon_slack_length
    assert clean.noise == calibration.noise


def test_an_online_refusal_names_the_window_means_from_the_c_report():
    long_mtu = [float(v) for v in _standing() + np.array([0.0, 0.2, 0.0, 0.0, 0.0])]
    calibration = StandingCalibration(CalibrationSettings(samples=5))
    for _ in range(5):
        assert calibration.update(long_mtu, NOMINAL) is None
    assert calibration.done and calibration.calibrated is None
    assert calibration.error.startswith(f"tendon_force = {long_mtu[0]!r} N and mtu_length = "
                                        f"{long_mtu[1]!r} m are no passive standing state")
    with pytest.raises(ValueError) as refused:
        standing_tendon_slack_length(NOMINAL, long_mtu[0], long_mtu[1])
    assert str(refused.value) == calibration.error


@pytest.mark.parametrize("strain", [0.049, 0.08])
def test_the_c_root_finder_brackets_the_residuals_root_within_its_tolerance(strain):
    model = replace(NOMINAL, contraction=replace(NOMINAL.contraction,
                                                 tendon_strain_at_one_norm_force=strain))
    c = model.contraction
    residual = standing_residual_function(c.tendon_strain_at_one_norm_force, c.tendon_sharpness,
                                          c.force_velocity_slope)
    vector = symbolic.parameter_vector(model)
    for force, length in [(700.0, 0.374), (400.0, 0.37), (1200.0, 0.38)]:
        slack = standing_tendon_slack_length(model, force, length)
        step = 2e-14
        below = float(residual(slack - step, force, length, vector)[0])
        above = float(residual(slack + step, force, length, vector)[0])
        assert below <= 0.0 <= above


def test_the_median_of_an_even_and_an_odd_count_and_a_nan_channel():
    scale = 0.6744897501960817 * math.sqrt(6.0)

    def with_second_differences(d: list[float]) -> np.ndarray:
        x = [0.0, 0.0]
        for value in d:
            x.append(value + 2.0 * x[-1] - x[-2])
        return np.array(x)

    odd = with_second_differences([3.0, -1.0, 2.0])          # |d| sorted: 1, 2, 3
    even = with_second_differences([4.0, -1.0, 3.0, -2.0])   # 1, 2, 3, 4: (2 + 3) / 2
    assert noise_sigma(odd)[0] == 2.0 / scale
    assert noise_sigma(even)[0] == 2.5 / scale
    assert still_noise_sigma(odd)[0] == math.sqrt((9.0 + 1.0 + 4.0) / 3.0 / 6.0)
    longer = with_second_differences([4.0, -1.0, 3.0, -2.0, 5.0, -6.0, 7.0, -8.0])
    both = np.column_stack((longer, longer))
    both[0, 1] = math.nan                      # one NaN difference: NaN, as numpy's median
    sigma = noise_sigma(both)
    assert sigma[0] == 4.5 / scale and math.isnan(sigma[1])
    with pytest.raises(ValueError, match="samples has 2 rows"):
        noise_sigma(np.zeros((2, 5)))


# -- the noise estimate's C entry points and the header's rules, anchored in numpy / scipy ------
def _robust_sigma(x: np.ndarray) -> np.ndarray:
    """measurement_noise.h's robust sigma, in numpy: median |d_k| / (PHI_75 sqrt(6))."""
    d = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return np.median(np.abs(d), axis=0) / (0.6744897501960817 * math.sqrt(6.0))


def _still_sigma(x: np.ndarray) -> np.ndarray:
    """measurement_noise.h's still-window sigma, in numpy: sqrt(mean d_k^2 / 6)."""
    d = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return np.sqrt(np.mean(d * d, axis=0) / 6.0)


def test_the_c_noise_estimates_refuse_fewer_than_three_rows_and_take_three():
    """rows < 3: -1 and sigma untouched (the binding refuses them before the C call, the native
    FMU calls the C directly); three rows: one second difference, |d| / (PHI_75 sqrt 6)."""
    from controller.estimation.noise import _c as noise_c
    robust, still = noise_c()
    scratch = np.zeros(8)
    for rows in (0, 1, 2):
        samples = np.ones((max(rows, 1), 2))
        sigma = np.full(2, 7.0)
        assert robust(samples.ctypes.data, rows, 2, sigma.ctypes.data, scratch.ctypes.data) == -1
        assert still(samples.ctypes.data, rows, 2, sigma.ctypes.data) == -1
        assert np.array_equal(sigma, [7.0, 7.0]), rows
    three = np.array([[1.0, 0.0], [2.0, 5.0], [4.0, -3.0]])   # d = 1, -13
    assert np.array_equal(noise_sigma(three), _robust_sigma(three))
    assert still_noise_sigma(three) == pytest.approx([1.0 / math.sqrt(6.0),
                                                      13.0 / math.sqrt(6.0)], rel=1e-15, abs=0)


def test_a_restored_state_whose_done_flag_is_not_0_or_1_is_refused():
    calibration = StandingCalibration()
    for sample in _noisy(5):
        calibration.update(sample, NOMINAL)
    before = calibration.snapshot()
    for done in (-1, 2):
        bad = before["state"].copy()
        bad[8:12] = np.frombuffer(np.int32(done).tobytes(), dtype=np.uint8)   # outputs.done
        with pytest.raises(ValueError, match="outside its limits"):
            calibration.restore({"state": bad, "calibrated": None})
        assert calibration.snapshot()["state"].tobytes() == before["state"].tobytes()


def test_the_reported_noise_is_the_still_estimate_of_each_channel_and_0_where_exact():
    """Per channel: sqrt(mean d^2 / 6) of the window (numpy) where that channel's own robust
    sigma is > 0; exactly 0 for the noise-free channels (V_MT, e here)."""
    sigma = ONE_PERCENT * np.array([1.0, 1.0, 0.0, 0.001, 0.0])   # a stays far below 1e-3
    stream = _noisy(20, sigma, seed=9)
    stream[:, 2] = 0.0
    stream[:, 4] = 0.0
    calibration = StandingCalibration()
    for sample in stream:
        calibration.update(sample, NOMINAL)
    assert calibration.noise is not None
    expected = _still_sigma(stream)
    expected[_robust_sigma(stream) == 0.0] = 0.0
    assert expected[[0, 1, 3]].min() > 0.0 and expected[2] == expected[4] == 0.0
    assert np.allclose(calibration.noise, expected, rtol=1e-12, atol=0.0)


def test_a_window_whose_mean_velocity_is_off_is_no_standing_state():
    """Every |V_MT| within its sample bound (1e-3 + 4 sigma) but the window's mean beyond 1e-3
    + 3 sigma / sqrt(n): not standing (the mean test sums every sample), no calibration."""
    settings = CalibrationSettings()
    sigma = ONE_PERCENT * np.array([1.0, 1.0, 0.0, 0.0, 0.0])
    stream = _noisy(20, sigma, seed=11)
    noise = np.random.default_rng(12).normal(size=20) * 1e-4
    stream[:, 2] = settings.max_mtu_velocity + 2e-4 + noise
    stream[-1, 2] = 0.0                                   # the newest sample at rest
    spread = _robust_sigma(stream)[2]
    assert np.all(np.abs(stream[:, 2]) <= settings.max_mtu_velocity
                  + settings.sample_sigmas * spread)
    assert abs(stream[:, 2].mean()) > (settings.max_mtu_velocity
                                       + settings.mean_sigmas * spread / math.sqrt(20))
    calibration = StandingCalibration(settings)
    assert all(calibration.update(sample, NOMINAL) is None for sample in stream)
    assert calibration.noise is None and calibration.error is None


def _brent_via_c(function, nominal: float, max_change: float) -> tuple[int, float]:
    """standing_tendon_slack_length on a hand-written residual `function` (l_Ts -> residual;
    tendon length 1e-3 l_Ts, so the no-fibre limit is far away): its status and root."""
    from controller import clib
    from controller.estimation.calibration import _c
    eval_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.POINTER(ctypes.c_double)),
                                 ctypes.POINTER(ctypes.POINTER(ctypes.c_double)),
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int)

    def evaluate(arg, res, iw, w, mem):
        x = arg[0][0]
        res[0][0] = function(x)
        res[1][0] = 1e-3 * x
        return 0

    callback = eval_type(evaluate)
    args, results = (ctypes.c_void_p * 4)(), (ctypes.c_void_p * 2)()
    struct = clib.EstFunction(ctypes.cast(callback, ctypes.c_void_p).value,
                              ctypes.addressof(args), ctypes.addressof(results), None, None)
    model = (ctypes.c_double * 1)(nominal)
    root, low, high = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
    status = _c()["slack"](ctypes.pointer(struct), model, 0, 100.0, 10.0, max_change,
                           ctypes.byref(root), ctypes.byref(low), ctypes.byref(high))
    return status, root.value


@pytest.mark.parametrize("name, function", [
    ("linear, an exact root on a bisection step", lambda x: x - 2.0),
    ("cubic", lambda x: (x - 1.7) ** 3 + 0.01 * (x - 1.7)),
    ("exponential", lambda x: math.exp(8.0 * (x - 2.3)) - 1.0),
    ("steep tanh", lambda x: math.tanh(40.0 * (x - 2.45))),
    # flat at -1 below the root: the first secant step lands on f = -1.0 exactly, on the other
    # side of the root from the bracket's upper end, which must become the bracket's other end
    ("flat at -1 below 2.5", lambda x: -1.0 if x < 2.5 else x - 2.5),
])
def test_the_c_root_finder_is_scipys_brentq(name, function):
    """The header's Brent variant is scipy.optimize.brentq's: on hand-written residuals over
    [1, 3] the same root to the last bit (scipy at the C tolerances), an exact zero returned.
    (Only rising residuals reach it: standing_tendon_slack_length refuses a bracket without
    r(low) <= 0 <= r(high).)"""
    from scipy.optimize import brentq
    status, root = _brent_via_c(function, nominal=2.0, max_change=0.5)
    assert status == 1, name   # STANDING_CALIBRATION_CALIBRATED
    expected = brentq(function, 1.0, 3.0, xtol=1e-14, rtol=4.0 * 2.220446049250313e-16,
                      maxiter=500)
    assert root == expected, name


# -- the settings' ranges and their C struct, written out by hand -------------------------------

#: (field, low, high, low inclusive, the refusal's allowed text): CalibrationSettings' ranges.
_RANGES = [
    ("max_activation", 0.0, 1.0, True, "[0, 1]"),
    ("max_mtu_velocity", 0.0, 10.0, True, "[0, 10] m/s"),
    ("min_tendon_force", 0.0, 1e6, False, "(0, 1e+06] N"),
    ("max_change", 0.0, 0.9, False, "(0, 0.9]"),
    ("sample_sigmas", 0.0, 100.0, True, "[0, 100]"),
    ("mean_sigmas", 0.0, 100.0, True, "[0, 100]"),
    ("body_weight_tolerance", 0.0, 10.0, True, "[0, 10]"),
]


@pytest.mark.parametrize("field, value, allowed", list(range_cases(_RANGES)))
def test_the_settings_keep_their_ranges_and_name_what_they_refuse(field, value, allowed):
    """Each CalibrationSettings field at both ends of its range and just past each: accepted, or
    refused with the whole message (name, value, the allowed range and its unit)."""
    check_range_case(CalibrationSettings, field, value, allowed)


@pytest.mark.parametrize("field, value, message", [
    ("samples", True, "samples = True (allowed: integer >= 1)"),
    ("samples", 2.5, "samples = 2.5 (allowed: integer >= 1)"),
    ("samples", 0, "samples = 0 (allowed: integer >= 1)"),
    ("samples", -3, "samples = -3 (allowed: integer >= 1)"),
    ("samples", 501, "samples = 501 (allowed: integer in [1, 500], the C window's size)"),
    ("max_wait", True, "max_wait = True (allowed: integer >= 0)"),
    ("max_wait", False, "max_wait = False (allowed: integer >= 0)"),
    ("max_wait", 2.5, "max_wait = 2.5 (allowed: integer >= 0)"),
    ("max_wait", -1, "max_wait = -1 (allowed: integer >= 0)"),
    ("max_wait", 2 ** 31, "max_wait = 2147483648 (allowed: integer in [0, 2147483647])"),
])
def test_the_integer_settings_refuse_bools_fractions_and_values_past_their_ends(field, value,
                                                                                message):
    """samples in 1..STANDING_CALIBRATION_MAX_SAMPLES (500), max_wait in 0..2^31 - 1 (a C int):
    a bool or a fraction is no count; the whole message is compared."""
    with pytest.raises(ValueError) as refused:
        CalibrationSettings(**{field: value})
    assert str(refused.value) == message


@pytest.mark.parametrize("field, value", [("samples", 1), ("samples", 500), ("max_wait", 0),
                                          ("max_wait", 2 ** 31 - 1)])
def test_the_integer_settings_take_both_ends_of_their_ranges(field, value):
    """Both ends of each count's range are taken."""
    assert getattr(CalibrationSettings(**{field: value}), field) == value


#: every CalibrationSettings field away from its default, each value distinct
_OWN = {"samples": 17, "max_wait": 345, "max_activation": 0.0123, "max_mtu_velocity": 0.0456,
        "min_tendon_force": 321.5, "max_change": 0.17, "sample_sigmas": 5.5, "mean_sigmas": 2.25,
        "body_weight_tolerance": 0.075}


def _struct_fields(struct: ctypes.Structure) -> dict:
    return {name: getattr(struct, name) for name, _ in struct._fields_}


def test_the_c_settings_struct_carries_every_setting_and_the_model_indices():
    """standing_calibration.h's StandingCalibrationSettings: each field the Python setting of
    its name (none dropped, none swapped), W and l_Ts at their places in the model vector; the
    online calibration runs on that struct, and a calibration without settings on the
    defaults'."""
    from controller.nlp.formulation import MODEL_PARAMETER_NAMES
    expected = {**_OWN, "body_weight_index": MODEL_PARAMETER_NAMES.index("body_weight"),
                "tendon_slack_length_index": MODEL_PARAMETER_NAMES.index("tendon_slack_length")}
    assert (expected["body_weight_index"], expected["tendon_slack_length_index"]) == (0, 4)
    settings = CalibrationSettings(**_OWN)
    assert _struct_fields(settings.c_struct()) == expected
    assert _struct_fields(StandingCalibration(settings).c_settings) == expected
    defaults = {"samples": 20, "max_wait": 200, "max_activation": 1e-3,
                "max_mtu_velocity": 1e-3, "min_tendon_force": 100.0, "max_change": 0.3,
                "sample_sigmas": 4.0, "mean_sigmas": 3.0, "body_weight_tolerance": 0.02,
                "body_weight_index": 0, "tendon_slack_length_index": 4}
    assert _struct_fields(CalibrationSettings().c_struct()) == defaults
    assert _struct_fields(StandingCalibration().c_settings) == defaults
    calibration = StandingCalibration(settings)
    address, _ = calibration.c_arguments
    assert address == ctypes.addressof(calibration.c_settings)


# -- the residual against the hand-written equilibrium --------------------------------------------

def _hand_written_residual(slack: float, force: float, length: float, muscle,
                           strain_at_one: float, sharpness: float) -> tuple[float, float]:
    """(F_T / (F0 cos alpha) - f_PE(l_M / l_opt), l_T) written out: the one-sided De Groote
    tendon inverted (softplus, then c1 exp(kT (l~T - c2)) - c3), l_M from the fibre's constant
    thickness l_opt sin(alpha_opt) and the MTU length left for it."""
    from tests import hand_written_model as hw
    k_t = math.log((1.0 + hw.TENDON_C3) / hw.TENDON_C1) / (1.0 + strain_at_one - hw.TENDON_C2)
    f0 = muscle.max_isometric_force
    raw = math.log(math.expm1(sharpness * force / f0)) / sharpness
    tendon = slack * (hw.TENDON_C2 + math.log((raw + hw.TENDON_C3) / hw.TENDON_C1) / k_t)
    along = length - tendon
    width = muscle.optimal_fiber_length * math.sin(muscle.pennation_angle)
    fiber = math.sqrt(width * width + along * along)
    cos_a = along / fiber
    return (force / (f0 * cos_a) - hw.passive_force_length(fiber / muscle.optimal_fiber_length),
            tendon)


def _other_model() -> HoppingParameters:
    """Every constant the residual reads away from its default: the vector's (F0, l_opt, l_Ts,
    pennation, damping) and the fixed ones (tendon strain at F0, softplus sharpness, slope)."""
    return replace(NOMINAL, muscle=NOMINAL.muscle.with_(
        max_isometric_force=4000.0, optimal_fiber_length=0.06, tendon_slack_length=0.28,
        pennation_angle=0.3), contraction=replace(
        NOMINAL.contraction, damping=0.37, tendon_strain_at_one_norm_force=0.08,
        tendon_sharpness=30.0, force_velocity_slope=1.5))


@pytest.mark.parametrize("slack, force, length", [
    (0.25, 700.0, 0.36), (0.30, 400.0, 0.37), (0.27, 1500.0, 0.40), (0.22, 150.0, 0.33)])
def test_the_residual_is_the_hand_written_passive_equilibrium(slack, force, length):
    """standing_residual_function at a trial l_Ts other than the vector's, for a model whose
    every constant differs from the defaults: the header's F_T / (F0 cos) - f_PE (the linearised
    velocity times the damping at a = 0) and the tendon length on the tendon curve."""
    model = _other_model()
    c = model.contraction
    residual = standing_residual_function(c.tendon_strain_at_one_norm_force, c.tendon_sharpness,
                                          c.force_velocity_slope)
    value, tendon = residual(slack, force, length, symbolic.parameter_vector(model))
    expected, expected_tendon = _hand_written_residual(slack, force, length, model.muscle,
                                                       c.tendon_strain_at_one_norm_force,
                                                       c.tendon_sharpness)
    assert abs(expected) > 1e-3
    assert float(value) == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert float(tendon) == pytest.approx(expected_tendon, rel=1e-14, abs=0.0)


def test_the_calibrated_slack_length_is_the_hand_written_equilibriums_root():
    """standing_tendon_slack_length for the other model: the root of the hand-written residual
    (scipy's brentq, to 1e-13 m); the online calibration returns the same l_Ts, in the model it
    was given."""
    from scipy.optimize import brentq
    model = _other_model()
    c = model.contraction
    force, length = 700.0, 0.36

    def hand(slack: float) -> float:
        return _hand_written_residual(slack, force, length, model.muscle,
                                      c.tendon_strain_at_one_norm_force, c.tendon_sharpness)[0]

    expected = brentq(hand, 0.2, 0.33, xtol=1e-15)
    slack = standing_tendon_slack_length(model, force, length)
    assert slack == pytest.approx(expected, rel=0.0, abs=1e-13)
    calibration = StandingCalibration(CalibrationSettings(samples=2))   # the means: exact
    sample = [force, length, 0.0, 0.0, 0.0]
    assert calibration.update(sample, model) is None
    calibrated = calibration.update(sample, model)
    assert calibrated is not None and calibration.tendon_slack_length == slack
    assert calibrated == replace(model, muscle=model.muscle.with_(tendon_slack_length=slack))


# -- standing_tendon_slack_length's arguments and its refusal, by hand ---------------------------

#: (argument, low, high, low inclusive, the refusal's allowed text)
_ARGUMENT_RANGES = [("tendon_force", 0.0, 1e6, False, "(0, 1e+06] N"),
                    ("mtu_length", 0.0, 10.0, False, "(0, 10] m")]


def _no_standing_state(force: float, length: float, low: float, high: float) -> str:
    return (f"tendon_force = {force!r} N and mtu_length = {length!r} m are no passive standing "
            f"state of the inner model for any tendon_slack_length in [{low:.4g}, {high:.4g}] m "
            "(allowed: a relaxed standing measurement)")


@pytest.mark.parametrize("field, value, allowed", list(range_cases(_ARGUMENT_RANGES)))
def test_the_measured_standing_state_is_refused_by_name_outside_its_range(field, value, allowed):
    """tendon_force in (0, 1e6] N and mtu_length in (0, 10] m, the other argument standing (700
    N, 0.374 m): past an end, the whole range refusal; at an end or just inside it the C search
    runs, and refuses (none of those is a standing state) with the header's message."""
    arguments = {"tendon_force": 700.0, "mtu_length": 0.374, field: value}
    with pytest.raises(ValueError) as refused:
        standing_tendon_slack_length(NOMINAL, **arguments)
    if allowed is None:
        assert str(refused.value).startswith(
            f"tendon_force = {arguments['tendon_force']!r} N and mtu_length = "
            f"{arguments['mtu_length']!r} m are no passive standing state")
    else:
        assert str(refused.value) == f"{field} = {value!r} is out of range (allowed: {allowed})"


def test_the_refusal_names_the_bracket_of_the_default_and_a_given_max_change():
    """No root within max_change (default 0.3) of the model's l_Ts: the bracket the message
    names is [(1 - max_change) l_Ts, (1 + max_change) l_Ts]; for a tendon so long at F_T that
    it leaves no fibre along the MTU before that, its top is (1 - 1e-9) L_MT / (l_T / l_Ts)
    (the one-sided De Groote tendon inverted by hand at 1e6 N)."""
    from tests import hand_written_model as hw
    slack = NOMINAL.muscle.tendon_slack_length
    force, length = 700.0, 0.574                      # 20 cm longer than standing
    for change in (0.3, 0.1):
        arguments = {} if change == 0.3 else {"max_change": change}
        with pytest.raises(ValueError) as refused:
            standing_tendon_slack_length(NOMINAL, force, length, **arguments)
        assert str(refused.value) == _no_standing_state(force, length, (1.0 - change) * slack,
                                                        (1.0 + change) * slack)
    heavy = 1e6
    norm = heavy / NOMINAL.muscle.max_isometric_force
    raw = norm + math.log(-math.expm1(-hw.TENDON_SHARPNESS * norm)) / hw.TENDON_SHARPNESS
    strain = hw.TENDON_C2 + math.log((raw + hw.TENDON_C3) / hw.TENDON_C1) / hw.TENDON_KT
    with pytest.raises(ValueError) as refused:
        standing_tendon_slack_length(NOMINAL, heavy, 0.374)
    assert str(refused.value) == _no_standing_state(heavy, 0.374, 0.7 * slack,
                                                    (1.0 - 1e-9) * 0.374 / strain)


def test_max_change_widens_the_search_to_a_root_beyond_its_default():
    """A standing MTU 7 cm longer than the nominal model's: the root lies about 23 % above the
    model's l_Ts (l_Ts' = l_Ts + 7 cm / (l_T / l_Ts) at W: the fibre is the same), found
    within 0.3 (the default) and refused within 0.2."""
    x = leg.standing_state(NOMINAL)
    force, length = float(leg.tendon_force_of_state(x, NOMINAL)), float(x[1]) + 0.07
    slack = NOMINAL.muscle.tendon_slack_length
    stretch = (x[1] - math.sqrt(x[0] ** 2 - NOMINAL.muscle.fiber_width ** 2)) / slack
    expected = slack + 0.07 / stretch
    assert 1.2 * slack < expected < 1.3 * slack
    assert standing_tendon_slack_length(NOMINAL, force, length) == pytest.approx(
        expected, rel=1e-12)
    with pytest.raises(ValueError, match="no passive standing state"):
        standing_tendon_slack_length(NOMINAL, force, length, max_change=0.2)


# -- the online binding's model bookkeeping --------------------------------------------------------

def test_the_online_calibration_runs_on_the_model_of_the_latest_sample():
    """A window begun with one model and completed with another calibrates the latter's
    equilibrium (its constants vector handed to C, not the first model's), in that model."""
    first = replace(NOMINAL, muscle=NOMINAL.muscle.with_(max_isometric_force=5000.0))
    x = leg.standing_state(NOMINAL)
    force, length = float(leg.tendon_force_of_state(x, NOMINAL)), float(x[1])
    expected = standing_tendon_slack_length(NOMINAL, force, length)
    assert abs(standing_tendon_slack_length(first, force, length) - expected) > 1e-3
    calibration = StandingCalibration(CalibrationSettings(samples=2))
    sample = [force, length, 0.0, 0.0, 0.0]
    assert calibration.update(sample, first) is None
    calibrated = calibration.update(sample, NOMINAL)
    assert calibration.tendon_slack_length == expected
    assert calibrated == replace(NOMINAL, muscle=NOMINAL.muscle.with_(
        tendon_slack_length=expected))


def test_c_model_keeps_the_model_in_use_and_its_addresses():
    """c_model gives the addresses update passes to C, kept while the model is the one in use
    (the C code of the robust composition holds them): the same for the same model, with the
    model's constants vector there."""
    calibration = StandingCalibration()
    vector_address, residual_address = calibration.c_model(NOMINAL)
    assert calibration.c_model(NOMINAL) == (vector_address, residual_address)
    calibration.update(_standing(), NOMINAL)
    assert calibration.c_model(NOMINAL) == (vector_address, residual_address)
    vector = (ctypes.c_double * len(symbolic.parameter_vector(NOMINAL))).from_address(
        vector_address)
    assert list(vector) == symbolic.parameter_vector(NOMINAL)


def test_a_restored_calibrated_snapshot_gives_the_calibrated_model_back():
    """restore returns the calibrated model with the C state (a done calibration restored into
    a fresh instance: the same model, l_Ts and body weight; a later restore of an uncalibrated
    snapshot forgets them)."""
    heavier = 1.05 * NOMINAL.body_weight                 # beyond the 2 % body-weight tolerance
    x = leg.standing_state(NOMINAL)
    sample = [heavier, float(x[1]), 0.0, 0.0, 0.0]
    calibration = StandingCalibration(CalibrationSettings(samples=2))
    empty = calibration.snapshot()
    calibration.update(sample, NOMINAL)
    calibrated = calibration.update(sample, NOMINAL)
    assert calibrated is not None and calibrated.body_weight == heavier
    fresh = StandingCalibration(CalibrationSettings(samples=2))
    fresh.restore(calibration.snapshot())
    assert fresh.calibrated == calibrated
    assert fresh.tendon_slack_length == calibration.tendon_slack_length
    assert fresh.body_weight == heavier and fresh.done
    fresh.restore(empty)
    assert fresh.calibrated is None and fresh.tendon_slack_length is None and not fresh.done
