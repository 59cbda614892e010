"""``ForceVelocitySlopeState`` of ``controller/clib/csrc/force_velocity_slope.h``, written out
from the header (the binding and the native FMU keep the state as bytes): the fields of a
snapshot or of the native FMU's serialised memory, for the tests that forge one. Each user
checks it against the real thing (its size against a snapshot's, its fields against what the
binding reports)."""

from __future__ import annotations

import ctypes

#: FORCE_VELOCITY_SLOPE_MAX_SPAN, FORCE_VELOCITY_SLOPE_MEASURED
MAX_SPAN, MEASURED = 64, 4


class SlopeState(ctypes.Structure):
    _fields_ = [("history", ctypes.c_double * MEASURED * MAX_SPAN),
                ("usable", ctypes.c_int * MAX_SPAN),
                ("next", ctypes.c_int), ("length", ctypes.c_int), ("has_regressor", ctypes.c_int),
                ("regressor_y", ctypes.c_double), ("regressor_phi", ctypes.c_double),
                ("theta", ctypes.c_double * 2), ("covariance", ctypes.c_double * 2 * 2),
                ("samples", ctypes.c_longlong), ("slope", ctypes.c_double),
                ("estimate", ctypes.c_double)]
