"""The white-noise level of measured signals from their own samples.

The second differences of a smooth signal sampled with white noise are the noise's (a standing
body, or any signal locally linear over three samples, adds nothing), so their median absolute
value gives a noise standard deviation robust to a few samples that move (a step, an outlier),
:func:`noise_sigma`, and, for a window known to be still, their mean square the efficient one,
:func:`still_noise_sigma`. Written once, in C: ``csrc/measurement_noise.c`` (the formulas are in
``csrc/measurement_noise.h``); the standing calibration's C code calls it directly, and these
functions are its binding for arrays.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable

import numpy as np

from controller import clib


@functools.cache
def _c() -> tuple[Callable[..., object], Callable[..., object]]:
    vp, c_int = ctypes.c_void_p, ctypes.c_int
    return (clib.declare("measurement_noise_sigma", c_int, vp, c_int, c_int, vp, vp),
            clib.declare("measurement_noise_still_sigma", c_int, vp, c_int, c_int, vp))


def _columns(samples: np.ndarray) -> np.ndarray:
    """``samples`` as a C-ordered 2-D float array (a 1-D array is one column), at least 3 rows."""
    x = np.asarray(samples, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[0] < 3:
        raise ValueError(f"samples has {x.shape[0]} rows (allowed: at least 3)")
    return np.ascontiguousarray(x)


def noise_sigma(samples: np.ndarray) -> np.ndarray:
    """The noise standard deviation of each column of ``samples`` (rows: consecutive samples,
    at least 3), in the columns' units, robust to a few moving samples (module docstring)."""
    x = _columns(samples)
    sigma = np.empty(x.shape[1])
    scratch = np.empty(x.shape[0] - 2)
    _c()[0](x.ctypes.data, x.shape[0], x.shape[1], sigma.ctypes.data, scratch.ctypes.data)
    return sigma


def still_noise_sigma(samples: np.ndarray) -> np.ndarray:
    """The noise standard deviation of each column of ``samples`` (at least 3 rows) of a still
    signal, from the mean square of the second differences (module docstring)."""
    x = _columns(samples)
    sigma = np.empty(x.shape[1])
    _c()[1](x.ctypes.data, x.shape[0], x.shape[1], sigma.ctypes.data)
    return sigma


__all__ = ["noise_sigma", "still_noise_sigma"]
