"""The noise estimates' binding (controller/estimation/noise.py) takes what numpy users pass:
integer, one-dimensional and non-contiguous arrays give the same sigma as the C-ordered float
array, against measurement_noise.h's rules written out in numpy. (The rules themselves, the
median of an even and an odd count, NaN channels and the C entry points are checked in
tests/test_standing_calibration_c.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.estimation.noise import noise_sigma, still_noise_sigma
from tests.c_sanitized import run_binding_sanitized

PHI_75 = 0.6744897501960817     # the standard normal's 75 % quantile


def _second_differences(x: np.ndarray) -> np.ndarray:
    return x[2:] - 2.0 * x[1:-1] + x[:-2]


def _robust(x: np.ndarray) -> np.ndarray:
    return np.median(np.abs(_second_differences(x)), axis=0) / (PHI_75 * math.sqrt(6.0))


def _still(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(_second_differences(x) ** 2, axis=0) / 6.0)


#: whole counts (an ADC's raw output) over 9 samples, 3 channels
COUNTS = np.array([[3, -1, 40], [5, 2, 41], [4, 0, 39], [9, 1, 40], [2, -3, 42],
                   [7, 4, 38], [6, 0, 40], [1, 2, 41], [8, -2, 39]], dtype=np.int64)


def test_integer_samples_are_taken_as_numbers_not_as_bytes():
    """An int64 array passed to C as doubles would be read bit for bit (denormals near 0)."""
    as_float = COUNTS.astype(float)
    np.testing.assert_allclose(noise_sigma(COUNTS), _robust(as_float), rtol=1e-15, atol=0)
    np.testing.assert_allclose(still_noise_sigma(COUNTS), _still(as_float), rtol=1e-15, atol=0)
    assert noise_sigma(COUNTS)[0] > 1.0          # counts of a few units: sigma of that order


def test_one_channel_and_a_column_slice_give_that_channels_sigma():
    x = COUNTS.astype(float)
    for column in range(3):
        expected = _robust(x[:, column])
        assert noise_sigma(x[:, column]).tolist() == [expected]      # 1-D: one channel
        assert noise_sigma(x[:, column:column + 1]).tolist() == [expected]
        assert still_noise_sigma(x[:, column]).tolist() == pytest.approx([_still(x[:, column])],
                                                                         rel=1e-15, abs=0)
    every_other = x[:, ::2]                       # not C-contiguous
    assert not every_other.flags.c_contiguous
    np.testing.assert_array_equal(noise_sigma(every_other), _robust(every_other))


@pytest.mark.parametrize("estimate", [noise_sigma, still_noise_sigma])
@pytest.mark.parametrize("rows", [0, 1, 2])
def test_fewer_than_three_rows_are_refused_with_the_count(estimate, rows):
    with pytest.raises(ValueError) as refused:
        estimate(np.zeros((rows, 2)))
    assert str(refused.value) == f"samples has {rows} rows (allowed: at least 3)"
    estimate(np.zeros((3, 2)))                    # three rows: one second difference


def test_the_binding_s_buffers_hold_what_the_c_writes_under_the_sanitizers(tmp_path):
    """The binding allocates the C's output and scratch arrays in numpy (the C writes the second
    differences' magnitudes into the scratch, rows - 2 of them): run under AddressSanitizer, a
    buffer one double short is a heap overflow (nothing else sees it: the write lands in
    memory no result reads). Every row count from the least (3) up, one to five channels; the
    sigmas match the numpy rules, so the run did the work."""
    done = run_binding_sanitized("""
import numpy as np
from controller.estimation.noise import noise_sigma, still_noise_sigma
rng = np.random.default_rng(7)
for rows in (3, 4, 5, 8, 33, 200):
    for channels in (1, 2, 5):
        x = rng.normal(size=(rows, channels))
        print(" ".join(repr(float(v)) for v in (*noise_sigma(x), *still_noise_sigma(x))))
""", tmp_path)
    assert done.returncode == 0 and "Sanitizer" not in done.stderr, (
        f"exit code {done.returncode}:\n{done.stderr[:3000]}")
    rng = np.random.default_rng(7)
    lines = iter(done.stdout.splitlines())
    for rows in (3, 4, 5, 8, 33, 200):
        for channels in (1, 2, 5):
            x = rng.normal(size=(rows, channels))
            printed = np.array([float(v) for v in next(lines).split()])
            np.testing.assert_allclose(printed, np.concatenate([_robust(x), _still(x)]),
                                       rtol=1e-13, atol=0, err_msg=f"{rows} x {channels}")
