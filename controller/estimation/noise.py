"""The white-noise level of measured signals from their own samples.

For samples x_k = s(t_k) + n_k of a smooth signal s with white noise n of standard deviation
sigma, the second difference d_k = x_k - 2 x_{k-1} + x_{k-2} is the noise's (variance
6 sigma^2) plus s'' T_s^2, which a standing body (or any signal that is locally linear over
three samples) makes zero. The estimate is robust to a few samples that move (a step, an
outlier): the median absolute second difference, scaled to a standard deviation,

    sigma = median_k |d_k| / (PHI_75 sqrt(6)),   PHI_75 = 0.6745 (the normal's 75 % quantile),

per column, and, for a window known to be still (its samples all pass a test built on the
robust estimate), the efficient one from the mean square, sigma^2 = mean_k d_k^2 / 6
(:func:`still_noise_sigma`). Plain arithmetic on an array (a sort for the median): a C twin is
a loop.
"""

from __future__ import annotations

import math

import numpy as np

#: The standard normal's 75 % quantile: median |N(0, 1)| [1].
PHI_75 = 0.6744897501960817


def second_differences(samples: np.ndarray) -> np.ndarray:
    """d_k = x_k - 2 x_{k-1} + x_{k-2} of each column of ``samples`` (rows: consecutive
    samples, at least 3; a 1-D array is one column)."""
    x = np.asarray(samples, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[0] < 3:
        raise ValueError(f"samples has {x.shape[0]} rows (allowed: at least 3)")
    return x[2:] - 2.0 * x[1:-1] + x[:-2]


def noise_sigma(samples: np.ndarray) -> np.ndarray:
    """The noise standard deviation of each column of ``samples`` (rows: consecutive samples,
    at least 3), in the columns' units (module docstring)."""
    second = second_differences(samples)
    return np.median(np.abs(second), axis=0) / (PHI_75 * math.sqrt(6.0))


def still_noise_sigma(samples: np.ndarray) -> np.ndarray:
    """The noise standard deviation of each column of ``samples`` (at least 3 rows) of a still
    signal, from the mean square of the second differences (module docstring)."""
    second = second_differences(samples)
    return np.sqrt(np.mean(second * second, axis=0) / 6.0)


__all__ = ["PHI_75", "noise_sigma", "second_differences", "still_noise_sigma"]
