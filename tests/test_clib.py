"""The binding of the mechanisms' C library (controller/clib/__init__.py): a generated CasADi
Function called from the C side gives CasADi's own values, and a C state round-trips."""

import ctypes

import casadi as ca
import numpy as np
import pytest

from controller import clib
from fmu_src.compiled import CompiledFunction


def test_a_generated_function_called_from_c_gives_casadis_values():
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y")
    function = ca.Function("clib_probe", [x, y], [ca.sin(x) * y, ca.sumsqr(x) + y])
    handle = clib.c_function(CompiledFunction(function))
    call = clib.declare("est_call", ctypes.c_int, ctypes.POINTER(clib.EstFunction), ctypes.c_int,
                        ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p)
    x_value, y_value = np.array([0.3, -1.2, 2.5]), np.array([1.7])
    out0, out1 = np.zeros(3), np.zeros(1)
    args = (ctypes.c_void_p * 2)(x_value.ctypes.data, y_value.ctypes.data)
    results = (ctypes.c_void_p * 2)(out0.ctypes.data, out1.ctypes.data)
    assert call(handle.pointer, 2, args, 2, results) == 0
    expected = function(x_value, y_value)
    np.testing.assert_array_equal(out0, np.asarray(expected[0]).ravel())
    np.testing.assert_array_equal(out1, np.asarray(expected[1]).ravel())


def test_a_state_snapshot_restores_its_bytes_and_refuses_another_size():
    state = clib.CState(16)
    ctypes.memmove(state.buffer, b"0123456789abcdef", 16)
    saved = state.snapshot()
    ctypes.memset(state.buffer, 0, 16)
    state.restore(saved)
    assert state.snapshot().tobytes() == b"0123456789abcdef"
    assert state.snapshot().dtype == np.uint8   # a numeric array: the FMU state format's
    with pytest.raises(ValueError, match="16"):
        state.restore(b"short")


def test_a_state_its_check_refuses_leaves_the_previous_one():
    refuse_nonzero_first_byte = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)(
        lambda pointer: ctypes.cast(pointer, ctypes.POINTER(ctypes.c_ubyte))[0])
    state = clib.CState(4, check=refuse_nonzero_first_byte)
    state.restore(np.array([0, 1, 2, 3], dtype=np.uint8))
    with pytest.raises(ValueError, match="limits"):
        state.restore(b"\x05\x00\x00\x00")
    assert state.snapshot().tolist() == [0, 1, 2, 3]


def test_the_library_is_built_from_every_source_of_the_folder():
    names = {path.name for path in clib.source_files()}
    assert {"estimation.c", "estimation.h"} <= names
    assert clib.build_library().exists()
