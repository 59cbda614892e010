"""The dF_T/dt offset estimator's C port (controller/clib/csrc/force_rate_offset.c through
controller/estimation/offset.py): a snapshot continues bit for bit in a fresh instance, sizes
the C code does not hold are refused by name, and non-finite inputs leave the outputs finite."""

from __future__ import annotations

import ctypes
import math
from types import SimpleNamespace

import numpy as np
import pytest

from controller import clib
from controller.configurations.variants import make_nmpc
from controller.estimation.offset import EstimatorSettings, ForceRateOffsetEstimator
from fmu_src import leg
from fmu_src.fmi import state_format
from fmu_src.leg import HoppingParameters


@pytest.fixture(scope="module")
def robust():
    """The robust configuration: its ideal-actuator NMPC (5 states) and the actuator-aware
    one it hands over to (the "lag" model: 6 states)."""
    controller = make_nmpc("robust", deadline=None)
    yield controller
    controller.close()


def _nmpcs(robust) -> dict:
    return {"ideal": robust.nmpc, "lag": robust.adaptation.lag_controller}


def _samples(count: int, seed: int) -> list[tuple[np.ndarray, float, float]]:
    """Measurements near standing (F_T 0.5-2 kN, some flight samples below active_force), a
    command and the applied force [N]."""
    plant = HoppingParameters()
    x = leg.standing_state(plant)
    standing = np.append(leg.fiber_state_to_force_state(x, plant), 0.0)
    rng = np.random.default_rng(seed)
    samples = []
    for k in range(count):
        m = standing.copy()
        m[0] = 10.0 if k % 17 == 16 else rng.uniform(500.0, 2000.0)
        m[1] += rng.normal(0.0, 0.005)
        m[2] = rng.normal(0.0, 0.2)
        m[3], m[4] = rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)
        samples.append((m, float(rng.uniform(0.0, 800.0)), float(rng.uniform(0.0, 800.0))))
    return samples


def _run(estimator: ForceRateOffsetEstimator, model: np.ndarray,
         samples: list[tuple[np.ndarray, float, float]]) -> list[tuple[float, ...]]:
    out = []
    for m, command, applied in samples:
        offset = estimator.update(m)
        estimator.predict(m, command, model, applied)
        out.append((offset, estimator.offset, estimator.prediction, estimator.filtered_force,
                    estimator.last_error))
    return out


@pytest.mark.parametrize("variant", ["ideal", "lag"])
@pytest.mark.parametrize("force_sigma", [0.0, 15.0])
def test_a_snapshot_continues_bit_for_bit_in_a_fresh_instance(robust, variant, force_sigma):
    nmpc = _nmpcs(robust)[variant]
    settings = EstimatorSettings(min_offset=None, process_noise=1e6)
    first = ForceRateOffsetEstimator(nmpc, settings)
    first.set_measurement_noise(force_sigma)
    samples = _samples(120, seed=4)
    _run(first, nmpc.model_vector, samples[:60])
    assert math.isfinite(first.prediction)   # one pending
    # through the FMU state format (fmi2SerializeFMUstate: plain data only)
    _, _, decoded = state_format.decode(state_format.encode("offset", None,
                                                            {"s": first.snapshot()}))
    fresh = ForceRateOffsetEstimator(nmpc, settings)   # its noise: 0 until restored
    fresh.restore(decoded["s"])
    assert fresh.force_sigma == force_sigma and fresh.gain == first.gain
    assert _run(fresh, nmpc.model_vector, samples[60:]) == _run(first, nmpc.model_vector,
                                                                samples[60:])
    assert first.offset != 0.0


def test_the_lag_models_prediction_uses_the_applied_force(robust):
    """The sixth state entry reaches the generated function of the "lag" model only."""
    m, command, _ = _samples(1, seed=2)[0]
    predictions = {}
    for variant, nmpc in _nmpcs(robust).items():
        estimator = ForceRateOffsetEstimator(nmpc)
        for applied in (0.0, 600.0):
            estimator.predict(m, command, nmpc.model_vector, applied)
            predictions[variant, applied] = estimator.prediction
    assert predictions["ideal", 0.0] == predictions["ideal", 600.0]
    assert predictions["lag", 0.0] != predictions["lag", 600.0]


def test_sizes_the_c_code_does_not_hold_are_refused_by_name(robust):
    seven = SimpleNamespace(formulation=SimpleNamespace(n_state=7, settings=None))
    with pytest.raises(ValueError, match=r"n_state = 7.*allowed.*6"):
        ForceRateOffsetEstimator(seven)   # type: ignore[arg-type]
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    m, command, applied = _samples(1, seed=1)[0]
    short = robust.nmpc.model_vector[:-1]
    with pytest.raises(ValueError, match="model_vector has shape"):
        estimator.predict(m, command, short, applied)
    with pytest.raises(ValueError, match="force_sigma"):
        estimator.set_measurement_noise(2e5)
    with pytest.raises(ValueError, match="state has 3 bytes"):
        estimator.restore(b"abc")
    with pytest.raises(ValueError, match="state has dtype float64"):
        estimator.restore(np.zeros(8))


def test_the_c_code_refuses_a_bad_noise_itself(robust):
    """The C entry point (what the native FMU calls) checks sigma_F too: -1, state unchanged."""
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    estimator.set_measurement_noise(15.0)
    before = estimator.snapshot()
    set_noise = clib.declare("force_rate_offset_set_measurement_noise", ctypes.c_int,
                             ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double)
    for bad in (math.nan, -1.0, math.inf, 1e6):
        assert set_noise(*estimator.c_arguments, bad) == -1
    assert np.array_equal(estimator.snapshot(), before)


def test_non_finite_inputs_leave_the_outputs_finite(robust):
    for variant, nmpc in _nmpcs(robust).items():
        estimator = ForceRateOffsetEstimator(nmpc)
        estimator.set_measurement_noise(15.0)
        model = nmpc.model_vector
        good = _samples(30, seed=3)
        _run(estimator, model, good)
        offset = estimator.offset
        m, command, applied = good[0]
        for bad in (math.nan, math.inf, -math.inf):
            for entry in range(5):
                broken = m.copy()
                broken[entry] = bad
                estimator.predict(broken, command, model, applied)
                assert math.isnan(estimator.prediction), (variant, entry, bad)
                assert estimator.update(m) == estimator.nmpc_offset
                assert estimator.offset == offset   # no prediction: no correction
            for acting, at_start in ((bad, applied), (command, bad)):
                estimator.predict(m, acting, model, at_start)
                assert math.isnan(estimator.prediction), (variant, acting, at_start)
            estimator.predict(m, command, model, applied)
            assert math.isfinite(estimator.update(np.full(5, bad)))   # a lost force sample
            assert math.isnan(estimator.prediction) and estimator.offset == offset
        huge = m.copy()
        huge[0] = 1e308
        estimator.predict(huge, 1e308, model, 1e308)
        assert math.isfinite(estimator.update(m)) and math.isfinite(estimator.offset)
        assert math.isfinite(estimator.time_constant) and math.isfinite(estimator.nmpc_offset)
