"""The standing calibration and the noise estimate in C (controller/clib/csrc/
standing_calibration.c, measurement_noise.c): what their Python bindings add to the older
tests: the C state as a snapshot, the window's size limit, non-finite samples, the C root
finder's tolerance, the median's two cases."""

from __future__ import annotations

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
